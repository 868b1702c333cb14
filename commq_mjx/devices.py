"""What the devices in use can hold: the memory a run's size is checked against
(`config.check_memory`) before any work."""

from __future__ import annotations

import os


def memory() -> tuple[int, str]:
    """(bytes, what they are): the accelerators' memory limits (the smallest times their number,
    since the worlds are split evenly), else this machine's physical RAM for the CPU devices."""
    import jax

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
