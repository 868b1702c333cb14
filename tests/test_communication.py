"""Communication graph, community detection and modularity, cross-checked with networkx."""

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

from commq_mjx import communication, neighbors
from commq_mjx.config import CommunityConfig
from commq_mjx.metrics import adjusted_rand_index

N = 30


def _nx_graph(adj):
    g = nx.Graph()
    g.add_nodes_from(range(adj.shape[0]))
    g.add_edges_from(zip(*np.nonzero(np.triu(adj, 1))))
    return g


def _partition(labels):
    return [set(np.nonzero(labels == c)[0].tolist()) for c in np.unique(labels)]


def planted_points(rng, groups=3, per=10, spread=2.5, sep=9.0):
    """Robots in `groups` Gaussian blobs on a ring (the deployment-region picture)."""
    ang = 2 * np.pi * np.arange(groups) / groups + rng.uniform(0, 2 * np.pi)
    centres = sep * np.stack([np.cos(ang), np.sin(ang)], 1)
    pts = np.concatenate([c + spread * rng.standard_normal((per, 2)) for c in centres])
    return pts, np.repeat(np.arange(groups), per)


@pytest.fixture(scope="module")
def detect_batch():
    f = lambda adj, key: communication.detect_communities(adj, jnp.arange(adj.shape[0], dtype=jnp.int32), key, 24)
    return jax.jit(jax.vmap(f))


@pytest.fixture(scope="module")
def graphs():
    rng = np.random.default_rng(0)
    planted, truth, control = [], [], []
    for _ in range(100):
        p, t = planted_points(rng)
        planted.append(p)
        truth.append(t)
        control.append(rng.uniform(-12, 12, (N, 2)))
    to_adj = jax.jit(jax.vmap(lambda p: communication.comm_graph(neighbors.all_pairs(p), 6.0)))
    return (np.asarray(to_adj(jnp.asarray(np.stack(planted), jnp.float32))), np.stack(truth),
            np.asarray(to_adj(jnp.asarray(np.stack(control), jnp.float32))))


def test_modularity_matches_networkx(graphs):
    adj_all, truth, control = graphs
    mod = jax.jit(lambda a, lab: communication.modularity(a, lab, N))
    rng = np.random.default_rng(1)
    for i in range(20):
        adj = adj_all[i] if i % 2 == 0 else control[i]
        labels = truth[i] if i % 4 == 0 else rng.integers(0, 5, N)
        g = _nx_graph(adj)
        if g.number_of_edges() == 0:
            continue
        want = nx.community.modularity(g, _partition(labels))
        got = float(mod(jnp.asarray(adj), jnp.asarray(labels, jnp.int32)))
        assert abs(got - want) < 1e-5, (i, got, want)


def test_modularity_of_empty_graph_is_zero():
    assert float(communication.modularity(jnp.zeros((4, 4), bool), jnp.arange(4), 4)) == 0.0


def _detection_report(detect_batch, adj, truth=None, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), len(adj))
    labels = np.asarray(detect_batch(jnp.asarray(adj), keys))
    ratios, aris = [], []
    for i in range(len(adj)):
        g = _nx_graph(adj[i])
        ours = nx.community.modularity(g, _partition(labels[i]))
        louv = nx.community.modularity(g, nx.community.louvain_communities(g, seed=i))
        ratios.append(ours / louv)
        if truth is not None:
            aris.append(adjusted_rand_index(labels[i], truth[i]))
    return np.array(ratios), np.array(aris), labels


def test_detection_reaches_louvain_modularity_on_planted_graphs(detect_batch, graphs):
    adj, truth, control = graphs
    ratios, aris, _ = _detection_report(detect_batch, adj, truth)
    c_ratios, _, _ = _detection_report(detect_batch, control, seed=1)
    print(f"\nplanted: modularity / louvain mean {ratios.mean():.3f} (min {ratios.min():.3f}); "
          f"ARI vs planted mean {aris.mean():.3f}; no-structure control: ratio {c_ratios.mean():.3f}")
    assert ratios.mean() >= 0.9
    assert aris.mean() > 0.7  # planted groups are recovered, not just any high-modularity cut
    assert c_ratios.mean() >= 0.85  # holds up without planted structure too


