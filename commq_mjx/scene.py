"""MJCF scene generated from a ScenarioConfig: unicycle robots, arena walls, obstacles.

Each robot is a sphere on slide-x, slide-y and hinge-yaw joints, each driven by a velocity
actuator. Gravity is off and there is no floor contact; robots carry contype=1/conaffinity=2 and
obstacles and walls contype=2/conaffinity=1, so MJX never forms robot-robot contact pairs.
"""

from __future__ import annotations

import mujoco

from commq_mjx.config import ScenarioConfig

ROBOT_MASS = 1.0
ROBOT_YAW_INERTIA = 0.05
# S = dt * kv / mass. Under implicitfast a velocity actuator gives v' = (v + S v_target) / (1 + S);
# the env cancels that lag exactly (v_target = v_cmd + (v_cmd - v) / S), so free motion follows the
# command at any S. S stays low so that actuators cannot push a robot through an obstacle in
# contact mode (S = 100 and above tunnelled through a 2 m box at 1 m/s in a check with MuJoCo).
TRACKING_STIFFNESS = 5.0
ROBOT_Z = 0.5
WALL_THICKNESS = 0.5


def actuator_gains(cfg: ScenarioConfig) -> tuple[float, float]:
    dt = cfg.decision_dt / cfg.substeps
    return TRACKING_STIFFNESS * ROBOT_MASS / dt, TRACKING_STIFFNESS * ROBOT_YAW_INERTIA / dt


def _robot_xml(i: int, cfg: ScenarioConfig) -> str:
    yaw = ROBOT_YAW_INERTIA
    return f"""
    <body name="robot{i}" pos="0 0 {ROBOT_Z}">
      <inertial pos="0 0 0" mass="{ROBOT_MASS}" diaginertia="{yaw} {yaw} {yaw}"/>
      <joint name="x{i}" type="slide" axis="1 0 0"/>
      <joint name="y{i}" type="slide" axis="0 1 0"/>
      <joint name="yaw{i}" type="hinge" axis="0 0 1"/>
      <geom name="robot{i}" type="sphere" size="{cfg.robot_radius}" contype="1" conaffinity="2" condim="1"/>
    </body>"""


def _static_xml(cfg: ScenarioConfig) -> str:
    L, t, z = cfg.arena, WALL_THICKNESS, ROBOT_Z
    h = 2 * z
    walls = [
        ("wall_w", -t, L / 2, t, L / 2 + 2 * t),
        ("wall_e", L + t, L / 2, t, L / 2 + 2 * t),
        ("wall_s", L / 2, -t, L / 2 + 2 * t, t),
        ("wall_n", L / 2, L + t, L / 2 + 2 * t, t),
    ]
    out = [
        f'<geom name="{n}" type="box" pos="{x} {y} {z}" size="{sx} {sy} {h}" contype="2" conaffinity="1" condim="1"/>'
        for n, x, y, sx, sy in walls
    ]
    for k, o in enumerate(cfg.obstacle_set):
        out.append(f'<geom name="obstacle{k}" {o.mjcf(z, h)} contype="2" conaffinity="1" condim="1"/>')
    return "\n    ".join(out)


def scene_xml(cfg: ScenarioConfig, num_robots: int | None = None) -> str:
    """The MJCF text; `num_robots` overrides cfg.num_robots (1 for the per-robot layout)."""
    n = cfg.num_robots if num_robots is None else num_robots
    kv_lin, kv_yaw = actuator_gains(cfg)
    contact_flag = "enable" if cfg.contact_mode == "obstacles" else "disable"
    actuators = "\n    ".join(
        f'<velocity name="vx{i}" joint="x{i}" kv="{kv_lin}"/>'
        f'<velocity name="vy{i}" joint="y{i}" kv="{kv_lin}"/>'
        f'<velocity name="w{i}" joint="yaw{i}" kv="{kv_yaw}"/>'
        for i in range(n)
    )
    robots = "".join(_robot_xml(i, cfg) for i in range(n))
    return f"""<mujoco model="commq_nav">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.decision_dt / cfg.substeps}" integrator="implicitfast" gravity="0 0 0">
    <flag contact="{contact_flag}" frictionloss="disable" equality="disable" limit="disable"/>
  </option>
  <worldbody>
    {_static_xml(cfg)}
    {robots}
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""


def build_model(cfg: ScenarioConfig, num_robots: int | None = None) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(scene_xml(cfg, num_robots))
