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
area under each curve) comes from the greedy evaluations during training. Outputs go to
`runs/compare/report/` by default: comparison.{md,json,png}, learning_curves.png per setting and
summary.md across settings.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from typing import Annotated, Optional

import numpy as np
import tyro

from commq_mjx import cli
from commq_mjx.checkpoint import CheckpointError
from commq_mjx.config import (INT32_MAX, RECORDING, RunConfig, apply_overrides, check_eval_memory, differing,
                              from_dict, identity, read_file, validate)
from commq_mjx.experiments import ARMS, FULL_DEFAULTS, GROUPS, PAIRS, QUICK, fixed_policy_loop
from commq_mjx.runs import CURVE_FILE, RunError, check_output_dir, read_metrics

METRICS = ("success_rate", "robot_arrival_rate", "completion_time", "path_efficiency", "path_efficiency_arrived",
           "formation_error", "collision_events", "collision_events_within", "collision_events_between",
           "collision_pair_steps", "conflict_events", "conflict_rate", "min_separation", "individual_return",
           "episode_return", "messages_per_step", "steps_to_convergence_success", "auc_success",
           "steps_to_convergence_r_ind", "auc_r_ind", "spread_last20_success")
HIGHER_IS_BETTER = {"success_rate", "robot_arrival_rate", "path_efficiency", "path_efficiency_arrived",
                    "min_separation", "individual_return", "episode_return", "auc_success", "auc_r_ind"}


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
        import yaml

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
    import jax

    from commq_mjx import agents, devices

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
    check_output_dir(out, "out", replaceable=_REPORT_NAMES + tuple(_tag(*x) for x in settings))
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


_REPORT_NAMES = ("comparison.md", "comparison.json", "comparison.png", "learning_curves.png", "summary.md")


def _finished(run: RunConfig, run_dir: str) -> bool:
    """A finished run of the same identity (what it records aside) is already there."""
    from commq_mjx.checkpoint import RunCheckpoints
    from commq_mjx.runs import stored_run

    try:
        stored, meta = stored_run(run_dir)
        with RunCheckpoints(run_dir, create=False) as ck:
            done = ck.latest_step() == run.loop.steps
    except (RunError, CheckpointError, KeyError):
        return False
    return done and not differing(identity(stored), run, ignore=RECORDING)


def train_or_reuse(run: RunConfig, run_dir: str) -> bool:
    """Trains the arm's run (all its seeds in one program) unless it is finished; True if it trained."""
    from train.train import train

    if _finished(run, run_dir):
        return False
    train(run, run_dir, overwrite=os.path.exists(run_dir), progress=False)
    return True


def convergence_of(run_dir: str, seeds: list[int], learns: bool = True) -> list[dict]:
    """Per seed: steps to 90 % of the greedy-success and r_ind plateaus, each curve's AUC and the
    spread of its last 20 % (for a policy that learns nothing only the spread: it converges at 0)."""
    from commq_mjx.metrics import convergence

    rows = read_metrics(os.path.join(run_dir, CURVE_FILE))
    out = []
    for seed in seeds:
        mine = sorted((r for r in rows if r["seed"] == seed), key=lambda r: r["train/env_steps"])
        steps = [r["train/env_steps"] for r in mine]
        res = {}
        for key, name in (("eval/success_rate", "success"), ("eval/individual_return", "r_ind")):
            c = convergence([r[key] for r in mine], steps)
            res[f"steps_to_convergence_{name}"] = c["steps_to_convergence"]
            res[f"auc_{name}"] = c["auc"]
            res[f"plateau_{name}"] = c["plateau"]
            res[f"spread_last20_{name}"] = c["spread_last"]
            if not learns:
                res[f"steps_to_convergence_{name}"] = res[f"auc_{name}"] = None
        res["curve"] = {"env_steps": steps, **{k: [r[k] for r in mine] for k in mine[0] if k.startswith("eval/")}} \
            if mine else {}
        out.append(res)
    return out


