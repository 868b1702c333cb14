"""The neighbour grid against the all-pairs reference: candidate lists, graph quantities and
community detection (and networkx), the control layer's pair terms, and whole trajectories of
the env with scenario.neighbors 'all_pairs' and 'grid' where no cell overflows."""

import dataclasses

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest
import yaml

from commq_mjx import cli, communication, control, neighbors
from commq_mjx.benchmarks.env_step import EnvBench, env_batches
from commq_mjx.config import AUTO_GRID_FROM, CommunityConfig, ControlConfig, RunConfig, ScenarioConfig, dump_yaml
from commq_mjx.env import CommqNavEnv
from commq_mjx.stages.world_spec import neighbourhood
from tests.test_communication import _nx_graph, _partition, planted_points
from train.train import TrainArgs


def _clustered(rng, n, arena, clusters=4, spread=3.0):
    """Robots in blobs (the dense case for a grid), some on and beyond the arena's edges."""
    centres = rng.uniform(0, arena, (clusters, 2))
    pts = centres[rng.integers(0, clusters, n)] + spread * rng.standard_normal((n, 2))
    pts[:3] = [[-0.5, 3.0], [arena + 0.2, arena + 0.2], [arena / 2, -0.1]]  # outside: clipped into border cells
    return jnp.asarray(pts, jnp.float32)


def _pairs_of(c: neighbors.Candidates, within: float) -> set:
    idx, dist = np.asarray(c.idx), np.asarray(c.dist)
    return {(i, int(j)) for i, m in zip(*np.nonzero(dist < within)) for j in [idx[i, m]]}


def _dense(c: neighbors.Candidates, slot_values, n, fill=0):
    """(N, M) slot values -> (N, N) by robot index."""
    out = np.full((n, n), fill, np.asarray(slot_values).dtype)
    idx, v = np.asarray(c.idx), np.asarray(slot_values)
    for i, m in zip(*np.nonzero(idx < n)):
        out[i, idx[i, m]] = v[i, m]
    return out


@pytest.mark.parametrize("n,arena,radius", [(30, 50.0, 8.0), (120, 40.0, 6.0), (200, 60.0, 3.0)])
def test_candidates_hold_every_pair_in_range_with_the_all_pairs_distance(n, arena, radius):
    rng = np.random.default_rng(n)
    pos = _clustered(rng, n, arena)
    grid = neighbors.Grid.covering(arena, radius, n)  # capacity n: no cell can overflow
    assert grid.size >= radius
    c = jax.jit(neighbors.candidates, static_argnums=1)(pos, grid)
    dist = np.asarray(jax.jit(lambda p: neighbors.all_pairs(p).dist)(pos))
    want = {(i, j) for i, j in zip(*np.nonzero(dist < radius)) if i != j}
    assert _pairs_of(c, radius) == want and len(want) > 2 * n
    idx = np.asarray(c.idx)
    ok = idx < n
    # the same formula; separately compiled programs may round the last bit differently (fused multiply-adds)
    np.testing.assert_allclose(np.asarray(c.dist)[ok], dist[np.nonzero(ok)[0], idx[ok]], rtol=2.5e-7, atol=0)
    assert int(c.overflow) == 0 and not np.any(idx == np.arange(n)[:, None])
    assert np.all(np.asarray(c.dist)[~ok] > 1e5)  # padding lies beyond every range


def test_overflow_is_counted_and_the_extra_robots_are_left_out():
    pos = jnp.asarray([[1.0 + 0.1 * k, 1.0] for k in range(7)] + [[30.0, 30.0]], jnp.float32)
    grid = neighbors.Grid.covering(40.0, 5.0, 4)
    c = neighbors.candidates(pos, grid)
    assert int(c.overflow) == 3  # 7 robots in one cell of capacity 4
    seen = _pairs_of(c, 5.0)
    assert {(0, j) for j in (1, 2, 3)} <= seen and not any(j >= 4 for i, j in seen if i < 4)
    assert (4, 0) in seen  # a robot left out still sees the ones its cell holds


