"""Compare learners and whole systems over seeds:
`python -m eval.compare [--quick] [--arms learners full] [--num-seeds 10] [--settings 20,3,0.3 ...]`.

An arm is a named set of overrides of the run config (`ARMS`; more with `--arm NAME:k=v,k=v`
or an `arms:` section of the `--config` file). Every arm trains its seeds in ONE compiled
program (`loop.num_seeds`), reusing a finished run of the same identity under `--runs-dir`, and
is evaluated with greedy episodes on layouts training never saw, all seeds in one program.
Pairs (community-aware arm vs its baseline) are compared per metric with the mean, the
interquartile mean, a 95 % bootstrap interval of the mean, a permutation test of the means
(exact when the seed counts allow, Monte-Carlo otherwise) and Benjamini-Hochberg q over the
pair's metrics; convergence (steps to 90 % of the greedy-success and r_ind plateaus, and the
area under each curve) comes from the greedy evaluations during training (the statistics:
`commq_mjx.comparison`). Outputs go to `runs/compare/report/` by default (`eval.report`):
comparison.{md,json,png}, learning_curves.png per setting and summary.md across settings.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import sys
import time
from typing import Annotated, Optional

import jax
import numpy as np
import tyro
import yaml

from commq_mjx import agents, cli, devices
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints, write_text_atomic
from commq_mjx.comparison import convergence_of, curve_statistics
from commq_mjx.config import (
    INT32_MAX,
    RECORDING,
    RunConfig,
    apply_overrides,
    check_eval_memory,
    differing,
    from_dict,
    identity,
    read_file,
    validate,
)
from commq_mjx.driver import train
from commq_mjx.experiments import (
    ARMS,
    EXPERIMENTS,
    FULL_DEFAULTS,
    GENERALISE,
    GROUPS,
    PAIRS,
    QUICK,
    QUICK_ARMS,
    QUICK_EPISODES,
    fixed_policy_loop,
)
from commq_mjx.runs import CURVE_FILE, SUMMARY_FILE, RunError, check_output_dir, read_metrics, stored_run
from commq_mjx.version import code_version

from . import plan as device_plan
from .evaluate import EvalArgs, EvalError, evaluate
from .report import (
    GENERALISED,
    REPORT_NAMES,
    fixed_arms,
    report_dir,
    write_generalisation,
    write_report,
    write_summary,
    wrote,
)


@dataclasses.dataclass(frozen=True)
class CompareArgs:
    """Train and evaluate several arms over seeds and compare them with confidence intervals."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")] = dataclasses.field(default_factory=RunConfig)
    arms: tuple[str, ...] = ("full",)
    """Arms or groups of arms to compare (`commq_mjx.experiments`): full (controller,
    community-system, fair-baseline-system, baseline-system and their DQN twins), learners
    (community, baseline, dqn, dqn-baseline; control layer off), paper (both), tabular, deep,
    tabular-systems, deep-systems, or any single arm name."""
    arm: tuple[str, ...] = ()
    """Extra arms, each 'NAME:field=value,field=value' (e.g. 'lam6:community.lam=0.6')."""
    pair: tuple[str, ...] = ()
    """Extra pairs to test, each 'AWARE:BASELINE' (the built-in pairs are tested when present)."""
    settings: tuple[str, ...] = ()
    """Table 1 settings, each 'ROBOTS,COMMUNITIES,LAMBDA' (e.g. 20,3,0.3 30,3,0.4 40,5,0.6): one
    comparison per setting and a summary across them. Default: the run config's own."""
    episodes: int = 16
    """Greedy evaluation episodes per seed of each arm."""
    eval_seed: int = 12345
    """Seed of the evaluation layouts (no training or learning-curve world is drawn from it)."""
    quick: bool = False
    """A CPU form on the formation scenario (parallel paths; `experiments.QUICK`: 4 robots, 2
    communities, a 20 m arena, 16 worlds x 600 steps, 2 seeds), sized so that a learner shows
    learning; its default arms are the controller, the IPPO system and its fair baseline
    (`experiments.QUICK_ARMS`; README, "Comparison", has its timing). Any option given on the
    command line is honoured on top of it."""
    runs_dir: str = "runs/compare"
    """Where the arms' runs live; a finished run of the same identity is reused."""
    out: Optional[str] = None
    """Report folder; default RUNS_DIR/report."""
    config: Optional[str] = None
    """A YAML or TOML run config for every arm; it may hold an `arms:` mapping of NAME: {field: value}."""
    merge: tuple[str, ...] = ()
    """Instead of running: merge the comparison.json reports in these folders (e.g. arms run in
    separate device calls) into one report per setting in --out, with summary.md across settings
    and generalisation.md from the generalisation.json reports found; nothing is trained. An arm
    held by several reports is kept once (the copy with more seeds, else the later one given)
    and said so."""
    plan: Optional[str] = None
    """Instead of running: lay out the experiment of this name (`experiments.EXPERIMENTS`: paper)
    as device calls, print it and write plan.json and plan.md in --out. With --merge, the plan
    beside the merged report: estimated against measured seconds (--walls) and the claims' rows
    not run."""
    call: Optional[int] = None
    """With --plan: print the items of this call (1, 2, ...) still to run under --runs-dir, one
    line each, for `docs/gpu_run.sh paper K`."""
    measured: tuple[str, ...] = ()
    """With --plan: folders of one-arm comparison reports with wall times to estimate from
    (default: the committed device reports, docs/results/gpu-*/arms)."""
    done: tuple[str, ...] = ()
    """With --plan: folders of reports already made; the items they hold (of the plan's seeds,
    worlds, steps and episodes) go into no call, and --merge with the plan merges them."""
    job_limit: float = 540.0
    """With --plan: the most seconds one job may run (a cluster's job time limit, or a device's
    per-command limit); every call of the plan is packed under it."""
    gpu_budget: float = 1800.0
    """With --plan: the GPU seconds to spend; the plan says which calls fit in them."""
    walls: Optional[str] = None
    """With --merge and --plan: the wall times `docs/gpu_run.sh` wrote (runs/gpu/logs/walls.jsonl)."""
    generalise: bool = False
    """Instead of comparing: evaluate each arm's finished run (trained first if it is not there)
    without retraining on the held-out variations of `experiments.GENERALISE` (dense and formation
    scenarios, 30/3, 60/6, detected communities); writes generalisation.{md,json} in --out."""


