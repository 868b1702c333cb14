"""Evaluate a trained run: `python -m eval.evaluate RUN_DIR [--episodes 8 --scenario NAME --seed S]`.

Restores the run's latest (or best) checkpoint, runs greedy episodes from fresh random layouts,
and writes `metrics.json` plus figures to RUN_DIR/eval/ (or --out). The checkpoint is only read;
outputs are written to a temporary folder and moved into place when complete.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import tempfile
from typing import Literal, Optional

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """Evaluate a checkpoint with greedy episodes."""

    checkpoint: tyro.conf.Positional[str]
    """A run directory written by `python -m train.train`."""
    episodes: int = 8
    """Greedy episodes, run in parallel from fresh random layouts."""
    scenario: Optional[Literal["formation", "crossing", "dense"]] = None
    """Evaluate on another scenario than the one trained on (same robots and communities)."""
    seed: int = 12345
    """Seed of the evaluation layouts (training never used it)."""
    device: Literal["cpu", "gpu"] = "cpu"
    """Where to run."""
    out: Optional[str] = None
    """Output folder; default RUN_DIR/eval."""
    best: bool = False
    """Restore the best checkpoint instead of the latest."""
    figures: bool = True
    """Draw the figures and the animation."""
    formation_blend: Optional[float] = None
    """Override the run's formation-term weight in [0, 1] (default: as trained)."""
    safety_filter: Optional[bool] = None
    """Switch the safety filter on or off (default: as trained)."""
    exchange: Optional[bool] = None
    """Switch the exchange of community aggregates on or off (default: as trained)."""

    def validate(self) -> None:
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise ValueError(f"episodes={self.episodes!r} is invalid: allowed an integer >= 1")

    def control_overrides(self) -> dict:
        names = ("formation_blend", "safety_filter", "exchange")
        return {k: getattr(self, k) for k in names if getattr(self, k) is not None}


class EvalError(RuntimeError):
    pass


def rollout(env, agent, agent_state, episodes: int, seed: int):
    """Greedy episodes in parallel; returns per-step arrays (T, E, ...) and the final info."""
    import jax
    import jax.numpy as jnp

    vreset, vstep = jax.vmap(env.reset), jax.vmap(env.step)
    steps = env.scenario.episode_steps

    @jax.jit
    def run(key):
        s0 = vreset(jax.random.split(key, episodes))

        def body(s, _):
            a = agent.act(agent_state, s, key, True)
            n = vstep(s, a)
            running = s.done == 0  # the step belongs to the episode (it had not ended before)
            return n, {"pos": n.info["pos"], "heading": n.info["heading"], "metrics": n.metrics,
                       "reward": n.reward, "running": running}

        sT, traj = jax.lax.scan(body, s0, None, length=steps)
        first = {"pos": s0.info["pos"], "heading": s0.info["heading"]}
        return first, traj, {k: sT.info[k] for k in ("arrived", "arrival_step", "path_length", "start_pos",
                                                      "goal", "task_labels")}

    out = run(jax.random.PRNGKey(seed))
    return jax.tree.map(np.asarray, out)


def summarize(env, first, traj, final) -> dict:
    from commq_mjx import metrics as M

    cfg = env.scenario
    labels = final["task_labels"][0]
    run = traj["running"].astype(float)  # (T, E)
    m = traj["metrics"]
    robot_steps = run.sum() * cfg.num_robots
    wsum = lambda k: float((m[k] * run).sum())
    succ = M.community_success(final["arrived"], labels, cfg.num_communities)
    ctime = M.completion_times(final["arrival_step"], labels, cfg.num_communities, cfg.decision_dt)
    eff = M.path_efficiency(final["start_pos"], final["goal"], final["path_length"], final["arrived"],
                            cfg.goal_radius)
    min_sep = np.where(run > 0, m["env/min_separation"], np.inf).min(axis=0)  # (E,)
    e = run.shape[1]
    nanmean = lambda x: float(np.nanmean(x)) if np.isfinite(x).any() else None
    return {
        "success_rate": float(succ.mean()),
        "robot_arrival_rate": float(np.asarray(final["arrived"]).mean()),
        "completion_time": nanmean(np.where(succ, ctime, np.nan)),
        "path_length": float(np.mean(final["path_length"])),
        "path_efficiency": nanmean(eff),
        "formation_error": wsum("env/formation_error") / run.sum(),
        "conflict_rate": 1000.0 * wsum("env/conflict_onsets") / robot_steps,
        "conflict_steps_per_1000": 1000.0 * wsum("env/conflicts") / robot_steps,
        "collisions": wsum("env/collisions") / e,
        "obstacle_contacts": (wsum("env/obstacle_contacts") + wsum("env/wall_contacts")) / e,
        "min_separation": float(min_sep.mean()),
        "min_separation_overall": float(min_sep.min()),
        "episode_return": float((traj["reward"] * run).sum() / e),
        # r_ind alone: the part of the reward both methods optimise, so it compares them fairly
        "individual_return": wsum("reward/individual") / e,
        "messages_per_step": wsum("env/messages_community") / run.sum(),
        "messages_per_step_all_neighbours": wsum("env/messages_all_neighbours") / run.sum(),
        "messages_per_step_all_to_all": wsum("env/messages_all_to_all") / run.sum(),
        "episode_steps": float(run.sum(axis=0).mean()),
    }


