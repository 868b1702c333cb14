"""Same-process A/B of the env step of two code trees:
`python ab_env.py BASE_PKG_DIR OUT.json [STEPS] [ROUNDS]`.

BASE_PKG_DIR holds a copy of the earlier tree's package renamed `commq_base` (every
`commq_mjx` in its .py files replaced), so both import side by side. Every setting of both
trees is compiled first (`commq_mjx.benchmarks.env_step.env_rollout`: every leaf of every step
consumed), then timed in rounds, the two trees of a setting back to back in alternating order
(ABBA), so that a shared machine's load falls on both alike. Reported: per tree the median
rate, and the median over rounds of the paired ratio after/before (wall clock and process CPU
time)."""
import json
import sys
import time

import jax
import numpy as np

sys.path.insert(0, sys.argv[1])
import commq_base.benchmarks as base_b  # noqa: E402
from commq_base.config import CommunityConfig as BM  # noqa: E402
from commq_base.config import ControlConfig as BC
from commq_base.config import RunConfig as BR

from commq_mjx.benchmarks import env_step  # noqa: E402
from commq_mjx.config import CommunityConfig, ControlConfig, RunConfig  # noqa: E402

# (robots, neighbours, worlds, filter, community labels)
SETTINGS = [(30, "all_pairs", 50, "on", "assigned"), (30, "all_pairs", 50, "off", "assigned"),
            (500, "grid", 3, "on", "assigned"), (30, "all_pairs", 50, "on", "detected")]
STEPS = int(sys.argv[3]) if len(sys.argv) > 3 else 50
ROUNDS = int(sys.argv[4]) if len(sys.argv) > 4 else 15
# a tree before the benchmarks package has them in commq_base.benchmarks, `_env_rollout`
base_b = getattr(base_b, "env_step", base_b)
TREES = (("before", base_b, BM, BC, BR), ("after", env_step, CommunityConfig, ControlConfig, RunConfig))

ready = []
for robots, pairs, batch, filt, labels in SETTINGS:
    two = []
    for tree, mod, M, C, R in TREES:
        env = mod.env_from_run(R(), mod._scenario(robots, neighbors=pairs), M(label_source=labels),
                               C(safety_filter=filt == "on"))
        rollout, state = (getattr(mod, "env_rollout", None) or mod._env_rollout)(env, batch, STEPS, "all")
        t0 = time.perf_counter()
        jax.block_until_ready(rollout(state))
        print(f"compiled {tree} N={robots} {pairs} filter {filt} {labels} in {time.perf_counter() - t0:.1f} s",
              flush=True)
        two.append((rollout, state))
    ready.append(((robots, pairs, batch, filt, labels), two))

wall = {k: ([], []) for k, _ in ready}
cpu = {k: ([], []) for k, _ in ready}
for r in range(ROUNDS):
    for key, two in ready:
        for t in ((0, 1) if r % 2 == 0 else (1, 0)):
            rollout, state = two[t]
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(rollout(state))
            wall[key][t].append(time.perf_counter() - t0)
            cpu[key][t].append(time.process_time() - c0)

rows = []
for key, _ in ready:
    robots, pairs, batch, filt, labels = key
    work = batch * robots * STEPS
    (wb, wa), (cb, ca) = map(np.asarray, wall[key]), map(np.asarray, cpu[key])
    row = {"robots": robots, "neighbors": pairs, "batch": batch, "filter": filt, "labels": labels, "steps": STEPS,
           "rounds": ROUNDS, "before_M_per_s": work / np.median(wb) / 1e6, "after_M_per_s": work / np.median(wa) / 1e6,
           "ratio_wall_median_of_pairs": float(np.median(wb / wa)),
           "ratio_cpu_median_of_pairs": float(np.median(cb / ca)),
           "ratio_wall_of_medians": float(np.median(wb) / np.median(wa)),
           "ratio_best": float(wb.min() / wa.min()), "wall_before": wb.tolist(), "wall_after": wa.tolist(),
           "cpu_before": cb.tolist(), "cpu_after": ca.tolist()}
    rows.append(row)
    print(f"N={robots:4d} {pairs:9s} filter {filt:3s} {labels:8s} B={batch:3d}: before {row['before_M_per_s']:.4f} "
          f"M/s, after {row['after_M_per_s']:.4f} M/s (medians); after/before rate: paired median "
          f"{row['ratio_wall_median_of_pairs']:.3f} "
          f"(CPU time {row['ratio_cpu_median_of_pairs']:.3f}), of medians {row['ratio_wall_of_medians']:.3f}, "
          f"best {row['ratio_best']:.3f}", flush=True)
json.dump({"device": str(jax.devices()[0]), "jax": jax.__version__, "rows": rows}, open(sys.argv[2], "w"), indent=1)