def test_take_gathers_one_or_several_attributes_with_fills():
    rng = np.random.default_rng(2)
    pos = _clustered(rng, 50, 30.0)
    c = neighbors.candidates(pos, neighbors.Grid.covering(30.0, 6.0, 50))
    labels, speed = jnp.asarray(rng.integers(0, 7, 50), jnp.int32), jnp.asarray(rng.uniform(size=50), jnp.float32)
    idx = np.asarray(c.idx)
    one = np.asarray(neighbors.take(c, labels, -1))
    lab2, sp2 = neighbors.take(c, labels, -1, speed, 9.0)
    want = np.where(idx < 50, np.asarray(labels)[np.minimum(idx, 49)], -1)
    np.testing.assert_array_equal(one, want)
    np.testing.assert_array_equal(np.asarray(lab2), want)
    np.testing.assert_array_equal(np.asarray(sp2), np.where(idx < 50, np.asarray(speed)[np.minimum(idx, 49)], 9.0))
    assert lab2.dtype == jnp.int32


def test_argmin_last_and_slot_counts_match_their_plain_forms():
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.integers(0, 4, (40, 300)).astype(np.float32))  # many ties
    low, first = neighbors.argmin_last(x)
    np.testing.assert_array_equal(np.asarray(first), np.asarray(jnp.argmin(x, -1)))
    np.testing.assert_array_equal(np.asarray(low), np.asarray(jnp.min(x, -1)))
    for m in (9, 72, 300):  # field widths 4, 7 and 9 bits
        masks = [jnp.asarray(rng.uniform(size=(40, m)) < p) for p in (0.1, 0.5, 0.9, 1.0, 0.0)]
        want = np.stack([np.asarray(k).sum(1) for k in masks], -1)
        np.testing.assert_array_equal(np.asarray(neighbors.slot_counts(*masks)), want)


# ----------------------------------------------------------------------------- graph quantities


def _graph_both(pos, comm_range, capacity=64):
    """The communication graph on lists and over all pairs, checked equal (pos inside [0, 40]^2)."""
    n = pos.shape[0]
    c = neighbors.candidates(pos, neighbors.Grid.covering(40.0, comm_range, capacity))
    assert int(c.overflow) == 0
    adj_l = communication.comm_graph(c, comm_range)
    adj = communication.comm_graph(neighbors.all_pairs(pos), comm_range)
    np.testing.assert_array_equal(_dense(c, adj_l, n, False), np.asarray(adj))
    return c, adj_l, adj


@pytest.mark.parametrize("num_labels", [5, 40])  # the per-label-bits and the scatter forms
def test_graph_quantities_on_lists_equal_the_all_pairs_ones_and_networkx(num_labels):
    rng = np.random.default_rng(4)
    for _ in range(6):
        pos, _ = planted_points(rng, groups=3, per=20)
        pos = jnp.asarray(pos + 20.0, jnp.float32)
        c, adj_l, adj = _graph_both(pos, 6.0)
        labels = jnp.asarray(rng.integers(0, num_labels, 60), jnp.int32)
        lab_j = neighbors.take(c, labels, -1)
        q = float(communication.modularity(adj_l, labels, num_labels, nbr_labels=lab_j))
        assert q == float(communication.modularity(adj, labels, num_labels))
        g = _nx_graph(np.asarray(adj))
        assert abs(q - nx.community.modularity(g, _partition(np.asarray(labels)))) < 1e-5
        _, robots_l = communication.bridges(adj_l, labels, nbr_labels=lab_j)
        np.testing.assert_array_equal(np.asarray(robots_l), np.asarray(communication.bridges(adj, labels)[1]))
        links = communication.community_links
        np.testing.assert_array_equal(np.asarray(links(adj_l, labels, num_labels, nbr_labels=lab_j)),
                                      np.asarray(links(adj, labels, num_labels)))
        for now in (True, False):
            a = communication.message_counts(adj_l, labels, num_labels, jnp.asarray(now), nbr_labels=lab_j)
            b = communication.message_counts(adj, labels, num_labels, jnp.asarray(now))
            assert {k: float(v) for k, v in a.items()} == {k: float(v) for k, v in b.items()}