def run_arm(run: RunConfig, run_dir: str, episodes: int, eval_seed: int) -> tuple[list[dict], bool]:
    """Trains (or reuses) and evaluates one arm; per-seed results (metrics, convergence, curve)."""
    from eval.evaluate import EvalArgs, evaluate

    trained = train_or_reuse(run, run_dir)
    res = evaluate(EvalArgs(run_dir, episodes=episodes, seed=eval_seed, figures=False,
                            out=os.path.join(run_dir, "eval")), trained=run)
    seeds = res["train_seeds"]
    from commq_mjx import agents

    conv = convergence_of(run_dir, seeds, agents.learns(run.learner.name))
    per_seed = [{**m, **c, "seed": s} for m, c, s in zip(res["per_seed"], conv, seeds)]
    return per_seed, trained


# ----------------------------------------------------------------------------- statistics


def summarize(values: list, key: int = 0) -> dict:
    """Mean, IQM and a 95 % percentile-bootstrap interval of the mean over seeds."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None and np.isfinite(v)], float)
    if len(x) == 0:
        return {"n": 0, "mean": None, "iqm": None, "ci95": [None, None]}
    if len(x) == 1 or np.ptp(x) == 0:
        return {"n": len(x), "mean": float(x.mean()), "iqm": float(x.mean()), "ci95": [float(x[0])] * 2}
    ci = stats.bootstrap((x,), np.mean, n_resamples=4000, confidence_level=0.95, method="percentile",
                         random_state=np.random.default_rng(key)).confidence_interval
    return {"n": len(x), "mean": float(x.mean()), "iqm": float(stats.trim_mean(x, 0.25)),
            "ci95": [float(ci.low), float(ci.high)]}


PERMUTATIONS = 20000  # Monte-Carlo resamples when the exact test would need more relabellings


def permutation_p(a: list, b: list) -> Optional[float]:
    """Two-sided permutation test of the difference of means: exact when C(n_a + n_b, n_a) <=
    PERMUTATIONS, Monte-Carlo (fixed seed) otherwise."""
    from scipy import stats

    a = np.asarray([v for v in a if v is not None and np.isfinite(v)], float)
    b = np.asarray([v for v in b if v is not None and np.isfinite(v)], float)
    if len(a) < 2 or len(b) < 2:
        return None
    res = stats.permutation_test((a, b), lambda x, y: np.mean(x) - np.mean(y), n_resamples=PERMUTATIONS,
                                 alternative="two-sided", random_state=np.random.default_rng(0))
    return float(res.pvalue)


def p_floor(n_a: int, n_b: int) -> float:
    """The smallest two-sided p an exact permutation test of the means can give: 2 / C(n_a + n_b, n_a)."""
    from math import comb

    return min(1.0, 2.0 / comb(n_a + n_b, n_a))


def report(results: dict[str, list[dict]], pairs) -> tuple[dict, str]:
    from scipy import stats

    arms = list(results)
    table = {m: {a: summarize([r.get(m) for r in results[a]], i) for i, a in enumerate(arms)} for m in METRICS}
    tests, floors = {}, {}
    for aware, base in pairs:
        if aware not in results or base not in results:
            continue
        pair = {}
        for m in METRICS:
            p = permutation_p([r.get(m) for r in results[aware]], [r.get(m) for r in results[base]])
            ma, mb = table[m][aware]["mean"], table[m][base]["mean"]
            better = None
            if ma is not None and mb is not None and ma != mb:
                better = aware if (ma > mb) == (m in HIGHER_IS_BETTER) else base
            pair[f"{aware} vs {base}: {m}"] = {"p": p, "better": better, "significant": p is not None and p < 0.05}
        tested = [k for k, t in pair.items() if t["p"] is not None]
        if tested:  # Benjamini-Hochberg over this pair's metrics: many metrics, few seeds
            for k, qk in zip(tested, stats.false_discovery_control([pair[k]["p"] for k in tested])):
                pair[k]["q"] = float(qk)
        tests.update(pair)
        floors[f"{aware} vs {base}"] = p_floor(len(results[aware]), len(results[base]))
    lines = ["| metric | " + " | ".join(arms) + " |", "|---|" + "---|" * len(arms)]
    for m in METRICS:
        lines.append(f"| {m} | " + " | ".join(_fmt(table[m][a]) for a in arms) + " |")
    lines += ["", "Mean over seeds (interquartile mean; 95 % bootstrap interval of the mean).", "",
              "| comparison | better mean | p (permutation) | significant at 0.05 | q (BH over the pair's metrics) |",
              "|---|---|---|---|---|"]
    for k, t in tests.items():
        p = "n/a" if t["p"] is None else f"{t['p']:.3g}"
        q = f"{t['q']:.3g}" if "q" in t else "n/a"
        lines.append(f"| {k} | {t['better'] or 'tie'} | {p} | {'yes' if t['significant'] else 'no'} | {q} |")
    for name, floor in floors.items():
        lines += ["", f"Smallest two-sided permutation p of {name} at these seed counts: {floor:.3g}"
                  + (" (no difference can reach 0.05)." if floor >= 0.05 else ".")]
    return {"table": table, "tests": tests, "p_floor": floors}, "\n".join(lines) + "\n"


def _fmt(s: dict) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.3g} (IQM {s['iqm']:.3g}; [{s['ci95'][0]:.3g}, {s['ci95'][1]:.3g}])"


# ----------------------------------------------------------------------------- figures

BAR_METRICS = ("success_rate", "robot_arrival_rate", "path_efficiency", "formation_error", "collision_events",
               "conflict_rate")
CURVE_PANELS = (("eval/success_rate", "greedy success"), ("eval/individual_return", "greedy r_ind per episode"),
                ("eval/collision_events", "collision events per episode"), ("eval/formation_error",
                                                                              "formation error (m)"))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure(stats_: dict, arms: list, path: str) -> None:
    plt = _plt()
    fig, axs = plt.subplots(1, len(BAR_METRICS), figsize=(2.7 * len(BAR_METRICS), 3.1))
    for ax, m in zip(axs, BAR_METRICS):
        cells = [(i, stats_["table"][m][a]) for i, a in enumerate(arms) if stats_["table"][m][a]["mean"] is not None]
        x = np.asarray([i for i, _ in cells])
        mv = np.asarray([c["mean"] for _, c in cells])
        # an interval of identical seeds (a fixed policy) can sit a rounding error off its mean
        err = np.maximum(np.asarray([[c["mean"] - c["ci95"][0], c["ci95"][1] - c["mean"]] for _, c in cells]).T, 0.0)
        ax.bar(x, mv, yerr=err if len(mv) else None, capsize=3, color=[plt.get_cmap("tab10").colors[i % 10] for i in x])
        ax.set_xticks(np.arange(len(arms)), arms, rotation=40, fontsize=6, ha="right")
        ax.set_title(m, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def curves_figure(results: dict[str, list[dict]], path: str) -> None:
    """Greedy learning curves on the held-out layouts: mean over seeds with a 95 % bootstrap band."""
    plt = _plt()
    fig, axs = plt.subplots(1, len(CURVE_PANELS), figsize=(4 * len(CURVE_PANELS), 3.3))
    span = max((max(r["curve"]["env_steps"]) for rs in results.values() for r in rs
                if r.get("curve") and r["curve"].get("env_steps")), default=0)
    for i, (arm, runs) in enumerate(results.items()):
        curves = [r["curve"] for r in runs if r.get("curve")]
        if not curves:
            continue
        n = min(len(c["env_steps"]) for c in curves)
        x = np.asarray(curves[0]["env_steps"][:n], float)
        color = plt.get_cmap("tab10").colors[i % 10]
        fixed = x[-1] < 0.1 * span  # a policy that learns nothing ran one chunk: a level, not a curve
        for ax, (key, title) in zip(axs, CURVE_PANELS):
            y = np.asarray([[np.nan if v is None else v for v in c[key][:n]] for c in curves], float)
            mean = np.nanmean(y, axis=0)
            if fixed:
                ax.axhline(float(np.nanmean(mean)), color=color, ls="--", lw=1, label=f"{arm} (fixed policy)")
                ax.set_title(title, fontsize=9)
                continue
            lo, hi = _band(y)
            ax.plot(x, mean, color=color, label=f"{arm} ({len(curves)} seeds)")
            ax.fill_between(x, lo, hi, color=color, alpha=0.18, lw=0)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("training env steps")
    axs[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _band(y: np.ndarray, resamples: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """95 % percentile-bootstrap band of the mean over seeds (rows), per column."""
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(y), (resamples, len(y)))
    means = np.nanmean(y[idx], axis=1)
    return np.nanpercentile(means, 2.5, axis=0), np.nanpercentile(means, 97.5, axis=0)


# ----------------------------------------------------------------------------- the comparison


def write_setting(plan: Plan, tag: str, results: dict, out: str, status: str, wall: float, trained: int) -> dict:
    from commq_mjx.checkpoint import write_text_atomic
    import jax

    stats_, md = report(results, plan.pairs)
    os.makedirs(out, exist_ok=True)
    run0 = max((r for r, _ in plan.settings[tag].values()), key=lambda r: r.loop.steps)  # a fixed policy runs one chunk
    budget = (f"{run0.loop.num_seeds} seeds per arm in one program each; {run0.loop.num_worlds} worlds x "
              f"{run0.loop.steps} steps; {plan.args.episodes} greedy episodes per seed; scenario "
              f"{run0.scenario.name}, {run0.scenario.num_robots} robots, {run0.scenario.num_communities} "
              f"communities, lambda {run0.community.lam:g}")
    header = (f"# Comparison {tag}{status}\n\n{budget}. This invocation ran on {jax.devices()[0].device_kind} for "
              f"{wall:.0f} s, training {trained} arm(s) and reusing the others. Arms (overrides of the run "
              f"config): " + "; ".join(f"**{a}** {json.dumps(plan.arms[a])}" for a in results) + "\n\n")
    write_text_atomic(os.path.join(out, "comparison.md"), header + md)
    runs = {a: [{k: v for k, v in r.items() if k != "curve"} for r in rs] for a, rs in results.items()}
    write_text_atomic(os.path.join(out, "comparison.json"), json.dumps(
        {"setting": tag, "budget": budget, "arms": {a: plan.arms[a] for a in results},
         "run_config": identity(run0), "device": jax.devices()[0].device_kind, "wall_s": wall, "runs": runs,
         "curves": {a: [r.get("curve") for r in rs] for a, rs in results.items()}, **stats_}, indent=1, default=str))
    figure(stats_, list(results), os.path.join(out, "comparison.png"))
    curves_figure(results, os.path.join(out, "learning_curves.png"))
    return stats_


SUMMARY_METRICS = ("success_rate", "robot_arrival_rate", "path_efficiency", "formation_error", "collision_events",
                   "conflict_rate", "individual_return", "steps_to_convergence_success", "spread_last20_success")


def write_summary(plan: Plan, found: dict[str, dict]) -> str:
    from commq_mjx.checkpoint import write_text_atomic

    lines = ["# Summary across settings\n",
             "Cell: community-aware mean vs baseline mean (permutation p); **bold** where p < 0.05, saying "
             "whether the community-aware arm is better or worse.\n"]
    for aware, base in plan.pairs:
        tags = [t for t in found if f"{aware} vs {base}: success_rate" in found[t]["tests"]]
        if not tags:
            continue
        lines += [f"## {aware} vs {base}\n", "| setting | " + " | ".join(SUMMARY_METRICS) + " |",
                  "|---|" + "---|" * len(SUMMARY_METRICS)]
        for tag in tags:
            cells = []
            for m in SUMMARY_METRICS:
                t = found[tag]["tests"][f"{aware} vs {base}: {m}"]
                ma, mb = (found[tag]["table"][m][a]["mean"] for a in (aware, base))
                cell = "n/a" if ma is None or mb is None else f"{ma:.3g} vs {mb:.3g}"
                cell += "" if t["p"] is None else f" (p {t['p']:.2g})"
                if t["significant"]:
                    cell = f"**{cell} {'better' if t['better'] == aware else 'worse'}**"
                cells.append(cell)
            lines.append(f"| {tag} | " + " | ".join(cells) + " |")
        floor = max(found[t]["p_floor"][f"{aware} vs {base}"] for t in tags)
        lines += ["", f"Smallest p the seed counts allow: {floor:.3g}"
                  + (" (no difference can reach 0.05)." if floor >= 0.05 else "."), ""]
    text = "\n".join(lines) + "\n"
    os.makedirs(plan.out, exist_ok=True)
    write_text_atomic(os.path.join(plan.out, "summary.md"), text)
    return text


def report_dir(out: str, tag: str, tags) -> str:
    """Where the report of setting `tag` goes: `out` itself, or out/TAG when there are several."""
    return os.path.join(out, tag) if len(tags) > 1 else out


def wrote(out: str, tags) -> str:
    """The line saying where the reports are."""
    paths = [os.path.join(report_dir(out, t, tags), "comparison.md") for t in tags]
    if len(tags) > 1:
        paths.append(os.path.join(out, "summary.md"))
    return "wrote " + ", ".join(paths)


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
        print(write_summary(plan, found))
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
            raise ValueError(f"arms={file_arms!r} in {where.config} is invalid: allowed a mapping NAME: {{field: value}}")
        base = from_dict(raw, base)
    default = CompareArgs(run=base, episodes=4 if where.quick else CompareArgs.episodes)
    args = cli.parse(CompareArgs, argv, default=default)
    return dataclasses.replace(args, run=validate(args.run)), file_arms


def merge_reports(folders: tuple[str, ...], out: str, pairs=PAIRS) -> dict[str, dict]:
    """One report per setting from the comparison.json files of several runs of eval.compare."""
    from commq_mjx.checkpoint import write_text_atomic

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
    found_stats = {}
    for tag, s in settings.items():
        results = {a: [{**r, "curve": c} for r, c in zip(s["runs"][a], s["curves"][a])] for a in s["runs"]}
        stats_, md = report(results, [p for p in pairs if p[0] in results and p[1] in results])
        d = report_dir(out, tag, settings)
        os.makedirs(d, exist_ok=True)
        header = (f"# Comparison {tag} (merged)\n\n{s['budget']}. Run on {s['device']}; merged from "
                  f"{len(s['sources'])} report(s). Arms: " + "; ".join(f"**{a}** {json.dumps(v)}"
                                                                   for a, v in s["arms"].items()) + "\n\n")
        write_text_atomic(os.path.join(d, "comparison.md"), header + md)
        write_text_atomic(os.path.join(d, "comparison.json"), json.dumps(
            {"setting": tag, "budget": s["budget"], "arms": s["arms"], "device": s["device"], "runs": s["runs"],
             "curves": s["curves"], "merged_from": s["sources"], **stats_}, indent=1, default=str))
        figure(stats_, list(results), os.path.join(d, "comparison.png"))
        curves_figure(results, os.path.join(d, "learning_curves.png"))
        found_stats[tag] = stats_
    return found_stats


def _main(argv) -> int:
    args, file_arms = _parse(list(sys.argv[1:] if argv is None else argv))
    if args.merge:
        out = args.out or os.path.join(args.runs_dir, "report")
        import re

        tags = tuple(n for n in (os.listdir(out) if os.path.isdir(out) else ()) if re.fullmatch(r"n\d+-k\d+-lam[\d.]+", n))
        check_output_dir(out, "out", replaceable=_REPORT_NAMES + tags)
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
