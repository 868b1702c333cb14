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
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints
from commq_mjx.comparison import convergence_of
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
from commq_mjx.experiments import ARMS, FULL_DEFAULTS, GROUPS, PAIRS, QUICK, fixed_policy_loop
from commq_mjx.runs import RunError, check_output_dir, stored_run
from eval.evaluate import EvalArgs, evaluate
from eval.report import REPORT_NAMES, report_dir, write_report, write_summary, wrote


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
    """A few-minute CPU form (4 robots, 2 communities, 20 m arena, 600 steps, 2 seeds); any option
    given on the command line is honoured on top of it."""
    runs_dir: str = "runs/compare"
    """Where the arms' runs live; a finished run of the same identity is reused."""
    out: Optional[str] = None
    """Report folder; default RUNS_DIR/report."""
    config: Optional[str] = None
    """A YAML or TOML run config for every arm; it may hold an `arms:` mapping of NAME: {field: value}."""
    merge: tuple[str, ...] = ()
    """Instead of running: merge the comparison.json reports in these folders (e.g. arms run in
    separate device calls) into one report per setting in --out; nothing is trained."""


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
            done = ck.latest_step() == run.loop.steps
    except (RunError, CheckpointError, KeyError):
        return False
    return done and not differing(identity(stored), run, ignore=RECORDING)


def train_or_reuse(run: RunConfig, run_dir: str) -> bool:
    """Trains the arm's run (all its seeds in one program) unless it is finished; True if it trained."""
    if _finished(run, run_dir):
        return False
    train(run, run_dir, overwrite=os.path.exists(run_dir), progress=False)
    return True


def run_arm(run: RunConfig, run_dir: str, episodes: int, eval_seed: int) -> tuple[list[dict], bool]:
    """Trains (or reuses) and evaluates one arm; per-seed results (metrics, convergence, curve)."""
    trained = train_or_reuse(run, run_dir)
    res = evaluate(EvalArgs(run_dir, episodes=episodes, seed=eval_seed, figures=False,
                            out=os.path.join(run_dir, "eval")), trained=run)
    seeds = res["train_seeds"]
    conv = convergence_of(run_dir, seeds, agents.learns(run.learner.name))
    per_seed = [{**m, **c, "seed": s} for m, c, s in zip(res["per_seed"], conv, seeds)]
    return per_seed, trained


# ----------------------------------------------------------------------------- the comparison


def write_setting(plan: Plan, tag: str, results: dict, out: str, status: str, wall: float, trained: int) -> dict:
    run0 = max((r for r, _ in plan.settings[tag].values()), key=lambda r: r.loop.steps)  # a fixed policy runs one chunk
    budget = (f"{run0.loop.num_seeds} seeds per arm in one program each; {run0.loop.num_worlds} worlds x "
              f"{run0.loop.steps} steps; {plan.args.episodes} greedy episodes per seed; scenario "
              f"{run0.scenario.name}, {run0.scenario.num_robots} robots, {run0.scenario.num_communities} "
              f"communities, lambda {run0.community.lam:g}")
    device = jax.devices()[0].device_kind
    header = (f"# Comparison {tag}{status}\n\n{budget}. This invocation ran on {device} for "
              f"{wall:.0f} s, training {trained} arm(s) and reusing the others. Arms (overrides of the run "
              f"config): " + "; ".join(f"**{a}** {json.dumps(plan.arms[a])}" for a in results) + "\n\n")
    record = {"setting": tag, "budget": budget, "arms": {a: plan.arms[a] for a in results},
              "run_config": identity(run0), "device": device, "wall_s": wall, "runs": _without_curves(results),
              "curves": {a: [r.get("curve") for r in rs] for a, rs in results.items()}}
    return write_report(out, header, record, results, plan.pairs)


def _without_curves(results: dict[str, list[dict]]) -> dict:
    return {a: [{k: v for k, v in r.items() if k != "curve"} for r in rs] for a, rs in results.items()}


