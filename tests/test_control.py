"""Motion control and coordination: action mapping, formation keeping, the safety filter, the
priority rule and the exchange switch."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import control
from commq_mjx.config import ControlConfig, Obstacle, ScenarioConfig
from commq_mjx.env import CommqNavEnv

from .conftest import SMALL

KEY = jax.random.PRNGKey(0)
TRIALS = 1000
BOX = Obstacle("box", (25.0, 10.0), (2.0, 2.0))  # away from the head-on lane at y = 25
SAFE_SCENE = ScenarioConfig(num_robots=6, num_communities=2, episode_steps=10_000, obstacles=(BOX,))


def _goal_seeker(state):
    """Hand-written continuous policy: full speed, turn toward the goal."""
    to = state.info["world"].goal - state.info["world"].pos
    err = jnp.arctan2(to[..., 1], to[..., 0]) - state.info["world"].heading
    err = jnp.mod(err + jnp.pi, 2 * jnp.pi) - jnp.pi
    return jnp.stack([jnp.ones_like(err), jnp.clip(2.0 * err, -1.0, 1.0)], -1)


def _make_rollout(env, steps, policy):
    """jitted (states) -> per-step metrics and |v|, |omega| maxima, over a batch of worlds."""
    vstep = jax.vmap(env.step)

    @jax.jit
    def run(states):
        def body(s, _):
            s = vstep(s, policy(s))
            speed = jnp.linalg.norm(s.info["world"].vel, axis=-1)
            out = {k: s.metrics[k] for k in ("env/collisions", "env/min_separation", "env/obstacle_contacts",
                                             "env/wall_contacts", "env/formation_error")}
            out.update(speed=jnp.max(speed), turn=jnp.max(jnp.abs(s.info["world"].omega)),
                       rx_any=jnp.any(s.info["world"].exchange.valid))
            return s, out

        return jax.lax.scan(body, states, None, length=steps)

    return run


@pytest.fixture(scope="session")
def safety_envs():
    """Filter on (exchange on) and filter off (exchange off) on the same scene."""
    on = CommqNavEnv(SAFE_SCENE, control=ControlConfig.off(safety_filter=True))
    off = CommqNavEnv(SAFE_SCENE, control=ControlConfig.off(exchange=False))
    return {name: (env, jax.jit(jax.vmap(env.reset_to)), _make_rollout(env, 400, _goal_seeker))
            for name, env in (("on", on), ("off", off))}


def _head_on(key, trials):
    """Community 0 (robots 0-2) heads +x, community 1 (3-5) heads -x, on one lane with random
    lateral offsets, at full speed toward goals straight across."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    lanes = jnp.asarray([-3.0, 0.0, 3.0])
    y0 = 25 + lanes + jax.random.uniform(k1, (trials, 3), minval=-1.0, maxval=1.0)
    y1 = 25 + lanes + jax.random.uniform(k2, (trials, 3), minval=-1.0, maxval=1.0)
    x0 = 15 + jax.random.uniform(k3, (trials, 3))
    pos = jnp.concatenate([jnp.stack([x0, y0], -1), jnp.stack([50 - x0, y1], -1)], 1)
    heading = jnp.concatenate([jnp.zeros((trials, 3)), jnp.full((trials, 3), jnp.pi)], 1)
    heading = heading + jax.random.uniform(k4, (trials, 6), minval=-0.1, maxval=0.1)
    goal = pos.at[:, :, 0].set(jnp.where(jnp.arange(6) < 3, 38.0, 12.0))
    return pos, heading, goal


def test_action_mapping_settles_at_goal_under_a_greedy_policy(small):
    """A hand-written greedy policy over the discrete actions drives one robot to its goal without
    chattering between actions, and the robot stays put once there."""
    env = small.env
    n = env.num_robots
    pos = jnp.asarray([[10.0, 10.0], [40.0, 40.0], [41.0, 40.0], [40.0, 41.0], [45.0, 45.0], [44.0, 45.0]])
    goal = pos.at[0].set(jnp.asarray([16.0, 13.0]))  # the others start on their goals and park
    s = small.reset_to(KEY, pos, jnp.full((n,), 2.0), goal)
    table = np.asarray(control.action_table(1.0, 1.0))
    dt = env.dt
    chosen, traj = [], []
    for _ in range(150):
        p, th = np.asarray(s.info["world"].pos[0]), float(s.info["world"].heading[0])
        # one-step lookahead with the exact unicycle chord, ties broken toward straight and slow
        thc = th + 0.5 * table[:, 1] * dt
        vc = table[:, 0] * np.sinc(0.5 * table[:, 1] * dt / np.pi)
        nxt = p + (vc * dt)[:, None] * np.stack([np.cos(thc), np.sin(thc)], -1)
        d = np.linalg.norm(np.asarray(goal[0]) - nxt, axis=1)
        a0 = int(np.argmin(d + 1e-3 * np.abs(table[:, 1])))
        chosen.append(a0)
        traj.append(p)
        s = small.step(s, jnp.asarray([a0] + [2] * (n - 1), jnp.int32))
    arrival = int(s.info["world"].arrival_step[0])
    straight = float(np.linalg.norm(np.asarray(goal[0] - pos[0]))) - env.scenario.goal_radius
    assert bool(s.info["world"].arrived[0]) and arrival * dt < straight / 1.0 + np.pi / 1.0 + 1.0
    assert straight / float(s.info["world"].path_length[0]) > 0.85  # starts 1.5 rad off the goal line
    # no left-right chattering: the turn direction flips at most twice on the way
    turns = np.sign(table[chosen[:arrival], 1])
    turns = turns[turns != 0]
    assert np.sum(turns[1:] != turns[:-1]) <= 2, chosen[:arrival]
    # parked: the last 50 positions do not move
    assert np.ptp(np.asarray(traj[-50:]), axis=0).max() < 1e-4


