"""Why a tabular run's greedy policy swings (`python -m eval.tabular_diagnosis`).

Reads every checkpoint kept under RUN_DIR/latest/ (train with `--checkpoint-every 500 --keep 100`
so the whole history is there) and, for seed 0 of the run, measures at each checkpoint:

* the greedy policy's reach: distinct states (and (state, greedy action) entries) it visits in
  `episodes` held-out episodes, and the share of its decisions spent in its 20 most visited states;
* its TD error on those greedy transitions, |r + gamma max Q(s') - Q(s, a)|, by state group (the
  hazard digit: clear / obstacle or wall / robot; and the filter digit, when the filter is on);
* between consecutive checkpoints, the share of the 50 most visited states whose greedy action
  changed, and the median gap between the best and second-best value in them;

and, from metrics.jsonl, how each training step's batch fell on the table (entries updated per
step, transitions averaged into one entry, the most into one). docs/TABULAR.md reads its numbers.
"""

from __future__ import annotations

import os
import sys

import jax
import numpy as np

from commq_mjx import features
from commq_mjx.agents.base import observation
from commq_mjx.checkpoint import RunCheckpoints
from commq_mjx.runs import METRICS_FILE, read_metrics, stored_run

TOP_VISITED = 20
TOP_FLIPS = 50


def greedy_transitions(env, agent, q_state, episodes: int, key):
    """(s, a, r, s', terminal, active) of `episodes` greedy episodes, each (T, E, N)."""
    vreset, vstep = jax.vmap(env.reset), jax.vmap(env.step)

    @jax.jit
    def roll(st, key):
        def body(s, _):
            w = s.info["world"]
            a = agent.act(st, observation(s), key, True)
            n = vstep(s, a)
            nw = n.info["world"]
            active = ~w.arrived & (s.done == 0)[:, None]
            return n, (w.state_index, a, nw.robot_reward, nw.state_index, nw.arrived & active, active)

        _, out = jax.lax.scan(body, vreset(jax.random.split(key, episodes)), None, length=env.episode_steps)
        return out

    return jax.tree.map(lambda x: jax.device_get(x), roll(q_state, key))


def hazard_group(states, env):
    """Per state index: 0 clear, 1 obstacle or wall, 2 robot (the hazard digit); and the filter digit."""
    sizes = features.digit_sizes(env.discretizer, env.control.safety_filter)
    digits, rest = [], np.asarray(states)
    for size in reversed(sizes):
        digits.append(rest % size)
        rest = rest // size
    digits = digits[::-1]  # most significant first: sector, distance, hazard, [held], [community]
    hz = digits[2]
    group = np.where(hz == 0, 0, np.where(hz <= 6, 1, 2))
    held = digits[3] if env.control.safety_filter else np.zeros_like(hz)
    return group, held


def diagnose(run_dir: str, episodes: int = 8, seed: int = 12345) -> dict:
    """Every kept checkpoint of seed 0 of a tabular run measured on `episodes` greedy episodes
    of the layouts of `seed` (the module's docstring), and how training's batches fell on the table."""
    from commq_mjx import training  # brax, MuJoCo and MJX: seconds of import that --help need not wait for

    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes={episodes!r} is invalid: allowed an integer >= 1")
    run, _ = stored_run(run_dir)
    if run.learner.name != "tabular":
        raise ValueError(f"run_dir={run_dir!r} is invalid: allowed a tabular run (this one is {run.learner.name})")
    env, agent = training.build(run)
    loop = run.loop
    template = {"agent": training.agent_template(agent, loop.num_seeds)}
    key = jax.random.PRNGKey(seed)
    rows, prev = [], None
    with RunCheckpoints(run_dir, create=False) as ck:
        for step in ck.steps():
            packed, _ = ck.restore(template, step=step, partial=True)
            st = jax.tree.map(lambda x: x[0], packed["agent"])  # seed 0
            q = np.asarray(st.q)
            s, a, r, s2, term, act = greedy_transitions(env, agent, st, episodes, key)
            s, a, r, s2, term, act = (np.asarray(x) for x in (s, a, r, s2, term, act))
            sv, av = s[act], a[act]
            t = 0 if q.shape[0] == 1 else np.broadcast_to(np.arange(q.shape[0]), s.shape)[act]
            target = r[act] + run.learner.gamma * np.where(term[act], 0.0, q[t, s2[act]].max(-1))
            td = np.abs(target - q[t, sv, av])
            states, counts = np.unique(sv, return_counts=True)
            order = states[np.argsort(-counts)]
            group, held = hazard_group(sv, env)
            row = {"step": int(step), "decisions": int(act.sum()), "states_visited": int(len(states)),
                   "entries_visited": int(len(np.unique(sv * 100 + av))),
                   "share_in_top20": float(np.sort(counts)[::-1][:TOP_VISITED].sum() / counts.sum()),
                   "td_abs": float(td.mean())}
            for g, name in enumerate(("clear", "obstacle", "robot")):
                row[f"td_abs_{name}"] = float(td[group == g].mean()) if (group == g).any() else None
                row[f"share_{name}"] = float((group == g).mean())
            if env.control.safety_filter:
                row["td_abs_held"] = float(td[held == 1].mean()) if (held == 1).any() else None
                row["share_held"] = float((held == 1).mean())
            top = order[:TOP_FLIPS]
            qt = q[0, top] if q.shape[0] == 1 else q[:, top].mean(0)
            srt = np.sort(qt, axis=-1)
            row["median_gap_top50"] = float(np.median(srt[:, -1] - srt[:, -2]))
            if prev is not None:
                row["greedy_flips_top50"] = float(np.mean(np.argmax(prev[top], -1) != np.argmax(qt, -1)))
            prev = q[0] if q.shape[0] == 1 else q.mean(0)
            rows.append(row)
            print(f"step {step}: {row['states_visited']} states, top-20 share {row['share_in_top20']:.2f}, "
                  f"|td| {row['td_abs']:.3f}, flips {row.get('greedy_flips_top50', float('nan')):.2f}",
                  file=sys.stderr)
    train_rows = [m for m in read_metrics(os.path.join(run_dir, METRICS_FILE)) if m.get("seed") == loop.seed]
    batch = {k: float(np.mean([m[k] for m in train_rows if m.get(k) is not None]))
             for k in ("train/entries_updated", "train/transitions_per_entry", "train/max_transitions_per_entry")
             if any(m.get(k) is not None for m in train_rows)}
    return {"run_dir": run_dir, "agent": run.learner.agent, "num_states": env.num_states,
            "table_entries": env.num_states * env.num_actions, "transitions_per_step": loop.num_worlds * env.num_robots,
            "batch": batch, "checkpoints": rows}
