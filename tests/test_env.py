"""The world: shapes, unicycle motion, arena bounds, placement, determinism, both layouts."""

import ast
import glob
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import control, layout
from commq_mjx.config import ControlConfig, RunConfig, ScenarioConfig, validate
from commq_mjx.env import CommqNavEnv
from commq_mjx.layout import obstacle_clearance, scenario_layout
from tests.conftest import ROOT, SMALL

KEY = jax.random.PRNGKey(0)


def _rollout(j, state, actions):
    """Steps through actions (T, N) with the jitted single-world step; returns the states."""
    out = []
    for a in actions:
        state = j.step(state, a)
        out.append(state)
    return out


def test_shapes_and_dtypes(small):
    env = small.env
    s = small.reset(KEY)
    n = env.num_robots
    assert s.obs.shape == (n, env.observation_size) and s.obs.dtype == jnp.float32
    assert s.reward.shape == () and s.done.shape == ()
    s2 = small.step(s, jnp.full((n,), 12, jnp.int32))
    assert s2.obs.shape == s.obs.shape
    assert s2.info["world"].robot_reward.shape == (n,)
    assert s2.info["world"].state_index.dtype == jnp.int32
    assert int(jnp.max(s2.info["world"].state_index)) < env.num_states
    w = s2.info["world"]
    for k in ("pos", "heading", "vel", "goal", "labels", "path_length", "arrived", "step"):
        assert hasattr(w, k), k
    assert s2.info["world"].pos.shape == (n, 2) and s2.info["world"].labels.shape == (n,)
    assert set(s2.metrics) == set(s.metrics)
    for k in ("env/collisions", "env/obstacle_contacts", "env/wall_contacts", "env/mean_goal_distance",
              "env/arrivals"):
        assert k in s2.metrics


def test_vmapped_batch_and_no_nan_long_rollout(small):
    env = small.env
    b, t = 8, 150
    states = small.vreset(jax.random.split(KEY, b))
    assert states.obs.shape == (b, env.num_robots, env.observation_size)
    key = jax.random.PRNGKey(3)
    for i in range(t):
        a = jax.random.randint(jax.random.fold_in(key, i), (b, env.num_robots), 0, control.NUM_ACTIONS)
        states = small.vstep(states, a)
        assert bool(jnp.all(jnp.isfinite(states.obs))), f"NaN in obs at step {i}"
        assert bool(jnp.all(jnp.isfinite(states.reward)))
        assert bool(jnp.all(jnp.isfinite(states.info["world"].pos)))
    assert int(states.info["world"].step[0]) == t


def test_matches_closed_form_unicycle(small):
    """Constant (v, omega) from a known pose follows the exact arc; no sideways velocity."""
    env = small.env
    n = env.num_robots
    pos0 = jnp.stack([jnp.linspace(20.0, 30.0, n), jnp.full((n,), 25.0)], -1)
    th0 = jnp.linspace(-2.5, 2.5, n)
    v = jnp.linspace(0.3, 1.0, n)
    w = jnp.linspace(-1.0, 1.0, n)
    goal = jnp.full((n, 2), 1.0)  # far away: nobody arrives and parks
    s = small.reset_to(KEY, pos0, th0, goal)
    cmd = jnp.stack([v, w], -1)
    steps, dt = 40, env.scenario.decision_dt
    lateral = []
    for _ in range(steps):
        prev_heading = s.info["world"].heading
        s = small.step(s, cmd)
        mid = prev_heading + 0.5 * w * dt  # the chord of an arc points along the mean heading
        vel = s.info["world"].vel
        lateral.append(jnp.abs(-jnp.sin(mid) * vel[:, 0] + jnp.cos(mid) * vel[:, 1]))
    t = steps * dt
    th = th0 + w * t
    x = pos0[:, 0] + v / w * (jnp.sin(th) - jnp.sin(th0))
    y = pos0[:, 1] - v / w * (jnp.cos(th) - jnp.cos(th0))
    err = jnp.linalg.norm(s.info["world"].pos - jnp.stack([x, y], -1), axis=-1)
    assert float(jnp.max(err)) < 5e-3, err  # metres after 4 s of motion
    dth = jnp.abs(jnp.angle(jnp.exp(1j * (s.info["world"].heading - th))))
    assert float(jnp.max(dth)) < 1e-3
    assert float(jnp.max(jnp.stack(lateral))) < 1e-3  # m/s of sideways slip