def test_detection_on_lists_makes_the_all_pairs_moves_and_reaches_louvain():
    rng = np.random.default_rng(5)
    dense = jax.jit(lambda a, k: communication.detect_communities(a, jnp.arange(a.shape[0], dtype=jnp.int32), k, 24))
    listed = jax.jit(lambda c, a, k: communication.detect_communities(a, jnp.arange(a.shape[0], dtype=jnp.int32), k, 24,
                                                                pairs=c))
    ratios = []
    for trial in range(8):
        pos, _ = planted_points(rng, groups=3, per=10)
        pos = jnp.asarray(pos + 20.0, jnp.float32)
        c, adj_l, adj = _graph_both(pos, 6.0)
        key = jax.random.PRNGKey(trial)
        got = np.asarray(listed(c, adj_l, key))
        np.testing.assert_array_equal(got, np.asarray(dense(adj, key)))  # the same moves, ids included
        warm = communication.detect_communities(adj_l, jnp.asarray(got), jax.random.PRNGKey(99), 8, pairs=c)
        assert (np.asarray(warm) == got).mean() > 0.95
        g = _nx_graph(np.asarray(adj))
        ratios.append(nx.community.modularity(g, _partition(got)) /
                      nx.community.modularity(g, nx.community.louvain_communities(g, seed=trial)))
    assert np.mean(ratios) >= 0.9


def test_link_drop_on_lists_is_symmetric_and_drops_about_its_share():
    rng = np.random.default_rng(6)
    pos = jnp.asarray(rng.uniform(0, 20, (80, 2)), jnp.float32)
    c = neighbors.candidates(pos, neighbors.Grid.covering(20.0, 5.0, 80))
    full = _dense(c, communication.comm_graph(c, 5.0), 80, False)
    kept = _dense(c, communication.comm_graph(c, 5.0, jax.random.PRNGKey(0), 0.5), 80, False)
    assert np.array_equal(kept, kept.T) and not np.any(kept & ~full)
    assert 0.4 < kept.sum() / full.sum() < 0.6


# ----------------------------------------------------------------------------- control terms


@pytest.mark.parametrize("s", [4, 40])  # shares from per-robot bit words, and from (S, S) tables
def test_filter_steering_repulsion_and_shares_on_lists_equal_all_pairs(s):
    rng = np.random.default_rng(7)
    n = 90
    pos = _clustered(rng, n, 25.0, clusters=3, spread=2.0)
    head = jnp.asarray(rng.uniform(-np.pi, np.pi, n), jnp.float32)
    cmd = jnp.asarray(np.stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)], 1), jnp.float32)
    labels = jnp.asarray(rng.integers(0, s, n), jnp.int32)
    prio, rxp = jnp.asarray(rng.normal(size=s), jnp.float32), jnp.asarray(rng.normal(size=(s, s)), jnp.float32)
    rxv = jnp.asarray(rng.uniform(size=(s, s)) > 0.3)
    c = neighbors.candidates(pos, neighbors.Grid.covering(25.0, 3.0, n))
    dense_sh, list_sh = control.pair_shares(labels, prio, rxp, rxv, 0.2), control.pair_shares(labels, prio, rxp, rxv,
                                                                                              0.2, c)
    idx = np.asarray(c.idx)
    ok = idx < n
    assert ok.sum() > 4 * n
    np.testing.assert_array_equal(np.asarray(list_sh)[ok], np.asarray(dense_sh)[np.nonzero(ok)[0], idx[ok]])
    normals = jnp.asarray(rng.normal(size=(n, 6, 2)), jnp.float32)
    normals = normals / jnp.linalg.norm(normals, axis=-1, keepdims=True)
    gaps = jnp.asarray(rng.uniform(0.2, 5.0, (n, 6)), jnp.float32)
    kw = dict(dt=0.1, robot_radius=0.3, margin=0.1, barrier_rate=0.5, sensing_range=3.0, yield_turn=1.0, max_speed=1.0,
              max_turn_rate=1.0, max_wait=30)
    yl, wt = jnp.asarray(rng.uniform(size=n) > 0.7), jnp.asarray(rng.integers(0, 40, n), jnp.int32)
    a = control.safety_filter(cmd, pos, head, dense_sh, normals, gaps, yl, wt, **kw)
    b = control.safety_filter(cmd, pos, head, list_sh, normals, gaps, yl, wt, pairs=c, **kw)
    held = np.asarray(a[0][:, 0]) < np.asarray(cmd[:, 0]) - 1e-3
    assert 5 < held.sum() < n  # the filter binds for some robots, not all
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_allclose(control.avoid_steering(cmd, pos, head, 0.3, 1.5, 1.0, 1.0, pairs=c),
                               control.avoid_steering(cmd, pos, head, 0.3, 1.5, 1.0, 1.0), atol=1e-6)
    form = lambda pairs: control.formation_command(pos, head, pos + 1.0, 0.0 * pos, 0.5, 0.2, 1.0, 1.0, labels, 0.5,
                                                   1.0, 0.3, pairs)
    np.testing.assert_allclose(form(c), form(None), atol=1e-5)


