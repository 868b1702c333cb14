"""A training run's logs beside its checkpoints: the checkpoint metadata, the JSON lines of
metrics.jsonl and curve.jsonl, the greedy evaluations on held-out layouts, TensorBoard events."""

from __future__ import annotations

import json
import math
import os
import time

import jax

from commq_mjx import cli, evaluation
from commq_mjx import metrics as M
from commq_mjx.config import RunConfig, identity
from commq_mjx.runs import FORMAT
from commq_mjx.version import code_version


def meta(run: RunConfig, env, agent, metrics: list[dict]) -> dict:
    return {
        "format": FORMAT, "code_version": code_version(), "agent": run.learner.agent, "run": identity(run),
        "episode_steps": env.episode_steps,
        "num_seeds": run.loop.num_seeds, "num_states": env.num_states, "num_actions": env.num_actions,
        "observation_size": env.observation_size, "learner": agent.describe,
        "devices": [str(d) for d in jax.devices()], "metrics": metrics,
    }


def finite(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def json_line(row: dict) -> str:
    return json.dumps({a: finite(b) for a, b in row.items()}) + "\n"


class GreedyCurve:
    """Greedy evaluations of every lane on the same held-out layouts, every `eval_every` steps,
    before the first step and at the last: one row per (step, seed), which the trainer writes to
    the curve.jsonl of the lane's arm. One program evaluates every lane, each in its arm's variant."""

    def __init__(self, env, agent, run: RunConfig, variants, started: float, launched: float):
        self.loop, self.env, self.variants, self.started, self.launched = run.loop, env, variants, started, launched
        self.on = run.loop.eval_every > 0
        if self.on:
            self.rollout = evaluation.make_rollout(env, agent, run.loop.eval_episodes, trajectories=False)
            self.key = jax.random.PRNGKey(run.loop.eval_layout_seed)

    def due(self, steps: int) -> bool:
        # the last step too: a run shorter than eval_every would end on the untrained policy's score
        return self.on and (steps % self.loop.eval_every == 0 or steps >= self.loop.steps)

    def __call__(self, agent_states, steps: int, seeds: list[int]) -> list[dict]:
        """One row per lane, `seeds` naming each lane's seed."""
        _, traj, final = cli.call_interruptibly(self.rollout, agent_states, self.key, self.variants)
        now = time.perf_counter()
        wall, since_launch = now - self.started, now - self.launched  # compilation included
        return [{"train/env_steps": steps, "seed": seed, **{f"eval/{k}": one[k] for k in M.names("curve")},
                 "time/wall_s": wall, "time/since_launch_s": since_launch}
                for seed, one in zip(seeds, evaluation.summarize_seeds(self.env, traj, final))]


class TensorBoard:
    """One event file per seed under RUN_DIR/tb/ (tensorboardX), written at each chunk."""

    def __init__(self, run_dir: str, seeds: list[int], on: bool):
        self.writers = {}
        if on:
            from tensorboardX import SummaryWriter

            for s in seeds:
                self.writers[s] = SummaryWriter(os.path.join(run_dir, "tb", f"seed{s}"))

    def write(self, seed: int, row: dict, step: int) -> None:
        w = self.writers.get(seed)
        if w is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and k != "seed" and math.isfinite(v):
                    w.add_scalar(k, v, step)

    def close(self) -> None:
        for w in self.writers.values():
            w.close()
