"""The held-out evaluation of a stored run (`python -m eval.evaluate`, and each arm of a
comparison): the run's latest (or best, or `step`) checkpoint, greedy episodes from fresh random
layouts (seeds training never used) for every seed of the run in one program, `metrics.json`
and figures in RUN_DIR/eval/ (or `out`). The world may differ from the one trained on where the
learner allows it (`eval_run`). The checkpoint is only read; outputs are written to a temporary
folder and moved into place when complete, and `out` never replaces a folder holding anything
but an earlier evaluation (without figures, that evaluation's figures are kept, and
metrics.json says which evaluation drew them).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time
from typing import Annotated, Literal, Optional

import jax
import tyro
from tqdm import tqdm

from commq_mjx import agents, cli, devices, evaluation, metrics
from commq_mjx.checkpoint import DamagedCheckpoint, RunCheckpoints
from commq_mjx.config import (
    INT32_MAX,
    RunConfig,
    apply_overrides,
    check_eval_memory,
    differing,
    identity,
    validate,
)
from commq_mjx.experiment import statistics
from commq_mjx.runs import CURVE_FILE, METRICS_FILE, RunError, check_output_dir, read_metrics, stored_run, swap_in

FIGURES = ("layout.png", "trajectories.png", "episode.gif", "learning_curve.png", "path_efficiency.png",
           "cooperation.png")
OUTPUTS = ("metrics.json",) + FIGURES


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """Evaluate a checkpoint with greedy episodes."""

    checkpoint: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """A run directory written by `python -m train.train`."""
    episodes: int = 8
    """Greedy episodes per seed, run in parallel from fresh random layouts."""
    seed: int = 12345
    """Seed of the evaluation layouts (training never used it)."""
    eval_seeds: int = 1
    """Layout seeds `seed`, `seed`+1, ... of `episodes` episodes each. With more than one, the
    table printed gives the mean over them with a 95 % bootstrap interval (`interval_95` in
    metrics.json): CPUs differ in floating-point rounding, so one seed's episodes can end
    differently on another machine, and a figure that should hold anywhere is a mean over
    several with its interval."""
    device: Literal["auto", "cpu", "gpu"] = "auto"
    """Where to run: 'auto' a GPU where JAX sees one, else the CPU; 'gpu' fails when JAX sees none."""
    out: Optional[str] = None
    """Output folder; default RUN_DIR/eval."""
    best: bool = False
    """Restore the best checkpoint instead of the latest."""
    step: Optional[int] = None
    """Restore the checkpoint of this step in RUN_DIR/latest/ (one of the last `keep` kept)
    instead of the latest."""
    figures: bool = True
    """Draw the figures and the animation (of the first seed). --no-figures keeps the figures of
    an earlier evaluation in the output folder."""
    overrides: Annotated[dict, tyro.conf.Suppress] = dataclasses.field(default_factory=dict)
    """Fields (dotted, e.g. {'scenario.num_robots': 40}) or whole parts of the run config to
    change for the evaluation; the run's config otherwise."""

    def check(self) -> None:
        if not isinstance(self.episodes, int) or not 1 <= self.episodes <= INT32_MAX:
            raise ValueError(f"episodes={self.episodes!r} is invalid: allowed an integer in [1, {INT32_MAX}] "
                             f"(the episode counter is int32)")
        if not isinstance(self.eval_seeds, int) or not 1 <= self.eval_seeds <= 1000:
            raise ValueError(f"eval_seeds={self.eval_seeds!r} is invalid: allowed an integer in [1, 1000]")
        if self.step is not None and (not isinstance(self.step, int) or self.step < 0 or self.best):
            raise ValueError(f"step={self.step!r} is invalid{' with --best' if self.best else ''}: allowed one "
                             f"step of RUN_DIR/latest/ (an integer >= 0), without --best")


class EvalError(RuntimeError):
    pass


def eval_run(trained: RunConfig, overrides: dict) -> RunConfig:
    """The run config to evaluate: the trained one with world fields replaced, checked against
    what the learner can take (its state and discretizer fixed; the same robot count for
    per-robot Q-tables)."""
    fixed = [k for k in overrides if k.split(".")[0] not in ("scenario", "community", "control")]
    if fixed:
        raise EvalError(f"{fixed[0]} cannot change at evaluation: allowed fields of scenario, community, control")
    run = validate(apply_overrides(trained, overrides))
    spec = agents.SPECS.get(trained.learner.name)
    why = spec.per_robot(trained.learner) if spec is not None and spec.per_robot is not None else None
    if why and run.scenario.num_robots != trained.scenario.num_robots:
        raise EvalError(f"num_robots={run.scenario.num_robots} is invalid for this run: its learner {why}, so it "
                        f"evaluates on {trained.scenario.num_robots} robots only")
    return run