# ----------------------------------------------------------------------------- the env, both paths


def _rollout(env, steps, worlds=2):
    n = env.num_robots

    def episode(key):
        def body(s, t):
            s = env.step(s, jnp.mod(jnp.arange(n) * 7 + t * 3, control.NUM_ACTIONS).astype(jnp.int32))
            w = s.info["world"]
            return s, (s.obs, s.metrics, w.pos, w.heading, w.labels, w.robot_reward, w.held, w.state_index)
        s0 = env.reset(key)
        return s0.metrics, jax.lax.scan(body, s0, jnp.arange(steps))[1]

    return jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(0), worlds))


def _both(steps, community=None, **scenario):
    ctl = ControlConfig.off(safety_filter=True, formation_blend=0.3)
    runs = [_rollout(CommqNavEnv(ScenarioConfig(neighbors=m, **scenario), community, ctl), steps)
            for m in ("all_pairs", "grid")]
    (m0_ref, ref), (m0_grid, grid) = runs
    assert float(jnp.max(grid[1]["env/grid_overflow"])) == 0.0 == float(jnp.max(m0_grid["env/grid_overflow"]))
    return (m0_ref, ref), (m0_grid, grid)


def _assert_same(ref, grid):
    (m0_ref, (obs, m, *world)), (m0_grid, (obs2, m2, *world2)) = ref, grid
    assert set(m) == set(m2) and set(m0_ref) == set(m0_grid)
    for k in m:
        np.testing.assert_allclose(np.asarray(m2[k]), np.asarray(m[k]), rtol=1e-6, atol=1e-5, err_msg=k)
        np.testing.assert_allclose(np.asarray(m0_grid[k]), np.asarray(m0_ref[k]), rtol=1e-6, atol=1e-5, err_msg=k)
    np.testing.assert_allclose(np.asarray(obs2), np.asarray(obs), atol=1e-5)
    for a, b in zip(world, world2):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), atol=1e-5)


@pytest.mark.parametrize("n,communities,steps,label_source", [(30, 3, 40, "detected"), (150, 5, 30, "assigned")])
def test_all_pairs_and_grid_give_the_same_trajectories(n, communities, steps, label_source):
    com = CommunityConfig(label_source=label_source, detect_every=2)
    ref, grid = _both(steps, com, num_robots=n, num_communities=communities, grid_cell_capacity=24,
                      grid_near_capacity=12)
    _assert_same(ref, grid)
    (_, (_, m, *_)) = ref
    assert float(jnp.sum(m["env/filter_interventions"])) > 0  # the filter acts in these rollouts
    assert float(jnp.sum(m["env/messages_all_neighbours"])) > 0


def test_grid_overflow_is_reported_when_cells_are_too_small():
    env = CommqNavEnv(ScenarioConfig(num_robots=30, neighbors="grid", grid_cell_capacity=2, grid_near_capacity=1),
                      control=ControlConfig.off(safety_filter=True))
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    assert float(s.metrics["env/grid_overflow"]) > 0
    ref = jax.jit(CommqNavEnv(ScenarioConfig(num_robots=30)).reset)(jax.random.PRNGKey(0))
    assert float(ref.metrics["env/grid_overflow"]) == 0.0  # all pairs: nothing to overflow


