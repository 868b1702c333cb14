"""Tabular Q-learning (Formula 3) over the discretized community-aware (or baseline) state.

Q(s, a) <- (1 - alpha) Q(s, a) + alpha [r + gamma max_a' Q(s', a')]

* no bootstrap past a terminal transition (a robot reaching its goal); a time-limit truncation
  bootstraps from the state the robot was in when time ran out;
* thousands of worlds update the same table(s) in one step. All targets are computed from the
  table before the step; then every distinct (table, s, a) hit k >= 1 times in the batch gets
  ONE Formula-3 update toward the mean of its k targets:
      Q(s, a) <- (1 - alpha) Q(s, a) + alpha * mean_k(target_k).
  (Applying k updates in sequence would weight the batch order; averaging makes a step
  independent of how worlds are ordered or sharded.)
* tables: one shared by all robots (homogeneous robots) or one per robot index (`Q_i` of the
  paper), shared by that robot across worlds.
* epsilon-greedy with a linear decay from eps_start to eps_end over eps_decay_steps env steps,
  constant afterwards; greedy evaluation takes argmax (first maximal action).

The baseline is this same learner on the baseline state (community digits dropped) and reward
(lambda = 0): `CommunityConfig(aware=False)`.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

TABLE_MODES = ("shared", "per_robot")


@dataclasses.dataclass(frozen=True)
class TabularConfig:
    """Tabular Q-learning settings (paper Table 1: alpha = 0.1, gamma = 0.95)."""

    alpha: float = 0.1
    """Learning rate alpha in (0, 1]."""
    gamma: float = 0.95
    """Discount factor gamma in [0, 1)."""
    tables: str = "shared"
    """'shared': one table for all robots; 'per_robot': a table per robot index."""
    eps_start: float = 1.0
    """Exploration rate at step 0."""
    eps_end: float = 0.05
    """Exploration rate after the decay."""
    eps_decay_steps: int = 2000
    """Env steps over which epsilon falls linearly from eps_start to eps_end."""
    q_init: float = 0.0
    """Initial value of every table entry."""

    def __post_init__(self):
        from commq_mjx.config import _require

        _require(0.0 < self.alpha <= 1.0, "alpha", self.alpha, "in (0, 1]")
        _require(0.0 <= self.gamma < 1.0, "gamma", self.gamma, "in [0, 1)")
        _require(self.tables in TABLE_MODES, "tables", self.tables, f"one of {TABLE_MODES}")
        for name in ("eps_start", "eps_end"):
            v = getattr(self, name)
            _require(0.0 <= v <= 1.0, name, v, "in [0, 1]")
        _require(isinstance(self.eps_decay_steps, int) and self.eps_decay_steps >= 1,
                 "eps_decay_steps", self.eps_decay_steps, "an integer >= 1")
        _require(math.isfinite(self.q_init), "q_init", self.q_init, "a finite number")


@struct.dataclass
class TabularState:
    q: jax.Array  # (T, S, A), T = 1 (shared) or N (per robot)
    step: jax.Array  # updates applied = env steps taken (int32); drives the epsilon schedule


def init(cfg: TabularConfig, num_states: int, num_actions: int, num_robots: int) -> TabularState:
    t = 1 if cfg.tables == "shared" else num_robots
    return TabularState(q=jnp.full((t, num_states, num_actions), cfg.q_init, jnp.float32),
                        step=jnp.zeros((), jnp.int32))


def epsilon(cfg: TabularConfig, step: jax.Array) -> jax.Array:
    frac = jnp.clip(step / cfg.eps_decay_steps, 0.0, 1.0)
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


def _table_index(q: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Table id for each robot of a (…, N) batch: 0 when shared, the robot index otherwise."""
    n = shape[-1]
    return jnp.broadcast_to(jnp.arange(n) if q.shape[0] > 1 else jnp.zeros((n,), jnp.int32), shape)


def q_values(ts: TabularState, s: jax.Array) -> jax.Array:
    """Q rows (…, N, A) for state indices s (…, N)."""
    return ts.q[_table_index(ts.q, s.shape), s]


def act(cfg: TabularConfig, ts: TabularState, s: jax.Array, key: jax.Array, greedy: bool = False) -> jax.Array:
    """epsilon-greedy (or greedy) actions (…, N) int32 for state indices s (…, N)."""
    best = jnp.argmax(q_values(ts, s), axis=-1).astype(jnp.int32)
    if greedy:
        return best
    k_explore, k_action = jax.random.split(key)
    explore = jax.random.uniform(k_explore, s.shape) < epsilon(cfg, ts.step)
    rand = jax.random.randint(k_action, s.shape, 0, ts.q.shape[-1], jnp.int32)
    return jnp.where(explore, rand, best)


def td_targets(cfg: TabularConfig, ts: TabularState, r, s_next, terminal) -> jax.Array:
    boot = jnp.max(q_values(ts, s_next), axis=-1)
    return r + cfg.gamma * jnp.where(terminal, 0.0, boot)


def update(cfg: TabularConfig, ts: TabularState, s, a, r, s_next, terminal, mask) -> tuple[TabularState, dict]:
    """One batched Formula-3 step. All arguments (…, N); `mask` False drops a transition
    (robots parked at their goal). Returns the new state and `train/` metrics."""
    target = td_targets(cfg, ts, r, s_next, terminal)
    t = _table_index(ts.q, s.shape)
    w = mask.astype(jnp.float32)
    flat = lambda x: x.reshape(-1)
    idx = (flat(t), flat(s), flat(a))
    total = jnp.zeros_like(ts.q).at[idx].add(flat(target * w))
    count = jnp.zeros_like(ts.q).at[idx].add(flat(w))
    hit = count > 0
    mean_target = total / jnp.maximum(count, 1.0)
    q = jnp.where(hit, (1.0 - cfg.alpha) * ts.q + cfg.alpha * mean_target, ts.q)
    td = (target - ts.q[t, s, a]) * w
    n = jnp.maximum(jnp.sum(w), 1.0)
    metrics = {
        "train/td_abs": jnp.sum(jnp.abs(td)) / n,
        "train/epsilon": epsilon(cfg, ts.step),
        "train/table_coverage": jnp.mean(jnp.any(q != cfg.q_init, axis=-1).astype(jnp.float32)),
    }
    return ts.replace(q=q, step=ts.step + 1), metrics