def test_commands_are_clipped_to_limits(small):
    env = small.env
    cfg = env.scenario
    n = env.num_robots
    pos0 = jnp.stack([jnp.linspace(20.0, 30.0, n), jnp.full((n,), 25.0)], -1)
    s = small.reset_to(KEY, pos0, jnp.zeros((n,)), jnp.full((n, 2), 1.0))
    wild = jnp.stack([jnp.linspace(-5.0, 5.0, n), jnp.linspace(-9.0, 9.0, n)], -1)
    for _ in range(5):
        s = small.step(s, wild)
        speed = jnp.linalg.norm(s.info["world"].vel, axis=-1)
        assert float(jnp.max(speed)) <= cfg.max_speed * (1 + 1e-3)
        assert float(jnp.max(jnp.abs(s.info["world"].omega))) <= cfg.max_turn_rate * (1 + 1e-3)
    table = control.action_table(cfg.max_speed, cfg.max_turn_rate)
    assert float(jnp.max(table[:, 0])) == cfg.max_speed and float(jnp.min(table[:, 0])) == 0.0
    assert float(jnp.max(jnp.abs(table[:, 1]))) == cfg.max_turn_rate
    assert tuple(table[control.STOP_ACTION].tolist()) == (0.0, 0.0)


def test_robots_never_leave_the_arena(small):
    env = small.env
    cfg = env.scenario
    n = env.num_robots
    # Start next to every wall, facing it, and drive straight at full speed.
    pos0 = jnp.asarray([[1.0, 25.0], [49.0, 25.0], [25.0, 1.0], [25.0, 49.0], [0.5, 0.5], [49.5, 49.5]])[:n]
    th0 = jnp.asarray([jnp.pi, 0.0, -jnp.pi / 2, jnp.pi / 2, -3 * jnp.pi / 4, jnp.pi / 4])[:n]
    s = small.reset_to(KEY, pos0, th0, jnp.full((n, 2), 25.0))
    for _ in range(30):
        s = small.step(s, jnp.full((n,), 12, jnp.int32))
        p = s.info["world"].pos
        assert float(jnp.min(p)) >= cfg.robot_radius - 1e-3
        assert float(jnp.max(p)) <= cfg.arena - cfg.robot_radius + 1e-3
    # Random policy, many worlds.
    states = small.vreset(jax.random.split(jax.random.PRNGKey(5), 8))
    for i in range(100):
        a = jax.random.randint(jax.random.fold_in(KEY, i), (8, n), 5, control.NUM_ACTIONS)
        states = small.vstep(states, a)
    p = states.info["world"].pos
    assert float(jnp.min(p)) >= cfg.robot_radius - 1e-3
    assert float(jnp.max(p)) <= cfg.arena - cfg.robot_radius + 1e-3


def test_initial_placement_never_overlaps_and_stays_in_regions(small):
    env = small.env
    cfg = env.scenario
    states = small.vreset(jax.random.split(jax.random.PRNGKey(11), 64))
    p = np.asarray(states.info["world"].pos)
    d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1) + np.eye(cfg.num_robots) * 1e9
    assert d.min() > 2 * cfg.robot_radius
    lay = scenario_layout(cfg)
    labels = cfg.assigned_labels
    lo = lay.deploy_centers[labels] - lay.deploy_half[labels]
    hi = lay.deploy_centers[labels] + lay.deploy_half[labels]
    assert np.all((p >= lo - 1e-4) & (p <= hi + 1e-4))
    assert obstacle_clearance(p.reshape(-1, 2), cfg.obstacle_set).min() > cfg.robot_radius
    h = np.asarray(states.info["world"].heading)
    assert h.std() > 1.0  # headings are random, not all equal


