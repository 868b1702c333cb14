"""The multi-robot world as a Brax `Env` whose pipeline_state is an `mjx.Data`, for ONE world.

Batching is `jax.vmap` (or Brax's `VmapWrapper`). Brax's wrappers need a scalar reward and done
per world, so `state.reward` is the mean over robots; everything per robot is in the typed
`World` at `state.info["world"]` (the per-robot rewards the learners use are
`World.robot_reward` (N,), the tabular state indices `World.state_index`).

This class holds the Brax contract and the order of the stages; the stages live beside it in
`commq_mjx.stages`, each a pure function of the world's static `WorldSpec` and the typed state:

    drive -> physics -> sensing (graph and communities -> exchange -> percepts)
          -> events -> reward (`reward`, Formula 2) -> episode (and metrics)

Actions are int32 (N,) indices into `control.action_table` or float (N, 2) (v, omega) commands.
The env of a run is built by `env_from_run`. Importing this module registers the env with Brax
as `commq_nav`.
"""

from __future__ import annotations

import dataclasses

import commq_mjx._mjx  # noqa: F401  (first: quiets MJX's import)

import jax
import jax.numpy as jnp
from brax import envs as _brax_envs
from brax.envs.base import Env, State

from commq_mjx import ENV_NAME, control, features, reward
from commq_mjx.config import (
    CommunityConfig,
    ControlConfig,
    DiscretizerConfig,
    LearnerConfig,
    RunConfig,
    ScenarioConfig,
    check_control_against,
    split_overrides,
)
from commq_mjx.stages import drive, episode, events, physics, sensing, start
from commq_mjx.stages.episode import FILTER_METRICS, STEP_METRICS  # noqa: F401  (their home for callers)
from commq_mjx.stages.state import Kinematics, Observed, Outcome, World
from commq_mjx.stages.world_spec import Variant, WorldSpec, variant_of  # noqa: F401  (env.variant_of: an arm's variant)

# Flat keywords that set fields of the learner part (what the robots see, the discount).
LEARNER_KEYWORDS = ("state", "gamma")


def env_from_run(run: RunConfig, scenario: ScenarioConfig | None = None, community: CommunityConfig | None = None,
                 control: ControlConfig | None = None) -> "CommqNavEnv":
    """The env of a run, or with other parts the env it is evaluated or benchmarked on: the run's
    discretizer and its learner part (the state it sees, the gamma its shaping uses)."""
    return CommqNavEnv(scenario or run.scenario, community or run.community, control or run.control,
                       run.discretizer, run.learner)