@dataclasses.dataclass(frozen=True)
class _Where:
    config: Optional[str] = None
    quick: bool = False


@dataclasses.dataclass(frozen=True)
class Plan:
    """What a comparison will do, fully checked before any training: per setting tag, per arm,
    the run config and its run directory."""

    args: CompareArgs
    arms: dict[str, dict]
    pairs: tuple[tuple[str, str], ...]
    settings: dict[str, dict[str, tuple[RunConfig, str]]]
    out: str


def _parse_arm(text: str) -> tuple[str, dict]:
    name, sep, body = text.partition(":")
    if not sep or not name:
        raise ValueError(f"arm={text!r} is invalid: allowed 'NAME:field=value,field=value'")
    overrides = {}
    for item in filter(None, body.split(",")):
        k, eq, v = item.partition("=")
        if not eq:
            raise ValueError(f"arm={text!r} is invalid: '{item}' is not field=value")
        overrides[k.strip()] = yaml.safe_load(v)
    return name, overrides


def parse_settings(settings: tuple[str, ...]) -> list[tuple[int, int, float]]:
    parsed = []
    for text in settings:
        try:
            n, k, lam = text.split(",")
            parsed.append((int(n), int(k), float(lam)))
        except ValueError:
            raise ValueError(f"settings={text!r} is invalid: allowed 'ROBOTS,COMMUNITIES,LAMBDA', "
                             f"e.g. '30,3,0.4'") from None
    return parsed


