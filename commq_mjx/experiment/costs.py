"""The plan's cost model (`experiment.plan`'s docstring states it): what a whole arm, a fused
program and a generalisation cost on a device, fitted to the committed reports that were timed
there, or assumed where a family was never measured."""

from __future__ import annotations

import dataclasses
import glob
import json
import os
from typing import Optional

from commq_mjx import agents
from commq_mjx.experiment.arms import ARMS, arm_family
from commq_mjx.runs import CURVE_FILE, read_metrics

# the checkout: its committed measurements and benchmarks
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# Where the committed measurements of whole arms on a device live.
# `reports`: one process's reports as `docs/gpu_run.sh` wrote them (each merged report beside them
# holds the same arms, so `merged` is not read).
MEASURED = tuple(sorted(glob.glob(os.path.join(ROOT, "docs", "results", "gpu-*", "arms"))
                        + glob.glob(os.path.join(ROOT, "docs", "results", "gpu-*", "reports"))
                        + glob.glob(os.path.join(ROOT, "docs", "results", "gpu-*", "n*-k*-lam*"))))
# Not measured yet (walls.jsonl records every call): installing the dependencies on a fresh
# machine (gpu_run.sh skips it on one that has them), and a call's own start.
INSTALL_S = 60
CALL_S = 10
ARM_PROCESS_S = 15  # per arm: the Python process and JAX start before the comparison's clock starts (not measured)
# What the model takes without a measurement (plan.md lists it beside the costs).
ASSUMED = (f"a call's own start ({CALL_S} s), installing the dependencies on a fresh machine ({INSTALL_S} s, "
           f"the first call), the Python process and JAX start before an arm's comparison clock starts "
           f"({ARM_PROCESS_S} s per arm) and the machine's start (not counted) are not measured (walls.jsonl "
           f"records every call, so the merged plan.md sets them against the measured seconds); every family "
           f"whose cost says \"assumed\"; the rollout learners' step budgets (`arms.STEPS`), not measured "
           f"at 1024 worlds")
# Where the share of the DQN's training step its update takes was measured (`bench train`).
UPDATE_SHARE_FROM = os.path.join(ROOT, "docs", "bench_train_h100.json")
# Per arm family without a measured arm: how many times its update goes over each transition
# through a network, relative to the DQN's one gradient step per transition, and why, as each
# learner declares it (`LearnerSpec.update_passes`). A family not named is taken as one pass.
UPDATE_PASSES = {stem or spec.name: passes for spec in agents.SPECS.values()
                 for stem, passes in spec.update_passes.items()}


@dataclasses.dataclass(frozen=True)
class Cost:
    """The measured (or assumed) costs of one learner's arm: `fixed` and `tail` seconds,
    `per_step` seconds per robot-world-seed step, and where they come from."""

    fixed: float
    per_step: float
    tail: float
    source: str


def _arm_measurement(path: str) -> Optional[dict]:
    """(family, fixed, per_step, tail) of a report of one arm with a wall time and a timed curve
    (the family of a built-in arm, `arms.arm_family`; else the arm's learner)."""
    with open(path) as f:
        rec = json.load(f)
    if len(rec.get("runs", {})) != 1 or not rec.get("wall_s"):
        return None
    arm = next(iter(rec["runs"]))
    cfg = rec.get("run_config", {})
    learner = (rec.get("arms", {}).get(arm) or {}).get("learner.name") or cfg.get("learner", {}).get("name")
    curve = next((c for c in rec.get("curves", {}).get(arm, []) if c and c.get("time/wall_s")), None)
    beside = os.path.join(os.path.dirname(path), CURVE_FILE)  # a report written before curves kept the clock
    if curve is None and os.path.isfile(beside):
        every = read_metrics(beside)
        first = min((x.get("seed", 0) for x in every), default=0)
        rows = [r for r in every if r.get("seed", 0) == first]
        curve = {"time/wall_s": [r.get("time/wall_s") for r in sorted(rows, key=lambda r: r["train/env_steps"])]}
    t = [x for x in (curve or {}).get("time/wall_s", []) if x is not None]
    if learner is None or len(t) < 2:
        return None
    loop, scen = cfg.get("loop", {}), cfg.get("scenario", {})
    size = loop["steps"] * scen["num_robots"] * loop["num_worlds"] * loop["num_seeds"]
    span = t[-1] - t[0]
    return {"learner": arm_family(arm) or learner, "arm": arm, "fixed": rec["wall_s"] - span, "per_step": span / size,
            "tail": rec["wall_s"] - t[-1], "path": os.path.relpath(path, ROOT), "device": rec.get("device")}


