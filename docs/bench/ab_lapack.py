"""The training chunk with jaxlib's LAPACK lowering of Cholesky and triangular solve (what JAX
does on the CPU) against XLA's own (what `commq_mjx._mjx` registers), in one process: both
compiled, then timed in alternating rounds; and the states they leave after one chunk from the
same start, compared (leaves that differ, values that differ, largest difference) between the
two and between two rounds of each.

    JAX_PLATFORMS=cpu COMMQ_COMPILE_CACHE=off python docs/bench/ab_lapack.py OUT.json [WORLDS] [ROUNDS]

WORLDS (default 512) must stay below 741 (22 223 robots of 30): from there the LAPACK form
deadlocks on a 2-core CPU, which is what the override is for.
"""
import json
import os
import platform
import sys
import time

import jax
import numpy as np
from jax.interpreters import mlir
from jax.lax import linalg

PRIMS = (linalg.cholesky_p, linalg.triangular_solve_p)
LAPACK = {p: mlir._platform_specific_lowerings["cpu"][p] for p in PRIMS}  # before commq_mjx replaces them

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))  # this tree's package
from commq_mjx import training  # noqa: E402  (applies the override)
from commq_mjx.agents import aliases  # noqa: E402
from commq_mjx.config import RunConfig, validate  # noqa: E402

XLA = {p: mlir._platform_specific_lowerings["cpu"][p] for p in PRIMS}


def main(out: str, worlds: int = 512, rounds: int = 3, chunk: int = 50) -> None:
    name, state = aliases()["community"]
    run = validate(RunConfig().replace(**{"learner.name": name, "learner.state": state, "loop.num_worlds": worlds}))
    env, agent = training.build(run)
    mesh = training.make_mesh(1, worlds)

    def carry():
        return training.shard_carry(training.init_carry(env, agent, worlds, training.seed_keys(0, 1)), mesh)

    fns, res = {}, {"worlds": worlds, "robots": env.num_robots, "chunk": chunk, "jax": jax.__version__,
                    "cpu": platform.processor() or platform.machine(), "compile": {}, "lapack_calls": {},
                    "chunk_cpu_s": {}, "chunk_wall_s": {}}
    # one factor-and-solve of 3x3 mass matrices as MJX's are, under each lowering
    m = jax.random.normal(jax.random.PRNGKey(1), (worlds * env.num_robots, 3, 3))
    a, b = m @ m.transpose(0, 2, 1) + 0.1 * np.eye(3, dtype=np.float32), jax.random.normal(jax.random.PRNGKey(2),
                                                                                         (m.shape[0], 3, 1))
    solved = {}
    for label, rules in (("lapack", LAPACK), ("xla", XLA)):
        mlir._platform_specific_lowerings["cpu"].update(rules)
        f = jax.jit(lambda a, b: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b))
        solved[label] = np.asarray(f(a, b)).astype(np.float64)
        c0, w0 = time.process_time(), time.perf_counter()
        fns[label] = training.compile_chunk(training.make_chunk(env, agent, worlds, chunk), carry(), mesh)
        res["compile"][label] = {"cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0}
        res["lapack_calls"][label] = fns[label].as_text().count("lapack_")
        print(label, "compiled:", res["compile"][label], "lapack calls:", res["lapack_calls"][label], flush=True)
    rel = np.abs(solved["lapack"] - solved["xla"]) / np.maximum(np.abs(solved["lapack"]), 1e-30)
    res["one_solve_rel_diff"] = {"median": float(np.median(rel)), "max": float(np.max(rel)),
                                 "equal_fraction": float(np.mean(solved["lapack"] == solved["xla"]))}
    final = {}
    for r in range(rounds):
        for label in (("lapack", "xla") if r % 2 == 0 else ("xla", "lapack")):
            c = jax.block_until_ready(carry())
            c0, w0 = time.process_time(), time.perf_counter()
            c = jax.block_until_ready(fns[label](c)[0])
            res["chunk_cpu_s"].setdefault(label, []).append(time.process_time() - c0)
            res["chunk_wall_s"].setdefault(label, []).append(time.perf_counter() - w0)
            leaves = jax.tree.leaves(training.to_host(training.pack(env, c)))
            final.setdefault(label, []).append([np.asarray(x) for x in leaves])

    def differ(a, b):  # (leaves that differ, values that differ, largest difference)
        d = [(int(np.sum(x != y)), float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64)), initial=0)))
             for x, y in zip(a, b)]
        return sum(n > 0 for n, _ in d), sum(n for n, _ in d), max(m for _, m in d)

    res["values"] = sum(x.size for x in final["xla"][0])
    res["lapack_rounds_differ"] = differ(final["lapack"][0], final["lapack"][-1])
    res["xla_rounds_differ"] = differ(final["xla"][0], final["xla"][-1])
    res["lapack_vs_xla_differ"] = differ(final["lapack"][0], final["xla"][0])
    for k in ("chunk_cpu_s", "chunk_wall_s"):
        print(k, {a: [round(x, 2) for x in b] for a, b in res[k].items()})
    for k in ("one_solve_rel_diff", "values", "lapack_rounds_differ", "xla_rounds_differ", "lapack_vs_xla_differ"):
        print(k, res[k])
    with open(out, "w") as f:
        json.dump(res, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:4]))
