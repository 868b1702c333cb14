"""Before/after equality of the env's results: every leaf of a reset and T steps of several
settings at a fixed seed, for two code trees.

    python ab_equal.py dump PACKAGE OUT.npz [T]   # PACKAGE: commq_mjx, or commq_base (ab_env.py's copy)
    python ab_equal.py compare BEFORE.npz AFTER.npz
"""
import importlib
import sys

import numpy as np


def dump(pkg: str, out: str, steps: int) -> None:
    import jax
    import jax.numpy as jnp

    cfg = importlib.import_module(pkg + ".config")
    envm = importlib.import_module(pkg + ".env")
    S, C, K = cfg.ScenarioConfig, cfg.CommunityConfig, cfg.ControlConfig
    settings = {
        "ap_filter": (S(num_robots=30), C(), K(safety_filter=True, formation_blend=0.3)),
        "ap_default": (S(num_robots=30), C(), K()),
        "ap_detect_drop": (S(num_robots=30), C(label_source="detected", detect_every=2, link_drop_prob=0.1),
                           K(safety_filter=True, formation_blend=0.3)),
        "grid_filter": (S(num_robots=30, neighbors="grid"), C(label_source="detected", detect_every=2),
                        K(safety_filter=True, formation_blend=0.3)),
        "grid_150": (S(num_robots=150, num_communities=5, neighbors="grid", grid_cell_capacity=24,
                       grid_near_capacity=12), C(), K(safety_filter=True, formation_blend=0.3)),
    }
    res = {}
    for name, (s, c, k) in settings.items():
        env = envm.env_from_run(cfg.RunConfig(), s, c, k)
        n = env.num_robots

        def episode(key, env=env, n=n):
            def body(st, t):
                st = env.step(st, jnp.mod(jnp.arange(n) * 7 + t * 3, 15).astype(jnp.int32))
                return st, (st.obs, st.reward, st.done, st.metrics, st.info["world"])
            s0 = env.reset(key)
            return (s0.obs, s0.metrics, s0.info["world"]), jax.lax.scan(body, s0, jnp.arange(steps))[1]

        got = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(0), 2))
        for path, x in jax.tree_util.tree_leaves_with_path(got):
            res[name + "|" + jax.tree_util.keystr(path)] = np.asarray(x)
        print(name, flush=True)
    np.savez(out, **res)


def compare(before: str, after: str) -> None:
    a, b = np.load(before), np.load(after)
    print("leaves only before:", sorted(set(a.files) - set(b.files)),
          "only after:", sorted(set(b.files) - set(a.files)))
    worst = {}
    for k in sorted(set(a.files) & set(b.files)):
        x, y = a[k], b[k]
        if x.shape != y.shape:
            diff, count = np.inf, x.size
        elif x.dtype.kind == "f":
            same = (x == y) | (np.isnan(x) & np.isnan(y))
            diff = float(np.max(np.where(same, 0.0, np.abs(x.astype(np.float64) - y)), initial=0.0))
            count = int(np.sum(~same))
        else:
            count = int(np.sum(x != y))
            diff = float(count)
        worst.setdefault(k.split("|")[0], []).append((diff, count, x.size, k))
    for setting, rows in worst.items():
        rows.sort(reverse=True)
        bad = [r for r in rows if r[1]]
        print(f"{setting}: {len(rows)} leaves, {sum(r[2] for r in rows)} values; {len(bad)} leaves differ")
        for diff, count, size, k in bad[:8]:
            print(f"    {k}: {count} of {size} values, max |difference| {diff:.3g}")


if __name__ == "__main__":
    if sys.argv[1] == "dump":
        dump(sys.argv[2], sys.argv[3], int(sys.argv[4]) if len(sys.argv) > 4 else 60)
    else:
        compare(sys.argv[2], sys.argv[3])