def curves_note(trained: RunConfig, run: RunConfig) -> str | None:
    """What the learning curves are of when the evaluated world is not the trained one: the
    curves (metrics.jsonl, curve.jsonl) are training's, not this evaluation's; None otherwise."""
    changed = differing(identity(trained), run)
    if not changed:
        return None
    s = trained.scenario
    return (f"learning curves: the training's, on {s.name} ({s.num_robots} robots, {s.num_communities} "
            f"communities), not of this evaluation's world ({', '.join(f'{k} {new}' for k, _, new in changed)})")


def learning_summary(run_dir: str) -> dict:
    """Per seed: the training curves (metrics.jsonl) and the greedy learning curve (curve.jsonl)."""
    rows = read_metrics(os.path.join(run_dir, METRICS_FILE))
    curves: dict[int, dict] = {}
    for r in rows:
        c = curves.setdefault(r.get("seed", 0), {"env_steps": [], "episode_return": [], "mean_reward": [],
                                                 "individual_reward": []})
        c["env_steps"].append(r["train/env_steps"])
        c["episode_return"].append(r.get("train/episode_return"))
        c["mean_reward"].append(r.get("train/mean_reward"))
        c["individual_reward"].append(r.get("reward/individual"))
    greedy: dict[int, dict] = {}  # the greedy evaluations on held-out layouts (curve.jsonl)
    for r in read_metrics(os.path.join(run_dir, CURVE_FILE)):
        g = greedy.setdefault(r.get("seed", 0), {})
        for k, v in r.items():
            if k == "train/env_steps" or k.startswith("eval/"):
                g.setdefault("env_steps" if k == "train/env_steps" else k, []).append(v)
    out = {"learning_curves": {str(k): v for k, v in curves.items()}} if curves else {}
    return {**out, "greedy_curves": {str(k): v for k, v in greedy.items()}} if greedy else out


@dataclasses.dataclass
class _Prepared:
    """One evaluation checked and ready to run: its args, the trained config and the evaluated
    one, the output folder, and the earlier evaluation there whose figures are kept."""

    args: EvalArgs
    trained: RunConfig
    run: RunConfig
    out: str
    earlier: dict
    kept: list


def _prepare(args: EvalArgs, trained: RunConfig | None, progress: bool) -> _Prepared:
    """Checks the arguments, the memory, the output folder and the checkpoint's files, before any
    env is built."""
    args.check()
    run_dir = args.checkpoint
    if trained is None:
        trained, _ = stored_run(run_dir, best=args.best, step=args.step)
    run = eval_run(trained, args.overrides)
    check_eval_memory(run, args.episodes, trained.loop.num_seeds, args.figures, *devices.memory())
    out = args.out or os.path.join(run_dir, "eval")
    try:
        check_output_dir(out, "out", run_dir=run_dir if args.out else None, replaceable=OUTPUTS)
    except RunError as e:
        if args.out:
            raise
        raise RunError(f"{e} (the default, inside the run directory); pass --out DIR to write the evaluation "
                       f"elsewhere") from None
    _restore(run_dir, None, args)  # a damaged checkpoint is named before the env is built
    earlier = _earlier_evaluation(out)
    kept = [] if args.figures else earlier["figures"]
    if progress and earlier["line"]:
        print(earlier["line"] + ("; its figures are kept (--no-figures)" if kept else ""), file=sys.stderr)
    return _Prepared(args, trained, run, out, earlier, kept)


def _agent_states(p: _Prepared):
    """(the agent states of every seed, the checkpoint's meta), restored for the trained agent."""
    from commq_mjx import training

    _, agent_t = training.build(p.trained)
    # the agent alone: the env state a checkpoint also holds may predate this code's env
    packed, meta = _restore(p.args.checkpoint, {"agent": training.agent_template(agent_t, p.trained.loop.num_seeds)},
                            p.args)
    return packed["agent"], meta