def test_grid_nearest_robot_is_limited_to_the_communication_range():
    cfg = dict(num_robots=4, num_communities=2, episode_steps=20, comm_range=5.0)
    pos = jnp.asarray([[5.0, 5.0], [7.0, 5.0], [40.0, 40.0], [40.0, 10.0]], jnp.float32)
    heading = jnp.zeros((4,))
    obs = {m: np.asarray(jax.jit(CommqNavEnv(ScenarioConfig(neighbors=m, **cfg)).reset_to)(
        jax.random.PRNGKey(0), pos, heading).obs) for m in ("all_pairs", "grid")}
    np.testing.assert_array_equal(obs["grid"][:2], obs["all_pairs"][:2])  # each other's nearest, 2 m apart
    gap, direction = slice(8, 9), slice(9, 11)  # hazard_robot_dist, _cos, _sin
    assert np.all(obs["grid"][2:, gap] == 1.0) and np.all(obs["grid"][2:, direction] == 0.0)  # none within 5 m
    assert np.all(np.abs(obs["all_pairs"][2:, direction]).sum(-1) > 0.5)


@pytest.mark.parametrize("field,value", [("neighbors", "kdtree"), ("grid_cell_capacity", 0),
                                         ("grid_near_capacity", -1)])
def test_invalid_neighbour_settings_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ScenarioConfig(**{field: value})


def test_pairs_beyond_the_filter_reach_never_change_its_output():
    """The short-range grid only holds pairs within `control.filter_reach`: cutting the sensing
    range there leaves every command, manoeuvre and wait as it was."""
    rng = np.random.default_rng(8)
    kw = dict(dt=0.1, robot_radius=0.3, margin=0.1, barrier_rate=0.5, yield_turn=1.0, max_speed=1.0, max_turn_rate=1.0,
              max_wait=30)
    reach = control.filter_reach(dt=0.1, robot_radius=0.3, margin=0.1, barrier_rate=0.5, yield_share=0.2, max_speed=1.0,
                                 sensing_range=3.0)
    assert 2.0 < reach < 3.0
    n = 120
    for _ in range(5):
        pos = jnp.asarray(rng.uniform(0, 9, (n, 2)), jnp.float32)  # dense: many pairs between reach and 3 m
        head = jnp.asarray(rng.uniform(-np.pi, np.pi, n), jnp.float32)
        cmd = jnp.asarray(np.stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)], 1), jnp.float32)
        shares = jnp.asarray(rng.choice([0.2, 0.5, 0.8], (n, n)), jnp.float32)
        walls = (jnp.zeros((n, 0, 2)), jnp.zeros((n, 0)))
        full = control.safety_filter(cmd, pos, head, shares, *walls, sensing_range=3.0, **kw)
        cut = control.safety_filter(cmd, pos, head, shares, *walls, sensing_range=reach, **kw)
        for a, b in zip(full, cut):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert int(jnp.sum(full[0][:, 0] < cmd[:, 0] - 1e-3)) > n // 4  # the filter binds
    # Not much shorter: two robots head on at 0.9 x the reach, the yielding one at full speed, bind.
    d = 0.9 * reach
    pos, head = jnp.asarray([[0.0, 0.0], [d, 0.0]]), jnp.asarray([0.0, jnp.pi])
    cmd, shares = jnp.asarray([[1.0, 0.0], [1.0, 0.0]]), jnp.asarray([[0.5, 0.2], [0.8, 0.5]])
    walls = (jnp.zeros((2, 0, 2)), jnp.zeros((2, 0)))
    seen = control.safety_filter(cmd, pos, head, shares, *walls, sensing_range=reach, **kw)[0]
    assert float(seen[0, 0]) < 0.99


