"""`bench control`: what the safety filter and the formation term cost the env step."""

from __future__ import annotations

import dataclasses
from typing import Optional

from commq_mjx.benchmarks.env_step import bench_env_step
from commq_mjx.config import ControlConfig, RunConfig, ScenarioConfig
from commq_mjx.env import env_from_run


@dataclasses.dataclass(frozen=True)
class ControlBench:
    """Cost of the safety filter and the formation term."""

    batch: tuple[int, ...] = (4096,)
    """Worlds stepped at once."""
    robots: tuple[int, ...] = (30, 100)
    """Robots per world."""
    steps: int = 100
    """Steps per timed call."""
    repeats: int = 3
    """Timed calls (the median is reported)."""
    out: Optional[str] = None
    """Write the result as JSON here."""


CONTROL_VARIANTS = {
    "none": ControlConfig.off(),
    "safety filter": ControlConfig.off(safety_filter=True),
    "formation term": ControlConfig.off(formation_blend=0.5),
    "filter + formation": ControlConfig.off(safety_filter=True, formation_blend=0.5),
}


def run_control(args, rows: list[dict] | None = None) -> list[dict]:
    """Env step cost of each coordination mechanism (section 5), per robot count."""
    rows = [] if rows is None else rows  # the caller's list: the rows finished so far survive an interrupt
    for n in args.robots:
        for b in args.batch:
            base = None
            for name, ctl in CONTROL_VARIANTS.items():
                env = env_from_run(RunConfig(), ScenarioConfig(num_robots=n), control=ctl)
                r = bench_env_step(env, b, args.steps, args.repeats)
                base = base or r
                share = 1.0 - base["run_s"] / r["run_s"]
                row = {"what": f"env.step + {name}", "layout": env.scenario.mjx_layout,
                       "contact_mode": env.scenario.contact_mode, "batch": b, "robots": n,
                       "steps": args.steps, **r, "cost_share": share}
                rows.append(row)
                print(f"{name:18s} B={b:6d} N={n:3d} {r['decisions_per_s'] / 1e6:9.2f} M dec/s  "
                      f"share of step {share:6.1%}  compile {r['compile_s']:6.1f} s", flush=True)
    return rows