def make_plan(args: CompareArgs, file_arms: dict | None = None) -> Plan:
    """Every arm's run config for every setting, each validated: a bad option fails here,
    before any training."""
    arms = dict(ARMS)
    arms.update({k: dict(v) for k, v in (file_arms or {}).items()})
    for text in args.arm:
        name, overrides = _parse_arm(text)
        arms[name] = overrides
    chosen = []
    for a in args.arms + tuple(_parse_arm(t)[0] for t in args.arm):
        names = GROUPS.get(a, (a,))
        for n in names:
            if n not in arms:
                raise ValueError(f"arms={a!r} is invalid: allowed one of {sorted(set(arms) | set(GROUPS))}")
            if n not in chosen:
                chosen.append(n)
    pairs = [p for p in PAIRS if p[0] in chosen and p[1] in chosen]
    for text in args.pair:
        a, sep, b = text.partition(":")
        if not sep or a not in chosen or b not in chosen:
            raise ValueError(f"pair={text!r} is invalid: allowed 'AWARE:BASELINE' of two compared arms {chosen}")
        pairs.append((a, b))
    if not isinstance(args.episodes, int) or not 1 <= args.episodes <= INT32_MAX:
        raise ValueError(f"episodes={args.episodes!r} is invalid: allowed an integer in [1, {INT32_MAX}]")
    settings = parse_settings(args.settings)
    if not settings:
        s = args.run.scenario
        settings = [(s.num_robots, s.num_communities, args.run.community.lam)]
    out = args.out or os.path.join(args.runs_dir, "report")
    check_output_dir(out, "out", replaceable=REPORT_NAMES + tuple(_tag(*x) for x in settings))
    plan: dict[str, dict[str, tuple[RunConfig, str]]] = {}
    memory = devices.memory()
    for n, k, lam in settings:
        tag = _tag(n, k, lam)
        base = args.run.replace(**{"scenario.num_robots": n, "scenario.num_communities": k, "community.lam": lam})
        plan[tag] = {}
        for name in chosen:
            try:
                run = validate(apply_overrides(base, arms[name]), jax.device_count(), memory)
                if not agents.learns(run.learner.name):
                    run = validate(fixed_policy_loop(run), jax.device_count(), memory)
                check_eval_memory(run, args.episodes, run.loop.num_seeds, False, *memory)
            except ValueError as e:
                raise ValueError(f"arm {name!r} at setting {tag}: {e}") from None
            plan[tag][name] = (run, os.path.join(args.runs_dir, tag, name))
    return Plan(args=args, arms={a: arms[a] for a in chosen}, pairs=tuple(pairs), settings=plan, out=out)


def _tag(n, k, lam) -> str:
    return f"n{n}-k{k}-lam{lam:g}"


def _finished(run: RunConfig, run_dir: str) -> bool:
    """A finished run of the same identity (what it records aside) is already there."""
    try:
        stored, meta = stored_run(run_dir)
        with RunCheckpoints(run_dir, create=False) as ck:
            latest = ck.latest_step()
        done = latest == run.loop.steps or (run.loop.stop == "flat" and stop_of(run_dir).get("at_step") == latest)
    except (RunError, CheckpointError, KeyError):
        return False
    return done and not differing(identity(stored), run, ignore=RECORDING)


def stop_of(run_dir: str) -> dict:
    """What ended the run in `run_dir` (summary.json's "stop": rule, ended_by, at_step,
    max_steps); {} for a run that has not recorded it."""
    try:
        with open(os.path.join(run_dir, SUMMARY_FILE)) as f:
            return json.load(f).get("stop") or {}
    except (OSError, ValueError):
        return {}


def train_or_reuse(run: RunConfig, run_dir: str) -> bool:
    """Trains the arm's run (all its seeds in one program) unless it is finished; True if it trained."""
    if _finished(run, run_dir):
        return False
    train(run, run_dir, overwrite=os.path.exists(run_dir), progress=False)
    return True


EVAL_PARAMS = "eval_params.json"  # in a run directory: what its eval/metrics.json was made with


def _sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _eval_params(run_dir: str, out: str, episodes: int, eval_seed: int, overrides: dict) -> dict:
    """What an evaluation of the run's checkpoint depends on: its parameters, the checkpoint
    (step and the code that trained it) and the code that evaluates."""
    _, meta = stored_run(run_dir)
    return {"out": os.path.relpath(out, run_dir), "episodes": episodes, "eval_seed": eval_seed,
            "overrides": json.loads(json.dumps(overrides, default=str)), "checkpoint_step": meta.get("step"),
            "checkpoint_code": meta.get("code_version"), "evaluator": code_version()}


def _params_path(run_dir: str, out: str) -> str:
    rel = os.path.relpath(out, run_dir)
    return os.path.join(run_dir, EVAL_PARAMS if rel == "eval" else f"{rel.replace(os.sep, '-')}_params.json")


