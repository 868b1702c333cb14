"""A training run's closing summary.json: per seed what the run reached (steps, episodes, the
last greedy evaluation on held-out layouts), what ended it, its start-up timings; and its table."""

from __future__ import annotations

import json
import os

from commq_mjx import metrics as M
from commq_mjx.checkpoint import write_text_atomic
from commq_mjx.config import RunConfig
from commq_mjx.runs import CURVE_FILE, METRICS_FILE, SUMMARY_FILE, read_metrics


def summary(run_dir: str, run: RunConfig) -> dict:
    """Per seed, from the run's logs: steps, episodes, the training success of the last chunk that
    finished episodes, and the last greedy evaluation on held-out layouts."""
    metrics = read_metrics(os.path.join(run_dir, METRICS_FILE))
    curve = read_metrics(os.path.join(run_dir, CURVE_FILE))
    seeds = []
    for k in range(run.loop.num_seeds):
        seed = run.loop.seed + k
        mine = [r for r in metrics if r.get("seed") == seed]
        done = [r for r in mine if r.get("train/episodes")]
        greedy = max((r for r in curve if r.get("seed") == seed), key=lambda r: r["train/env_steps"], default={})
        seeds.append({
            "seed": seed, "steps": mine[-1]["train/env_steps"] if mine else 0,
            "episodes": int(sum(r.get("train/episodes") or 0 for r in mine)),
            "train_success_rate": done[-1].get("train/success_rate") if done else None,
            "greedy_at_step": greedy.get("train/env_steps"),
            **{f"greedy_{key}": greedy.get(f"eval/{key}") for key in M.names("run_summary")}})
    return {"run_dir": run_dir, "agent": run.learner.agent, "steps": run.loop.steps,
            "greedy_episodes": run.loop.eval_episodes, "seeds": seeds}


def write_summary(run_dir: str, run: RunConfig, startup: dict | None = None, ended: tuple | None = None) -> None:
    """summary.json; `startup`: this invocation's start-up timings (a resumed run's are its own);
    `ended`: what ended the run ("flat": loop.stop's rule, or "budget": loop.steps) and the step."""
    s = summary(run_dir, run) | ({"startup": startup} if startup else {})
    if ended is not None:
        s["stop"] = {"rule": run.loop.stop, "ended_by": ended[0], "at_step": ended[1], "max_steps": run.loop.steps}
    write_text_atomic(os.path.join(run_dir, SUMMARY_FILE), json.dumps(s, indent=1) + "\n")


def read_summary(run_dir: str) -> dict:
    with open(os.path.join(run_dir, SUMMARY_FILE)) as f:
        return json.load(f)


def summary_table(s: dict) -> str:
    """The summary as a few lines of text: one row per seed."""
    fmt = lambda v, spec: "n/a" if v is None else format(v, spec)
    shown = M.shown_in("run_summary")
    head = ("seed", "steps", "episodes", "train success", *(f"greedy {m.titled}" for m in shown))
    rows = [[str(r["seed"]), str(r["steps"]), str(r["episodes"]), fmt(r["train_success_rate"], ".2f"),
             *(fmt(r.get(f"greedy_{m.name}"), m.fmt) for m in shown)] for r in s["seeds"]]
    widths = [max(len(x) for x in col) for col in zip(head, *rows)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths)).rstrip()
    at = sorted({r["greedy_at_step"] for r in s["seeds"] if r["greedy_at_step"] is not None})
    note = (f"greedy: {s['greedy_episodes']} held-out layouts at step {', '.join(map(str, at))}"
            if at else "greedy: no evaluation on held-out layouts (--eval-every 0)")
    return "\n".join([line(head)] + [line(r) for r in rows] +
                     [note, f"wrote {s['run_dir']} ({SUMMARY_FILE}, {METRICS_FILE}, {CURVE_FILE}, latest/, best/)"])