def test_formation_error_falls_below_bound_with_learned_commands_zero():
    """From random placement, the formation term alone brings every community to its shape:
    formation error < 0.1 m in every one of 64 worlds within 30 s."""
    env = CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off(formation_blend=1.0))
    b = 64
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(7), b))
    stop = jnp.full((b, env.num_robots), control.STOP_ACTION, jnp.int32)
    vstep = jax.vmap(env.step)

    def body(s, _):
        s = vstep(s, stop)
        return s, s.metrics["env/formation_error"]

    run = jax.jit(lambda s: jax.lax.scan(body, s, None, length=300))

    _, err = run(states)
    err = np.asarray(err)
    assert err[0].min() > 1.0  # random placement starts far from the shape
    assert err[-1].max() < 0.1, err[-1].max()
    # the error falls: mean at 15 s below a fifth of the start
    assert err[149].mean() < 0.2 * err[0].mean()


def test_filter_by_hand():
    """Two robots 1 m apart closing head-on: the filter cuts the speed to the barrier's bound;
    robots moving apart, or far apart, keep their commands."""
    pos = jnp.asarray([[0.0, 0.0], [1.0, 0.0]])
    heading = jnp.asarray([0.0, jnp.pi])
    cmd = jnp.asarray([[1.0, 0.0], [1.0, 0.0]])
    shares = jnp.full((2, 2), 0.5)
    no_walls = (jnp.zeros((2, 0, 2)), jnp.zeros((2, 0)))
    kw = dict(dt=0.1, robot_radius=0.3, margin=0.1, barrier_rate=0.5, sensing_range=3.0, yield_turn=0.0,
              max_speed=1.0, max_turn_rate=1.0)
    out, started, _ = control.safety_filter(cmd, pos, heading, shares, *no_walls, **kw)
    # h = 1 - 0.7^2 = 0.51; a = 2 dt (delta . e) = -0.2; v <= barrier_rate sigma h / -a = 0.5*0.5*0.51/0.2
    np.testing.assert_allclose(np.asarray(out[:, 0]), [0.5 * 0.5 * 0.51 / 0.2] * 2, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(out[:, 1]), [0.0, 0.0])
    assert not bool(started.any())
    apart = control.safety_filter(cmd, pos, heading + jnp.pi, shares, *no_walls, **kw)[0]
    np.testing.assert_allclose(np.asarray(apart), np.asarray(cmd))
    far = control.safety_filter(cmd, pos * 10, heading, shares, *no_walls, **kw)[0]
    np.testing.assert_allclose(np.asarray(far), np.asarray(cmd))
    # a wall 0.5 m ahead: gap 0.2 -> v <= barrier_rate (g - margin) / dt = 0.5
    wall = (jnp.asarray([[[-1.0, 0.0]]]), jnp.asarray([[0.5 - 0.3]]))
    one = control.safety_filter(cmd[:1], pos[:1], heading[:1], shares[:1, :1], *wall, **kw)[0]
    np.testing.assert_allclose(float(one[0, 0]), 0.5, rtol=1e-5)


def test_priority_rule_shares():
    labels = jnp.asarray([0, 0, 1, 2])
    own = jnp.asarray([-5.0, -2.0, -9.0])  # community 1 is nearest its goal
    rx = jnp.broadcast_to(own[None], (3, 3))
    valid = jnp.asarray([[False, True, False], [True, False, False], [False, False, False]])
    s = np.asarray(control.pair_shares(labels, own, rx, valid, 0.2))
    assert s[0, 1] == 0.5  # same community
    assert s[0, 2] == pytest.approx(0.2) and s[2, 0] == pytest.approx(0.8)  # 0 (farther) yields to 1
    assert s[0, 3] == 0.5 and s[3, 0] == 0.5  # 0 and 2 never heard of each other