def evaluate_or_reuse(run: RunConfig, run_dir: str, out: str, episodes: int, eval_seed: int, overrides: dict,
                      reuse: bool) -> tuple[dict, bool]:
    """(the evaluation's result, whether it was reused): with `reuse`, the evaluation already in
    `out` when it was made with the same parameters of the same checkpoint by the same code
    (recorded beside it with the SHA-256 of its metrics.json, so an evaluation written over it
    since is not taken for it); otherwise a fresh one, recorded so."""
    params = _eval_params(run_dir, out, episodes, eval_seed, overrides)
    side, metrics = _params_path(run_dir, out), os.path.join(out, "metrics.json")
    if reuse and os.path.isfile(side) and os.path.isfile(metrics):
        with open(side) as f:
            kept = json.load(f)
        if kept.get("params") == params and kept.get("metrics_sha256") == _sha256(metrics):
            with open(metrics) as f:
                return json.load(f), True
    res = evaluate(EvalArgs(run_dir, episodes=episodes, seed=eval_seed, figures=False, out=out,
                            overrides=overrides), trained=run)
    write_text_atomic(side, json.dumps({"params": params, "metrics_sha256": _sha256(metrics)}, indent=1))
    return res, False


def run_arm(run: RunConfig, run_dir: str, episodes: int, eval_seed: int) -> tuple[list[dict], str]:
    """Trains (or reuses) and evaluates (or reuses the evaluation of) one arm; per-seed results
    (metrics, convergence, curve) and what was done: "trained", "reused run" (evaluated afresh)
    or "reused run and evaluation"."""
    trained = train_or_reuse(run, run_dir)
    res, reused = evaluate_or_reuse(run, run_dir, os.path.join(run_dir, "eval"), episodes, eval_seed, {},
                                    reuse=not trained)
    seeds = res["train_seeds"]
    conv = convergence_of(run_dir, seeds, agents.learns(run.learner.name))
    per_seed = [{**m, **c, "seed": s} for m, c, s in zip(res["per_seed"], conv, seeds)]
    return per_seed, "trained" if trained else "reused run and evaluation" if reused else "reused run"


# ----------------------------------------------------------------------------- the comparison


def write_setting(plan: Plan, tag: str, results: dict, out: str, status: str, wall: float, done: dict) -> dict:
    run0 = max((r for r, _ in plan.settings[tag].values()), key=lambda r: r.loop.steps)  # a fixed policy runs one chunk
    steps = {a: plan.settings[tag][a][0].loop.steps for a in results}
    budget = (f"{run0.loop.num_seeds} seeds per arm in one program each; {run0.loop.num_worlds} worlds x "
              f"{_steps_text(steps, {a: plan.arms[a] for a in results})} steps; {plan.args.episodes} greedy "
              "episodes per seed; scenario "
              f"{run0.scenario.name}, {run0.scenario.num_robots} robots, {run0.scenario.num_communities} "
              f"communities, lambda {run0.community.lam:g}")
    device = jax.devices()[0].device_kind
    what = {k: [a for a, d in done.items() if d == k] for k in dict.fromkeys(done.values())}
    header = (f"# Comparison {tag}{status}\n\n{budget}. This invocation ran on {device} for {wall:.0f} s: "
              + "; ".join(f"{k} {', '.join(v)}" for k, v in what.items()) + ". Arms (overrides of the run config): "
              + "; ".join(f"**{a}** {json.dumps(plan.arms[a])}" for a in results) + "\n\n")
    dirs = {a: plan.settings[tag][a][1] for a in results}
    record = {"setting": tag, "budget": budget, "arms": {a: plan.arms[a] for a in results},
              "run_config": identity(run0), "steps": steps, "episodes": plan.args.episodes, "device": device,
              "devices": {a: device for a in results}, "commits": {a: _trained_by(d) for a, d in dirs.items()},
              "stops": {a: stop_of(d) for a, d in dirs.items()},
              "worlds": {a: plan.settings[tag][a][0].loop.num_worlds for a in results}, "wall_s": wall, "done": done,
              "runs": _without_curves(results),
              "curves": {a: [r.get("curve") for r in rs] for a, rs in results.items()}}
    return write_report(out, header, record, results, plan.pairs)


def _trained_by(run_dir: str) -> str | None:
    """The code version that trained the run's checkpoint (`version.code_version`)."""
    try:
        return stored_run(run_dir)[1].get("code_version")
    except (RunError, CheckpointError, KeyError):
        return None


def _steps_text(steps: dict, arms: dict) -> str:
    """The training steps of the learning arms: one number, or each arm's where they differ."""
    learning = {a: n for a, n in steps.items() if a not in fixed_arms(arms)}
    values = sorted(set(learning.values()))
    if len(values) <= 1:
        return str(values[0] if values else max(steps.values()))
    return "/".join(str(v) for v in values) + " (" + ", ".join(f"{a} {n}" for a, n in learning.items()) + ")"