def _program_starts(rec: dict) -> dict[str, tuple[float, float, float]]:
    """Each arm's program: its start, seconds after launch (from its curve's two clocks), and its
    curve's first and last clock reading (arms of one program share all three)."""
    out = {}
    for arm, curves in rec.get("curves", {}).items():
        c = next((c for c in curves if c and c.get("time/wall_s") and c.get("time/since_launch_s")), None)
        if c is not None:
            t = c["time/wall_s"]
            out[arm] = (round(c["time/since_launch_s"][0] - t[0], 1), round(t[0], 3), round(t[-1], 3))
    return out


def program_measurements(path: str) -> list[dict]:
    """(family, arms, fixed, per_step, tail) of every program of two or more arms in a report
    (its arms share one program start). A program's tail runs to the first program that starts
    after its last curve point (a merged report holds programs of several processes, whose
    clocks overlap); one that none follows runs to the end of its process's clock, the report's
    `wall_s` (which a merged report has not: then no tail, None)."""
    with open(path) as f:
        rec = json.load(f)
    programs: dict[tuple, list[str]] = {}
    for arm, key in _program_starts(rec).items():
        programs.setdefault(key, []).append(arm)
    order = sorted(k[0] for k in programs)
    cfg = rec.get("run_config", {})
    scen, loop = cfg.get("scenario", {}), cfg.get("loop", {})
    out = []
    for key, arms in sorted(programs.items()):
        t0 = key[0]
        if len(arms) < 2:
            continue
        c = next(c for c in rec["curves"][arms[0]] if c and c.get("time/wall_s"))
        t = c["time/wall_s"]
        # the steps trained: where the stop rule ended it, else the budget
        steps = ((rec.get("stops") or {}).get(arms[0]) or {}).get("at_step") or (rec.get("steps") or {}).get(
            arms[0], loop.get("steps"))
        size = steps * scen["num_robots"] * loop["num_worlds"] * loop["num_seeds"] * len(arms)
        nxt = next((u for u in order if u >= t0 + t[-1]), rec.get("wall_s"))
        end = None if nxt is None else nxt - t0
        out.append({"learner": arm_family(arms[0]), "arms": arms, "fixed": t[0], "per_step": (t[-1] - t[0]) / size,
                    "tail": None if end is None else (end - t[-1]) / len(arms), "path": os.path.relpath(path, ROOT),
                    "device": rec.get("device")})
    return out


def measured_program_costs(folders=MEASURED) -> dict[str, Cost]:
    """Per arm family, the mean costs of its measured fused programs (`program_measurements`):
    fixed per program, per_step per arm-robot-world-seed step, tail per arm."""
    rows = []
    for folder in folders:
        for root, _, files in sorted(os.walk(folder)):
            if "comparison.json" in files:
                rows += program_measurements(os.path.join(root, "comparison.json"))
    costs = {}
    for fam in dict.fromkeys(r["learner"] for r in rows):
        mine = [r for r in rows if r["learner"] == fam]
        tails = [r["tail"] for r in mine if r["tail"] is not None] or [
            r["tail"] for r in rows if r["tail"] is not None] or [0.0]
        devices = sorted({r["device"] for r in mine if r["device"]})
        costs[fam] = Cost(sum(r["fixed"] for r in mine) / len(mine), sum(r["per_step"] for r in mine) / len(mine),
                          sum(tails) / len(tails),
                          f"measured: {len(mine)} fused program(s) on {', '.join(devices) or 'an unnamed device'} "
                          f"({'; '.join(' + '.join(r['arms']) for r in mine)})")
    return costs


def arm_costs_from_programs(programs: dict[str, Cost], arms: dict[str, Cost]) -> dict[str, Cost]:
    """Per family measured only in fused programs (none of its arms alone), the cost of one arm
    alone as a program of one: the program's start and one arm's tail as fixed seconds (an arm's
    `fixed` holds everything but its training), its per-step seconds."""
    return {f: Cost(p.fixed + p.tail, p.per_step, p.tail, f"{p.source}; an arm alone priced as a program of one")
            for f, p in programs.items() if f not in arms}


