"""A comparison's pipeline: every arm of every setting trained (or its finished run reused) and
evaluated on held-out layouts (or its evaluation reused), one report per setting rewritten after
each arm, a summary across settings; and the generalisation of finished runs to held-out
variations without retraining. `eval.compare` is its command line; the reports are
`experiment.report`'s, the statistics `experiment.statistics`'s.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
from typing import Annotated, Optional

import jax
import numpy as np
import tyro
import yaml

from commq_mjx import agents, devices
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints, write_text_atomic
from commq_mjx.config import (
    INT32_MAX,
    RECORDING,
    RunConfig,
    apply_overrides,
    check_eval_memory,
    differing,
    identity,
    validate,
)
from commq_mjx.driver import fusable, train, train_arms
from commq_mjx.experiment.arms import ARMS, GENERALISE, GROUPS, PAIRS, arm_steps, fixed_policy_loop
from commq_mjx.experiment.report import (
    GENERALISED,
    REPORT_NAMES,
    fixed_arms,
    report_dir,
    write_generalisation,
    write_report,
    write_summary,
)
from commq_mjx.experiment.statistics import convergence_of
from commq_mjx.run_evaluation import EvalArgs, EvalError, evaluate, evaluate_fused
from commq_mjx.runs import SUMMARY_FILE, RunError, check_output_dir, stored_run
from commq_mjx.version import code_version


@dataclasses.dataclass(frozen=True)
class CompareOptions:
    """What a comparison runs: the base run config, the arms and pairs, the settings, the
    held-out evaluation, and where the runs and the report go (`eval.compare`'s options)."""

    run: Annotated[RunConfig, tyro.conf.arg(name="")] = dataclasses.field(default_factory=RunConfig)
    arms: tuple[str, ...] = ("full",)
    """Arms or groups of arms to compare (`commq_mjx.experiment.arms`): full (controller,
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
    runs_dir: str = "runs/compare"
    """Where the arms' runs live; a finished run of the same identity is reused."""
    out: Optional[str] = None
    """Report folder; default RUNS_DIR/report."""
    family_budgets: bool = False
    """Each learning arm trains for at most its learner family's budget (`LearnerSpec.max_steps`,
    `arms.arm_steps`: PQN 6000, the others 10000) instead of loop.steps, so that one comparison
    runs every family at the experiment's budgets."""
    fuse: bool = True
    """Train the arms of one learner at one setting that differ only in `driver.FUSED_FIELDS` (the
    state it sees, the formation blend, the exchange: a system, its fair baseline and its baseline
    system; the learner-only pair) as one program (`driver.train_arms`): one compilation and one
    evaluation program for all, each arm's run directory as alone."""


@dataclasses.dataclass(frozen=True)
class Plan:
    """What a comparison will do, fully checked before any training: per setting tag, per arm,
    the run config and its run directory."""

    args: CompareOptions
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


def make_plan(args: CompareOptions, file_arms: dict | None = None) -> Plan:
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
                run = apply_overrides(base, arms[name])
                if args.family_budgets and agents.learns(run.learner.name):
                    run = run.replace(**{"loop.steps": arm_steps(name)})
                run = validate(run, jax.device_count(), memory)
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
    kept = _reusable(run_dir, out, episodes, eval_seed, overrides) if reuse else None
    if kept is not None:
        return kept, True
    res = evaluate(EvalArgs(run_dir, episodes=episodes, seed=eval_seed, figures=False, out=out,
                            overrides=overrides), trained=run)
    _record(run_dir, out, episodes, eval_seed, overrides)
    return res, False


def _reusable(run_dir: str, out: str, episodes: int, eval_seed: int, overrides: dict) -> dict | None:
    """The evaluation in `out` when it was made with these parameters of the run's checkpoint by
    this code and not written over since (`_record`); else None."""
    params = _eval_params(run_dir, out, episodes, eval_seed, overrides)
    side, metrics = _params_path(run_dir, out), os.path.join(out, "metrics.json")
    if os.path.isfile(side) and os.path.isfile(metrics):
        with open(side) as f:
            kept = json.load(f)
        if kept.get("params") == params and kept.get("metrics_sha256") == _sha256(metrics):
            with open(metrics) as f:
                return json.load(f)
    return None


def _record(run_dir: str, out: str, episodes: int, eval_seed: int, overrides: dict) -> None:
    """Beside the run: what the evaluation now in `out` was made with, and its metrics.json's hash."""
    params = _eval_params(run_dir, out, episodes, eval_seed, overrides)
    side, metrics = _params_path(run_dir, out), os.path.join(out, "metrics.json")
    write_text_atomic(side, json.dumps({"params": params, "metrics_sha256": _sha256(metrics)}, indent=1))


def evaluate_group(arms: dict[str, tuple[RunConfig, str]], group: list[str], trained: set[str], episodes: int,
                   eval_seed: int) -> dict[str, tuple[dict, bool]]:
    """(result, reused) of each arm of a fused group: its evaluation reused where it can be (not
    trained now), the others as one program (`run_evaluation.evaluate_fused`) when they are
    several; an arm left alone is not in the answer (`run_arm` evaluates it)."""
    found, fresh = {}, []
    for name in group:
        run, run_dir = arms[name]
        kept = None if name in trained else _reusable(run_dir, os.path.join(run_dir, "eval"), episodes, eval_seed, {})
        if kept is not None:
            found[name] = (kept, True)
        else:
            fresh.append(name)
    if len(fresh) > 1:
        args = [EvalArgs(arms[n][1], episodes=episodes, seed=eval_seed, figures=False,
                         out=os.path.join(arms[n][1], "eval")) for n in fresh]
        try:
            fused = evaluate_fused(args, [arms[n][0] for n in fresh])
        except MemoryError as e:  # the group's lanes together do not fit: each arm alone (`run_arm`)
            print(f"evaluating {', '.join(fresh)} one by one: {e}", file=sys.stderr)
            return found
        for name, res in zip(fresh, fused):
            _record(arms[name][1], os.path.join(arms[name][1], "eval"), episodes, eval_seed, {})
            found[name] = (res, False)
    return found


def fused_groups(arms: dict[str, tuple[RunConfig, str]]) -> list[list[str]]:
    """The arms of one setting in groups that train as one program (`driver.fusable`), each
    group in the order of its first arm; an arm that fuses with none is a group of its own."""
    groups: list[list[str]] = []
    for name, (run, _) in arms.items():
        home = next((g for g in groups if agents.learns(run.learner.name) and fusable(arms[g[0]][0], run)), None)
        if home is None:
            groups.append([name])
        else:
            home.append(name)
    return groups


def train_group(arms: dict[str, tuple[RunConfig, str]], group: list[str]) -> list[str]:
    """Trains the arms of `group` that have no finished run, as one program when there are
    several (each alone otherwise); the names trained."""
    todo = [n for n in group if not _finished(*arms[n])]
    if len(todo) > 1:
        dirs = [arms[n][1] for n in todo]
        train_arms([arms[n][0] for n in todo], dirs, overwrite=any(os.path.exists(d) for d in dirs), progress=False)
    elif todo:
        train_or_reuse(*arms[todo[0]])
    return todo


def run_arm(run: RunConfig, run_dir: str, episodes: int, eval_seed: int,
            trained: bool | None = None, evaluated: tuple[dict, bool] | None = None) -> tuple[list[dict], str]:
    """Trains (or reuses) and evaluates (or reuses the evaluation of) one arm; per-seed results
    (metrics, convergence, curve) and what was done: "trained", "reused run" (evaluated afresh)
    or "reused run and evaluation". `trained`: the caller trained it just now (`train_group`);
    `evaluated`: (result, reused) of its evaluation, made by the caller (`evaluate_group`)."""
    trained = train_or_reuse(run, run_dir) if trained is None else trained
    res, reused = evaluated or evaluate_or_reuse(run, run_dir, os.path.join(run_dir, "eval"), episodes, eval_seed,
                                                 {}, reuse=not trained)
    seeds = res["train_seeds"]
    conv = convergence_of(run_dir, seeds, agents.learns(run.learner.name))
    per_seed = [{**m, **c, "seed": s} for m, c, s in zip(res["per_seed"], conv, seeds)]
    return per_seed, "trained" if trained else "reused run and evaluation" if reused else "reused run"


# ----------------------------------------------------------------------------- the comparison


def write_setting(plan: Plan, tag: str, results: dict, out: str, status: str, wall: float, done: dict) -> dict:
    run0 = max((r for r, _ in plan.settings[tag].values()), key=lambda r: r.loop.steps)  # a fixed policy runs one chunk
    steps = {a: plan.settings[tag][a][0].loop.steps for a in results}
    how = ("one program per learner and fusable arms (a system with its fair baseline and baseline system)"
           if plan.args.fuse else "one program per arm")
    budget = (f"{run0.loop.num_seeds} seeds per arm, {how}; {run0.loop.num_worlds} worlds x "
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
        groups = fused_groups(arms) if plan.args.fuse else [[n] for n in arms]
        group_of = {n: g for g in groups for n in g}
        trained: dict[str, list[str]] = {}  # arm -> the arms of the program that trained it now
        evaluated: dict[str, tuple[dict, bool]] = {}
        for i, (name, (run, run_dir)) in enumerate(arms.items()):
            group = group_of[name]
            if name == group[0]:  # the group trains, and is evaluated, when its first arm is reached
                now = train_group(arms, group)
                trained.update({n: now for n in now})
                evaluated.update(evaluate_group(arms, group, set(now), plan.args.episodes, plan.args.eval_seed))
            per_seed, done[name] = run_arm(run, run_dir, plan.args.episodes, plan.args.eval_seed,
                                           trained=name in trained, evaluated=evaluated.get(name))
            if len(trained.get(name, ())) > 1:
                done[name] = f"trained in one program with {', '.join(n for n in trained[name] if n != name)}"
            results[name] = per_seed
            s = np.mean([r["success_rate"] for r in per_seed])
            print(f"{tag} {name}: {len(per_seed)} seeds, success {s:.2f} ({done[name]})", file=sys.stderr)
            status = "" if i == len(arms) - 1 else f" (partial: {i + 1} of {len(arms)} arms so far)"
            found[tag] = write_setting(plan, tag, results, out, status, time.perf_counter() - t0, done)
    if len(plan.settings) > 1:
        print(write_summary(plan.out, plan.pairs, found))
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
            t0 = time.perf_counter()
            trained = train_or_reuse(run, run_dir)
            train_s = time.perf_counter() - t0
            cells = {}
            for var, over in {"trained": {}, **variations}.items():
                where = os.path.join(run_dir, "eval" if var == "trained" else os.path.join("generalise", var))
                t0 = time.perf_counter()
                try:
                    res, reused = evaluate_or_reuse(run, run_dir, where, args.episodes, args.eval_seed, over,
                                                    reuse=not trained)
                except (ValueError, EvalError) as e:  # the learner cannot take this world
                    cells[var] = {"error": str(e).splitlines()[0]}
                    continue
                # wall_s: the plan prices a generalisation by it (experiment.costs), compilation included
                cells[var] = {"per_seed": [{m: r.get(m) for m in GENERALISED} for r in res["per_seed"]],
                              "reused": reused, "scenario": res["scenario"], "num_robots": res["num_robots"],
                              "num_communities": res["num_communities"],
                              "wall_s": round(time.perf_counter() - t0, 3)}
                s = np.mean([r["success_rate"] for r in res["per_seed"]])
                print(f"{tag} {name} on {var}: success {s:.2f}{' (reused)' if reused else ''}", file=sys.stderr)
            rows[name] = {"trained_here": trained, "train_s": round(train_s, 3), "overrides": plan.arms[name],
                          "variations": cells, "device": jax.devices()[0].device_kind}
        rec = {"setting": tag, "episodes": args.episodes, "eval_seed": args.eval_seed,
               "variations": {"trained": {}, **variations}, "arms": rows}
        found[tag] = rec
    write_generalisation(plan.out, found)
    return found
