"""`bench worlds`: time to solution of one arm at several world counts per seed, and the cheapest
count that reaches the same success as the largest (the experiment's and `bench solution`'s
default follow it; docs/BENCHMARKS.md, "Worlds per seed")."""

from __future__ import annotations

import dataclasses
import json
from typing import Callable, Optional

from commq_mjx.benchmarks.solution import SolutionBench, run_solution, solution_point


@dataclasses.dataclass(frozen=True)
class WorldsBench:
    """Greedy success against training steps and wall seconds at several worlds per seed."""

    arm: str = "pqn-system"
    """An arm of `commq_mjx.experiment.arms.ARMS`."""
    robots: int = 40
    """Robots per world."""
    communities: int = 5
    """Communities."""
    lam: float = 0.6
    """community.lam."""
    seeds: int = 10
    """Seeds trained in one program."""
    worlds: tuple[int, ...] = (128, 256, 512, 1024)
    """Worlds per seed, one run each."""
    steps: int = 6000
    """Training steps of every run (the same exploration schedule at every world count)."""
    eval_every: int = 250
    """Steps between greedy evaluations."""
    eval_episodes: int = 8
    """Greedy episodes per evaluation."""
    target: float = 0.95
    """The mean greedy success that counts as a solution (and stays one to the end)."""
    tol: float = 0.01
    """A world count reaches "the same success" when its plateau is within this of the largest's."""
    read: tuple[str, ...] = ()
    """Instead of training: `bench solution` JSON files of such runs (one per world count)."""
    figure: Optional[str] = None
    """Draw success against steps and against wall seconds here (PNG)."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def _rows_from(paths: tuple[str, ...], target: float) -> list[dict]:
    """The solution rows of earlier `bench solution` runs, their solution point counted anew
    (`solution_point`: where the mean curve stays at the target)."""
    rows = []
    for path in paths:
        with open(path) as f:
            result = json.load(f)
            for r in result["rows"]:
                curve = [{"train/env_steps": s, "seed": 0, "eval/success_rate": v, "time/since_launch_s": t}
                         for s, v, t in zip(r["curve_steps"], r["curve_success"], r["curve_wall_s"])]
                rows.append({**r, **solution_point(curve, target), "source": path, "device": result.get("device"),
                             "date": result.get("date")})
    return sorted(rows, key=lambda r: r["batch"])


def cheapest(rows: list[dict], tol: float) -> dict:
    """The row of the fewest whole-run seconds whose plateau is within `tol` of the plateau of
    the largest world count (the rows' `batch`)."""
    largest = max(rows, key=lambda r: r["batch"])
    same = [r for r in rows if r["plateau_success"] is not None
            and r["plateau_success"] >= largest["plateau_success"] - tol]
    return min(same, key=lambda r: r["wall_s_total"])


def figure(rows: list[dict], path: str, chosen: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for r in rows:
        label = f"{r['batch']} worlds" + (" (chosen)" if r["batch"] == chosen else "")
        width = 2.5 if r["batch"] == chosen else 1.2
        a.plot(r["curve_steps"], r["curve_success"], lw=width, label=label)
        b.plot(r["curve_wall_s"], r["curve_success"], lw=width, label=label)
    for ax, x in ((a, "training steps"), (b, "seconds since launch (compilation and evaluations included)")):
        ax.axhline(rows[0]["target"], color="grey", ls=":", lw=1)
        ax.set_xlabel(x)
        ax.grid(alpha=0.3)
    a.set_ylabel(f"greedy success, mean over {rows[0]['seeds']} seeds ({rows[0]['eval_episodes']} episodes each)")
    a.legend(loc="lower right")
    r0 = rows[0]
    fig.suptitle(f"{r0['what'].replace('time to solution ', '')} at {r0['robots']} robots / {r0['communities']} "
                 f"communities / lambda {r0['lam']}: worlds per seed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_worlds(args: WorldsBench, train: Callable, rows: list[dict] | None = None) -> list[dict]:
    """One `bench solution` run per world count (or the files of `read`), a table of where each
    is solved and stays solved, and the cheapest count that reaches the largest's success."""
    rows = [] if rows is None else rows  # the caller's list: the rows finished so far survive an interrupt
    if args.read:
        rows.extend(_rows_from(args.read, args.target))
    else:
        for w in args.worlds:
            one = SolutionBench(arm=args.arm, robots=args.robots, communities=args.communities, lam=args.lam,
                                seeds=args.seeds, worlds=w, steps=args.steps, eval_every=args.eval_every,
                                eval_episodes=args.eval_episodes, target=args.target)
            run_solution(one, train, rows)
    pick = cheapest(rows, args.tol)
    for r in rows:
        r["chosen"] = r is pick
        r["choice_rule"] = f"fewest whole-run seconds with a plateau within {args.tol} of the largest count's"
    fmt = lambda v, spec: "—" if v is None else format(v, spec)
    print("\n| worlds per seed | solved and stays (step) | its s from launch | first >= target (step) | "
          "plateau | whole run s | launch -> first step s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        mark = " **(chosen)**" if r["chosen"] else ""
        print(f"| {r['batch']}{mark} | {fmt(r['at_step'], 'd')} | {fmt(r['wall_s_to_solution'], '.1f')} | "
              f"{fmt(r['first_touch_step'], 'd')} | {fmt(r['plateau_success'], '.3f')} | {r['wall_s_total']:.1f} | "
              f"{r['launch_to_first_step_s']:.1f} |")
    if args.figure:
        figure(rows, args.figure, pick["batch"])
    return rows