def _without_curves(results: dict[str, list[dict]]) -> dict:
    return {a: [{k: v for k, v in r.items() if k != "curve"} for r in rs] for a, rs in results.items()}


def compare(plan: Plan) -> dict[str, dict]:
    """Runs the plan setting by setting, arm by arm; every setting's report is rewritten after
    each arm (marked partial until all arms finish), so a comparison cut short leaves valid
    reports of the arms it finished. A finished run is reused, and so is its evaluation when
    made with the same parameters; the report says which."""
    t0 = time.perf_counter()
    found = {}
    for tag, arms in plan.settings.items():
        out = report_dir(plan.out, tag, plan.settings)
        results: dict[str, list[dict]] = {}
        done: dict[str, str] = {}
        for i, (name, (run, run_dir)) in enumerate(arms.items()):
            per_seed, done[name] = run_arm(run, run_dir, plan.args.episodes, plan.args.eval_seed)
            results[name] = per_seed
            s = np.mean([r["success_rate"] for r in per_seed])
            print(f"{tag} {name}: {len(per_seed)} seeds, success {s:.2f} ({done[name]})", file=sys.stderr)
            status = "" if i == len(arms) - 1 else f" (partial: {i + 1} of {len(arms)} arms so far)"
            found[tag] = write_setting(plan, tag, results, out, status, time.perf_counter() - t0, done)
    if len(plan.settings) > 1:
        print(write_summary(plan.out, plan.pairs, found))
    return found


def _parse(argv: list[str]) -> tuple[CompareArgs, dict]:
    argv = cli.merge_repeated(["--num-seeds" if t == "--seeds" else t for t in argv],
                              ("--arms", "--arm", "--pair", "--settings", "--merge", "--measured", "--done"))
    where, _ = cli.parse(_Where, argv, known_only=True)
    base = RunConfig().replace(**FULL_DEFAULTS)
    if where.quick:
        base = base.replace(**QUICK)
    file_arms = {}
    if where.config:
        raw = read_file(where.config)
        file_arms = raw.pop("arms", {})
        if not isinstance(file_arms, dict):
            raise ValueError(f"arms={file_arms!r} in {where.config} is invalid: "
                             "allowed a mapping NAME: {field: value}")
        base = from_dict(raw, base)
    default = CompareArgs(run=base, episodes=QUICK_EPISODES if where.quick else CompareArgs.episodes,
                          arms=QUICK_ARMS if where.quick else CompareArgs.arms)
    loop = default.run.loop
    args = cli.parse(CompareArgs, argv, default=default, first=cli.help_first(
        "eval.compare",
        [("--quick", "the controller, the IPPO system and its fair baseline on a small world: a CPU form"),
         ("--arms pqn-system pqn-fair-baseline-system --num-seeds 5", "the default learner's fair pair, 5 seeds"),
         ("--merge runs/a/report runs/b/report --out runs/all/report", "arms run in separate calls, one report")],
        [("--arms NAME ...", f"arms or groups of arms (default {' '.join(default.arms)}); list below"),
         ("--steps N", f"training steps per world (default {loop.steps})"),
         ("--seed N", f"the first seed (default {loop.seed})"),
         ("--num-worlds N", f"worlds per seed (default {loop.num_worlds})"),
         ("--num-seeds N", f"seeds per arm (default {loop.num_seeds})"),
         ("--out DIR", "the report folder (default RUNS_DIR/report)"),
         ("--config FILE", "a YAML or TOML run config for every arm, with an optional arms: mapping")]))
    if args.plan is not None and args.plan not in EXPERIMENTS:
        raise ValueError(f"plan={args.plan!r} is invalid: allowed one of {sorted(EXPERIMENTS)}")
    for name in ("job_limit", "gpu_budget"):
        v = getattr(args, name)
        if not (isinstance(v, (int, float)) and 0 < v < float("inf")):
            raise ValueError(f"{name}={v!r} is invalid: allowed seconds > 0")
    if args.call is not None and args.plan is None:
        raise ValueError(f"call={args.call!r} is invalid without --plan: allowed with --plan NAME")
    return dataclasses.replace(args, run=validate(args.run)), file_arms


def budget_name(arm: str, steps) -> str:
    """An arm's name in a merged report where the same arm was run at several budgets."""
    return f"{arm}@{steps}"