def learning_summary(run_dir: str) -> dict:
    from commq_mjx import metrics as M

    path = os.path.join(run_dir, "metrics.jsonl")
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    steps = [r["train/env_steps"] for r in rows]
    ret = [r.get("train/episode_return") for r in rows]
    return {"steps_to_convergence": M.steps_to_convergence(ret, steps),
            "learning_curve": {"env_steps": steps, "episode_return": ret,
                               "mean_reward": [r["train/mean_reward"] for r in rows],
                               "individual_reward": [r.get("reward/individual") for r in rows]}}


def evaluate(args: EvalArgs) -> dict:
    import jax

    args.validate()
    from commq_mjx import training
    from commq_mjx.checkpoint import CheckpointError, RunCheckpoints
    from commq_mjx.experiment import args_from_dict, build

    run_dir = args.checkpoint
    if not os.path.isdir(run_dir):
        raise EvalError(f"no run directory at {run_dir!r}")
    try:
        ck = RunCheckpoints(run_dir, create=False)
        meta = ck.read_meta(best=args.best)
        targs = args_from_dict(meta["train_args"])
    except (CheckpointError, KeyError, TypeError, ValueError) as e:
        raise EvalError(f"{run_dir!r} is not a readable run: {e}") from e
    env, agent = build(targs)
    template = training.to_host(training.pack(training.init_carry(env, agent, targs.num_worlds, jax.random.PRNGKey(0))))
    packed, meta = ck.restore(template, best=args.best)
    ck.close()
    scenario = env.scenario
    if args.scenario and args.scenario != targs.scenario:
        scenario = dataclasses.replace(env.scenario, scenario=args.scenario)
    control = dataclasses.replace(env.control, **args.control_overrides())
    if scenario != env.scenario or control != env.control:
        control.check_against(scenario)
        env, agent = build(targs, scenario, control)
    first, traj, final = rollout(env, agent, packed["agent"], args.episodes, args.seed)
    result = {
        "agent": targs.agent, "scenario": env.scenario.scenario, "train_scenario": targs.scenario,
        "num_robots": env.scenario.num_robots, "num_communities": env.scenario.num_communities,
        "lam": env.community.effective_lam, "episodes": args.episodes, "eval_seed": args.seed,
        "train_seed": targs.seed, "checkpoint_step": meta["step"], "best": args.best,
        "code_version": meta.get("code_version"), "device": str(jax.devices()[0]),
        "control": training.config_dict(env.control),
        **summarize(env, first, traj, final), **learning_summary(run_dir),
    }
    out = args.out or os.path.join(run_dir, "eval")
    parent = os.path.dirname(os.path.abspath(out))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".eval-", dir=parent)
    try:
        with open(os.path.join(tmp, "metrics.json"), "w") as f:
            json.dump(result, f, indent=1, allow_nan=False, default=lambda x: None)
        if args.figures:
            from eval import figures

            figures.draw_all(env, first, traj, final, result, tmp)
        if os.path.exists(out):
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def main(argv=None) -> int:
    args = tyro.cli(EvalArgs, args=argv)
    try:
        args.validate()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.device == "cpu":
        os.environ["JAX_PLATFORMS"] = "cpu"
    from commq_mjx.checkpoint import CheckpointError

    try:
        result = evaluate(args)
    except (EvalError, CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    keys = ("success_rate", "completion_time", "path_efficiency", "formation_error", "conflict_rate",
            "collisions", "min_separation", "episode_return", "messages_per_step")
    print(json.dumps({k: result[k] for k in keys}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
