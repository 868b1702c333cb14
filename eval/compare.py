"""Compare learners over seeds: `python -m eval.compare [--quick] [--agents ...] [--seeds 5]`.

Trains (or reuses, when a run of the same options already exists) every agent for every seed,
evaluates each run's latest checkpoint with greedy episodes, and writes `comparison.md`,
`comparison.json` and `comparison.png` with, per metric and agent, the mean over seeds, the
interquartile mean, a 95 % bootstrap confidence interval of the mean, and a permutation test of
each community-aware learner against its baseline.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from typing import Literal, Optional

import numpy as np
import tyro

METRICS = ("episode_return", "individual_return", "success_rate", "robot_arrival_rate", "completion_time",
           "path_length", "path_efficiency", "formation_error", "conflict_rate", "collisions", "min_separation",
           "messages_per_step", "steps_to_convergence")
HIGHER_IS_BETTER = {"episode_return", "individual_return", "success_rate", "robot_arrival_rate", "path_efficiency",
                    "min_separation"}
PAIRS = (("community", "baseline"), ("dqn", "dqn-baseline"))
QUICK = dict(scenario="formation", num_robots=4, num_communities=2, arena_size=20.0, region_half_size=2.0,
             episode_steps=200, num_worlds=16, steps=600, chunk=100, checkpoint_every=600, eps_decay_steps=300)


@dataclasses.dataclass(frozen=True)
class CompareArgs:
    """Train and evaluate several learners over seeds and compare them with confidence intervals."""

    agents: tuple[Literal["community", "baseline", "dqn", "dqn-baseline"], ...] = (
        "community", "baseline", "dqn", "dqn-baseline")
    """Learners to compare."""
    seeds: int = 5
    """Seeds per learner (0 .. seeds-1)."""
    quick: bool = False
    """A few-minute CPU form: 4 robots, 2 communities, a 20 m arena, 600 training steps, 2 seeds."""
    scenario: Literal["formation", "crossing", "dense"] = "crossing"
    num_robots: int = 30
    num_communities: int = 3
    lam: float = 0.4
    """Community reward weight (paper: 0.3-0.6)."""
    steps: int = 8000
    num_worlds: int = 32
    episodes: int = 16
    """Greedy evaluation episodes per run."""
    runs_dir: str = "runs/compare"
    """Where the runs live; an existing run with the same options is reused."""
    out: Optional[str] = None
    """Output folder; default docs/compare (docs/compare_quick with --quick)."""
    settings: tuple[str, ...] = ()
    """A sweep over Table 1 settings, each 'ROBOTS,COMMUNITIES,LAMBDA' (e.g. 20,3,0.3 40,5,0.6):
    one comparison per setting in OUT/n<R>-k<C>-lam<L>/ and a summary in OUT/sweep.md.
    Overrides --num-robots, --num-communities and --lam."""

    def parsed_settings(self) -> list[tuple[int, int, float]]:
        parsed = []
        for text in self.settings:
            try:
                n, k, lam = text.split(",")
                parsed.append((int(n), int(k), float(lam)))
            except ValueError:
                raise ValueError(f"settings={text!r} is invalid: allowed 'ROBOTS,COMMUNITIES,LAMBDA', "
                                 f"e.g. '30,3,0.4'") from None
        return parsed


def run_options(args: CompareArgs, agent: str, seed: int) -> dict:
    if args.quick:
        return {**QUICK, "agent": agent, "seed": seed, "lam": args.lam}
    # One checkpoint at the end: the comparison evaluates only the final policy, and with
    # thousands of worlds each save of the full carry costs tens of MB.
    return dict(agent=agent, seed=seed, scenario=args.scenario, num_robots=args.num_robots,
                num_communities=args.num_communities, lam=args.lam, steps=args.steps,
                num_worlds=args.num_worlds, checkpoint_every=args.steps)


def _train_or_reuse(opts: dict, run_dir: str) -> bool:
    """Trains the run unless a finished one with the same options is there; True if it trained."""
    from commq_mjx.checkpoint import CheckpointError, RunCheckpoints
    from commq_mjx.experiment import RESUMABLE, TrainArgs, differing_options
    from train.train import train

    targs = TrainArgs(**opts, out=run_dir, progress=False)
    # What a run learns depends on every option but those a resumption may change, steps aside.
    no_effect = tuple(k for k in RESUMABLE if k != "steps")
    try:
        with RunCheckpoints(run_dir, create=False) as ck:
            finished = ck.latest_step() == targs.steps
            stored = ck.read_meta()["train_args"]
        if finished and not differing_options(stored, targs, ignore=no_effect):
            return False
    except (CheckpointError, KeyError):
        pass
    train(dataclasses.replace(targs, overwrite=os.path.exists(run_dir)))
    return True


def summarize(values: list[float], key: int = 0) -> dict:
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


def permutation_p(a: list, b: list) -> Optional[float]:
    from scipy import stats

    a = np.asarray([v for v in a if v is not None and np.isfinite(v)], float)
    b = np.asarray([v for v in b if v is not None and np.isfinite(v)], float)
    if len(a) < 2 or len(b) < 2:
        return None
    res = stats.permutation_test((a, b), lambda x, y: np.mean(x) - np.mean(y), n_resamples=4000,
                                 alternative="two-sided", random_state=np.random.default_rng(0))
    return float(res.pvalue)


def _fmt(s: dict) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.3g} (IQM {s['iqm']:.3g}; [{s['ci95'][0]:.3g}, {s['ci95'][1]:.3g}])"


def report(results: dict, args: CompareArgs) -> tuple[dict, str]:
    from scipy import stats

    agents = [a for a in args.agents if a in results]
    table = {m: {a: summarize([r.get(m) for r in results[a]], i) for i, a in enumerate(agents)} for m in METRICS}
    tests = {}
    for aware, base in PAIRS:
        if aware in results and base in results:
            pair = {}
            for m in METRICS:
                p = permutation_p([r.get(m) for r in results[aware]], [r.get(m) for r in results[base]])
                ma, mb = table[m][aware]["mean"], table[m][base]["mean"]
                better = None
                if ma is not None and mb is not None and ma != mb:
                    better = aware if (ma > mb) == (m in HIGHER_IS_BETTER) else base
                pair[f"{aware} vs {base}: {m}"] = {"p": p, "better": better,
                                                   "significant": p is not None and p < 0.05}
            # Benjamini-Hochberg over this pair's metrics: many metrics, few seeds.
            tested = [k for k, t in pair.items() if t["p"] is not None]
            if tested:
                q = stats.false_discovery_control([pair[k]["p"] for k in tested])
                for k, qk in zip(tested, q):
                    pair[k]["q"] = float(qk)
            tests.update(pair)
    lines = ["| metric | " + " | ".join(agents) + " |", "|---|" + "---|" * len(agents)]
    for m in METRICS:
        lines.append(f"| {m} | " + " | ".join(_fmt(table[m][a]) for a in agents) + " |")
    lines += ["", "Mean over seeds (interquartile mean; 95 % bootstrap interval of the mean).", "",
              "| comparison | better mean | p (permutation) | significant at 0.05 | q (BH over the pair's metrics) |",
              "|---|---|---|---|---|"]
    for k, t in tests.items():
        p = "n/a" if t["p"] is None else f"{t['p']:.3f}"
        q = f"{t['q']:.3f}" if "q" in t else "n/a"
        lines.append(f"| {k} | {t['better'] or 'tie'} | {p} | {'yes' if t['significant'] else 'no'} | {q} |")
    floors = {}
    for aware, base in PAIRS:
        if aware in results and base in results:
            floors[f"{aware} vs {base}"] = p_floor(len(results[aware]), len(results[base]))
            lines.append("")
            lines.append(f"With {len(results[aware])} and {len(results[base])} seeds the smallest two-sided "
                         f"permutation p of {aware} vs {base} is {floors[f'{aware} vs {base}']:.3g}"
                         + (": no difference can reach 0.05 at this seed count." if floors[f"{aware} vs {base}"]
                            >= 0.05 else "."))
    return {"table": table, "tests": tests, "p_floor": floors}, "\n".join(lines) + "\n"


def p_floor(n_a: int, n_b: int) -> float:
    """The smallest two-sided p an exact permutation test of the means can give: 2 / C(n_a + n_b, n_a)."""
    from math import comb

    return min(1.0, 2.0 / comb(n_a + n_b, n_a))


def figure(stats_: dict, agents: list, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    show = ("individual_return", "robot_arrival_rate", "path_efficiency", "formation_error", "conflict_rate",
            "collisions")
    fig, axs = plt.subplots(1, len(show), figsize=(2.6 * len(show), 2.9))
    for ax, m in zip(axs, show):
        means = [stats_["table"][m][a]["mean"] for a in agents]
        lo = [stats_["table"][m][a]["ci95"][0] for a in agents]
        hi = [stats_["table"][m][a]["ci95"][1] for a in agents]
        ok = [v is not None for v in means]
        x = np.arange(len(agents))[ok]
        mv = np.asarray([v for v in means if v is not None])
        err = np.asarray([[v - l, h - v] for v, l, h, o in zip(means, lo, hi, ok) if o]).T
        ax.bar(x, mv, yerr=err if len(mv) else None, capsize=3, color=plt.get_cmap("tab10").colors[: len(mv)])
        ax.set_xticks(np.arange(len(agents)), agents, rotation=30, fontsize=7)
        ax.set_title(m, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def curves_figure(results: dict, path: str, episode_steps: int = 600) -> None:
    """Learning curves against env steps, mean over seeds with a min..max band: each learner's own
    training return per episode, and the mean r_ind per robot-step (the part both methods share),
    averaged over one episode length (worlds start together, so the per-chunk value swings with
    the episode's phase)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("episode_return", "own training return per episode"),
              ("individual_reward", "r_ind per robot-step, mean over an episode length (comparable)"))
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.4))
    for i, (agent, runs) in enumerate(results.items()):
        curves = [r.get("learning_curve") for r in runs if r.get("learning_curve")]
        if not curves:
            continue
        n = min(len(c["env_steps"]) for c in curves)
        x = np.asarray(curves[0]["env_steps"][:n], float)
        color = plt.get_cmap("tab10").colors[i]
        for ax, (key, title) in zip(axs, panels):
            y = np.asarray([[np.nan if v is None else v for v in c.get(key, [None] * n)[:n]] for c in curves], float)
            if key == "individual_reward" and n > 1:
                w = max(1, min(n, int(round(episode_steps / (x[1] - x[0])))))
                y = np.stack([np.convolve(r, np.ones(w) / w, mode="full")[:n] for r in y])
                y[:, : w - 1] = np.nan  # a full window only
            ok = np.isfinite(y).all(axis=0)
            ax.plot(x[ok], y[:, ok].mean(axis=0), color=color, label=f"{agent} ({len(curves)} seeds)")
            ax.fill_between(x[ok], y[:, ok].min(axis=0), y[:, ok].max(axis=0), color=color, alpha=0.2, lw=0)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("env steps")
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