def base_arm(name: str) -> str:
    """The arm of a report's column name (`budget_name`'s inverse)."""
    return name.split("@", 1)[0]


def _provenance(path: str) -> dict:
    """provenance.json beside a report: its device and commit, given when it was brought into the
    project (for a report that recorded neither, or recorded the commit of a stale checkout)."""
    side = os.path.join(os.path.dirname(path), "provenance.json")
    if not os.path.isfile(side):
        return {}
    with open(side) as f:
        return json.load(f)


def _read_reports(folders: tuple[str, ...]) -> tuple[dict[str, dict], dict[str, dict]]:
    """(per setting tag the runs, curves and arms of every comparison.json under `folders`; per
    setting the generalisation.json rows). An arm run at several budgets is one column per
    budget, named ARM@STEPS (`budget_name`), never one replacing the other. An arm held by several
    reports at one budget is kept once: the copy with more seeds, else the later one (in the
    order of `folders`, then of the paths within one); a warning line says which, and the setting
    records it."""
    settings: dict[str, dict] = {}
    general: dict[str, dict] = {}
    entries: dict[str, dict[tuple[str, int], dict]] = {}  # tag -> (arm, steps) -> what one report holds of it
    for folder in folders:
        found = sorted(os.path.join(r, n) for r, _, files in os.walk(folder) for n in files
                       if n in ("comparison.json", "generalisation.json"))
        if not found:
            raise ValueError(f"merge={folder!r} is invalid: allowed folders holding comparison.json or "
                             f"generalisation.json reports")
        for path in found:
            with open(path) as f:
                rec = json.load(f)
            tag = rec["setting"]
            if path.endswith("generalisation.json"):
                g = general.setdefault(tag, {"setting": tag, "variations": {}, "arms": {}, "sources": []})
                g["variations"].update(rec.get("variations", {}))
                g["arms"].update(rec.get("arms", {}))
                g["sources"].append(path)
                continue
            s = settings.setdefault(tag, {"budget": rec["budget"], "sources": [], "duplicates": [], "max_steps": -1,
                                          "episodes": rec.get("episodes")})
            steps = rec.get("run_config", {}).get("loop", {}).get("steps", 0)
            if steps > s["max_steps"]:  # the budget line of the longest-trained arm (a fixed policy runs one chunk)
                s["budget"], s["max_steps"] = rec["budget"], steps
            prov = _provenance(path)
            mine = entries.setdefault(tag, {})
            for arm, runs in rec["runs"].items():
                n = (rec.get("steps") or {}).get(arm, steps)
                new = {"runs": runs, "path": path, "arm": rec["arms"][arm],
                       "curves": _with_clock(rec["curves"][arm], [r.get("seed") for r in runs], path,
                                             len(rec["runs"]) == 1),
                       # provenance.json, written when a report was brought in, corrects what it recorded
                       "device": prov.get("device") or (rec.get("devices") or {}).get(arm, rec.get("device")),
                       "commit": prov.get("commit") or (rec.get("commits") or {}).get(arm),
                       "worlds": (rec.get("worlds") or {}).get(
                           arm, rec.get("run_config", {}).get("loop", {}).get("num_worlds")),
                       "stop": (rec.get("stops") or {}).get(arm, {})}
                old = mine.get((arm, n))
                if old is not None:
                    keep = len(runs) >= len(old["runs"])
                    why = "more seeds" if len(runs) != len(old["runs"]) else "the later one given"
                    kept, dropped = (new, old) if keep else (old, new)
                    s["duplicates"].append({"arm": arm, "kept": kept["path"], "dropped": dropped["path"], "why": why})
                    print(f"warning: {tag} {arm} at {n} steps is in more than one report: kept {kept['path']} "
                          f"({len(kept['runs'])} seeds) over {dropped['path']} ({len(dropped['runs'])} seeds): {why}",
                          file=sys.stderr)
                    if not keep:
                        continue
                mine[(arm, n)] = new
            s["sources"].append(path)
    for tag, mine in entries.items():
        s = settings[tag]
        budgets: dict[str, set] = {}
        for arm, n in mine:
            budgets.setdefault(arm, set()).add(n)
        s["names"] = {}
        for key in ("runs", "curves", "arms", "steps", "worlds", "devices", "commits", "stops", "from"):
            s[key] = {}
        for (arm, n), e in sorted(mine.items(), key=lambda kv: (list(budgets).index(kv[0][0]), kv[0][1])):
            name = budget_name(arm, n) if len(budgets[arm]) > 1 else arm
            s["names"][(arm, n)] = name
            s["runs"][name], s["curves"][name], s["arms"][name] = e["runs"], e["curves"], e["arm"]
            s["steps"][name], s["devices"][name], s["commits"][name] = n, e["device"], e["commit"]
            s["worlds"][name] = e["worlds"]
            s["stops"][name], s["from"][name] = e["stop"], e["path"]
    return settings, general


