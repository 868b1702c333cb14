"""An upper bound for the table: a deep policy distilled into the tabular learner's own state.

A deep learner (PQN, DQN) acts on the continuous observation `[x_i, x̄_c]`; the table acts on
its discretization (`features.discretize`, the `state_index` every world carries whatever the
learner). Running the deep policy greedily over many held-out episodes and counting, per table
state, which action it takes gives the best table a learner could hope for on that state: each
state's most frequent action. Evaluated as a fixed policy, that table says whether the state can
hold the task (then a table that fails it learns badly) or not (then the discretization loses
what the task needs). Where the deep policy's action in one table state is not unanimous the
state aliases situations the network tells apart; which observation features separate its
actions inside such states says what the discretization drops.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from commq_mjx import evaluation, features
from commq_mjx.agents.base import observation
from commq_mjx.checkpoint import RunCheckpoints, write_text_atomic
from commq_mjx.checks import check_part
from commq_mjx.devices import to_host
from commq_mjx.runs import stored_run


def make_counts(env, agent, episodes: int):
    """A jitted (agent_states (S, ...), key) -> per seed the deep policy's greedy decisions of
    `episodes` episodes on the layouts of `key`, tallied by table state: "counts" (S, states,
    actions) and, per (state, action), the sum and sum of squares of each observation feature
    (S, states, actions, D) for the feature analysis. Only the decisions of robots still driving
    in a running episode count (an arrived robot's action moves nothing)."""
    ns, na, d = env.num_states, env.num_actions, env.observation_size
    vreset, vstep = jax.vmap(env.reset), jax.vmap(env.step)

    def one_seed(agent_state, key):
        s0 = vreset(jax.random.split(key, episodes))
        zero = (jnp.zeros((ns * na,), jnp.float32), jnp.zeros((ns * na, d), jnp.float32),
                jnp.zeros((ns * na, d), jnp.float32))

        def body(carry, _):
            s, (n, f1, f2) = carry
            obs = observation(s)
            a = agent.act(agent_state, obs, key, True)
            w = s.info["world"]
            live = ((s.done == 0)[:, None] & ~w.arrived).reshape(-1).astype(jnp.float32)
            cell = (obs.state * na + a).reshape(-1)
            x = obs.features.reshape(-1, d)
            n = n.at[cell].add(live)
            f1 = f1.at[cell].add(x * live[:, None])
            f2 = f2.at[cell].add(x * x * live[:, None])
            return (vstep(s, a), (n, f1, f2)), None

        (_, (n, f1, f2)), _ = jax.lax.scan(body, (s0, zero), None, length=env.episode_steps)
        return {"counts": n.reshape(ns, na), "sum": f1.reshape(ns, na, d), "sumsq": f2.reshape(ns, na, d)}

    run = jax.jit(jax.vmap(one_seed, in_axes=(0, None)))
    return lambda agent_states, key: to_host(run(agent_states, key))


def table_of(counts: np.ndarray) -> np.ndarray:
    """Per state the most frequent action (S, states) of `counts` (S, states, actions); a state
    the deep policy never visited takes the seed's most frequent action overall."""
    best = counts.argmax(-1)
    fallback = counts.sum(1).argmax(-1)  # (S,)
    unseen = counts.sum(-1) == 0
    return np.where(unseen, fallback[:, None], best).astype(np.int32)


def aliasing(counts: np.ndarray) -> dict:
    """How far one action per table state falls short of the deep policy, per seed then mean:
    the share of visited states whose decisions are not unanimous, the same weighted by
    decisions, and agreement: the share of all decisions the distilled table would make alike
    (sum over states of the top action's count over all decisions)."""
    total = counts.sum(-1)  # (S, states)
    visited = total > 0
    top = counts.max(-1)
    split = visited & (top < total)
    per_seed = [{"visited_states": int(visited[k].sum()),
                 "split_states": float(split[k].sum() / max(visited[k].sum(), 1)),
                 "split_decisions": float(total[k][split[k]].sum() / max(total[k].sum(), 1)),
                 "agreement": float(top[k].sum() / max(total[k].sum(), 1))} for k in range(counts.shape[0])]
    return {key: float(np.mean([r[key] for r in per_seed])) for key in per_seed[0]} | {"per_seed": per_seed}


def separating_features(out: dict, names: list[str], min_decisions: int = 30) -> list[dict]:
    """Per observation feature, how much of its variance inside a table state the deep policy's
    action explains (the between-action share, eta squared), over the states whose decisions are
    split and number at least `min_decisions` (in a state of a few decisions any feature that
    varies separates them), weighted by their decisions; summed over seeds. A feature with a
    large share is one the network reads to choose between actions the table cannot tell apart."""
    n = out["counts"].sum(0)  # (states, actions)
    s1, s2 = out["sum"].sum(0), out["sumsq"].sum(0)  # (states, actions, D)
    total = n.sum(-1)
    split = (total >= max(min_decisions, 1)) & (n.max(-1) < total)
    rows = []
    nt = total[split][:, None]  # (K, 1)
    ns = n[split][:, :, None]  # (K, A, 1)
    mean_state = s1[split].sum(1) / nt  # (K, D)
    within = s2[split].sum(1) - nt * mean_state ** 2  # total sum of squares in the state
    mean_a = np.divide(s1[split], ns, out=np.zeros_like(s1[split]), where=ns > 0)
    between = (ns * (mean_a - mean_state[:, None, :]) ** 2).sum(1)
    eta = np.divide(between, within, out=np.zeros_like(between), where=within > 1e-9)
    w = total[split] / max(total[split].sum(), 1)
    share = (eta * w[:, None]).sum(0)
    for i, name in enumerate(names):
        rows.append({"feature": name, "between_action_share": float(share[i])})
    return sorted(rows, key=lambda r: -r["between_action_share"])


def feature_names(community: bool) -> list[str]:
    """The observation's feature names, in order (`features.IND_FEATURES` then COM_FEATURES)."""
    return list(features.IND_FEATURES) + (list(features.COM_FEATURES) if community else [])


@dataclasses.dataclass(frozen=True)
class Distilled:
    """A distilled table (S, states) of actions, and what its making measured."""

    table: np.ndarray
    aliasing: dict
    separating: list[dict]


def distill(env, agent, agent_states, episodes: int, key, community: bool) -> Distilled:
    """The deep policy of every seed of `agent_states` distilled into its table (`table_of`) from
    `episodes` greedy episodes on the layouts of `key`."""
    out = make_counts(env, agent, episodes)(agent_states, key)
    names = feature_names(community)
    if len(names) != env.observation_size:
        names = [f"feature {i}" for i in range(env.observation_size)]
    return Distilled(table=table_of(out["counts"]), aliasing=aliasing(out["counts"]),
                     separating=separating_features(out, names))


def table_states(tabular_agent, table: np.ndarray, num_actions: int):
    """Tabular learner states (S, ...) whose greedy action in each state is `table`'s: Q one-hot."""
    keys = jnp.stack([jax.random.PRNGKey(k) for k in range(table.shape[0])])
    states = jax.vmap(tabular_agent.init)(keys)
    q = jax.nn.one_hot(jnp.asarray(table), num_actions, dtype=states.q.dtype)[:, None]  # (S, 1, states, A)
    return states.replace(q=jnp.broadcast_to(q, states.q.shape))


# What a distilled table and its network are compared on (`distill_run`'s "network" and "table").
COMPARED = ("success_rate", "robot_arrival_rate", "formation_error", "collision_events", "path_efficiency")


def distill_run(run_dir: str, episodes: int = 64, seed: int = 777, eval_episodes: int = 16, eval_seed: int = 12345,
                out: str | None = None, scheme: str | None = None, fields: tuple[str, ...] = ()) -> dict:
    """A deep run's (PQN, DQN) greedy policy distilled from `episodes` episodes per seed on the
    layouts of `seed`, then the table and the network evaluated as fixed policies on
    `eval_episodes` episodes per seed of `eval_seed`, every seed of the run in one program;
    distill.json and table.npy written in `out` (default RUN_DIR/distill, RUN_DIR/distill-SCHEME
    with `scheme`). `scheme` and `fields` (FIELD=VALUE in YAML, applied after it) set the
    table's discretizer, so that one deep run bounds every state design."""
    from commq_mjx import training  # brax, MuJoCo and MJX: seconds of import that --help need not wait for

    for name, v in (("episodes", episodes), ("eval_episodes", eval_episodes)):
        if not isinstance(v, int) or not 1 <= v <= 1_000_000:
            raise ValueError(f"{name}={v!r} is invalid: allowed an integer in [1, 1000000]")
    trained, _ = stored_run(run_dir)
    if scheme is not None:
        trained = trained.replace(**{"discretizer.scheme": scheme})
    for item in fields:
        field, sep, value = item.partition("=")
        if not sep or not field:
            raise ValueError(f"set={item!r} is invalid: allowed FIELD=VALUE (a discretizer field)")
        trained = trained.replace(**{f"discretizer.{field}": yaml.safe_load(value)})
    check_part(trained.discretizer, "discretizer")
    if trained.learner.name not in ("pqn", "dqn"):
        raise ValueError(f"run_dir={run_dir!r} is invalid: allowed a run of a deep Q-learner (pqn, dqn); "
                         f"this one's learner is {trained.learner.name!r}")
    env, agent = training.build(trained)
    with RunCheckpoints(run_dir, create=False) as ck:
        packed, meta = ck.restore({"agent": training.agent_template(agent, trained.loop.num_seeds)}, partial=True)
    community = trained.learner.state == "community"
    print(f"distilling {trained.loop.num_seeds} seed(s) of {run_dir} (step {meta['step']}) from "
          f"{episodes} episodes each into {env.num_states} table states...", file=sys.stderr, flush=True)
    d = distill(env, agent, packed["agent"], episodes, jax.random.PRNGKey(seed), community)
    table_run = trained.replace(**{"learner.name": "tabular", "learner.td_lambda": 0.0, "loop.rollout_steps": 1})
    _, table_agent = training.build(table_run)
    tables = table_states(table_agent, d.table, env.num_actions)
    key = jax.random.PRNGKey(eval_seed)
    print("evaluating the network and its table on held-out layouts...", file=sys.stderr, flush=True)
    deep = evaluation.summarize_seeds(env, *evaluation.make_rollout(env, agent, eval_episodes, False)(
        packed["agent"], key)[1:])
    table = evaluation.summarize_seeds(env, *evaluation.make_rollout(env, table_agent, eval_episodes, False)(
        tables, key)[1:])
    mean = lambda rows, k: float(np.mean([r[k] for r in rows if r[k] is not None])) if rows else None
    result = {"run_dir": run_dir, "learner": trained.learner.agent, "checkpoint_step": meta["step"],
              "num_robots": trained.scenario.num_robots, "num_communities": trained.scenario.num_communities,
              "lam": trained.community.lam, "scheme": trained.discretizer.scheme, "num_states": env.num_states,
              "num_actions": env.num_actions,
              "episodes": episodes, "seed": seed, "eval_episodes": eval_episodes,
              "eval_seed": eval_seed, "device": str(jax.devices()[0]),
              "network": {k: mean(deep, k) for k in COMPARED}, "table": {k: mean(table, k) for k in COMPARED},
              "per_seed": [{"network": {k: a[k] for k in COMPARED}, "table": {k: b[k] for k in COMPARED}}
                           for a, b in zip(deep, table)],
              "aliasing": d.aliasing, "separating_features": d.separating}
    out = out or os.path.join(run_dir, "distill" if scheme is None else f"distill-{scheme}")
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "distill.json"), json.dumps(result, indent=1, default=str) + "\n")
    np.save(os.path.join(out, "table.npy"), d.table)
    return {**result, "wrote": os.path.join(out, "distill.json")}
