"""What learners do with a rollout, written once for the table, the Q-network and the
actor-critic: λ-returns, GAE, and epochs of shuffled minibatches.

    G_t = r_t + γ (1 - terminal_t) [(1 - λ_t) v_t + λ_t G_{t+1}]

v_t is the learner's value of the state after step t (max_a Q(s_{t+1}, a) for Q(λ), V(s_{t+1})
for GAE), taken before any reset, so a truncated episode bootstraps from the state it was cut
in and an arrival (terminal) does not bootstrap. λ_t is λ where the return may run on into the
next step of the rollout, and 0 where it may not: at the rollout's last step (which bootstraps
from v), at the end of a world's episode (the next step is another episode's) and, for Watkins's
Q(λ), where the next action was exploratory. λ = 0 is the one-step target r_t + γ v_t.

GAE(λ) (Schulman et al. 2016) is the same recursion less the value: A_t = G_t - V(s_t).

Time is the leading axis of every argument here: (T, ...). (rlax has these recursions, but its
distribution dependency pulls in a nightly TensorFlow Probability, so they are written here.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def trace_lambdas(last: jax.Array, lam: float, keep: jax.Array | None = None) -> jax.Array:
    """λ_t (T, ...): `lam` where the return runs on from step t into step t + 1.

    Args:
      last: (T, ...) bool, the world's episode ended at step t.
      lam: the trace decay λ in [0, 1].
      keep: (T, ...) bool or None, whether step t + 1 keeps the trace (Watkins: its action was
        the greedy one); its last row is not read.
    """
    go = ~last
    if keep is not None:
        go = go & jnp.concatenate([keep[1:], jnp.zeros_like(keep[:1])], 0)
    go = go.at[-1].set(False)  # the rollout's last step bootstraps
    return jnp.where(go, jnp.float32(lam), 0.0)


def lambda_returns(r: jax.Array, v: jax.Array, terminal: jax.Array, gamma: float, lam: jax.Array | float) -> jax.Array:
    """G_t (T, ...) by a reverse scan; `lam` is λ_t (T, ...) from `trace_lambdas`, or 0.

    Args:
      r: (T, ...) rewards.
      v: (T, ...) the value of the state after each step (before a reset).
      terminal: (T, ...) bool, no bootstrap after this step.
      gamma: the discount γ.
      lam: λ_t (T, ...), or the float 0 for one-step targets.
    """
    if isinstance(lam, (int, float)) and lam == 0:
        return r + gamma * jnp.where(terminal, 0.0, v)  # Formula 3's target, without a scan

    def back(g_next, x):
        r_t, v_t, term_t, lam_t = x
        g = r_t + gamma * jnp.where(term_t, 0.0, (1.0 - lam_t) * v_t + lam_t * g_next)
        return g, g

    _, g = jax.lax.scan(back, jnp.zeros_like(r[0]), (r, v, terminal, lam), reverse=True)
    return g


def gae(r: jax.Array, value: jax.Array, next_value: jax.Array, terminal: jax.Array, gamma: float,
        lam: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(advantages, value targets) (T, ...): GAE(λ) with the cuts of `trace_lambdas`.

    Args:
      value: (T, ...) V(s_t) when the step was taken.
      next_value: (T, ...) V of the state after the step (before a reset).
    """
    target = lambda_returns(r, next_value, terminal, gamma, lam)
    return target - value, target


def minibatch_epochs(key: jax.Array, data, epochs: int, minibatches: int, step, carry):
    """`step(carry, minibatch) -> (carry, metrics)` over `epochs` shuffles of `data` (a pytree of
    (P, ...) arrays) cut into `minibatches` equal parts (P mod minibatches samples, different
    ones each epoch, sit out). Returns (carry, metrics averaged over the gradient steps)."""
    p = jax.tree.leaves(data)[0].shape[0]
    size = p // minibatches

    def epoch(c, k):
        parts = jax.random.permutation(k, p)[: size * minibatches].reshape(minibatches, size)
        return jax.lax.scan(lambda cc, idx: step(cc, jax.tree.map(lambda x: x[idx], data)), c, parts)

    carry, ms = jax.lax.scan(epoch, carry, jax.random.split(key, epochs))
    return carry, jax.tree.map(jnp.mean, ms)


def flat_samples(tree, trailing: int = 0):
    """(…, T, N, ...) arrays as (P, ...) samples, P = every leading entry (worlds, steps, robots);
    `trailing` is the number of per-sample axes (1 for observation features)."""
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[x.ndim - trailing:]), tree)


def gradient_steps(loop, epochs: int, minibatches: int) -> int:
    """The gradient steps of a run that takes `epochs` x `minibatches` of them on every rollout
    (what a learning-rate schedule over the whole run spans)."""
    return max(1, loop.steps // loop.rollout_steps) * epochs * minibatches