def compare(plan: Plan) -> dict[str, dict]:
    """Runs the plan setting by setting, arm by arm; every setting's report is rewritten after
    each arm (marked partial until all arms finish), so a comparison cut short leaves valid
    reports of the arms it finished."""
    t0 = time.perf_counter()
    found = {}
    for tag, arms in plan.settings.items():
        out = report_dir(plan.out, tag, plan.settings)
        results: dict[str, list[dict]] = {}
        trained = 0
        for i, (name, (run, run_dir)) in enumerate(arms.items()):
            per_seed, t = run_arm(run, run_dir, plan.args.episodes, plan.args.eval_seed)
            trained += t
            results[name] = per_seed
            s = np.mean([r["success_rate"] for r in per_seed])
            print(f"{tag} {name}: {len(per_seed)} seeds, success {s:.2f}", file=sys.stderr)
            status = "" if i == len(arms) - 1 else f" (partial: {i + 1} of {len(arms)} arms so far)"
            found[tag] = write_setting(plan, tag, results, out, status, time.perf_counter() - t0, trained)
    if len(plan.settings) > 1:
        print(write_summary(plan.out, plan.pairs, found))
    return found


def _parse(argv: list[str]) -> tuple[CompareArgs, dict]:
    argv = cli.merge_repeated(["--num-seeds" if t == "--seeds" else t for t in argv],
                              ("--arms", "--arm", "--pair", "--settings", "--merge"))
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
    default = CompareArgs(run=base, episodes=4 if where.quick else CompareArgs.episodes)
    args = cli.parse(CompareArgs, argv, default=default)
    return dataclasses.replace(args, run=validate(args.run)), file_arms


def _read_reports(folders: tuple[str, ...]) -> dict[str, dict]:
    """Per setting tag, the runs, curves and arms of every comparison.json under `folders`."""
    settings: dict[str, dict] = {}
    for folder in folders:
        found = [os.path.join(r, "comparison.json") for r, _, files in os.walk(folder) if "comparison.json" in files]
        if not found:
            raise ValueError(f"merge={folder!r} is invalid: allowed folders holding comparison.json reports")
        for path in found:
            with open(path) as f:
                rec = json.load(f)
            tag = rec["setting"]
            s = settings.setdefault(tag, {"runs": {}, "curves": {}, "arms": {}, "budget": rec["budget"],
                                          "device": rec["device"], "sources": [], "steps": -1})
            steps = rec.get("run_config", {}).get("loop", {}).get("steps", 0)
            if steps > s["steps"]:  # the budget line of the longest-trained arm (a fixed policy runs one chunk)
                s["budget"], s["steps"] = rec["budget"], steps
            for arm, runs in rec["runs"].items():
                s["runs"][arm] = runs
                s["curves"][arm] = rec["curves"][arm]
                s["arms"][arm] = rec["arms"][arm]
            s["sources"].append(path)
    return settings


def merge_reports(folders: tuple[str, ...], out: str, pairs=PAIRS) -> dict[str, dict]:
    """One report per setting from the comparison.json files of several runs of eval.compare."""
    settings = _read_reports(folders)
    found = {}
    for tag, s in settings.items():
        results = {a: [{**r, "curve": c} for r, c in zip(s["runs"][a], s["curves"][a])] for a in s["runs"]}
        header = (f"# Comparison {tag} (merged)\n\n{s['budget']}. Run on {s['device']}; merged from "
                  f"{len(s['sources'])} report(s). Arms: " + "; ".join(f"**{a}** {json.dumps(v)}"
                                                                   for a, v in s["arms"].items()) + "\n\n")
        record = {"setting": tag, "budget": s["budget"], "arms": s["arms"], "device": s["device"], "runs": s["runs"],
                  "curves": s["curves"], "merged_from": s["sources"]}
        found[tag] = write_report(report_dir(out, tag, settings), header, record, results, pairs)
    return found


def _main(argv) -> int:
    args, file_arms = _parse(list(sys.argv[1:] if argv is None else argv))
    if args.merge:
        out = args.out or os.path.join(args.runs_dir, "report")
        tags = tuple(n for n in (os.listdir(out) if os.path.isdir(out) else ())
                     if re.fullmatch(r"n\d+-k\d+-lam[\d.]+", n))
        check_output_dir(out, "out", replaceable=REPORT_NAMES + tags)
        print(wrote(out, list(merge_reports(args.merge, out))), file=sys.stderr)
        return 0
    plan = make_plan(args, file_arms)
    compare(plan)
    print(wrote(plan.out, list(plan.settings)), file=sys.stderr)
    return 0


def main(argv=None) -> int:
    return cli.run_command(lambda: _main(argv), (RunError, CheckpointError, ValueError, OSError))


def command() -> None:
    """The console command: main() with the process's exit status."""
    cli.exit_process(main())


if __name__ == "__main__":
    command()
