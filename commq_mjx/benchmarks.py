"""Benchmarks (not tests): what `python -m bench env|train|control|scaling|solution` measures.

Robot-decisions/s = worlds x robots x steps / wall time of a jitted `lax.scan` of vmapped steps,
timed after a warm-up call (compile time reported apart); the median of `repeats` runs.
`train` times the whole training chunk (act, env step, update, resets) and the same chunk with
the update removed; their ratio gives the update's share of a training step. `control` times
the env step with the safety filter and the formation term on and off; the filter's cost is
1 - t(off) / t(on). Each benchmark's parameters are one frozen dataclass below (the bench
command line is generated from them); `run(params)` measures and returns the rows.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
from typing import Callable, Literal, Optional

from commq_mjx._mjx import mjx  # first: quiets MJX's import
import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import agents, control
from commq_mjx.config import (CONTACT_MODES, MJX_LAYOUTS, NEIGHBOR_MODES, ControlConfig, RunConfig, ScenarioConfig,
                              resolve)
from commq_mjx.env import CommqNavEnv, env_from_run

Alias = Literal[tuple(agents.aliases())]  # type: ignore[valid-type]
Learning = Literal[agents.learning_aliases()]  # type: ignore[valid-type]

TRAIN_VARIANTS = {
    # name: (learner update on, reset mode, env metrics reduced per step)
    "train": (True, "pool", True),
    "no update": (False, "pool", True),
    "no env metrics": (True, "pool", False),
    "reset every step (cond)": (True, "cond", True),
}


@dataclasses.dataclass(frozen=True)
class EnvBench:
    """Env step throughput (robot-decisions/s), against the bare mjx.step and JaxMARL's MPE."""

    batch: tuple[int, ...] = (1024, 4096, 16384)
    """Worlds stepped at once."""
    robots: tuple[int, ...] = (30,)
    """Robots per world."""
    robots_total: Optional[int] = None
    """Equal robots in total instead of equal worlds: each robot count N steps robots_total // N
    worlds (--batch is then unused), so that per-robot rates at different N compare the same
    work (how the `scenario.neighbors auto` crossover is measured)."""
    steps: int = 100
    """Steps per timed call."""
    repeats: int = 3
    """Timed calls (the median is reported)."""
    contacts: tuple[Literal[CONTACT_MODES], ...] = ("none", "obstacles")  # type: ignore[valid-type]
    """scenario.contact_mode of each setting."""
    layouts: tuple[Literal[MJX_LAYOUTS], ...] = ("per_robot",)  # type: ignore[valid-type]
    """scenario.mjx_layout of each setting."""
    filter: tuple[Literal["off", "on"], ...] = ("off",)
    """The safety filter off and/or on."""
    neighbors: tuple[Literal[NEIGHBOR_MODES], ...] = ("all_pairs",)  # type: ignore[valid-type]
    """How pairwise quantities find pairs (scenario.neighbors)."""
    consume: tuple[Literal["all", "obs"], ...] = ("all", "obs")
    """all: every leaf of every step is read (honest); obs: obs and reward only."""
    raw: bool = True
    """Also time the bare mjx.step rows (--no-raw skips them)."""
    interleave: bool = False
    """Compile every env setting first, then time them in rounds (steadier on a shared machine;
    env.step rows only)."""
    jaxmarl: bool = True
    """Also time the JaxMARL peer row (--no-jaxmarl skips it)."""
    out: Optional[str] = None
    """Write the result as JSON here."""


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
    chunk (about 30 s on an H100), so the default times the update's share alone and fits a
    few-minute device call; every variant: `--variants` with all four names."""
    out: Optional[str] = None
    """Write the result as JSON here."""


@dataclasses.dataclass(frozen=True)
class ControlBench:
    """Cost of the safety filter and the formation term."""

    batch: tuple[int, ...] = (4096,)
    """Worlds stepped at once."""
    robots: tuple[int, ...] = (30, 100)
    """Robots per world."""
    steps: int = 100
    """Steps per timed call."""
    repeats: int = 3
    """Timed calls (the median is reported)."""
    out: Optional[str] = None
    """Write the result as JSON here."""


@dataclasses.dataclass(frozen=True)
class ScalingBench:
    """Training throughput over 1, 2, 4, 8 devices (weak and strong)."""

    devices: tuple[int, ...] = (1, 2, 4, 8)
    """Device counts (those beyond the visible devices are skipped)."""
    worlds_per_device: int = 4096
    """Worlds per device (weak scaling; strong scaling keeps the largest count's total)."""
    robots: int = 30
    """Robots per world."""
    steps: int = 100
    """Steps per timed chunk."""
    repeats: int = 3
    """Timed calls (the median is reported)."""
    agents: tuple[Alias, ...] = ("community", "dqn")  # type: ignore[valid-type]
    """Learners to time."""
    out: Optional[str] = None
    """Write the result as JSON here."""


@dataclasses.dataclass(frozen=True)
class SolutionBench:
    """Wall clock until the greedy success of one arm reaches a target."""

    arm: str = "dqn-system"
    """An arm of `commq_mjx.experiments.ARMS` (default: the community DQN system)."""
    robots: int = 40
    """Robots per world."""
    communities: int = 5
    """Communities."""
    lam: float = 0.6
    """community.lam."""
    seeds: int = 10
    """Seeds trained in one program."""
    worlds: int = 1024
    """Worlds per seed."""
    steps: int = 10000
    """Training steps."""
    eval_every: int = 500
    """Steps between greedy evaluations."""
    eval_episodes: int = 8
    """Greedy episodes per evaluation."""
    target: float = 0.95
    """The mean greedy success that counts as a solution."""
    out: Optional[str] = None
    """Write the result as JSON here."""


def _device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')} x{jax.device_count()}"


_LAST_CPU_S = [float("nan")]  # process CPU seconds of the fastest timed call of the last `_timeit`


def _timeit(fn, *args, repeats: int = 3):
    """(compile s, median wall s of `repeats` calls, output); the least process CPU time of those
    calls goes to _LAST_CPU_S (on a shared machine it moves less than the wall clock)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    times.sort()
    _LAST_CPU_S[0] = min(cpu)
    return compile_s, times[len(times) // 2], out


def _checksum(tree) -> jax.Array:
    """One float from every leaf of a (batched) pytree, so that nothing computed is dead code."""
    return sum(jnp.sum(jnp.asarray(x, jnp.float32)) for x in jax.tree.leaves(tree))


def bench_env_step(env: CommqNavEnv, batch: int, steps: int, repeats: int, consume: str = "all") -> dict:
    """`consume`: 'all' reads every leaf of every step's state (obs, reward, done, metrics, the
    whole World) into a checksum, so XLA cannot drop any of it; 'obs' reads only obs and reward
    (the earlier form, which lets XLA drop every metric and info leaf nothing reads)."""
    rollout, state = _env_rollout(env, batch, steps, consume)
    compile_s, run_s, _ = _timeit(rollout, state, repeats=repeats)
    n = env.num_robots
    return {"compile_s": compile_s, "run_s": run_s, "decisions_per_s": batch * n * steps / run_s,
            "cpu_s": _LAST_CPU_S[0], "decisions_per_cpu_s": batch * n * steps / _LAST_CPU_S[0]}


def _env_rollout(env: CommqNavEnv, batch: int, steps: int, consume: str):
    """The jitted rollout `bench_env_step` times, and its start state."""
    n = env.num_robots
    keys = jax.random.split(jax.random.PRNGKey(1), batch)
    state = jax.jit(jax.vmap(env.reset))(keys)
    step = jax.vmap(env.step)
    base = (jnp.arange(batch)[:, None] * 7 + jnp.arange(n)[None, :] * 3).astype(jnp.int32)

    @jax.jit
    def rollout(state):
        def body(s, t):
            a = jnp.mod(base + t, control.NUM_ACTIONS)
            s = step(s, a)
            if consume == "all":
                return s, _checksum((s.obs, s.reward, s.done, s.metrics, s.info))
            return s, jnp.sum(s.reward)
        s, r = jax.lax.scan(body, state, jnp.arange(steps))
        return s.obs, r

    return rollout, state


def bench_env_interleaved(jobs: list[tuple[dict, CommqNavEnv]], steps: int, repeats: int) -> list[dict]:
    """`bench_env_step` for several settings at once: all compiled first, then timed in
    `repeats` rounds, one call of each per round, so that a shared machine's load falls on every
    setting alike. Rate: the median call (and, as `*_best`, the fastest one)."""
    ready = []
    for meta, env in jobs:
        rollout, state = _env_rollout(env, meta["batch"], steps, meta["consume"])
        t0 = time.perf_counter()
        jax.block_until_ready(rollout(state))
        ready.append((meta, rollout, state, time.perf_counter() - t0))
        print(f"compiled N={meta['robots']} filter {meta['filter']} {meta['neighbors']} in {ready[-1][3]:.1f} s",
              flush=True)
    wall, cpu = [[] for _ in ready], [[] for _ in ready]
    for _ in range(repeats):
        for k, (_, rollout, state, _) in enumerate(ready):
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(rollout(state))
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    out = []
    for (meta, _, _, compile_s), w, c in zip(ready, wall, cpu):
        work = meta["batch"] * meta["robots"] * steps
        out.append({**meta, "compile_s": compile_s, "run_s": float(np.median(w)), "decisions_per_s": work / np.median(w),
                    "decisions_per_s_best": work / min(w), "cpu_s": min(c), "decisions_per_cpu_s": work / min(c),
                    "run_s_rounds": w})
    return out


def bench_jaxmarl(robots: int, batch: int, steps: int, repeats: int) -> dict | None:
    """JaxMARL's MPE simple_spread with `robots` agents, its obs, reward and done consumed the same
    way; None when jaxmarl is not installed (the `bench` extra)."""
    try:
        import jaxmarl
    except ImportError:
        return None
    env = jaxmarl.make("MPE_simple_spread_v3", num_agents=robots, num_landmarks=robots)
    keys = jax.random.split(jax.random.PRNGKey(1), batch)
    obs, state = jax.vmap(env.reset)(keys)
    agents = env.agents

    @jax.jit
    def rollout(state):
        def body(c, t):
            st, key = c
            key, k = jax.random.split(key)
            acts = {a: jax.random.randint(jax.random.fold_in(k, i), (batch,), 0, 5) for i, a in enumerate(agents)}
            obs, st, rew, done, _ = jax.vmap(env.step)(jax.random.split(k, batch), st, acts)
            return (st, key), _checksum((obs, rew, done))
        (st, _), r = jax.lax.scan(body, (state, jax.random.PRNGKey(2)), jnp.arange(steps))
        return r

    compile_s, run_s, _ = _timeit(rollout, state, repeats=repeats)
    return {"compile_s": compile_s, "run_s": run_s, "decisions_per_s": batch * robots * steps / run_s}


def bench_raw_mjx(env: CommqNavEnv, batch: int, steps: int, repeats: int) -> dict:
    """The bare `mjx.step` of the same model(s): the physics ceiling the env step is held against."""
    n = env.num_robots
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), env.mjx_data0)
    per_robot = env.scenario.mjx_layout == "per_robot"
    one = jax.vmap(mjx.step, in_axes=(None, 0)) if per_robot else mjx.step
    step = jax.vmap(one, in_axes=(None, 0))

    @jax.jit
    def rollout(data):
        def body(d, _):
            d = d.replace(ctrl=jnp.ones_like(d.ctrl) * 0.5)
            return step(env.mjx_model, d), None
        d, _ = jax.lax.scan(body, data, None, length=steps)
        return d.qpos

    compile_s, run_s, _ = _timeit(rollout, data, repeats=repeats)
    return {"compile_s": compile_s, "run_s": run_s, "decisions_per_s": batch * n * steps / run_s}


def _scenario(robots: int, **kw) -> ScenarioConfig:
    """The default crossing at this robot count; beyond 40 robots 5 communities (the arena and
    regions grow with the robot count, ScenarioConfig's defaults)."""
    return ScenarioConfig(num_robots=robots, num_communities=3 if robots <= 30 else 5, **kw)


def env_batches(args, robots: int) -> tuple[int, ...]:
    """The world counts the env benchmark times at `robots` per world: --batch, or with
    --robots-total the worlds that hold that many robots in all (robots_total // robots)."""
    if args.robots_total is None:
        return args.batch
    if args.robots_total < robots:
        raise ValueError(f"robots_total={args.robots_total} is invalid: allowed >= every --robots value ({robots})")
    return (args.robots_total // robots,)


def _env_settings(args):
    """Every (robots, layout, contacts, filter, neighbours) the env benchmark times."""
    for robots in args.robots:
        for layout in args.layouts:
            for contact in args.contacts:
                for filt in args.filter:
                    for pairs in args.neighbors:
                        yield robots, layout, contact, filt, pairs


def run_env(args) -> list[dict]:
    for robots in args.robots:  # refused before any work
        env_batches(args, robots)
    rows = _run_env_interleaved(args) if args.interleave else []
    for robots, layout, contact, filt, pairs in ([] if args.interleave else _env_settings(args)):
        cfg = _scenario(robots, contact_mode=contact, mjx_layout=layout, neighbors=pairs)
        env = env_from_run(RunConfig(), cfg, control=ControlConfig(safety_filter=filt == "on"))
        for b in env_batches(args, robots):
            jobs = [(f"env.step (consume {c})", lambda e, bb, c=c: bench_env_step(e, bb, args.steps, args.repeats, c))
                    for c in args.consume]
            if args.raw and filt == "off" and pairs == args.neighbors[0]:
                jobs.append(("raw mjx.step", lambda e, bb: bench_raw_mjx(e, bb, args.steps, args.repeats)))
            for what, fn in jobs:
                r = fn(env, b)
                row = {"what": what, "layout": layout, "contact_mode": contact, "filter": filt,
                       "neighbors": pairs if what.startswith("env") else "-", "batch": b, "robots": robots,
                       "robots_total": args.robots_total, "steps": args.steps, **r}
                rows.append(row)
                print(f"{what:22s} {layout:9s} {contact:9s} filter {filt:3s} {pairs:9s} B={b:6d} N={robots:4d} "
                      f"{r['decisions_per_s'] / 1e6:9.3f} M dec/s  compile {r['compile_s']:6.1f} s", flush=True)
    _print_scaling(rows)
    if args.jaxmarl and not args.interleave:
        for b in args.batch:
            r = bench_jaxmarl(30, b, args.steps, args.repeats)
            row = {"what": "JaxMARL MPE_simple_spread_v3 (consume all)", "layout": "-", "contact_mode": "-",
                   "filter": "-", "batch": b, "robots": 30, "steps": args.steps}
            if r is None:
                print("JaxMARL peer row: missing (jaxmarl is not installed; pip install '.[bench]')", flush=True)
                row.update(missing="jaxmarl not installed", decisions_per_s=float("nan"), compile_s=float("nan"))
            else:
                row.update(r)
                print(f"JaxMARL simple_spread N=30 B={b} {r['decisions_per_s'] / 1e6:9.3f} M dec/s", flush=True)
            rows.append(row)
    return rows


def _print_scaling(rows: list[dict]) -> None:
    """Per-robot rate of each env row against the smallest robot count of the same setting, on its
    own neighbour path and on all_pairs (the default there): the issue's 'N = 500 per-robot rate
    >= 0.5x N = 30'. Rows are already per robot-decision; wall clock and process CPU time."""
    groups = {}
    for r in rows:
        if r["what"].startswith("env.step"):
            size = f"{r['robots_total']} robots in total" if r.get("robots_total") else f"B={r['batch']}"
            groups.setdefault((r["what"], r["layout"], r["contact_mode"], r["filter"], size), []).append(r)
    for key, rs in groups.items():
        small = min(r["robots"] for r in rs)
        base = {r["neighbors"]: r for r in rs if r["robots"] == small}
        for r in rs:
            for name, b in (("", base[r["neighbors"]]), ("_all_pairs", base.get("all_pairs"))):
                if b is not None:
                    r[f"rate_vs_n{small}{name}"] = r["decisions_per_s"] / b["decisions_per_s"]
                    r[f"cpu_rate_vs_n{small}{name}"] = r["decisions_per_cpu_s"] / b["decisions_per_cpu_s"]
        for pairs in sorted({r["neighbors"] for r in rs}):
            mine = [r for r in rs if r["neighbors"] == pairs and r["robots"] > small]
            for name in [""] + (["_all_pairs"] if pairs != "all_pairs" and "all_pairs" in base else []):
                if mine:
                    print(f"per-robot rate vs N={small} {pairs if not name else 'all_pairs'} ({pairs}, filter {key[3]}, "
                          f"{key[4]}; wall / CPU time): " + ", ".join(
                              f"N={r['robots']} {r[f'rate_vs_n{small}{name}']:.2f} / "
                              f"{r[f'cpu_rate_vs_n{small}{name}']:.2f}" for r in mine), flush=True)
        _print_crossing(rs, key)


def _print_crossing(rs: list[dict], key: tuple) -> None:
    """At each robot count timed both ways, the grid's rate over all pairs' (> 1: the grid is
    faster), as the median of the per-round ratios where the rounds were interleaved."""
    by_n = {}
    for r in rs:
        by_n.setdefault(r["robots"], {})[r["neighbors"]] = r
    both = {n: d for n, d in sorted(by_n.items()) if {"all_pairs", "grid"} <= set(d)}
    for n, d in both.items():
        g, a = d["grid"], d["all_pairs"]
        if "run_s_rounds" in g and "run_s_rounds" in a:  # same rounds: paired, per robot-decision
            ratio = np.median(np.asarray(a["run_s_rounds"]) / np.asarray(g["run_s_rounds"])
                              * (g["batch"] / a["batch"]))
        else:
            ratio = g["decisions_per_s"] / a["decisions_per_s"]
        g["grid_over_all_pairs"] = a["grid_over_all_pairs"] = float(ratio)
    if both:
        print(f"grid / all_pairs per-robot rate (filter {key[3]}, {key[4]}): "
              + ", ".join(f"N={n} {d['grid']['grid_over_all_pairs']:.2f}" for n, d in both.items()), flush=True)


def _run_env_interleaved(args) -> list[dict]:
    """`run_env`'s env.step rows, timed by `bench_env_interleaved` (no raw or peer rows)."""
    jobs = []
    for robots, layout, contact, filt, pairs in _env_settings(args):
        env = env_from_run(RunConfig(), _scenario(robots, contact_mode=contact, mjx_layout=layout, neighbors=pairs),
                           control=ControlConfig(safety_filter=filt == "on"))
        for b in env_batches(args, robots):
            for c in args.consume:
                jobs.append(({"what": f"env.step (consume {c})", "layout": layout, "contact_mode": contact,
                              "filter": filt, "neighbors": pairs, "batch": b, "robots": robots,
                              "robots_total": args.robots_total, "steps": args.steps, "consume": c}, env))
    rows = bench_env_interleaved(jobs, args.steps, args.repeats)
    for r in rows:
        print(f"{r['what']:22s} {r['layout']:9s} {r['contact_mode']:9s} filter {r['filter']:3s} {r['neighbors']:9s} "
              f"B={r['batch']:6d} N={r['robots']:4d} {r['decisions_per_s'] / 1e6:9.3f} M dec/s (median; best "
              f"{r['decisions_per_s_best'] / 1e6:.3f}, CPU time {r['decisions_per_cpu_s'] / 1e6:.3f})", flush=True)
    return rows


CONTROL_VARIANTS = {
    "none": ControlConfig(),
    "safety filter": ControlConfig(safety_filter=True),
    "formation term": ControlConfig(formation_blend=0.5),
    "filter + formation": ControlConfig(safety_filter=True, formation_blend=0.5),
}


def run_control(args) -> list[dict]:
    """Env step cost of each coordination mechanism (section 5), per robot count."""
    rows = []
    for n in args.robots:
        for b in args.batch:
            base = None
            for name, ctl in CONTROL_VARIANTS.items():
                env = env_from_run(RunConfig(), ScenarioConfig(num_robots=n), control=ctl)
                r = bench_env_step(env, b, args.steps, args.repeats)
                base = base or r
                share = 1.0 - base["run_s"] / r["run_s"]
                row = {"what": f"env.step + {name}", "layout": env.scenario.mjx_layout,
                       "contact_mode": env.scenario.contact_mode, "batch": b, "robots": n,
                       "steps": args.steps, **r, "cost_share": share}
                rows.append(row)
                print(f"{name:18s} B={b:6d} N={n:3d} {r['decisions_per_s'] / 1e6:9.2f} M dec/s  "
                      f"share of step {share:6.1%}  compile {r['compile_s']:6.1f} s", flush=True)
    return rows


def _train_run(agent_name: str, robots: int, worlds: int, steps: int, **more):
    from commq_mjx.config import RunConfig, validate

    name, state = agents.aliases()[agent_name]
    return validate(RunConfig().replace(**{
        "learner.name": name, "learner.state": state, "scenario.num_robots": robots, "loop.num_worlds": worlds,
        "loop.steps": steps, "loop.chunk": steps, "loop.checkpoint_every": steps, **more}))


def _train_settings(args):
    """(alias, batch, overrides, row name) of every row the training benchmark times."""
    for agent_name in args.agents:
        deep = agents.aliases()[agent_name][0] == "dqn"
        for frac in args.update_fraction if deep else (1.0,):
            more = {"learner.dqn.update_fraction": frac} if deep else {}
            name = f"train {agent_name}" + (f" (update {frac:g} of the worlds)" if frac != 1.0 else "")
            for b in args.batch:
                yield agent_name, b, more, name


def bench_train(args) -> list[dict]:
    """Training throughput (act + env step + update + resets) against the honest env step of the
    same worlds, with stages switched off one at a time to show where the time goes."""
    from commq_mjx import training

    rows = []
    for agent_name, b, more, name in _train_settings(args):
        run = resolve(_train_run(agent_name, args.robots, b, args.steps, **more))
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
            compile_s, run_s, _ = _timeit(lambda c: chunk(c)[1], carry, repeats=args.repeats)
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


def run_scaling(args) -> list[dict]:
    """Weak (fixed worlds per device) and strong (fixed total) scaling of the training chunk over
    the first n visible devices, plus the largest difference of the learned state from 1 device."""
    from commq_mjx import training

    devices = jax.devices()
    counts = [n for n in args.devices if n <= len(devices)]
    rows = []
    for agent_name in args.agents:
        ref = {}
        for mode in ("weak", "strong"):
            base_rate = None
            for n in counts:
                b = args.worlds_per_device * n if mode == "weak" else args.worlds_per_device * max(counts)
                run = resolve(_train_run(agent_name, args.robots, b, args.steps))
                env, agent = training.build(run)
                mesh = training.make_mesh(1, b, devices[:n])
                carry = training.shard_carry(training.init_carry(env, agent, b, training.seed_keys(0, 1)), mesh)
                chunk = jax.jit(training.make_chunk(env, agent, b, args.steps, rollout_steps=run.loop.rollout_steps))
                compile_s, run_s, out = _timeit(lambda c: chunk(c)[0].agent, carry, repeats=args.repeats)
                rate = b * args.robots * args.steps / run_s
                base_rate = base_rate or rate / counts[0]
                eff = rate / (base_rate * n)
                diff = None
                if mode == "strong":
                    leaves = [np.asarray(jax.device_get(x), np.float64) for x in jax.tree.leaves(out)]
                    ref.setdefault(agent_name, leaves)
                    diff = max(float(np.max(np.abs(a - r))) for a, r in zip(leaves, ref[agent_name]))
                row = {"what": f"scaling {mode} {agent_name}", "layout": env.scenario.mjx_layout,
                       "contact_mode": env.scenario.contact_mode, "batch": b, "robots": args.robots,
                       "steps": args.steps, "devices": n, "decisions_per_s": rate, "compile_s": compile_s,
                       "efficiency": eff, "max_abs_diff_vs_1_device": diff}
                rows.append(row)
                print(f"{mode:6s} {agent_name:9s} devices={n} B={b:6d} {rate / 1e6:9.3f} M transitions/s "
                      f"efficiency {eff:6.1%}" + ("" if diff is None else f"  max |diff| vs 1 device {diff:.2e}"),
                      flush=True)
    return rows


def solution_point(curve: list[dict], target: float, min_rise: float = 0.05) -> dict:
    """Where a run's greedy curve (curve.jsonl rows, one per (step, seed)) first reaches a
    solution: the mean success over the seeds at each evaluation step, the first step at which it
    is >= `target`; else, if the curve rises by at least `min_rise` to its plateau, the first step
    90 % of the way there (`metrics.convergence`); else none. `wall_s` is the time since launch
    where the curve has it (`time/since_launch_s`), else since training began; compilation and every
    greedy evaluation before it are included."""
    from commq_mjx import metrics

    steps = sorted({r["train/env_steps"] for r in curve})
    mean = [float(np.mean([r["eval/success_rate"] for r in curve if r["train/env_steps"] == s])) for s in steps]
    key = "time/since_launch_s" if all("time/since_launch_s" in r for r in curve) else "time/wall_s"
    wall = [max(r[key] for r in curve if r["train/env_steps"] == s) for s in steps]
    conv = metrics.convergence(mean, steps)
    out = {"curve_steps": steps, "curve_success": mean, "curve_wall_s": wall, "plateau_success": conv["plateau"],
           "reached": "never", "at_step": None, "wall_s_to_solution": None, "success_there": None}
    hit = next((i for i, m in enumerate(mean) if m >= target), None)
    how = f"success >= {target}"
    rises = conv["plateau"] is not None and conv["plateau"] - mean[0] >= min_rise
    if hit is None and rises and conv["steps_to_convergence"] is not None:
        hit, how = steps.index(conv["steps_to_convergence"]), "90 % of the plateau"
    if hit is not None:
        out.update(reached=how, at_step=steps[hit], wall_s_to_solution=wall[hit], success_there=mean[hit])
    return out


def run_solution(args, train: Callable) -> list[dict]:
    """Time to solution: train one arm of `seeds` seeds in one program with periodic greedy
    evaluations, then read from its curve when the mean greedy success reached `target`
    (`solution_point`). The wall clock includes compilation and the evaluations themselves, so
    it depends on --eval-every and --eval-episodes. `train` is the trainer measured
    (`driver.train`, given by the caller: the driver stands beside the benchmarks, not below)."""
    import os
    import shutil
    import tempfile

    from commq_mjx.config import RunConfig, apply_overrides, validate
    from commq_mjx.experiments import ARMS
    from commq_mjx.runs import CURVE_FILE, SUMMARY_FILE, read_metrics

    if args.arm not in ARMS:
        raise ValueError(f"arm={args.arm!r} is invalid: allowed one of {sorted(ARMS)}")
    if not 0.0 < args.target <= 1.0:
        raise ValueError(f"target={args.target} is invalid: allowed a success rate in (0, 1]")
    run = validate(apply_overrides(RunConfig(), {
        **ARMS[args.arm], "scenario.num_robots": args.robots, "scenario.num_communities": args.communities,
        "community.lam": args.lam, "loop.num_seeds": args.seeds, "loop.num_worlds": args.worlds,
        "loop.steps": args.steps, "loop.eval_every": args.eval_every, "loop.eval_episodes": args.eval_episodes,
        "loop.checkpoint_every": args.steps}), jax.device_count())
    where = tempfile.mkdtemp(prefix="commq-solution-")  # this command's own folder, removed after
    try:
        t0 = time.perf_counter()
        train(run, os.path.join(where, "run"), progress=False)
        total = time.perf_counter() - t0
        point = solution_point(read_metrics(os.path.join(where, "run", CURVE_FILE)), args.target)
        with open(os.path.join(where, "run", SUMMARY_FILE)) as f:
            startup = json.load(f).get("startup", {})
    finally:
        shutil.rmtree(where, ignore_errors=True)
    row = {"what": f"time to solution {args.arm}", "layout": run.scenario.mjx_layout,
           "contact_mode": run.scenario.contact_mode, "batch": args.worlds, "robots": args.robots,
           "communities": args.communities, "lam": args.lam, "seeds": args.seeds, "steps": args.steps,
           "eval_every": args.eval_every, "eval_episodes": args.eval_episodes, "target": args.target,
           # not a steady-state rate: the whole run, compilation and greedy evaluations included
           "decisions_per_s": float("nan"), "compile_s": startup.get("compile_chunk_s", float("nan")),
           "launch_to_first_step_s": startup.get("launch_to_first_step_s", float("nan")),
           "decisions_per_s_incl_compile_eval": args.seeds * args.worlds * args.robots * args.steps / total,
           "wall_s_total": total, **point}
    hit = point["at_step"] is not None
    print(f"{row['what']}: {args.robots} robots / {args.communities} communities / lambda {args.lam}, "
          f"{args.seeds} seeds x {args.worlds} worlds: " + (
              f"{point['reached']} (mean success {point['success_there']:.2f}) at step {point['at_step']}, "
              f"{point['wall_s_to_solution']:.1f} s after launch" if hit else "no solution reached")
          + f"; plateau {point['plateau_success']:.2f}; whole run {total:.1f} s; launch -> first training step "
          f"{row['launch_to_first_step_s']:.1f} s, of it compiling the chunk {row['compile_s']:.1f} s", flush=True)
    return [row]


RUNS = {EnvBench: run_env, TrainBench: bench_train, ControlBench: run_control, ScalingBench: run_scaling}
POSITIVE = ("batch", "robots_total", "steps", "repeats", "worlds_per_device", "devices", "seeds", "worlds", "eval_episodes",
            "eval_every")


def _check_out(path: str) -> None:
    """Refuses an --out the result could not be written to, before any work and creating nothing."""
    import os

    parent = os.path.dirname(os.path.abspath(path))
    if not (os.path.isdir(parent) and os.access(parent, os.W_OK)) or os.path.isdir(path) or (
            os.path.exists(path) and not os.access(path, os.W_OK)):
        raise ValueError(f"out={path!r} is invalid: allowed a file path in an existing, writable folder")


def run(params, train: Callable | None = None) -> dict:
    """Runs the benchmark `params` (one of the dataclasses above) and returns its result: the
    rows, with the device, versions and date. `train`: the trainer a SolutionBench measures."""
    for f in dataclasses.fields(params):
        if getattr(params, f.name) == ():  # a list option given without values
            raise ValueError(f"{f.name}=() is invalid: allowed one or more values")
    for name in POSITIVE:
        values = getattr(params, name, None)
        values = values if isinstance(values, tuple) else [values] if values is not None else []
        for v in values:
            if v < 1:
                raise ValueError(f"{name}={v} is invalid: allowed integers >= 1")
    if params.out:
        _check_out(params.out)
    if isinstance(params, SolutionBench):
        if train is None:
            raise ValueError("the time-to-solution benchmark needs the trainer it measures (train=driver.train)")
        rows = run_solution(params, train)
    else:
        rows = RUNS[type(params)](params)
    return {"device": _device_name(), "jax": jax.__version__, "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%d"), "rows": rows}


def print_table(result: dict) -> None:
    print(f"\ndevice {result['device']}  jax {result['jax']}  {result['date']}")
    print("| what | layout | contacts | filter | pairs | B | N | M robot-decisions/s | compile s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in result["rows"]:
        print(f"| {r['what']} | {r['layout']} | {r['contact_mode']} | {r.get('filter', '-')} | "
              f"{r.get('neighbors', '-')} | {r['batch']} | {r['robots']} | {r['decisions_per_s'] / 1e6:.3f} | "
              f"{r['compile_s']:.1f} |")