def test_detection_warm_start_keeps_identities(detect_batch, graphs):
    adj, truth, _ = graphs
    labels = np.asarray(detect_batch(jnp.asarray(adj[:4]), jax.random.split(jax.random.PRNGKey(0), 4)))
    warm = jax.jit(jax.vmap(lambda a, lab, k: communication.detect_communities(a, lab, k, 8)))
    again = np.asarray(warm(jnp.asarray(adj[:4]), jnp.asarray(labels, jnp.int32),
                            jax.random.split(jax.random.PRNGKey(9), 4)))
    # The same graph, warm-started: a converged partition stays put, ids included.
    assert (again == labels).mean() > 0.95


def test_no_retracing_across_calls(detect_batch, graphs):
    adj, _, _ = graphs
    detect_batch(jnp.asarray(adj), jax.random.split(jax.random.PRNGKey(3), len(adj)))
    before = detect_batch._cache_size()
    detect_batch(jnp.asarray(adj[::-1]), jax.random.split(jax.random.PRNGKey(4), len(adj)))
    assert detect_batch._cache_size() == before


def test_comm_graph_range_and_link_drop():
    pos = jnp.asarray([[0.0, 0.0], [3.0, 0.0], [10.0, 0.0]])
    adj = communication.comm_graph(neighbors.all_pairs(pos), 5.0)
    np.testing.assert_array_equal(np.asarray(adj), [[0, 1, 0], [1, 0, 0], [0, 0, 0]])
    rng = np.random.default_rng(0)
    pts = jnp.asarray(rng.uniform(0, 10, (40, 2)), jnp.float32)
    full = communication.comm_graph(neighbors.all_pairs(pts), 5.0)
    dropped = communication.comm_graph(neighbors.all_pairs(pts), 5.0, jax.random.PRNGKey(0), 0.5)
    assert bool(jnp.all(dropped == dropped.T)) and bool(jnp.all(~dropped | full))
    kept = float(jnp.sum(dropped) / jnp.sum(full))
    assert 0.4 < kept < 0.6


def test_bridges_and_message_counts_by_hand():
    # 0-1-2 community 0, 3-4 community 1, one bridge 2-3; 5 alone in community 2.
    adj = np.zeros((6, 6), bool)
    for i, j in [(0, 1), (1, 2), (2, 3), (3, 4)]:
        adj[i, j] = adj[j, i] = True
    labels = jnp.asarray([0, 0, 0, 1, 1, 2])
    edges, robots = communication.bridges(jnp.asarray(adj), labels)
    assert np.asarray(robots).tolist() == [False, False, True, True, False, False]
    assert int(edges.sum()) == 2
    links = np.asarray(communication.community_links(jnp.asarray(adj), labels, 3))
    assert links.tolist() == [[False, True, False], [True, False, False], [False, False, False]]
    m = communication.message_counts(jnp.asarray(adj), labels, 3, jnp.asarray(True))
    assert float(m["community"]) == 2 * 2 + 2 * 1 + 0 + 2  # trees of sizes 3, 2, 1 plus one bridge each way
    assert float(m["all_neighbours"]) == 8 and float(m["all_to_all"]) == 30
    quiet = communication.message_counts(jnp.asarray(adj), labels, 3, jnp.asarray(False))
    assert float(quiet["community"]) == 6


@pytest.mark.parametrize("field,value", [("lam", -0.1), ("detect_every", 0), ("exchange_every", 0),
                                         ("label_source", "louvain"), ("link_drop_prob", 1.0)])
def test_invalid_community_values_raise(field, value):
    with pytest.raises(ValueError, match=field):
        CommunityConfig(**{field: value})