def evaluate(args: EvalArgs, trained: RunConfig | None = None, progress: bool = False) -> dict:
    """Evaluates every seed of the run; returns the mean over seeds with `per_seed` beside it.
    `progress`: lines on stderr (the evaluation it replaces, the compilation, a bar over the
    layout seeds), for the command."""
    from commq_mjx import training  # brax, MuJoCo and MJX: seconds of import that --help need not wait for

    p = _prepare(args, trained, progress)
    states, meta = _agent_states(p)
    env, agent = training.build(p.run)
    rollout = evaluation.make_rollout(env, agent, args.episodes, trajectories=args.figures)
    keys = [jax.random.PRNGKey(args.seed + j) for j in range(args.eval_seeds)]
    if progress:
        _compile(rollout, states, keys[0])
    bar = tqdm(total=len(keys), disable=not progress, unit="seed", desc="layout seeds", dynamic_ncols=True,
               file=sys.stderr)
    by_eval_seed = []
    try:
        for j, key in enumerate(keys):  # one program for every layout seed: `--seed S` alone gives seed S's figures
            got = cli.call_interruptibly(rollout, states, key)
            if j == 0:
                drawn = got  # the figures are of the first layout seed
            by_eval_seed.append(evaluation.summarize_seeds(env, *got[1:]))
            bar.update(1)
    finally:
        bar.close()
    result = _result(p, env, by_eval_seed, meta)
    _write(p, result, env, drawn, progress)
    return result


def evaluate_fused(args: list[EvalArgs], trained: list[RunConfig]) -> list[dict]:
    """The arms of one fused program (`fusion.fusable`: their configs differ in per-lane data
    alone) evaluated as one program, their seeds' lanes side by side, each lane in its arm's
    variant: one compilation and one rollout for all. Each arm's metrics.json is the one
    `evaluate` writes alone, the same numbers (no lane reads another). Every arm evaluates the same
    episodes and layout seeds without figures and without overrides, so its world is its training's.
    Every check (arguments, memory, output folders, checkpoints) comes before any rollout; each
    arm's folder is then swapped in when its own is complete, one arm after another."""
    from commq_mjx import training
    from commq_mjx.fusion import check_fusable, program_run
    from commq_mjx.stages.world_spec import variant_of

    if not args or len(args) != len(trained):
        raise ValueError(f"{len(args)} evaluations for {len(trained)} trained runs: allowed one for each, at least one")
    outs = [os.path.abspath(a.out or os.path.join(a.checkpoint, "eval")) for a in args]
    if len(set(outs)) != len(outs):
        raise ValueError(f"out={outs!r} is invalid for a fused evaluation: allowed one output folder per arm")
    first = args[0]
    for a in args:
        for name in ("episodes", "seed", "eval_seeds", "best", "step"):
            if getattr(a, name) != getattr(first, name):
                raise ValueError(f"{name}={getattr(a, name)!r} is invalid for a fused evaluation of {a.checkpoint}: "
                                 f"allowed the first arm's {getattr(first, name)!r}")
        if a.figures or a.overrides:
            raise ValueError(f"figures={a.figures!r}, overrides={a.overrides!r} are invalid for a fused evaluation: "
                             f"allowed no figures and no overrides (evaluate the arm alone)")
    try:  # the whole group, as training checks it: each arm against the first, and the program's pairs
        check_fusable(list(trained))
    except RunError as e:
        raise ValueError(f"trained={[t.learner.agent for t in trained]!r} is invalid for a fused evaluation: an arm's "
                         f"config differs from the first arm's in more than per-lane data ({e})") from None
    lanes = sum(t.loop.num_seeds for t in trained)
    try:  # the program's lanes together, in the program's env (its control the union of the arms')
        check_eval_memory(program_run(list(trained)), first.episodes, lanes, False, *devices.memory())
    except ValueError as e:
        raise MemoryError(f"the {len(args)} arms' {lanes} lanes together: {e}") from None
    preps = [_prepare(a, t, False) for a, t in zip(args, trained)]
    restored = [_agent_states(p) for p in preps]
    env, agent = training.build(program_run([p.run for p in preps]))
    states = jax.tree.map(lambda *x: jax.numpy.concatenate(x), *(s for s, _ in restored))
    variants = training.lane_variants(env, lanes, [variant_of(p.run.community, p.run.learner, p.run.control)
                                                   for p in preps for _ in range(p.trained.loop.num_seeds)])
    rollout = evaluation.make_rollout(env, agent, first.episodes, trajectories=False)
    by_arm: list[list] = [[] for _ in preps]
    for j in range(first.eval_seeds):
        _, traj, final = cli.call_interruptibly(rollout, states, jax.random.PRNGKey(first.seed + j), variants)
        lo = 0
        for i, p in enumerate(preps):
            hi = lo + p.trained.loop.num_seeds
            mine = jax.tree.map(lambda x, a=lo, b=hi: x[a:b], (traj, final))
            by_arm[i].append(evaluation.summarize_seeds(env, *mine))
            lo = hi
    results = []
    for p, got, (_, meta) in zip(preps, by_arm, restored):
        own_env, _ = training.build(p.run)  # its own lambda and control for the record
        result = _result(p, own_env, got, meta)
        _write(p, result, own_env, None)
        results.append(result)
    return results


