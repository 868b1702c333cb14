"""Stage 1, drive: each robot's action becomes the (v, omega) it drives (docs/CONTROL.md):
action -> (v, omega) -> formation blend -> parking -> wall guard -> steering and safety filter."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from commq_mjx import control, neighbors
from commq_mjx.stages.state import Commands, World
from commq_mjx.stages.world_spec import WorldSpec


def decide(spec: WorldSpec, w: World, action: jax.Array, blend: jax.Array | None = None,
           keep: jax.Array | None = None) -> Commands:
    """The commands of int (N,) actions or float (N, 2) (v, omega) commands; a command with a
    non-finite entry is replaced by stop (0, 0) and counted. `blend`: the world's formation beta
    (`Variant.blend`; default the spec's): the term's code is in the program where the spec's
    beta is > 0 (a fused program's: the largest of its arms'), and a world of beta 0 selects the
    learned command, exactly what its arm computes alone without that code."""
    cfg, ctl = spec.scenario, spec.control
    finite = jnp.all(jnp.isfinite(action), axis=-1) if action.ndim == 2 else jnp.ones(action.shape, bool)
    if action.ndim == 1 and ctl.action_frame == "goal":
        cmd = control.goal_frame_command(action, w.pos, w.heading, w.goal, cfg.max_speed, cfg.max_turn_rate)
    else:
        cmd = control.to_command(jnp.where(finite[:, None], action, 0.0) if action.ndim == 2 else action,
                                 cfg.max_speed, cfg.max_turn_rate)
    pairs = spec.neighbourhood.near(w.pos, ((w.labels, -1),))
    labels_j = pairs.extra[0]
    if ctl.formation_blend > 0:
        form = control.formation_command(w.pos, w.heading, w.place, w.community_vel, ctl.formation_gain,
                                         ctl.projection_distance, cfg.max_speed, cfg.max_turn_rate, w.labels,
                                         ctl.formation_repulsion, ctl.repulsion_range, cfg.robot_radius, pairs,
                                         labels_j)
        cmd = control.blend(cmd, form, ctl.formation_blend, None) if blend is None else control.blend(
            cmd, form, blend, keep)
    active = ~w.arrived
    cmd = jnp.where(active[:, None], cmd, 0.0)  # an arrived robot parks
    r = cfg.robot_radius
    cmd = control.wall_guard(w.pos, w.heading, cmd, cfg.decision_dt, r, cfg.arena - r)
    none = jnp.zeros_like(active)
    out = Commands(cmd=cmd, yield_timer=w.yield_timer, waited=w.waited, held=none,
                   filter_cut=jnp.zeros(active.shape), waiting=none, nonfinite=~finite)
    return _filter(spec, w, out, active, pairs, labels_j) if ctl.safety_filter else out


def _filter(spec: WorldSpec, w: World, c: Commands, active: jax.Array, pairs: neighbors.Candidates,
            labels_j: jax.Array) -> Commands:
    """Avoidance steering and the safety filter (`control.safety_filter`) on the commands;
    the robots' yield-manoeuvre timers and wait counts for the next step, which robots the
    filter held back (changed their command) and the speed it took away."""
    cfg, ctl = spec.scenario, spec.control
    r, cmd = cfg.robot_radius, c.cmd
    if ctl.steer_gain > 0:
        cmd = control.avoid_steering(cmd, w.pos, w.heading, r, ctl.steer_range, ctl.steer_gain, cfg.max_turn_rate,
                                     pairs=pairs)
    shares = control.pair_shares(w.labels, w.priority, w.exchange.priority, w.exchange.valid, ctl.yield_share,
                                 pairs, labels_j)
    f = control.safety_filter(
        cmd, w.pos, w.heading, shares, w.surfaces.normal, w.surfaces.gap, (w.yield_timer > 0) & active, w.waited,
        dt=cfg.decision_dt, robot_radius=r, margin=ctl.safety_margin, barrier_rate=ctl.barrier_rate,
        sensing_range=ctl.sensing_range, yield_turn=ctl.yield_turn, max_speed=cfg.max_speed,
        max_turn_rate=cfg.max_turn_rate, max_wait=ctl.max_wait, pairs=pairs)
    cut = jnp.maximum(cmd[:, 0] - f.cmd[:, 0], 0.0) / cfg.max_speed
    timer = jnp.where(f.started, ctl.yield_steps, jnp.maximum(w.yield_timer - 1, 0))
    return c.replace(cmd=f.cmd, yield_timer=timer, waited=jnp.where(f.waiting, w.waited + 1, 0), waiting=f.waiting,
                     filter_cut=cut, held=active & ((cut > 1e-3) | (jnp.abs(cmd[:, 1] - f.cmd[:, 1]) > 1e-3)))