def test_same_key_same_trajectory_different_keys_differ(small):
    env = small.env
    acts = jax.random.randint(jax.random.PRNGKey(2), (20, env.num_robots), 0, control.NUM_ACTIONS)
    a = _rollout(small, small.reset(jax.random.PRNGKey(7)), acts)
    b = _rollout(small, small.reset(jax.random.PRNGKey(7)), acts)
    c = _rollout(small, small.reset(jax.random.PRNGKey(8)), acts)
    np.testing.assert_array_equal(np.asarray(a[-1].info["world"].pos), np.asarray(b[-1].info["world"].pos))
    np.testing.assert_array_equal(np.asarray(a[-1].obs), np.asarray(b[-1].obs))
    assert not np.allclose(np.asarray(a[-1].info["world"].pos), np.asarray(c[-1].info["world"].pos))


def test_joint_and_per_robot_layouts_agree(small, small_joint):
    env = small.env
    acts = jax.random.randint(jax.random.PRNGKey(4), (15, env.num_robots), 0, control.NUM_ACTIONS)
    a = _rollout(small, small.reset(KEY), acts)[-1]
    b = _rollout(small_joint, small_joint.reset(KEY), acts)[-1]
    np.testing.assert_allclose(np.asarray(a.info["world"].pos), np.asarray(b.info["world"].pos), atol=1e-4)
    np.testing.assert_allclose(np.asarray(a.obs), np.asarray(b.obs), atol=1e-3)


def test_done_when_time_is_up(small):
    env = small.env
    s = small.reset(KEY)
    stop = jnp.full((env.num_robots,), control.STOP_ACTION, jnp.int32)
    for _ in range(env.scenario.episode_steps - 1):
        s = small.step(s, stop)
    assert float(s.done) == 0.0
    s = small.step(s, stop)
    assert float(s.done) == 1.0 and bool(s.info["world"].time_up)


def test_done_when_all_arrived_and_arrived_robots_park(small):
    env = small.env
    n = env.num_robots
    pos0 = jnp.stack([jnp.linspace(20.0, 30.0, n), jnp.full((n,), 25.0)], -1)
    goal = pos0 + jnp.asarray([1.5, 0.0])
    s = small.reset_to(KEY, pos0, jnp.zeros((n,)), goal)
    arrived_at = None
    for t in range(10):
        s = small.step(s, jnp.full((n,), 12, jnp.int32))
        if bool(jnp.all(s.info["world"].arrived)):
            arrived_at = t
            break
    assert arrived_at is not None and float(s.done) == 1.0
    assert float(s.metrics["env/arrived_fraction"]) == 1.0
    parked = s.info["world"].pos
    s = small.step(s, jnp.full((n,), 12, jnp.int32))
    np.testing.assert_allclose(np.asarray(s.info["world"].pos), np.asarray(parked), atol=2e-3)
    assert np.all(np.asarray(s.info["world"].arrival_step) >= 1)


@pytest.mark.parametrize("field,value", [
    ("num_robots", 1), ("num_communities", 0), ("arena_size", -1.0), ("arena_size", 0.0),
    ("max_speed", 0.0), ("max_turn_rate", -1.0), ("comm_range", 0.0), ("robot_radius", 0.0),
    ("safety_distance", -2.0), ("decision_dt", 0.0), ("episode_steps", 0), ("contact_mode", "all"),
    ("name", "Crossing"), ("mjx_layout", "split"), ("formation_shape", "blob"), ("substeps", 0),
])
def test_invalid_scenario_values_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ScenarioConfig(**{field: value})