def _result(p: _Prepared, env, by_eval_seed: list[list[dict]], meta: dict) -> dict:
    """metrics.json's record of an evaluation: the mean over seeds, `per_seed`, and (with
    several layout seeds) each one's mean and the 95 % interval over them."""
    args, run, trained, loop = p.args, p.run, p.trained, p.trained.loop
    per_seed = by_eval_seed[0]
    seeds = [loop.seed + k for k in range(loop.num_seeds)]
    overall = evaluation.mean_over_seeds(per_seed)
    more = {}
    if args.eval_seeds > 1:
        per_seed = [evaluation.mean_over_seeds([e[k] for e in by_eval_seed]) for k in range(len(seeds))]
        means = [evaluation.mean_over_seeds(e) for e in by_eval_seed]  # over training seeds, per layout seed
        overall = evaluation.mean_over_seeds(means)  # the mean the interval is of (a None left out alike)
        more = {"per_eval_seed": means, "interval_95": {name: _interval([m[name] for m in means])
                                                        for name in metrics.names("printed")}}
    result = {
        "agent": trained.learner.agent, "scenario": run.scenario.name, "train_scenario": trained.scenario.name,
        "num_robots": run.scenario.num_robots, "num_communities": run.scenario.num_communities,
        "lam": env.lam, "episodes": args.episodes, "eval_seed": args.seed,
        "eval_seeds": [args.seed + j for j in range(args.eval_seeds)], "train_seeds": seeds,
        "checkpoint_step": meta["step"], "best": args.best, "code_version": meta.get("code_version"),
        "device": str(jax.devices()[0]), "control": dataclasses.asdict(run.control),
        **overall, "per_seed": per_seed, **more, **learning_summary(args.checkpoint),
        "curves_note": curves_note(trained, run),
    }
    # which evaluation drew the figures beside this metrics.json: this one, or the earlier one kept
    drew = {k: result[k] for k in ("checkpoint_step", "best", "eval_seed", "episodes", "scenario")}
    result["figures"] = ({"files": list(FIGURES), "of": drew} if args.figures else
                         {"files": p.kept, "of": p.earlier["figures_of"]} if p.kept else None)
    return result


def _write(p: _Prepared, result: dict, env, drawn, progress: bool = False) -> None:
    """metrics.json (and with figures, of `drawn` = the first layout seed's (first, traj,
    final)) into a temporary folder beside `out`, swapped in when complete."""
    out = p.out
    parent = os.path.dirname(os.path.abspath(out))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".eval-", dir=parent)
    try:
        os.chmod(tmp, 0o755)
        with open(os.path.join(tmp, "metrics.json"), "w") as f:
            json.dump(result, f, indent=1, allow_nan=False, default=lambda x: None)
        if p.args.figures:
            from commq_mjx.experiment import figures  # matplotlib: seconds of import, for the figures alone

            if progress:
                print("drawing the figures and the animation...", file=sys.stderr, flush=True)
            one = lambda tree: jax.tree.map(lambda x: x[0], tree)
            figures.draw_all(env, *(one(x) for x in drawn), result, tmp)
        for name in p.kept:  # linked, not moved: the earlier folder stays whole until the swap
            _link_or_copy(os.path.join(out, name), os.path.join(tmp, name))
        swap_in(tmp, out)  # over an earlier evaluation at most: check_output_dir allowed nothing else
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _compile(rollout, agent_states, key) -> None:
    """Compiles the rollout on a line of its own (seconds to minutes, with no other sign of life)."""
    print("compiling the evaluation (once per command)...", end="", flush=True, file=sys.stderr)
    t0, done = time.perf_counter(), False
    try:
        cli.call_interruptibly(rollout.compile, agent_states, key)
        done = True
    finally:
        print(f" {time.perf_counter() - t0:.1f} s" if done else "", file=sys.stderr)


