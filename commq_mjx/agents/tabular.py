"""Tabular Q-learning (Formula 3) over the discretized community-aware (or independent) state,
and its λ-return form, Q(λ), over rollouts.

Q(s, a) <- (1 - alpha) Q(s, a) + alpha [r + gamma max_a' Q(s', a')]          (Formula 3)

* no bootstrap past a terminal transition (a robot reaching its goal); a time-limit truncation
  bootstraps from the state the robot was in when time ran out;
* thousands of worlds update the same table(s) in one step. All targets are computed from the
  table before the step; then every distinct (table, s, a) hit k >= 1 times in the batch gets
  ONE Formula-3 update toward the mean of its k targets:
      Q(s, a) <- (1 - alpha) Q(s, a) + alpha * mean_k(target_k),
  alpha fixed (Table 1: 0.1), or falling linearly to alpha_min over the run ('decay'), or
  1 - (1 - alpha)^k (`step_size='per_transition'`: k updates of alpha toward that mean), or
  max(alpha_min, k / (n + k)) after n earlier transitions of that entry (`'visits'`: the running
  mean of all its targets, floored).
  (Applying k updates in sequence would weight the batch order; averaging makes a step
  independent of how worlds are ordered or sharded.) The mean is taken in two passes (a first
  mean, then the mean of the targets' deviations from it), so summing thousands of float32
  targets does not bias it;
* Q(λ) (`learner.td_lambda` > 0, `loop.rollout_steps` T > 1): the same step, taken once per env
  step of the rollout in order, toward the λ-return G_t (`agents.rollouts`) computed from the
  table the rollout acted with and bootstrapping from max_a Q(s_T, a) at its end. Watkins's form
  (default) cuts the trace after an exploratory action, so Q* stays the fixed point whatever the
  exploration (at ε = 0.05 a trace survives 0.95 of steps); Peng's (`tabular.trace='peng'`)
  never cuts, learns from longer traces early, and converges to a mix of Q* and the values of the
  exploring policy. λ = 0 (or T = 1) is Formula 3 exactly;
* tables: one shared by all robots (homogeneous robots) or one per robot index (`Q_i` of the
  paper), shared by that robot across worlds;
* epsilon-greedy with a linear decay from eps_start to eps_end over eps_decay_steps env steps,
  constant afterwards; greedy evaluation takes argmax (first maximal action).

The baseline is this same learner on the independent state and reward (`learner.state`).
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Literal, Optional, get_args

import jax
import jax.numpy as jnp
from flax import struct

from commq_mjx.agents.base import (
    Agent,
    EnvShape,
    LearnerConfig,
    LearnerSpec,
    Transition,
    epsilon_greedy,
    linear_epsilon,
    rollout_steps,
)
from commq_mjx.agents.rollouts import lambda_returns, trace_lambdas
from commq_mjx.checks import Part, is_integer, is_number, one_of, require, short, unit

TableMode = Literal["shared", "per_robot"]
StepSize = Literal["constant", "decay", "per_transition", "visits"]
Trace = Literal["watkins", "peng"]
TABLE_MODES = get_args(TableMode)
STEP_SIZES = get_args(StepSize)
TRACES = get_args(Trace)


@dataclasses.dataclass(frozen=True)
class TabularConfig(Part):
    """Tabular Q-learning (Formula 3; Q(lambda) with learner.td_lambda > 0 over rollouts)."""

    alpha: Annotated[float, short("--alpha")] = 0.1
    """Learning rate alpha in (0, 1] (Table 1: 0.1)."""
    tables: Annotated[TableMode, short("--tables")] = "shared"
    """'shared': one table for all robots; 'per_robot': a table per robot index (the paper's Q_i)."""
    q_init: float = 0.0
    """Initial value of every table entry."""
    step_size: StepSize = "constant"
    """How far an entry hit by k transitions in one step moves toward the mean of their targets:
    'constant': alpha, whatever k; 'decay': alpha falling linearly to alpha_min over the run
    (alpha_decay_steps); 'per_transition': 1 - (1 - alpha)^k, what k Formula-3 updates
    of alpha toward that mean give (so a step's data counts by its amount); 'visits':
    max(alpha_min, k / (n + k)), n the transitions the entry has averaged so far (a running mean
    of all its targets, Robbins-Monro, floored so that later targets still count)."""
    alpha_min: float = 0.01
    """The floor of the 'visits' step size and the end of the 'decay' one."""
    alpha_decay_steps: Optional[int] = None
    """Env steps of the 'decay' step size; None: the run's loop.steps (resolved when it starts)."""
    trace: Trace = "watkins"
    """Q(lambda)'s trace: 'watkins' cuts it after an exploratory action (Q* stays the fixed point
    under any exploration); 'peng' never cuts it."""

    def _check(self):
        require(is_number(self.alpha) and 0.0 < self.alpha <= 1.0, "alpha", self.alpha, "in (0, 1]")
        one_of(self, "step_size", STEP_SIZES)
        require(self.alpha_decay_steps is None or (is_integer(self.alpha_decay_steps) and self.alpha_decay_steps >= 1),
                "alpha_decay_steps", self.alpha_decay_steps, "None (the run's loop.steps) or an integer >= 1")
        unit(self, ("alpha_min",), lo_open=True)
        one_of(self, "tables", TABLE_MODES)
        require(is_number(self.q_init), "q_init", self.q_init, "a finite number")
        one_of(self, "trace", TRACES)


@struct.dataclass
class TabularState:
    q: jax.Array  # (T, S, A), T = 1 (shared) or N (per robot)
    step: jax.Array  # updates applied = env steps taken (int32); drives the epsilon schedule


@struct.dataclass
class CountedTabularState(TabularState):
    """With the 'visits' step size: how many transitions each entry has averaged."""

    visits: jax.Array  # (T, S, A) float32


def init(cfg: LearnerConfig, num_states: int, num_actions: int, num_robots: int) -> TabularState:
    t = 1 if cfg.tabular.tables == "shared" else num_robots
    q = jnp.full((t, num_states, num_actions), cfg.tabular.q_init, jnp.float32)
    step = jnp.zeros((), jnp.int32)
    if cfg.tabular.step_size == "visits":
        return CountedTabularState(q=q, step=step, visits=jnp.zeros_like(q))
    return TabularState(q=q, step=step)


def step_sizes(cfg: LearnerConfig, ts: TabularState, count: jax.Array) -> jax.Array:
    """The step size of every entry this update (T, S, A), given this step's counts."""
    if cfg.tabular.step_size == "visits":
        return jnp.maximum(cfg.tabular.alpha_min, count / jnp.maximum(ts.visits + count, 1.0))
    if cfg.tabular.step_size == "decay":
        t = cfg.tabular
        if t.alpha_decay_steps is None:
            raise ValueError("learner.tabular.alpha_decay_steps is unresolved: "
                             "build the learner from config.resolve(run)")
        frac = jnp.clip(ts.step / t.alpha_decay_steps, 0.0, 1.0)
        return jnp.full_like(count, t.alpha + frac * (t.alpha_min - t.alpha))
    if cfg.tabular.step_size == "per_transition":
        return 1.0 - (1.0 - cfg.tabular.alpha) ** count
    return jnp.full_like(count, cfg.tabular.alpha)


def epsilon(cfg: LearnerConfig, step: jax.Array) -> jax.Array:
    return linear_epsilon(cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps, step)


def _table_index(q: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Table id for each robot of a (…, N) batch: 0 when shared, the robot index otherwise."""
    n = shape[-1]
    return jnp.broadcast_to(jnp.arange(n) if q.shape[0] > 1 else jnp.zeros((n,), jnp.int32), shape)


def q_values(ts: TabularState, s: jax.Array) -> jax.Array:
    """Q rows (…, N, A) for state indices s (…, N)."""
    return ts.q[_table_index(ts.q, s.shape), s]


def greedy_actions(ts: TabularState, s: jax.Array) -> jax.Array:
    return jnp.argmax(q_values(ts, s), axis=-1).astype(jnp.int32)


def act(cfg: LearnerConfig, ts: TabularState, s: jax.Array, key: jax.Array, greedy: bool = False) -> jax.Array:
    """epsilon-greedy (or greedy) actions (…, N) int32 for state indices s (…, N)."""
    best = greedy_actions(ts, s)
    if greedy:
        return best
    return epsilon_greedy(best, epsilon(cfg, ts.step), ts.q.shape[-1], key)


def td_targets(cfg: LearnerConfig, ts: TabularState, r, s_next, terminal) -> jax.Array:
    boot = jnp.max(q_values(ts, s_next), axis=-1)
    return r + cfg.gamma * jnp.where(terminal, 0.0, boot)


def step_toward(cfg: LearnerConfig, ts: TabularState, s, a, target, mask) -> tuple[TabularState, dict]:
    """One batched Formula-3 step toward `target` (…, N) of every (s, a) (…, N); `mask` False
    drops a transition (robots parked at their goal). Returns the new state and `train/` metrics."""
    t = _table_index(ts.q, s.shape)
    w = mask.astype(jnp.float32)
    flat = lambda x: x.reshape(-1)
    idx = (flat(t), flat(s), flat(a))
    count = jnp.zeros_like(ts.q).at[idx].add(flat(w))
    safe = jnp.maximum(count, 1.0)
    first = jnp.zeros_like(ts.q).at[idx].add(flat(target * w)) / safe
    dev = jnp.zeros_like(ts.q).at[idx].add(flat((target - first[idx].reshape(target.shape)) * w)) / safe
    mean_target = first + dev
    hit = count > 0
    alpha = step_sizes(cfg, ts, count)
    q = jnp.where(hit, (1.0 - alpha) * ts.q + alpha * mean_target, ts.q)
    td = (target - ts.q[t, s, a]) * w
    n = jnp.maximum(jnp.sum(w), 1.0)
    entries = jnp.sum(hit).astype(jnp.float32)
    metrics = {
        "train/td_abs": jnp.sum(jnp.abs(td)) / n,
        "train/table_coverage": jnp.mean(jnp.any(q != cfg.tabular.q_init, axis=-1).astype(jnp.float32)),
        # how the batch falls on the table: entries updated this step, transitions averaged per entry
        "train/entries_updated": entries,
        "train/transitions_per_entry": jnp.sum(w) / jnp.maximum(entries, 1.0),
        "train/max_transitions_per_entry": jnp.max(count),
    }
    if isinstance(ts, CountedTabularState):
        ts = ts.replace(visits=ts.visits + count)
        metrics["train/step_size_mean"] = jnp.sum(jnp.where(hit, alpha, 0.0)) / jnp.maximum(entries, 1.0)
    return ts.replace(q=q, step=ts.step + 1), metrics


def update(cfg: LearnerConfig, ts: TabularState, s, a, r, s_next, terminal, mask) -> tuple[TabularState, dict]:
    """One batched Formula-3 step on one step of experience. All arguments (…, N)."""
    return step_toward(cfg, ts, s, a, td_targets(cfg, ts, r, s_next, terminal), mask)


def lambda_targets(cfg: LearnerConfig, ts: TabularState, tr: Transition) -> jax.Array:
    """The λ-return G_t (…, T, N) of every step of a rollout, from the table it acted with."""
    tm = lambda x: jnp.moveaxis(x, -2, 0)  # (…, T, N) -> (T, …, N)
    boot = jnp.max(q_values(ts, tr.next_obs.state), axis=-1)
    lam = cfg.td_lambda
    if lam > 0:
        keep = tm(tr.a == greedy_actions(ts, tr.obs.state)) if cfg.tabular.trace == "watkins" else None
        lam = trace_lambdas(tm(tr.last), lam, keep)
    g = lambda_returns(tm(tr.r), tm(boot), tm(tr.terminal), cfg.gamma, lam)
    return jnp.moveaxis(g, 0, -2)


def update_rollout(cfg: LearnerConfig, ts: TabularState, tr: Transition) -> tuple[TabularState, dict]:
    """A rollout (…, T, N): Formula 3's step toward each env step's λ-return, one step per env
    step in order (so an entry moves as often as with T = 1)."""
    s, a, mask = tr.obs.state, tr.a, tr.mask
    if rollout_steps(tr) == 1:  # one step: Formula 3 as it always was
        return update(cfg, ts, s[..., 0, :], a[..., 0, :], tr.r[..., 0, :], tr.next_obs.state[..., 0, :],
                      tr.terminal[..., 0, :], mask[..., 0, :])
    g = lambda_targets(cfg, ts, tr)
    tm = lambda x: jnp.moveaxis(x, -2, 0)
    ts, ms = jax.lax.scan(lambda st, x: step_toward(cfg, st, *x), ts, (tm(s), tm(a), tm(g), tm(mask)))
    return ts, {k: jnp.mean(v) for k, v in ms.items()}


def make(cfg: LearnerConfig, shape: EnvShape) -> Agent:
    """Tabular Q-learning on the discretized state `Observation.state`."""
    tables = "one table shared by all robots" if cfg.tabular.tables == "shared" else f"{shape.num_robots} tables"
    form = "Formula 3" if not cfg.td_lambda else f"{cfg.tabular.trace.capitalize()}'s Q({cfg.td_lambda:g})"
    return Agent(
        name="tabular",
        describe=f"tabular Q-learning ({form}): {shape.num_states} states x {shape.num_actions} actions, {tables}",
        init=lambda key: init(cfg, shape.num_states, shape.num_actions, shape.num_robots),
        act=lambda ts, obs, key, greedy: act(cfg, ts, obs.state, key, greedy),
        update=lambda ts, tr: update_rollout(cfg, ts, tr),
        epsilon=lambda ts: epsilon(cfg, ts.step),
    )


# The table of the experiment's arms: its state and step size (the experiment's batch of 512
# worlds visits the motion state's 43 776 entries; the CPU's 64 worlds do not)
GPU_TABLE = {"discretizer.scheme": "motion", "learner.tabular.step_size": "decay"}


def resolve(run) -> dict:
    """The 'decay' step size's alpha_decay_steps (None -> the run's loop.steps); only where it is
    used, so runs of the other step sizes stay equal."""
    tab = run.learner.tabular
    if tab.step_size == "decay" and tab.alpha_decay_steps is None:
        return {"learner.tabular.alpha_decay_steps": run.loop.steps}
    return {}


def per_robot(cfg: LearnerConfig) -> Optional[str]:
    return "keeps one Q-table per robot" if cfg.tabular.tables == "per_robot" else None


SPEC = LearnerSpec(
    name="tabular", make=make, config=TabularConfig, resolve=resolve, per_robot=per_robot,
    update_passes={"": (1, "a table update, cheaper than one gradient step: an upper bound"),
                   "qlambda": (1, "a table update per step of the rollout, cheaper than one gradient step: an upper "
                                  "bound")},
    aliases={"community": "community", "baseline": "independent"},
    # "": the paper's learner (Formula 3, one step at a time); qlambda: Watkins's Q(0.9) over
    # rollouts of 25 steps
    # both tables of the experiment on the 'motion' state with a falling step size, on which each
    # learns every Table 1 setting on the GPU and on 'danger' with a constant one neither does
    # (docs/TABULAR.md, "The table converges"); a plain --agent community keeps the CPU's state
    arms={"": dict(GPU_TABLE), "qlambda": {"learner.td_lambda": 0.9, "loop.rollout_steps": 25, **GPU_TABLE}},
    # budgets: the paper's, kept though neither table's curve at 40/5 on the GPU has flattened by
    # then (docs/results/gpu/n40-k5-lam0.6 for qlambda, docs/results/gpu-h200-2026-12-17-tabular for
    # Formula 3; docs/LEARNERS.md, "Budgets"), so the reports flag them "not converged" rather than a
    # longer budget being guessed
    max_steps={"": 10_000, "qlambda": 10_000},
    pairs=(("qlambda-system", "community-system"),),
    describe="a Q-table (Formula 3; Q(lambda) with learner.td_lambda > 0)",
)
