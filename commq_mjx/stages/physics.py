"""Stage 2, physics: MJX substeps in `lax.scan`, and the robots' kinematics read back."""

from __future__ import annotations

from commq_mjx._mjx import mjx  # first: quiets MJX's import

import jax
import jax.numpy as jnp
import mujoco

from commq_mjx import control, scene
from commq_mjx.stages.state import Kinematics
from commq_mjx.stages.world_spec import WorldSpec

# The physics state a step needs; mjx.step recomputes everything else in mjx.Data from it.
DATA_KEEP = ("time", "qpos", "qvel", "qacc_warmstart", "ctrl")  # act is empty: no activations


def advance(spec: WorldSpec, model: mjx.Model, data: mjx.Data, cmd: jax.Array) -> mjx.Data:
    """The decision's MJX substeps under commands (N, 2); each re-aims the velocity target along
    the robot's chord heading, so a held (v, omega) lands where the unicycle model says."""
    cfg, n = spec.scenario, spec.num_robots
    dt = cfg.decision_dt / cfg.substeps
    step = jax.vmap(mjx.step, in_axes=(None, 0)) if cfg.mjx_layout == "per_robot" else mjx.step
    v, w = cmd[:, 0], cmd[:, 1]
    vc = control.chord_speed(v, w, dt)

    def substep(data, _):
        qpos, qvel = data.qpos.reshape(n, 3), data.qvel.reshape(n, 3)
        th = control.chord_heading(qpos[:, 2], w, dt)
        target = jnp.stack([vc * jnp.cos(th), vc * jnp.sin(th), w], -1)
        ctrl = target + (target - qvel) / scene.TRACKING_STIFFNESS
        data = data.replace(ctrl=ctrl.reshape(data.ctrl.shape))
        return step(model, data), None

    data, _ = jax.lax.scan(substep, data, None, length=cfg.substeps)
    return data


def kinematics(data: mjx.Data, goal: jax.Array) -> Kinematics:
    """Poses, velocities and goal distances (N, ...) of `data`; goal (N, 2)."""
    n = goal.shape[0]
    qpos, qvel = data.qpos.reshape(n, 3), data.qvel.reshape(n, 3)
    pos = qpos[:, :2]
    heading = jnp.mod(qpos[:, 2] + jnp.pi, 2 * jnp.pi) - jnp.pi
    return Kinematics(pos=pos, heading=heading, vel=qvel[:, :2], omega=qvel[:, 2],
                      goal_dist=jnp.linalg.norm(goal - pos, axis=-1))


def build(spec: WorldSpec) -> tuple[mujoco.MjModel, mjx.Model, mjx.Data]:
    """The host model, the device model and the blank data a reset fills: one one-robot model
    vmapped over the robots (`per_robot`) or one model of all of them (`joint`)."""
    cfg, n = spec.scenario, spec.num_robots
    per_robot = cfg.mjx_layout == "per_robot"
    mj_model = scene.build_model(cfg, 1 if per_robot else n)
    # On this process's own device: MJX otherwise takes jax.devices()[0], which in a
    # multi-process run belongs to process 0 only.
    device = jax.local_devices()[0]
    model = mjx.put_model(mj_model, device=device, impl="jax")
    data0 = mjx.make_data(mj_model, device=device, impl="jax")
    if per_robot:
        data0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), data0)
    return mj_model, model, data0