SWEEP_METRICS = ("success_rate", "robot_arrival_rate", "path_efficiency", "formation_error", "conflict_rate",
                 "collisions", "individual_return")


def sweep_plan(args: CompareArgs) -> dict[str, CompareArgs]:
    """One CompareArgs per Table 1 setting, each validated: a bad setting fails before any training."""
    from commq_mjx.experiment import TrainArgs

    out = args.out or "docs/compare_sweep"
    runs = {}
    for n, k, lam in args.parsed_settings():
        tag = f"n{n}-k{k}-lam{lam:g}"
        runs[tag] = dataclasses.replace(args, settings=(), num_robots=n, num_communities=k, lam=lam,
                                        runs_dir=os.path.join(args.runs_dir, tag), out=os.path.join(out, tag))
        TrainArgs(**run_options(runs[tag], args.agents[0], 0))
    return runs


def sweep(args: CompareArgs, runs: dict[str, CompareArgs] | None = None) -> dict:
    """One comparison per Table 1 setting, and a summary table of the pairs across settings."""
    from commq_mjx.checkpoint import write_text_atomic

    out = args.out or "docs/compare_sweep"
    runs = sweep_plan(args) if runs is None else runs
    found = {tag: compare(one) for tag, one in runs.items()}
    lines = [f"# Sweep over Table 1 settings\n", f"Per setting: {args.seeds} seeds, scenario {args.scenario}, "
             f"{args.steps} steps x {args.num_worlds} worlds, {args.episodes} greedy episodes per run. "
             "Cell: community-aware mean vs baseline mean (permutation p); **bold** where p < 0.05, "
             "saying whether the community-aware learner is better or worse.\n"]
    for aware, base in PAIRS:
        tags = [t for t in found if f"{aware} vs {base}: success_rate" in found[t]["tests"]]
        if not tags:
            continue
        lines += [f"## {aware} vs {base}\n", "| setting | " + " | ".join(SWEEP_METRICS) + " |",
                  "|---|" + "---|" * len(SWEEP_METRICS)]
        for tag in tags:
            cells = []
            for m in SWEEP_METRICS:
                t = found[tag]["tests"][f"{aware} vs {base}: {m}"]
                ma, mb = (found[tag]["table"][m][a]["mean"] for a in (aware, base))
                cell = "n/a" if ma is None or mb is None else f"{ma:.3g} vs {mb:.3g}"
                cell += "" if t["p"] is None else f" (p {t['p']:.2f})"
                if t["significant"]:
                    cell = f"**{cell} {'better' if t['better'] == aware else 'worse'}**"
                cells.append(cell)
            lines.append(f"| {tag} | " + " | ".join(cells) + " |")
        floor = max(found[t]["p_floor"][f"{aware} vs {base}"] for t in tags)
        lines += ["", f"Smallest p a setting's seed count allows: {floor:.3g}"
                  + (" (no difference can reach 0.05)." if floor >= 0.05 else "."), ""]
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "sweep.md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return found


