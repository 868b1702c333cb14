"""`bench env`: the env step's throughput (robot-decisions/s) against the bare `mjx.step` of the
same models and JaxMARL's MPE, per robot count, layout, contact mode, filter and neighbour path."""

from __future__ import annotations

import dataclasses
import time
from typing import Literal, Optional

from commq_mjx._mjx import mjx  # first: quiets MJX's import

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx import control
from commq_mjx.benchmarks.timing import LAST_CPU_S, checksum, timeit
from commq_mjx.config import CONTACT_MODES, MJX_LAYOUTS, NEIGHBOR_MODES, ControlConfig, RunConfig, ScenarioConfig
from commq_mjx.env import CommqNavEnv, env_from_run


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


def bench_env_step(env: CommqNavEnv, batch: int, steps: int, repeats: int, consume: str = "all") -> dict:
    """`consume`: 'all' reads every leaf of every step's state (obs, reward, done, metrics, the
    whole World) into a checksum, so XLA cannot drop any of it; 'obs' reads only obs and reward
    (the earlier form, which lets XLA drop every metric and info leaf nothing reads)."""
    rollout, state = env_rollout(env, batch, steps, consume)
    compile_s, run_s, _ = timeit(rollout, state, repeats=repeats)
    n = env.num_robots
    return {"compile_s": compile_s, "run_s": run_s, "decisions_per_s": batch * n * steps / run_s,
            "cpu_s": LAST_CPU_S[0], "decisions_per_cpu_s": batch * n * steps / LAST_CPU_S[0]}


def env_rollout(env: CommqNavEnv, batch: int, steps: int, consume: str):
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
                return s, checksum((s.obs, s.reward, s.done, s.metrics, s.info))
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
        rollout, state = env_rollout(env, meta["batch"], steps, meta["consume"])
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
        out.append({**meta, "compile_s": compile_s, "run_s": float(np.median(w)),
                    "decisions_per_s": work / np.median(w), "decisions_per_s_best": work / min(w),
                    "cpu_s": min(c), "decisions_per_cpu_s": work / min(c), "run_s_rounds": w})
    return out


def bench_jaxmarl(robots: int, batch: int, steps: int, repeats: int) -> dict | None:
    """JaxMARL's MPE simple_spread with `robots` agents, its obs, reward and done consumed the same
    way; None when jaxmarl is not installed (the `bench` extra)."""
    try:  # optional (the `bench` extra) and slow to import: only for its own row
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
            return (st, key), checksum((obs, rew, done))
        (st, _), r = jax.lax.scan(body, (state, jax.random.PRNGKey(2)), jnp.arange(steps))
        return r

    compile_s, run_s, _ = timeit(rollout, state, repeats=repeats)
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

    compile_s, run_s, _ = timeit(rollout, data, repeats=repeats)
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


def run_env(args, rows: list[dict] | None = None) -> list[dict]:
    for robots in args.robots:  # refused before any work
        env_batches(args, robots)
    rows = [] if rows is None else rows  # the caller's list: the rows finished so far survive an interrupt
    if args.interleave:
        rows.extend(_run_env_interleaved(args))
    for robots, layout, contact, filt, pairs in ([] if args.interleave else _env_settings(args)):
        cfg = _scenario(robots, contact_mode=contact, mjx_layout=layout, neighbors=pairs)
        env = env_from_run(RunConfig(), cfg, control=ControlConfig.off(safety_filter=filt == "on"))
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
                    print(f"per-robot rate vs N={small} {pairs if not name else 'all_pairs'} ({pairs}, "
                          f"filter {key[3]}, {key[4]}; wall / CPU time): " + ", ".join(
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
    for d in both.values():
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
                           control=ControlConfig.off(safety_filter=filt == "on"))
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
