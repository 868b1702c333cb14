"""How every benchmark times: the median of repeated calls after a compiling one, the process CPU
time beside the wall clock, and a checksum that keeps every computed leaf alive."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')} x{jax.device_count()}"


LAST_CPU_S = [float("nan")]  # process CPU seconds of the fastest timed call of the last `timeit`


def timeit(fn, *args, repeats: int = 3):
    """(compile s, median wall s of `repeats` calls, output); the least process CPU time of those
    calls goes to LAST_CPU_S (on a shared machine it moves less than the wall clock)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    times.sort()
    LAST_CPU_S[0] = min(cpu)
    return compile_s, times[len(times) // 2], out


def checksum(tree) -> jax.Array:
    """One float from every leaf of a (batched) pytree, so that nothing computed is dead code."""
    return sum(jnp.sum(jnp.asarray(x, jnp.float32)) for x in jax.tree.leaves(tree))
