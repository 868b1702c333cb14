"""The devices in use: what they can hold (the memory a run's size is checked against before
any work) and how arrays spread over them come back to the host."""

from __future__ import annotations

import os

import jax
import numpy as np
from jax._src import distributed
from jax.experimental import multihost_utils


def memory() -> tuple[int, str]:
    """(bytes, what they are): the accelerators' memory limits (the smallest times their number,
    since the worlds are split evenly), else this machine's physical RAM for the CPU devices."""
    local = jax.local_devices()
    limits = [_limit(d) for d in local]
    if local and all(limits):
        n = jax.device_count()
        return min(limits) * n, f"{n} x {local[0].device_kind} device memory"
    ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    procs = jax.process_count()
    return ram * procs, "physical RAM" if procs == 1 else f"{procs} processes' physical RAM"


def _limit(device) -> int | None:
    try:
        stats = device.memory_stats()
    except Exception:  # backends without memory statistics raise rather than return None
        return None
    return (stats or {}).get("bytes_limit")


_SYNCS = [0]


def wait_for_all_processes() -> None:
    """A barrier of the coordination service (minutes of patience), before the first collective
    of a program the processes compiled at different speeds: the CPU collectives (gloo) give up
    when a peer is more than 30 s late. Every process calls it at the same points."""
    _SYNCS[0] += 1
    distributed.global_state.client.wait_at_barrier(f"commq_mjx_gather_{_SYNCS[0]}", 30 * 60 * 1000)


def to_host(tree):
    """A pytree of (possibly sharded) arrays as host numpy arrays. Arrays spread over several
    processes (multi-host runs) are gathered, a collective every process must join."""
    spread = any(isinstance(x, jax.Array) and not x.is_fully_addressable for x in jax.tree.leaves(tree))
    if spread:
        wait_for_all_processes()

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))

    return jax.tree.map(one, tree)