def budget_pairs(pairs, names: dict[tuple[str, int], str], fixed=()) -> tuple[tuple[str, str], ...]:
    """`pairs` of arms over the columns of a merged setting (`names`: (arm, steps) -> column):
    each pair once per budget at which both of its arms ran, never across budgets; an arm in
    `fixed` (a policy that learns nothing, run for one chunk) pairs with every budget of the other."""
    out = []
    for a, b in pairs:
        left = [(n, name) for (arm, n), name in names.items() if arm == a]
        right = [(n, name) for (arm, n), name in names.items() if arm == b]
        for n, x in left:
            for m, y in right:
                if n == m or a in fixed or b in fixed:
                    out.append((x, y))
    return tuple(dict.fromkeys(out))


def _with_clock(curves: list, seeds: list, path: str, alone: bool) -> list:
    """An arm's curves with the wall clock of each point: a report written before the curves kept
    it takes it from the curve.jsonl beside it (the run's, copied out with a report of one arm)."""
    beside = os.path.join(os.path.dirname(path), CURVE_FILE)
    if not alone or not os.path.isfile(beside) or all(c and c.get("time/wall_s") for c in curves):
        return curves
    rows = read_metrics(beside)
    out = []
    for c, seed in zip(curves, seeds):
        if not c or not c.get("env_steps"):
            out.append(c)
            continue
        mine = {r["train/env_steps"]: r for r in rows if r.get("seed") == seed}
        keys = {k for r in mine.values() for k in r if k.startswith("time/")}
        out.append({**c, **{k: [mine.get(x, {}).get(k) for x in c["env_steps"]] for k in keys}})
    return out


def merge_reports(folders: tuple[str, ...], out: str, pairs=PAIRS, expected: dict | None = None,
                  missing_note: str = "") -> dict[str, dict]:
    """One report per setting from the comparison.json files of several runs of eval.compare;
    summary.md across them (with `expected`: setting -> pairs, the claims' rows not run), and
    generalisation.md from the generalisation.json files."""
    settings, general = _read_reports(folders)
    found, every_pair = {}, list(pairs)
    for tag, s in settings.items():
        fixed = fixed_arms(s["arms"])
        # the curve statistics anew from the curves: a report of an earlier version counted them otherwise
        results = {a: [{**r, **(curve_statistics(c, a not in fixed) if c else {}), "curve": c}
                       for r, c in zip(s["runs"][a], s["curves"][a])] for a in s["runs"]}
        tested = budget_pairs(pairs, s["names"], fixed_arms({a: s["arms"][n] for (a, _), n in s["names"].items()}))
        every_pair += [p for p in tested if p not in every_pair]
        devices = {d: [a for a, x in s["devices"].items() if x == d] for d in dict.fromkeys(s["devices"].values())}
        ran = "; ".join(f"{d or 'an unnamed device'} ({', '.join(a)})" for d, a in devices.items())
        dup = "".join(f" {d['arm']} was in several reports: kept {d['kept']} ({d['why']})." for d in s["duplicates"])
        header = (f"# Comparison {tag} (merged)\n\n{s['budget']}. Run on {ran}; merged from "
                  f"{len(s['sources'])} report(s).{dup} Arms: " + "; ".join(f"**{a}** {json.dumps(v)}"
                                                                       for a, v in s["arms"].items()) + "\n\n")
        record = {"setting": tag, "budget": s["budget"], "arms": s["arms"], "steps": s["steps"],
                  "episodes": s["episodes"], "device": next(iter(devices), None), "devices": s["devices"],
                  "commits": s["commits"], "stops": s["stops"], "worlds": s["worlds"], "runs": s["runs"],
                  "curves": s["curves"],
                  "merged_from": s["from"], "merge_sources": s["sources"], "merge_duplicates": s["duplicates"]}
        found[tag] = write_report(report_dir(out, tag, settings), header, record, results, tested)
    if len(found) > 1 or expected:
        write_summary(out, tuple(every_pair), found, expected=expected, missing_note=missing_note)
    if general:
        write_generalisation(out, general)
    return found


