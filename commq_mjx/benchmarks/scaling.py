"""`bench scaling`: the training chunk over 1, 2, 4, 8 devices, weak and strong, and how far the
learned state moves from the one-device result."""

from __future__ import annotations

import dataclasses
from typing import Literal, Optional

import jax
import numpy as np

from commq_mjx import agents, training
from commq_mjx.benchmarks.timing import timeit
from commq_mjx.benchmarks.train_step import train_run
from commq_mjx.config import resolve

Alias = Literal[tuple(agents.aliases())]  # type: ignore[valid-type]


@dataclasses.dataclass(frozen=True)
class ScalingBench:
    """Training throughput over 1, 2, 4, 8 devices (weak and strong)."""

    devices: tuple[int, ...] = (1, 2, 4, 8)
    """Device counts (those beyond the visible devices are skipped)."""
    worlds_per_device: int = 4096
    """Worlds per device (weak scaling; strong scaling keeps the largest count's total)."""
    robots: int = 30
    """Robots per world."""
    steps: int = 100
    """Steps per timed chunk."""
    repeats: int = 3
    """Timed calls (the median is reported)."""
    agents: tuple[Alias, ...] = ("community", "dqn")  # type: ignore[valid-type]
    """Learners to time."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def run_scaling(args, rows: list[dict] | None = None) -> list[dict]:
    """Weak (fixed worlds per device) and strong (fixed total) scaling of the training chunk over
    the first n visible devices, plus the largest difference of the learned state from 1 device."""
    devices = jax.devices()
    counts = [n for n in args.devices if n <= len(devices)]
    rows = [] if rows is None else rows  # the caller's list: the rows finished so far survive an interrupt
    for agent_name in args.agents:
        ref = {}
        for mode in ("weak", "strong"):
            base_rate = None
            for n in counts:
                b = args.worlds_per_device * n if mode == "weak" else args.worlds_per_device * max(counts)
                run = resolve(train_run(agent_name, args.robots, b, args.steps))
                env, agent = training.build(run)
                mesh = training.make_mesh(1, b, devices[:n])
                carry = training.shard_carry(training.init_carry(env, agent, b, training.seed_keys(0, 1)), mesh)
                chunk = jax.jit(training.make_chunk(env, agent, b, args.steps, rollout_steps=run.loop.rollout_steps))
                compile_s, run_s, out = timeit(lambda c, chunk=chunk: chunk(c)[0].agent, carry, repeats=args.repeats)
                rate = b * args.robots * args.steps / run_s
                base_rate = base_rate or rate / counts[0]
                eff = rate / (base_rate * n)
                diff = None
                if mode == "strong":
                    leaves = [np.asarray(jax.device_get(x), np.float64) for x in jax.tree.leaves(out)]
                    ref.setdefault(agent_name, leaves)
                    diff = max(float(np.max(np.abs(a - r))) for a, r in zip(leaves, ref[agent_name]))
                row = {"what": f"scaling {mode} {agent_name}", "layout": env.scenario.mjx_layout,
                       "contact_mode": env.scenario.contact_mode, "batch": b, "robots": args.robots,
                       "steps": args.steps, "devices": n, "decisions_per_s": rate, "compile_s": compile_s,
                       "efficiency": eff, "max_abs_diff_vs_1_device": diff}
                rows.append(row)
                print(f"{mode:6s} {agent_name:9s} devices={n} B={b:6d} {rate / 1e6:9.3f} M transitions/s "
                      f"efficiency {eff:6.1%}" + ("" if diff is None else f"  max |diff| vs 1 device {diff:.2e}"),
                      flush=True)
    return rows