def write_report(args: CompareArgs, results: dict, out: str, *, seeds_done: int, seeds: int, trained: int,
                 wall: float, device: str) -> tuple[dict, str]:
    """comparison.{md,json,png} and learning_curves.png for the seeds finished so far."""
    from commq_mjx.checkpoint import write_text_atomic
    from commq_mjx.experiment import TrainArgs

    stats_, md = report(results, args)
    os.makedirs(out, exist_ok=True)
    status = "" if seeds_done == seeds else f" (partial: {seeds_done} of {seeds} seeds finished so far)"
    header = (f"# Comparison ({'quick' if args.quick else 'full'}){status}\n\n{seeds_done} seeds per learner; "
              f"options {json.dumps(run_options(args, '<agent>', '<seed>'))}; "
              f"{args.episodes if not args.quick else 4} greedy episodes per run; this invocation ran on {device} "
              f"for {wall:.0f} s, training {trained} runs and reusing the others\n\n")
    write_text_atomic(os.path.join(out, "comparison.md"), header + md)
    write_text_atomic(os.path.join(out, "comparison.json"),
           json.dumps({"args": dataclasses.asdict(args), "device": device, "wall_s": wall, "seeds_done": seeds_done,
                       "runs": results, **stats_}, indent=1, default=str))
    figure(stats_, list(results), os.path.join(out, "comparison.png"))
    episode_steps = TrainArgs(**run_options(args, args.agents[0], 0)).episode_steps
    curves_figure(results, os.path.join(out, "learning_curves.png"), episode_steps)
    return stats_, md