def test_auto_takes_all_pairs_below_the_measured_crossover_and_the_grid_from_it(monkeypatch, capsys):
    """scenario.neighbors defaults to 'auto': all pairs below config.AUTO_GRID_FROM robots of the
    backend it runs on (the crossover docs/BENCHMARKS.md measured at equal robots in total; the
    tests run on the CPU), the grid from it on; an explicit mode is kept at any size. The env
    builds what it resolves to, and its --help and the env's start line say so."""
    assert ScenarioConfig().neighbors == "auto"
    cut = AUTO_GRID_FROM["cpu"]
    below = ScenarioConfig(num_robots=cut - 1, num_communities=5)
    at = ScenarioConfig(num_robots=cut, num_communities=5)
    assert (below.neighbor_structure, at.neighbor_structure) == ("all_pairs", "grid")
    assert neighbourhood(below, ControlConfig.off()).everyone and not neighbourhood(at, ControlConfig.off()).everyone
    for mode in ("all_pairs", "grid"):
        for cfg in (below, at):
            assert dataclasses.replace(cfg, neighbors=mode).neighbor_structure == mode
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit):
        cli.parse(TrainArgs, ["--help"])
    help_text = " ".join(capsys.readouterr().out.replace("│", " ").split())
    assert f"on the CPU all_pairs below {cut} robots, grid from {cut} on" in help_text
    gpu = AUTO_GRID_FROM["gpu"]
    assert f"on a GPU all_pairs up to {gpu - 1} robots, grid above" in help_text
    assert CommqNavEnv(num_robots=6, num_communities=2).describe().endswith(
        f"pairs: all_pairs (auto on cpu: all_pairs below {cut} robots per world, grid from {cut} on)")
    # the crossover's measurement: equal robots in total, not equal worlds
    bench = EnvBench(robots=(30, 500), robots_total=1500)
    assert [env_batches(bench, n) for n in bench.robots] == [(50,), (3,)]
    assert env_batches(EnvBench(batch=(16,)), 500) == (16,)


def test_auto_resolves_against_the_backend_it_runs_on(monkeypatch):
    """On a GPU (the H100 crossover in docs/BENCHMARKS.md: the grid never faster up to 500 robots
    per world) 'auto' keeps all pairs at 500 robots where the CPU's cut takes the grid; a backend
    not measured takes the CPU's cut. The backend is asked when the config is used, so the env
    built under a 'gpu' backend builds all pairs, and its start line and the printed run config
    say why."""
    cpu, gpu = AUTO_GRID_FROM["cpu"], AUTO_GRID_FROM["gpu"]
    assert gpu > 500 >= cpu
    big = ScenarioConfig(num_robots=500, num_communities=5)
    assert big.neighbor_choice("gpu")[0] == "all_pairs"
    assert big.neighbor_choice("cpu")[0] == "grid"
    assert ScenarioConfig(num_robots=gpu, num_communities=5).neighbor_choice("gpu")[0] == "grid"
    assert ScenarioConfig(num_robots=cpu - 1, num_communities=5).neighbor_choice("cpu")[0] == "all_pairs"
    structure, why = big.neighbor_choice("tpu")
    assert structure == "grid" and "tpu, not measured: the cpu's cut" in why
    assert dataclasses.replace(big, neighbors="grid").neighbor_choice("gpu") == ("grid", "scenario.neighbors")
    run = RunConfig().replace(**{"scenario.num_robots": 500, "scenario.num_communities": 5})
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert big.neighbor_structure == "all_pairs" and neighbourhood(big, ControlConfig.off()).everyone
    assert CommqNavEnv(num_robots=6, num_communities=2).describe().endswith(
        f"pairs: all_pairs (auto on gpu: all_pairs below {gpu} robots per world, grid from {gpu} on)")
    # the printed and stored config keeps 'auto' and says what it took here
    text = dump_yaml(run)
    assert yaml.safe_load(text)["scenario"]["neighbors"] == "auto"
    assert text.endswith(f"# scenario.neighbors auto takes all_pairs here (auto on gpu: all_pairs below {gpu} "
                         f"robots per world, grid from {gpu} on)\n")
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert big.neighbor_structure == "grid" and not neighbourhood(big, ControlConfig.off()).everyone
    assert dump_yaml(run).endswith(f"# scenario.neighbors auto takes grid here (auto on cpu: all_pairs below {cpu} "
                                   f"robots per world, grid from {cpu} on)\n")
    assert "# scenario.neighbors" not in dump_yaml(run.replace(**{"scenario.neighbors": "grid"}))