def test_head_on_crossing_1000_trials(safety_envs):
    """Two communities crossing head-on at full speed: with the filter no collision in 1000
    trials, speeds within limits and nearly everyone through; without it, collisions occur."""
    pos, heading, goal = _head_on(jax.random.PRNGKey(11), TRIALS)
    keys = jax.random.split(KEY, TRIALS)
    res = {}
    for name, (_, reset_to, run) in safety_envs.items():
        final, m = run(reset_to(keys, pos, heading, goal))
        res[name] = (jax.tree.map(np.asarray, m), np.asarray(final.info["world"].arrived))
    m_on, arrived_on = res["on"]
    m_off, _ = res["off"]
    assert m_on["env/collisions"].sum() == 0
    assert m_on["env/min_separation"].min() >= 2 * SAFE_SCENE.robot_radius
    assert m_on["speed"].max() <= SAFE_SCENE.max_speed + 1e-4
    assert m_on["turn"].max() <= SAFE_SCENE.max_turn_rate + 1e-4
    assert arrived_on.mean() > 0.98
    assert m_off["env/collisions"].sum() > 100  # the test can fail
    # exchange off: no community ever hears of the other, even when they meet; on: they do
    assert not m_off["rx_any"].any() and m_on["rx_any"].any()


def _at_hazards(key, trials):
    """Robots 0-2 around the box (120 degrees apart) heading at its centre; robots 3-5 near the
    left, right and top walls heading at them."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    ang = (jax.random.uniform(k1, (trials, 1), minval=-np.pi, maxval=np.pi)
           + jnp.asarray([0.0, 2.0, 4.0]) * np.pi / 3)
    r = 4.0 + 3.0 * jax.random.uniform(k2, (trials, 3))
    around = jnp.asarray(BOX.center) + r[..., None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
    head_box = ang + jnp.pi + jax.random.uniform(k3, (trials, 3), minval=-0.3, maxval=0.3)
    u = jax.random.uniform(k4, (trials, 3))
    walls = jnp.stack([
        jnp.stack([2.0 + u[:, 0], 30.0 + 15.0 * u[:, 1]], -1),  # left wall
        jnp.stack([47.0 + u[:, 0], 20.0 + 15.0 * u[:, 2]], -1),  # right wall
        jnp.stack([30.0 + 15.0 * u[:, 1], 47.0 + u[:, 2]], -1),  # top wall
    ], 1)
    head_wall = jnp.broadcast_to(jnp.asarray([np.pi, 0.0, np.pi / 2]), (trials, 3))
    return jnp.concatenate([around, walls], 1), jnp.concatenate([head_box, head_wall], 1)


def test_obstacles_and_walls_with_and_without_filter(safety_envs):
    """Robots driven straight at a box and at the walls at full speed: with the filter they stop
    short of every surface (no contact in 1000 trials); without it they touch."""
    pos, heading = _at_hazards(jax.random.PRNGKey(5), TRIALS)
    goal = pos + 100.0  # unreachable: nobody parks
    keys = jax.random.split(KEY, TRIALS)
    straight = lambda s: jnp.broadcast_to(jnp.asarray([1.0, 0.0]), s.info["world"].pos.shape)
    out = {}
    for name, (env, reset_to, _) in safety_envs.items():
        s0 = reset_to(keys, pos, heading, goal)
        assert float(jnp.sum(s0.metrics["env/obstacle_contacts"] + s0.metrics["env/wall_contacts"])) == 0
        _, m = _make_rollout(env, 120, straight)(s0)
        out[name] = {k: float(np.sum(m[f"env/{k}"])) for k in ("obstacle_contacts", "wall_contacts")}
    assert out["on"] == {"obstacle_contacts": 0.0, "wall_contacts": 0.0}
    # without the filter robots drive into the box (the wall guard alone keeps them in the arena)
    assert out["off"]["obstacle_contacts"] > 1000


@pytest.mark.parametrize("field,value", [
    ("formation_blend", 1.5), ("formation_blend", -0.1), ("formation_gain", 0.0),
    ("projection_distance", -1.0), ("safety_margin", -0.1), ("barrier_rate", 0.0),
    ("barrier_rate", 0.9), ("yield_share", 0.7), ("yield_turn", 2.0), ("yield_steps", -1),
    ("safety_filter", 1), ("exchange", "yes"), ("sensing_range", float("nan")),
])
def test_invalid_control_values_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ControlConfig(**{field: value})


def test_sensing_range_too_short_for_the_filter_raises():
    with pytest.raises(ValueError, match="sensing_range"):
        CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off(safety_filter=True, sensing_range=0.5))


def test_one_default_control_layer_for_the_env_and_the_run():
    """Issue 37 item 19: ControlConfig() had the filter off and blend 0 while RunConfig().control
    was the full layer, so Brax's `commq_nav` was not the system that trains by default."""
    from brax import envs

    import commq_mjx
    from commq_mjx.config import FULL_CONTROL, RunConfig

    assert ControlConfig() == RunConfig().control == ControlConfig(**FULL_CONTROL)
    assert envs.get_environment(commq_mjx.ENV_NAME, num_robots=4, num_communities=2).control == RunConfig().control
    off = ControlConfig.off()
    assert (off.formation_blend, off.safety_filter, off.exchange) == (0.0, False, True)
