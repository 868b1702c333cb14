"""`bench train`: training throughput (act, env step, update, resets) against the env step of the
same worlds, with stages switched off one at a time to show where the time goes."""

from __future__ import annotations

import dataclasses
from typing import Literal, Optional

import jax

from commq_mjx import agents, training
from commq_mjx.benchmarks.env_step import bench_env_step
from commq_mjx.benchmarks.timing import timeit
from commq_mjx.config import RunConfig, resolve, validate

Learning = Literal[agents.learning_aliases()]  # type: ignore[valid-type]


TRAIN_VARIANTS = {
    # name: (learner update on, reset mode, env metrics reduced per step)
    "train": (True, "pool", True),
    "no update": (False, "pool", True),
    "no env metrics": (True, "pool", False),
    "reset every step (cond)": (True, "cond", True),
}


@dataclasses.dataclass(frozen=True)
class TrainBench:
    """Training throughput and the update's share of a step."""

    batch: tuple[int, ...] = (4096,)
    """Worlds per training chunk."""
    robots: int = 30
    """Robots per world."""
    steps: int = 100
    """Steps per timed chunk."""
    repeats: int = 3
    """Timed calls (the median is reported)."""
    agents: tuple[Learning, ...] = ("community", "dqn", "pqn", "ippo")  # type: ignore[valid-type]
    """Learners to time (each at its own rollout length; steps must be a multiple of it)."""
    update_fraction: tuple[float, ...] = (1.0,)
    """DQN only: learner.dqn.update_fraction of each row (the share of worlds a gradient step reads)."""
    variants: tuple[Literal[tuple(TRAIN_VARIANTS)], ...] = ("train", "no update")  # type: ignore[valid-type]
    """Stages switched off one at a time (the first is the reference). Each variant compiles its own
    chunk (compile times: docs/BENCHMARKS.md, "Training throughput"), so the default times the
    update's share alone and fits a few-minute device call; every variant: `--variants` with all
    four names."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def train_run(agent_name: str, robots: int, worlds: int, steps: int, **more):
    name, state = agents.aliases()[agent_name]
    return validate(RunConfig().replace(**{
        "learner.name": name, "learner.state": state, "scenario.num_robots": robots, "loop.num_worlds": worlds,
        "loop.steps": steps, "loop.chunk": steps, "loop.checkpoint_every": steps, **more}))


def _train_settings(args):
    """(alias, batch, overrides, row name) of every row the training benchmark times."""
    for agent_name in args.agents:
        field = agents.spec(agents.aliases()[agent_name][0]).update_fraction  # None: it updates every world
        for frac in args.update_fraction if field else (1.0,):
            more = {field: frac} if field else {}
            name = f"train {agent_name}" + (f" (update {frac:g} of the worlds)" if frac != 1.0 else "")
            for b in args.batch:
                yield agent_name, b, more, name


def bench_train(args, rows: list[dict] | None = None) -> list[dict]:
    """Training throughput (act + env step + update + resets) against the honest env step of the
    same worlds, with stages switched off one at a time to show where the time goes."""
    rows = [] if rows is None else rows  # the caller's list: the rows finished so far survive an interrupt
    for agent_name, b, more, name in _train_settings(args):
        run = resolve(train_run(agent_name, args.robots, b, args.steps, **more))
        env, agent = training.build(run)
        env_rate = bench_env_step(env, b, args.steps, args.repeats, "all")["decisions_per_s"]
        res = {}
        print(f"{name} B={b} N={args.robots}: timing {len(args.variants)} variants", flush=True)
        for what in args.variants:
            update_on, reset, env_metrics = TRAIN_VARIANTS[what]
            ag = agent if update_on else agent._replace(update=lambda ts, tr: (ts, {}))
            carry = training.shard_carry(training.init_carry(env, ag, b, training.seed_keys(0, 1)),
                                         training.make_mesh(1, b))
            chunk = jax.jit(training.make_chunk(env, ag, b, args.steps, rollout_steps=run.loop.rollout_steps,
                                                reset=reset, metrics=env_metrics))
            compile_s, run_s, _ = timeit(lambda c, chunk=chunk: chunk(c)[1], carry, repeats=args.repeats)
            res[what] = {"compile_s": compile_s, "run_s": run_s,
                         "transitions_per_s": b * args.robots * args.steps / run_s}
        full = res[args.variants[0]]
        row = {"what": name, "layout": env.scenario.mjx_layout, "contact_mode":
               env.scenario.contact_mode, "batch": b, "robots": args.robots, "steps": args.steps,
               "decisions_per_s": full["transitions_per_s"], "compile_s": full["compile_s"],
               "env_decisions_per_s": env_rate, "ratio_to_env": full["transitions_per_s"] / env_rate,
               "variants": {k: {**v, "share_of_train_step": 1.0 - v["run_s"] / full["run_s"]}
                            for k, v in res.items()}}
        if "no update" in res:
            row["update_share"] = row["variants"]["no update"]["share_of_train_step"]
        rows.append(row)
        print(f"{name:12s} B={b:6d} N={args.robots:3d} {row['decisions_per_s'] / 1e6:9.3f} M "
              f"transitions/s = {row['ratio_to_env']:.2f} x the env step ({env_rate / 1e6:.3f} M, every leaf read)",
              flush=True)
        for k, v in row["variants"].items():
            if k != args.variants[0]:
                print(f"    {k:26s} {v['transitions_per_s'] / 1e6:9.3f} M/s  (time {v['run_s'] / full['run_s']:.2f} x "
                      f"the training step's)", flush=True)
    return rows