class CommqNavEnv(Env):
    """Community-aware multi-robot navigation (`commq_nav` in Brax's registry).

    Build with config parts, or with flat keywords naming their fields (`scenario` may be a
    scenario name): `CommqNavEnv(num_robots=40, num_communities=5, lam=0.5, scenario="dense")`.
    The learner part gives `state`, what the robots' learners see: 'community' (s_i = [x_i,
    x̄_c(i)]) or 'independent' (x_i only), and `gamma`, the discount that the formation shaping
    gamma Phi' - Phi uses: the learner's own, one field for both
    (`brax.envs.get_environment("commq_nav", gamma=0.95)` shapes with 0.95).
    `community_reward` (default: with the community state) adds lambda r_com to the reward.
    The control part defaults to the full layer a run trains with (`ControlConfig()` ==
    `RunConfig().control`: formation term, safety filter, exchange), so the registry's env is the
    system that trains by default; `control=ControlConfig.off()` is the learner alone.
    """

    def __init__(self, scenario: ScenarioConfig | str | None = None, community: CommunityConfig | None = None,
                 control: ControlConfig | None = None, discretizer: DiscretizerConfig | None = None,
                 learner: LearnerConfig | None = None, **overrides):
        if isinstance(scenario, str):
            overrides["name"] = scenario
            scenario = None
        mine = {k: overrides.pop(k) for k in LEARNER_KEYWORDS if k in overrides}
        learner = learner or LearnerConfig()
        learner = dataclasses.replace(learner, **mine) if mine else learner
        parts = split_overrides({"scenario": scenario, "community": community, "control": control,
                                 "discretizer": discretizer}, **overrides)
        for p in (*parts.values(), learner):
            p.check()
        check_control_against(parts["control"], parts["scenario"])
        self.spec = WorldSpec.build(parts["scenario"], parts["community"], parts["control"], parts["discretizer"],
                                    learner)
        sp = self.spec
        self.scenario, self.community, self.control, self.discretizer = sp.scenario, sp.community, sp.control, \
            sp.discretizer
        self.learner = learner
        self.num_robots, self.num_labels, self.lam = sp.num_robots, sp.num_labels, sp.lam
        self.episode_steps = sp.episode_steps  # the time limit in decisions
        self.mj_model, self.mjx_model, data0 = physics.build(sp)
        self.mjx_data0 = data0  # public: the blank data a reset fills (benchmarks step it bare)

    # ------------------------------------------------------------------ Brax Env interface
    @property
    def state_kind(self) -> str:
        return self.learner.state

    @property
    def community_state(self) -> bool:
        return self.spec.community_state

    @property
    def observation_size(self) -> int:
        return features.observation_size()

    @property
    def action_size(self) -> int:
        """Length of one world's action vector: one discrete decision per robot."""
        return self.num_robots

    @property
    def num_actions(self) -> int:
        return control.NUM_ACTIONS

    @property
    def num_states(self) -> int:
        return features.num_states(self.discretizer, self.control.safety_filter)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.scenario.decision_dt

    def describe(self, lanes: bool = False) -> str:
        """One line: the state the learners see, and how pairs are found. `lanes`: a fused
        program's env, whose state kind and lambda are each lane's own (left out here)."""
        sizes = " x ".join(map(str, features.digit_sizes(self.discretizer, self.control.safety_filter)))
        pairs, why = self.scenario.neighbor_choice()
        auto = f" ({why})" if self.scenario.neighbors == "auto" else ""
        state = "" if lanes else f"{self.state_kind} state: "
        lam = "" if lanes else f"lambda {self.lam:g}; "
        return (f"{state}{self.num_states} tabular states ({sizes}) or {self.observation_size} features; "
                f"{self.num_actions} actions; {lam}pairs: {pairs}{auto}")

    @staticmethod
    def world(state: State) -> World:
        return state.info["world"]

    # ------------------------------------------------------------------ reset
    def reset(self, rng: jax.Array, variant: Variant | None = None) -> State:
        """Robots placed without overlap inside their community's region, random headings.
        `variant`: this world's arm in a fused program (default: the env's own config); it is
        kept in `info["variant"]`, and every step of the episode reads it there."""
        k_place, k_jit, k_head, k_rest = jax.random.split(rng, 4)
        pos, heading = start.placement(self.spec, k_place, k_jit, k_head)
        if self.scenario.goal_assignment == "index":
            return self.reset_to(k_rest, pos, heading, variant=variant)
        goal, rank = start.assign_goals(self.spec, pos)
        return self.reset_to(k_rest, pos, heading, goal=goal, rank=rank, variant=variant)

    def reset_to(self, rng: jax.Array, pos: jax.Array, heading: jax.Array, goal: jax.Array | None = None,
                 task_labels: jax.Array | None = None, rank: jax.Array | None = None,
                 variant: Variant | None = None) -> State:
        """A state with the given poses (N, 2), (N,) and optionally goals (N, 2), task
        communities (N,) and formation ranks (N,) (tests, figures, hand-made scenarios)."""
        variant = self.spec.default_variant() if variant is None else variant
        k_obs, k_next = jax.random.split(rng)
        w = start.blank_world(self.spec, k_next, pos, heading, goal, task_labels, rank)
        qpos = jnp.concatenate([pos, heading[:, None]], -1)
        data = self.mjx_data0.replace(qpos=qpos.reshape(self.mjx_data0.qpos.shape))
        o = self._observe(w, physics.kinematics(data, w.goal), k_obs, variant, cold=True)
        m = {**episode.pair_metrics(self.spec, o.world, o.communities, o.pairs, o.exchange_now),
             **episode.outcome_metrics(self.spec, None)}
        return State(pipeline_state=data, obs=o.obs, reward=jnp.zeros(()), done=jnp.zeros(()), metrics=m,
                     info={"world": o.world, "variant": variant})

    # ------------------------------------------------------------------ step
    def step(self, state: State, action: jax.Array) -> State:
        """One decision of every robot: `action` int (N,) indices into `control.action_table`
        (clipped into range) or float (N, 2) (v, omega) commands (clipped to the limits; a
        non-finite command is replaced by stop and counted in env/nonfinite_commands)."""
        sp, action, prev, v = self.spec, self._checked(action), self.world(state), state.info["variant"]
        cmds = drive.decide(sp, prev, action, v.blend, v.keep)
        data = physics.advance(sp, self.mjx_model, state.pipeline_state, cmds.cmd)
        key, k_obs = jax.random.split(prev.rng)
        w = prev.replace(step=prev.step + 1, yield_timer=cmds.yield_timer, waited=cmds.waited, held=cmds.held, rng=key)
        o = self._observe(w, physics.kinematics(data, w.goal), k_obs, v, cold=False)
        w, ev = o.world, o.events
        arrived_now = episode.arrivals(sp, prev, w)
        robot_reward, terms = reward.community_reward(
            sp.community, v.lam, discount=sp.gamma, prev_goal_dist=prev.goal_dist, goal_dist=w.goal_dist,
            active=~prev.arrived, arrived_now=arrived_now, collision_onset=ev.collision_onset,
            overlapping=ev.overlapping, near_gap=ev.near_gap, touching=ev.touching_obstacle | ev.touching_wall,
            filter_cut=cmds.filter_cut, prev_potential=prev.potential, potential=w.potential,
            centroid_dist=ev.centroid_dist, conflict_onset=ev.conflict_onset, in_conflict=ev.in_conflict)
        w, done = episode.advance(sp, prev, w, arrived_now, robot_reward)
        out = Outcome(commands=cmds, events=ev, arrived_now=arrived_now, arrived=w.arrived, terms=terms)
        m = {**episode.pair_metrics(sp, w, o.communities, o.pairs, o.exchange_now),
             **episode.outcome_metrics(sp, out)}
        return state.replace(pipeline_state=data, obs=o.obs, reward=jnp.mean(robot_reward), done=done, metrics=m,
                             info={**state.info, "world": w})

    def _observe(self, w: World, kin: Kinematics, key: jax.Array, v: Variant, cold: bool) -> Observed:
        """Sensing and events at the new positions (reset and step alike), and the world
        updated to what they found."""
        sp = self.spec
        c = sensing.communities(sp, w, kin, key, cold)
        exchange_now = jnp.asarray(cold) | (jnp.mod(w.step, sp.community.exchange_every) == 0)
        rx = sensing.exchange(sp, w, c, exchange_now, v.exchange)
        near = events.near_pairs(sp, w, kin.pos, c.labels)
        sensed = sensing.percepts(sp, kin, w.goal, c, rx, w.held, near, v.community)
        pe = events.pair_events(sp, w, c.labels, near, cold).replace(nearest=sensed.nearest_dist)
        collide, conflict = events.kept(pe)
        formation_dev = jnp.linalg.norm((kin.pos - c.centroid[c.labels]) - c.offsets, axis=-1)
        w = w.replace(pos=kin.pos, heading=kin.heading, vel=kin.vel, omega=kin.omega, goal_dist=kin.goal_dist,
                      labels=c.labels, priority=-c.mean_goal_dist, place=sensed.place,
                      community_vel=c.mean_vel[c.labels], exchange=rx, conflict=conflict, collide=collide,
                      state_index=sensed.state_index, surfaces=sensed.surfaces,
                      potential=reward.formation_potential(sp.community, formation_dev))
        return Observed(world=w, obs=sensed.obs, communities=c, exchange_now=exchange_now,
                        events=events.robot_events(pe, sensed, c), pairs=pe)

    def _checked(self, action) -> jax.Array:
        action = jnp.asarray(action)
        n = self.num_robots
        ok = action.shape == (n,) if jnp.issubdtype(action.dtype, jnp.integer) else action.shape == (n, 2)
        if not ok or action.dtype == jnp.bool_:
            raise ValueError(f"action of shape {action.shape} and dtype {action.dtype} is invalid: allowed int ({n},) "
                             f"action indices or float ({n}, 2) (v, omega) commands for one world")
        return action

    # ------------------------------------------------------------------ checkpoints
    @staticmethod
    def checkpoint_state(state: State) -> dict:
        """The part of a (batched) state a checkpoint keeps: mjx.Data cut to what a step reads,
        the world's fields but its surfaces (they follow from the positions; so checkpoints keep
        the tree they had before the world held them)."""
        data = {k: getattr(state.pipeline_state, k) for k in physics.DATA_KEEP}
        w = state.info["world"]
        world = {f.name: getattr(w, f.name) for f in dataclasses.fields(w) if f.name != "surfaces"}
        return {"data": data, "obs": state.obs, "reward": state.reward, "done": state.done,
                "metrics": state.metrics, "world": world}

    def restore_state(self, kept: dict, template: State) -> State:
        """Inverse of `checkpoint_state`, rebuilding mjx.Data from the template's and the
        surfaces from the positions."""
        data = template.pipeline_state.replace(**kept["data"])
        pos = kept["world"]["pos"]
        surfaces = jax.jit(lambda p: sensing.surfaces_at(self.spec, p))(pos) if self.control.safety_filter else None
        w = World(**kept["world"], surfaces=surfaces)
        return template.replace(pipeline_state=data, obs=kept["obs"], reward=kept["reward"], done=kept["done"],
                                metrics=kept["metrics"], info={**template.info, "world": w})


_brax_envs.register_environment(ENV_NAME, CommqNavEnv)