def _earlier_evaluation(out: str) -> dict:
    """What the folder `out` holds of an earlier evaluation: the line saying it is replaced (None
    if there is none), its figures and which evaluation drew them."""
    if not os.path.isdir(out) or not os.listdir(out):
        return {"line": None, "figures": [], "figures_of": None}
    figs = [f for f in FIGURES if os.path.isfile(os.path.join(out, f))]
    try:
        with open(os.path.join(out, "metrics.json")) as f:
            old = json.load(f)
        seeds = old.get("eval_seeds") or [old["eval_seed"]]
        what = (f"checkpoint step {old['checkpoint_step']}{' (best)' if old.get('best') else ''}, "
                f"{_count(old['episodes'], 'episode')} x {_count(len(seeds), 'layout seed')} from "
                f"{seeds[0]}")
        drew = old["figures"]["of"] if isinstance(old.get("figures"), dict) else {
            k: old.get(k) for k in ("checkpoint_step", "best", "eval_seed", "episodes", "scenario")}
    except (OSError, ValueError, KeyError, TypeError):
        what, drew = "unreadable metrics.json", None
    return {"line": f"replacing the earlier evaluation in {out} ({what})", "figures": figs, "figures_of": drew}


def _count(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def result_table(result: dict) -> str:
    """The evaluation as a short table: per metric the table prints (`metrics.METRICS`), its
    value, its 95 % interval over the layout seeds where there are several, its unit and the
    episodes it is over; a line above says what was evaluated and one below what the numbers are."""
    intervals = result.get("interval_95", {})
    n_eval, n_train = len(result["eval_seeds"]), len(result["train_seeds"])
    episodes = str(result["episodes"] * n_eval * n_train)
    num = lambda v: "n/a" if v is None else format(v, ".3g")
    rows = [("metric", "value", "95 % interval", "unit", "episodes")]
    for m in metrics.shown_in("printed"):
        low, high = intervals.get(m.name) or (None, None)
        rows.append((m.label, num(result.get(m.name)), "" if low is None or high is None else
                     f"[{num(low)}, {num(high)}]", m.unit, episodes))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    just = (str.ljust, str.rjust, str.ljust, str.ljust, str.rjust)
    lines = ["  ".join(j(c, w) for j, c, w in zip(just, r, widths)).rstrip() for r in rows]
    step = f"checkpoint step {result['checkpoint_step']}{' (best)' if result.get('best') else ''}"
    head = (f"{result['agent']}, {step}, on {result['scenario']} ({result['num_robots']} robots, "
            f"{result['num_communities']} communities): {_count(result['episodes'], 'greedy episode')} x "
            f"{_count(n_eval, 'layout seed')} from {result['eval_seeds'][0]} x {_count(n_train, 'training seed')}")
    if n_eval > 1:
        foot = f"value: the mean over the {n_eval} layout seeds; interval: 95 % bootstrap over them"
    else:
        foot = "one layout seed: no interval (--eval-seeds K gives the mean over K with its 95 % interval)"
    return "\n".join([head, *lines, foot] + ([result["curves_note"]] if result.get("curves_note") else []))


def _interval(values: list) -> list:
    """The 95 % bootstrap interval of the mean of `values` over layout seeds; [None, None] with
    fewer than two values (one value is no interval)."""
    return statistics.summarize(values)["ci95"] if sum(v is not None for v in values) >= 2 else [None, None]


def _restore(run_dir: str, template, args: EvalArgs):
    """(state, meta) of the checkpoint `args` name, restored into `template`; with no template,
    only its files are checked."""
    try:
        with RunCheckpoints(run_dir, create=False) as ck:
            if template is None:
                return ck.verify(args.step, args.best)
            return ck.restore(template, step=args.step, best=args.best, partial=True, verified=True)
    except DamagedCheckpoint as e:
        some = e.latest[-1] if e.latest else "N"
        raise e.with_hint(f"evaluate an intact one with --step {some} (of latest/) or --best") from None
