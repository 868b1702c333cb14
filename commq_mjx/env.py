"""The multi-robot world as a Brax `Env` whose pipeline_state is an `mjx.Data`, for ONE world.

Batching is `jax.vmap` (or Brax's `VmapWrapper`). Brax's wrappers need a scalar reward and done
per world, so `state.reward` is the mean over robots; the per-robot rewards the learners use are
`state.info['robot_reward']` (N,), and the tabular state indices are `state.info['state_index']`.

Actions are int32 (N,) indices into `control.action_table` or float (N, 2) (v, omega) commands.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from commq_mjx import control, features, metrics, network, reward, scene
from commq_mjx.config import (CommunityConfig, ControlConfig, ScenarioConfig, placement_jitter,
                              placement_slots, scenario_layout, split_overrides, static_goals)

CONTACT_TOL = 0.01  # metres: a gap below this counts as touching


def _wrap(a: jax.Array) -> jax.Array:
    return jnp.mod(a + jnp.pi, 2 * jnp.pi) - jnp.pi


class CommqNavEnv(Env):
    """Community-aware multi-robot navigation (`commq_nav` in Brax's registry).

    Build with configs, or with flat keywords naming their fields:
    `CommqNavEnv(num_robots=40, num_communities=5, lam=0.5)`.
    """

    def __init__(self, scenario: ScenarioConfig | None = None, community: CommunityConfig | None = None,
                 discretizer: features.Discretizer | None = None, control: ControlConfig | None = None,
                 **overrides):
        if overrides:
            scenario, community, control = split_overrides((scenario, community, control), **overrides)
        self.scenario = scenario or ScenarioConfig()
        self.community = community or CommunityConfig()
        self.control = control or ControlConfig()
        self.control.check_against(self.scenario)
        self.discretizer = discretizer or features.Discretizer()
        cfg = self.scenario
        n = cfg.num_robots
        self.num_robots = n
        self.num_slots = cfg.num_communities if self.community.label_source == "assigned" else n

        layout = scenario_layout(cfg)
        slots = placement_slots(cfg, layout)
        width = max(len(s) for s in slots)
        self._slots = jnp.asarray(np.stack([np.pad(s, ((0, width - len(s)), (0, 0))) for s in slots]),
                                  jnp.float32)
        self._slot_count = jnp.asarray([len(s) for s in slots])
        self._task_labels = jnp.asarray(cfg.assigned_labels)
        self._goals = jnp.asarray(static_goals(cfg, layout), jnp.float32)
        self._travel_heading = jnp.asarray(layout.travel_heading, jnp.float32)
        self._obstacles = cfg.obstacles

        self._per_robot = cfg.mjx_layout == "per_robot"
        self.mj_model: mujoco.MjModel = scene.build_model(cfg, 1 if self._per_robot else n)
        self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
        data0 = mjx.make_data(self.mj_model, impl="jax")
        if self._per_robot:
            data0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), data0)
        self._data0 = data0

    # ------------------------------------------------------------------ Brax Env interface
    @property
    def observation_size(self) -> int:
        return features.observation_size(self.community.aware)

    @property
    def action_size(self) -> int:
        """Length of one world's action vector: one discrete decision per robot."""
        return self.num_robots

    @property
    def num_actions(self) -> int:
        return control.NUM_ACTIONS

    @property
    def num_states(self) -> int:
        return self.discretizer.num_states(self.community.aware)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.scenario.decision_dt

    # ------------------------------------------------------------------ physics
    def _qpos(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        n = self.num_robots
        return data.qpos.reshape(n, 3), data.qvel.reshape(n, 3)

    def _physics(self, data: mjx.Data, cmd: jax.Array) -> mjx.Data:
        """MJX substeps; each re-aims the velocity target along the robot's chord heading."""
        dt = self.scenario.decision_dt / self.scenario.substeps
        step = jax.vmap(mjx.step, in_axes=(None, 0)) if self._per_robot else mjx.step
        v, w = cmd[:, 0], cmd[:, 1]
        vc = control.chord_speed(v, w, dt)

        def substep(data, _):
            qpos, qvel = self._qpos(data)
            th = control.chord_heading(qpos[:, 2], w, dt)
            target = jnp.stack([vc * jnp.cos(th), vc * jnp.sin(th), w], -1)
            ctrl = target + (target - qvel) / scene.TRACKING_STIFFNESS
            data = data.replace(ctrl=ctrl.reshape(data.ctrl.shape))
            return step(self.mjx_model, data), None

        data, _ = jax.lax.scan(substep, data, None, length=self.scenario.substeps)
        return data

    # ------------------------------------------------------------------ geometry helpers
    def _surfaces(self, pos: jax.Array) -> tuple[jax.Array, jax.Array]:
        """For each robot and each wall (4) then obstacle (M): the vector (N, 4+M, 2) from the robot
        centre to the nearest surface point, and the signed centre-to-surface distance (N, 4+M)."""
        L = self.scenario.arena_size
        x, y = pos[:, 0], pos[:, 1]
        zero = jnp.zeros_like(x)
        vecs = [jnp.stack([-x, zero], -1), jnp.stack([L - x, zero], -1),
                jnp.stack([zero, -y], -1), jnp.stack([zero, L - y], -1)]
        dists = [x, L - x, y, L - y]
        for o in self._obstacles:
            c = jnp.asarray(o.center)
            if o.kind == "box":
                h = jnp.asarray(o.size)
                q = jnp.clip(pos, c - h, c + h)
                inside = jnp.all(jnp.abs(pos - c) <= h, axis=-1)
                depth = jnp.min(h - jnp.abs(pos - c), axis=-1)
                vec = q - pos
                d = jnp.where(inside, -depth, jnp.linalg.norm(vec + 1e-12, axis=-1))
            else:
                if o.kind == "sphere":
                    centre, radius = jnp.broadcast_to(c, pos.shape), o.size[0]
                else:
                    hx, radius = o.size
                    centre = jnp.stack([jnp.clip(x, c[0] - hx, c[0] + hx), jnp.full_like(y, c[1])], -1)
                to_c = centre - pos
                dc = jnp.linalg.norm(to_c + 1e-12, axis=-1)
                vec = to_c * (1.0 - radius / jnp.maximum(dc, 1e-6))[:, None]
                d = dc - radius
            vecs.append(vec)
            dists.append(d)
        return jnp.stack(vecs, 1), jnp.stack(dists, -1)

    def _nearest_obstacle(self, pos: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """Vector (N, 2) to the nearest obstacle-or-wall surface point and its gap to the robot's
        surface (N,); then the gap to the nearest wall alone and to the nearest obstacle alone."""
        r = self.scenario.robot_radius
        vecs, d = self._surfaces(pos)
        i = jnp.argmin(d, axis=-1)
        vec = jnp.take_along_axis(vecs, i[:, None, None], 1)[:, 0]
        wall_gap = jnp.min(d[:, :4], -1) - r
        obstacle_gap = jnp.min(d[:, 4:], -1) - r if d.shape[1] > 4 else jnp.full_like(pos[:, 0], jnp.inf)
        return vec, jnp.min(d, -1) - r, wall_gap, obstacle_gap

    def _community_heading(self, labels, pos, goal):
        if self.community.label_source == "assigned":
            return self._travel_heading
        to_goal = goal - pos
        unit = to_goal / jnp.maximum(jnp.linalg.norm(to_goal, axis=-1, keepdims=True), 1e-6)
        mean, _ = features.segment_mean(unit, labels, self.num_slots)
        return jnp.arctan2(mean[:, 1], mean[:, 0])

    def _labels(self, info, adj, key, cold: bool):
        prev_labels, step = info["labels"], info["step"]
        if self.community.label_source == "assigned":
            return info["task_labels"]
        sweeps = self.community.detect_iters * (3 if cold else 1)
        if cold:
            return network.detect_communities(adj, jnp.arange(self.num_robots, dtype=jnp.int32), key, sweeps)
        due = jnp.mod(step, self.community.detect_every) == 0
        return jax.lax.cond(due, lambda: network.detect_communities(adj, prev_labels, key, sweeps),
                            lambda: prev_labels)

    def _exchange(self, info, adj, labels, centroid, mean_vel, radius, priority, counts, now):
        """On exchange steps (`now`), communities joined by a bridge swap aggregates; otherwise
        and elsewhere they keep what they last received."""
        s = self.num_slots
        links = network.community_links(adj, labels, s) & now & self.control.exchange
        alive = (counts[:, None] > 0) & (counts[None, :] > 0)
        take = lambda new, old: jnp.where(links.reshape(links.shape + (1,) * (new.ndim - 2)), new, old)
        b = lambda x: jnp.broadcast_to(x[None], (s,) + x.shape)
        return {
            "rx_centroid": take(b(centroid), info["rx_centroid"]),
            "rx_vel": take(b(mean_vel), info["rx_vel"]),
            "rx_radius": take(b(radius), info["rx_radius"]),
            "rx_priority": take(b(priority), info["rx_priority"]),
            "rx_valid": (info["rx_valid"] | links) & alive,
        }

    # ------------------------------------------------------------------ the shared observe path
    def _observe(self, info: dict, data: mjx.Data, key: jax.Array, cold: bool):
        """Everything derived from the new physics state: graph, labels, Formula 1, metrics."""
        cfg, ccfg = self.scenario, self.community
        qpos, qvel = self._qpos(data)
        pos, heading = qpos[:, :2], _wrap(qpos[:, 2])
        vel, omega = qvel[:, :2], qvel[:, 2]
        goal = info["goal"]
        goal_dist = jnp.linalg.norm(goal - pos, axis=-1)
        k_drop, k_detect = jax.random.split(key)

        dist = network.pairwise_distance(pos)
        adj = network.comm_graph(dist, cfg.comm_range, k_drop, ccfg.link_drop_prob)
        labels = self._labels(info, adj, k_detect, cold)
        s = self.num_slots
        centroid, counts = features.segment_mean(pos, labels, s)
        mean_vel, _ = features.segment_mean(vel, labels, s)
        mean_gd, _ = features.segment_mean(goal_dist, labels, s)
        spread = jnp.linalg.norm(pos - centroid[labels], axis=-1)
        radius = jax.ops.segment_max(spread, labels, s)
        radius = jnp.where(counts > 0, radius, 0.0)
        slot = info["slot"] if ccfg.label_source == "assigned" else features.rank_in_community(labels)
        offsets = features.desired_offsets(labels, slot, self._community_heading(labels, pos, goal),
                                           cfg.formation_shape, cfg.formation_spacing, s)
        exchange_now = jnp.asarray(cold) | (jnp.mod(info["step"], ccfg.exchange_every) == 0)
        rx = self._exchange(info, adj, labels, centroid, mean_vel, radius, -mean_gd, counts, exchange_now)

        # Nearest other community among the aggregates this robot's community has received.
        own = labels
        rc, rv = rx["rx_centroid"][own], rx["rx_vel"][own]  # (N, S, 2)
        valid = rx["rx_valid"][own] & (jnp.arange(s)[None, :] != own[:, None])
        dc = jnp.where(valid, jnp.linalg.norm(rc - pos[:, None], axis=-1), jnp.inf)
        j = jnp.argmin(dc, axis=-1)
        pick = lambda a: jnp.take_along_axis(a, j.reshape((-1, 1) + (1,) * (a.ndim - 2)), 1)[:, 0]
        other_known = jnp.any(valid, axis=-1)

        obst_vec, obst_gap, wall_gap, obstacle_only_gap = self._nearest_obstacle(pos)
        rdist = jnp.where(jnp.eye(self.num_robots, dtype=bool), jnp.inf, dist)
        near = jnp.argmin(rdist, axis=-1)
        ego = lambda v: features.rotate(v, -heading)
        percepts = features.Percepts(
            goal_ego=ego(goal - pos),
            speed=jnp.linalg.norm(vel, axis=-1),
            turn_rate=omega,
            obstacle_ego=ego(obst_vec),
            obstacle_gap=obst_gap,
            robot_ego=ego(pos[near] - pos),
            robot_gap=jnp.min(rdist, axis=-1) - 2 * cfg.robot_radius,
            centroid_ego=ego(centroid[labels] - pos),
            community_vel_ego=ego(mean_vel[labels]),
            community_progress=mean_gd[labels] - goal_dist,
            place_ego=ego(centroid[labels] + offsets - pos),
            other_known=other_known,
            other_ego=jnp.where(other_known[:, None], ego(pick(rc) - pos), 0.0),
            other_radius=jnp.where(other_known, pick(rx["rx_radius"][own]), 0.0),
            other_vel_ego=jnp.where(other_known[:, None], ego(pick(rv) - vel), 0.0),
        )
        obs = features.observation(percepts, cfg.arena_size, cfg.max_speed, cfg.max_turn_rate, ccfg.aware)
        state_index = self.discretizer(percepts, ccfg.aware)

        collide = metrics.collision_matrix(dist, cfg.robot_radius)
        conflict = metrics.conflict_matrix(dist, labels, cfg.safety_distance)
        msgs = network.message_counts(adj, labels, s, exchange_now)
        _, bridge_robots = network.bridges(adj, labels)
        derived = dict(
            pos=pos, heading=heading, vel=vel, omega=omega, goal_dist=goal_dist, labels=labels,
            comm_adj=adj, state_index=state_index, conflict=conflict, place=centroid[labels] + offsets,
            community_vel=mean_vel[labels], priority=-mean_gd, **rx,
        )
        events = dict(
            collided=jnp.any(collide, axis=1),
            touching_obstacle=obstacle_only_gap < CONTACT_TOL,
            touching_wall=wall_gap < CONTACT_TOL,
            formation_dev=jnp.linalg.norm((pos - centroid[labels]) - offsets, axis=-1),
            centroid_dist=spread,
            in_conflict=jnp.any(conflict, axis=1),
        )
        step_metrics = {
            "env/collisions": metrics.upper_pairs(collide),
            "env/conflicts": metrics.upper_pairs(conflict),
            "env/conflict_onsets": metrics.upper_pairs(conflict & ~info["conflict"]),
            "env/min_separation": metrics.min_separation(dist),
            "env/formation_error": metrics.formation_error(pos, labels, offsets, s),
            "env/mean_goal_distance": jnp.mean(goal_dist),
            "env/modularity": network.modularity(adj, labels, s),
            "env/num_communities": jnp.sum(counts > 0).astype(jnp.float32),
            "env/bridge_robots": jnp.sum(bridge_robots).astype(jnp.float32),
            "env/messages_community": msgs["community"],
            "env/messages_all_neighbours": msgs["all_neighbours"],
            "env/messages_all_to_all": msgs["all_to_all"],
        }
        return obs, derived, events, step_metrics

    # ------------------------------------------------------------------ reset / step
    def reset(self, rng: jax.Array) -> State:
        """Robots placed without overlap inside their community's region, random headings."""
        cfg = self.scenario
        k_place, k_jit, k_head, k_rest = jax.random.split(rng, 4)
        jit = placement_jitter(cfg)
        starts = []
        for c, size in enumerate(cfg.community_sizes):
            kc = jax.random.fold_in(k_place, c)
            score = jnp.where(jnp.arange(self._slots.shape[1]) < self._slot_count[c],
                              jax.random.uniform(kc, (self._slots.shape[1],)), jnp.inf)
            starts.append(self._slots[c][jnp.argsort(score)[:size]])
        pos = jnp.concatenate(starts, 0)
        pos = pos + jax.random.uniform(k_jit, pos.shape, minval=-jit, maxval=jit)
        heading = jax.random.uniform(k_head, (self.num_robots,), minval=-jnp.pi, maxval=jnp.pi)
        return self.reset_to(k_rest, pos, heading)

    def reset_to(self, rng: jax.Array, pos: jax.Array, heading: jax.Array, goal: jax.Array | None = None,
                 task_labels: jax.Array | None = None, slot: jax.Array | None = None) -> State:
        """A state with the given poses (N, 2), (N,) and optionally goals (N, 2), task
        communities (N,) and formation places (N,) (tests, figures, hand-made scenarios)."""
        task_labels = self._task_labels if task_labels is None else jnp.asarray(task_labels, jnp.int32)
        slot = features.rank_in_community(task_labels) if slot is None else jnp.asarray(slot, jnp.int32)
        k_obs, k_next = jax.random.split(rng)
        qpos = jnp.concatenate([pos, heading[:, None]], -1)
        data = self._data0.replace(qpos=qpos.reshape(self._data0.qpos.shape))
        n, s = self.num_robots, self.num_slots
        info = {
            "goal": self._goals if goal is None else jnp.asarray(goal, jnp.float32),
            "labels": task_labels if self.community.label_source == "assigned"
            else jnp.arange(n, dtype=jnp.int32),
            "task_labels": task_labels,
            "slot": slot,
            "step": jnp.zeros((), jnp.int32),
            "conflict": jnp.zeros((n, n), bool),
            "rx_centroid": jnp.zeros((s, s, 2)), "rx_vel": jnp.zeros((s, s, 2)),
            "rx_radius": jnp.zeros((s, s)), "rx_priority": jnp.zeros((s, s)),
            "rx_valid": jnp.zeros((s, s), bool),
            "yield_timer": jnp.zeros((n,), jnp.int32),
        }
        obs, derived, _, step_metrics = self._observe(info, data, k_obs, cold=True)
        zeros = jnp.zeros((n,))
        info.update(derived)
        info.update(
            start_pos=pos, path_length=zeros, arrived=jnp.zeros((n,), bool),
            arrival_step=jnp.full((n,), -1, jnp.int32), robot_reward=zeros,
            time_up=jnp.zeros((), bool), rng=k_next,
        )
        m = {**step_metrics, **self._zero_event_metrics()}
        return State(pipeline_state=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=m, info=info)

    def _zero_event_metrics(self) -> dict:
        keys = ["env/obstacle_contacts", "env/wall_contacts", "env/arrivals", "env/arrived_fraction"]
        keys += [f"reward/{t}" for t in reward.IND_TERMS + reward.COM_TERMS]
        keys += ["reward/individual", "reward/community", "reward/total"]
        return {k: jnp.zeros(()) for k in keys}

    def _command(self, info: dict, learned: jax.Array, active: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Learned (v, omega) -> formation blend -> parking -> wall guard -> safety filter; also
        the robots' yield-manoeuvre timers for the next step."""
        cfg, ctl = self.scenario, self.control
        pos, heading = info["pos"], info["heading"]
        cmd = learned
        if ctl.formation_blend > 0:
            form = control.formation_command(pos, heading, info["place"], info["community_vel"],
                                             ctl.formation_gain, ctl.projection_distance,
                                             cfg.max_speed, cfg.max_turn_rate)
            cmd = control.blend(cmd, form, ctl.formation_blend)
        cmd = jnp.where(active[:, None], cmd, 0.0)  # an arrived robot parks
        r = cfg.robot_radius
        cmd = control.wall_guard(pos, heading, cmd, cfg.decision_dt, r, cfg.arena_size - r)
        if ctl.safety_filter:
            shares = control.pair_shares(info["labels"], info["priority"], info["rx_priority"],
                                         info["rx_valid"], ctl.yield_share)
            vecs, dists = self._surfaces(pos)
            normals = -vecs / jnp.maximum(jnp.linalg.norm(vecs, axis=-1, keepdims=True), 1e-9)
            timer = info["yield_timer"]
            cmd, started = control.safety_filter(
                cmd, pos, heading, shares, normals, dists - r, (timer > 0) & active,
                dt=cfg.decision_dt, robot_radius=r, margin=ctl.safety_margin, gamma=ctl.barrier_rate,
                sensing_range=ctl.sensing_range, yield_turn=ctl.yield_turn, max_speed=cfg.max_speed,
                max_turn_rate=cfg.max_turn_rate)
            return cmd, jnp.where(started, ctl.yield_steps, jnp.maximum(timer - 1, 0))
        return cmd, info["yield_timer"]

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self.scenario
        info = dict(state.info)
        arrived = info["arrived"]
        active = ~arrived
        cmd, info["yield_timer"] = self._command(
            info, control.to_command(action, cfg.max_speed, cfg.max_turn_rate), active)
        data = self._physics(state.pipeline_state, cmd)

        key, k_obs = jax.random.split(info["rng"])
        info["step"] = info["step"] + 1
        prev_pos, prev_gd = info["pos"], info["goal_dist"]
        obs, derived, ev, step_metrics = self._observe(info, data, k_obs, cold=False)
        gd = derived["goal_dist"]
        arrived_now = active & (gd < cfg.goal_radius)
        touching = ev["touching_obstacle"] | ev["touching_wall"]
        robot_reward, terms = reward.community_reward(
            self.community, prev_goal_dist=prev_gd, goal_dist=gd, active=active,
            arrived_now=arrived_now, collided=ev["collided"], touching=touching,
            formation_dev=ev["formation_dev"], centroid_dist=ev["centroid_dist"],
            in_conflict=ev["in_conflict"],
        )
        info.update(derived)
        arrived = arrived | arrived_now
        all_arrived = jnp.all(arrived)
        time_up = info["step"] >= cfg.episode_steps
        info.update(
            path_length=info["path_length"] + jnp.linalg.norm(derived["pos"] - prev_pos, axis=-1),
            arrived=arrived,
            arrival_step=jnp.where(arrived_now, info["step"], info["arrival_step"]),
            robot_reward=robot_reward, time_up=time_up & ~all_arrived, rng=key,
        )
        m = dict(step_metrics)
        m.update({
            "env/obstacle_contacts": jnp.sum(ev["touching_obstacle"]).astype(jnp.float32),
            "env/wall_contacts": jnp.sum(ev["touching_wall"]).astype(jnp.float32),
            "env/arrivals": jnp.sum(arrived_now).astype(jnp.float32),
            "env/arrived_fraction": jnp.mean(arrived.astype(jnp.float32)),
        })
        m.update({f"reward/{k}": jnp.mean(v) for k, v in terms.items()})
        done = (all_arrived | time_up).astype(jnp.float32)
        return state.replace(pipeline_state=data, obs=obs, reward=jnp.mean(robot_reward), done=done,
                             metrics=m, info=info)