def test_fewer_robots_than_communities_and_overfull_regions_raise():
    with pytest.raises(ValueError, match="num_robots"):
        ScenarioConfig(num_robots=3, num_communities=5)
    overfull = ScenarioConfig(num_robots=400, num_communities=3, region_half_size=2.0)  # its layout refuses it
    for build in (layout.check_fits, CommqNavEnv):
        with pytest.raises(ValueError, match="num_robots=400 is invalid: allowed at most what the regions hold"):
            build(overfull)
    with pytest.raises(ValueError, match="scenario.num_robots=400"):
        validate(RunConfig(scenario=overfull))


def test_scenarios_build_for_paper_ranges():
    for name in ("formation", "crossing", "dense"):
        for k in (3, 4, 5):
            for n in (20, 30, 40):
                cfg = ScenarioConfig(name=name, num_robots=n, num_communities=k)
                assert sum(cfg.community_sizes) == n
                layout.check_fits(cfg)


def test_a_restored_checkpoint_with_the_filter_steps_exactly_as_the_original():
    """A checkpoint keeps the world without the filter's surfaces (they follow from the
    positions); the restored state rebuilds them and steps bit for bit as the one saved."""
    env = CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off(safety_filter=True))
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    a = jnp.full((2, env.num_robots), 12, jnp.int32)
    s = step(reset(jax.random.split(KEY, 2)), a)
    kept = jax.tree.map(np.asarray, env.checkpoint_state(s))
    assert "surfaces" not in kept["world"] and "pos" in kept["world"]
    r = env.restore_state(kept, reset(jax.random.split(jax.random.PRNGKey(1), 2)))
    for x, y in zip(jax.tree.leaves((s.info["world"], step(s, a))), jax.tree.leaves((r.info["world"], step(r, a)))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _project_imports(path: str) -> set:
    """The commq_mjx modules a file imports anywhere in it (`from commq_mjx import x` as commq_mjx.x)."""
    out = set()
    for n in ast.walk(ast.parse(open(path).read())):
        if isinstance(n, ast.Import):
            out |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom) and n.module:
            out |= {n.module} | {f"{n.module}.{a.name}" for a in n.names}
    return {m for m in out if m.startswith("commq_mjx")}


def test_the_library_imports_no_cycle_and_the_world_stands_on_its_stages():
    """No library module imports itself back through others; the stages sit under the env (none
    imports it or what stands on it), and the neighbour structure under every pairwise quantity."""
    mods = {}
    for path in glob.glob(os.path.join(ROOT, "commq_mjx", "**", "*.py"), recursive=True):
        name = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".").removesuffix(".__init__")
        mods[name] = path
    graph = {m: {d for d in _project_imports(p) if d in mods and d != m and not d.startswith(m + ".")}
             for m, p in mods.items()}  # a package importing its own parts is no cycle
    state = {}

    def visit(m, path):
        state[m] = "open"
        for d in graph[m]:
            assert state.get(d) != "open", f"import cycle: {' -> '.join(path + [m, d])}"
            if d not in state:
                visit(d, path + [m])
        state[m] = "done"

    for m in mods:
        if m not in state:
            visit(m, [])
    assert len(mods) > 30 and sum(map(len, graph.values())) > 60  # the walk saw the library
    above = {"commq_mjx.env", "commq_mjx.training", "commq_mjx.evaluation", "commq_mjx.driver", "commq_mjx.benchmarks"}
    stages = [m for m in mods if m.startswith("commq_mjx.stages.")]
    assert len(stages) >= 7 and "commq_mjx.stages.drive" in stages
    for m in stages:
        assert not graph[m] & above, (m, graph[m] & above)
    assert graph["commq_mjx.neighbors"] == set()
    for m in ("commq_mjx.communication", "commq_mjx.control"):
        assert graph[m] == {"commq_mjx.neighbors"}, (m, graph[m])