def measured_costs(folders=MEASURED) -> dict[str, Cost]:
    """Per arm family, the mean costs of its measured arms under `folders` (comparison.json files)."""
    rows = []
    for folder in folders:
        for root, _, files in sorted(os.walk(folder)):
            if "comparison.json" in files:
                m = _arm_measurement(os.path.join(root, "comparison.json"))
                if m is not None:
                    rows.append(m)
    costs = {}
    for learner in dict.fromkeys(r["learner"] for r in rows):
        mine = [r for r in rows if r["learner"] == learner]
        devices = sorted({r["device"] for r in mine if r["device"]})
        costs[learner] = Cost(*(sum(r[k] for r in mine) / len(mine) for k in ("fixed", "per_step", "tail")),
                              f"measured: {len(mine)} arm(s) on {', '.join(devices) or 'an unnamed device'} "
                              f"({', '.join(r['arm'] for r in mine)})")
    return costs


def measured_generalise_costs(folders=MEASURED) -> dict[str, tuple[float, str]]:
    """Per arm family, (seconds per held-out variation, where measured): the mean wall time of the
    variations a generalisation report evaluated afresh (not reused, not the arm's own world),
    compilation of each variation's own shapes included. Reports written before they kept the
    time add nothing."""
    rows: dict[str, list[tuple[float, str]]] = {}
    for folder in folders:
        for root, _, files in sorted(os.walk(folder)):
            if "generalisation.json" not in files:
                continue
            with open(os.path.join(root, "generalisation.json")) as f:
                rec = json.load(f)
            for arm, row in rec.get("arms", {}).items():
                for var, cell in row.get("variations", {}).items():
                    if var != "trained" and not cell.get("reused") and cell.get("wall_s") is not None:
                        rows.setdefault(arm_family(arm) or arm, []).append((cell["wall_s"], row.get("device")))
    out = {}
    for fam, xs in rows.items():
        devices = sorted({d for _, d in xs if d})
        out[fam] = (sum(w for w, _ in xs) / len(xs),
                    f"measured: {len(xs)} variation(s) on {', '.join(devices) or 'an unnamed device'}")
    return out


def update_share(path: str = UPDATE_SHARE_FROM) -> tuple[float, str]:
    """(the share of the DQN's training step its update takes, where it was measured); 1.0 (every
    pass costs a whole step: the most an update can cost) when no measurement is there."""
    try:
        with open(path) as f:
            rec = json.load(f)
        row = next(r for r in rec["rows"] if r.get("what") == "train dqn" and r.get("update_share") is not None)
    except (OSError, ValueError, KeyError, StopIteration):
        return 1.0, "no measurement of the DQN's update share: taken as 1"
    return float(row["update_share"]), (f"{row['update_share']:.0%} of the DQN's training step, measured on "
                                        f"{rec.get('device', 'a device')} ({os.path.relpath(path, ROOT)})")


def _learns(family: str) -> bool:
    arms = [a for a, f in ((a, arm_family(a)) for a in ARMS) if f == family]
    name = ARMS[arms[0]].get("learner.name") if arms else family
    return name not in agents.SPECS or agents.learns(name)


def cost_of(family: str, costs: dict[str, Cost], share: tuple[float, str] | None = None) -> Cost:
    """The family's measured costs, or the assumed ones (this module's docstring) when it has none."""
    if family in costs:
        return costs[family]
    learning = [c for n, c in costs.items() if _learns(n)] or list(costs.values())
    if not learning:
        raise ValueError("no measured arm to estimate from: pass --measured FOLDER of one-arm comparison reports")
    fixed, tail = max(c.fixed for c in costs.values()), max(c.tail for c in costs.values())
    if not _learns(family):
        return Cost(fixed, 0.0, tail, "assumed: no measured arm of this fixed policy; the largest measured "
                                      "fixed and tail seconds, no training")
    u, where = share or update_share()
    passes, why = UPDATE_PASSES.get(family, (1, "taken as the DQN's one pass"))
    ref = max(learning, key=lambda c: c.per_step)
    factor = (1 - u) + u * passes
    return Cost(fixed, ref.per_step * factor, tail,
                f"assumed: no measured arm of this family; fixed and tail the largest measured, per step the "
                f"largest measured ({ref.source.removeprefix('measured: ')}) x {factor:.2f} = (1 - u) + u x "
                f"{passes} passes ({why}), u = {where}")