# ----------------------------------------------------------------------------- generalisation


def generalise(plan: Plan, variations: dict | None = None) -> dict[str, dict]:
    """Each arm of the plan evaluated on every variation (dotted overrides of scenario and
    community) from its finished run, without retraining (an arm with no finished run is trained
    first, and the report says so); beside them the arm's own evaluation. One generalisation
    report per setting in --out."""
    variations = GENERALISE if variations is None else variations
    args, found = plan.args, {}
    for tag, arms in plan.settings.items():
        rows = {}
        for name, (run, run_dir) in arms.items():
            trained = train_or_reuse(run, run_dir)
            cells = {}
            for var, over in {"trained": {}, **variations}.items():
                where = os.path.join(run_dir, "eval" if var == "trained" else os.path.join("generalise", var))
                try:
                    res, reused = evaluate_or_reuse(run, run_dir, where, args.episodes, args.eval_seed, over,
                                                    reuse=not trained)
                except (ValueError, EvalError) as e:  # the learner cannot take this world
                    cells[var] = {"error": str(e).splitlines()[0]}
                    continue
                cells[var] = {"per_seed": [{m: r.get(m) for m in GENERALISED} for r in res["per_seed"]],
                              "reused": reused, "scenario": res["scenario"], "num_robots": res["num_robots"],
                              "num_communities": res["num_communities"]}
                s = np.mean([r["success_rate"] for r in res["per_seed"]])
                print(f"{tag} {name} on {var}: success {s:.2f}{' (reused)' if reused else ''}", file=sys.stderr)
            rows[name] = {"trained_here": trained, "overrides": plan.arms[name], "variations": cells}
        rec = {"setting": tag, "episodes": args.episodes, "eval_seed": args.eval_seed,
               "variations": {"trained": {}, **variations}, "arms": rows}
        found[tag] = rec
    write_generalisation(plan.out, found)
    return found


def _main(argv) -> int:
    args, file_arms = _parse(list(sys.argv[1:] if argv is None else argv))
    out = args.out or os.path.join(args.runs_dir, "report")
    if args.plan is not None and not args.merge:
        p = device_plan.make_plan(args.plan, args.measured or device_plan.MEASURED, limit_s=args.job_limit,
                                  budget_s=args.gpu_budget, done=args.done)
        if args.call is not None:
            print("\n".join(device_plan.call_lines(p, args.call, args.runs_dir)))
            return 0
        check_output_dir(out, "out", replaceable=REPORT_NAMES + _tags_in(out))
        device_plan.write(p, out)
        print(device_plan.markdown(p))
        print(f"wrote {os.path.join(out, 'plan.md')}, {os.path.join(out, 'plan.json')}", file=sys.stderr)
        return 0
    if args.merge:
        check_output_dir(out, "out", replaceable=REPORT_NAMES + _tags_in(out))
        expected, note = None, ""
        if args.plan is not None:
            p = device_plan.with_measured(device_plan.make_plan(args.plan, args.measured or device_plan.MEASURED,
                                                                limit_s=args.job_limit, budget_s=args.gpu_budget,
                                                                done=args.done), device_plan.read_walls(args.walls))
            device_plan.write(p, out)
            expected = device_plan.expected_pairs(p, PAIRS)
            note = device_plan.missing_note(p)
        print(wrote(out, list(merge_reports(args.merge + args.done, out, expected=expected, missing_note=note))),
              file=sys.stderr)
        return 0
    plan = make_plan(args, file_arms)
    if args.generalise:
        generalise(plan)
        print(f"wrote {os.path.join(plan.out, 'generalisation.md')}", file=sys.stderr)
        return 0
    compare(plan)
    print(wrote(plan.out, list(plan.settings)), file=sys.stderr)
    return 0


def _tags_in(out: str) -> tuple[str, ...]:
    """The setting folders an earlier report wrote in `out`."""
    return tuple(n for n in (os.listdir(out) if os.path.isdir(out) else ()) if re.fullmatch(r"n\d+-k\d+-lam[\d.]+", n))


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (RunError, CheckpointError, ValueError, OSError, EvalError))


def command() -> None:
    """The console command: main() with the process's exit status."""
    cli.exit_process(main())


if __name__ == "__main__":
    command()