def compare(args: CompareArgs) -> dict:
    import time

    import jax

    from eval.evaluate import EvalArgs, evaluate

    t0 = time.perf_counter()
    seeds = 2 if args.quick else args.seeds
    out = args.out or ("docs/compare_quick" if args.quick else "docs/compare")
    device = jax.devices()[0].device_kind
    results: dict[str, list] = {a: [] for a in args.agents}
    trained = 0
    # Seed-major, with the report rewritten after every seed: a comparison cut short (a time
    # limit, a lost machine) leaves a valid report of the seeds it finished, every learner alike.
    for seed in range(seeds):
        for agent in args.agents:
            opts = run_options(args, agent, seed)
            run_dir = os.path.join(args.runs_dir + ("_quick" if args.quick else ""), f"{agent}-s{seed}")
            trained += _train_or_reuse(opts, run_dir)
            res = evaluate(EvalArgs(run_dir, episodes=4 if args.quick else args.episodes, figures=False,
                                    out=os.path.join(run_dir, "eval")))
            results[agent].append(res)
            print(f"{agent} seed {seed}: return {res['episode_return']:.2f} success {res['success_rate']:.2f}",
                  file=sys.stderr)
        stats_, md = write_report(args, results, out, seeds_done=seed + 1, seeds=seeds, trained=trained,
                                  wall=time.perf_counter() - t0, device=device)
    print(md)
    return stats_


def main(argv=None) -> int:
    args = tyro.cli(CompareArgs, args=argv)
    if args.seeds < 1:
        print(f"error: seeds={args.seeds} is invalid: allowed an integer >= 1", file=sys.stderr)
        return 2
    try:
        plan = sweep_plan(args) if args.settings else None
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if plan:
        sweep(args, plan)
    else:
        compare(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
