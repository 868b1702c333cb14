"""Deep Q-learning on the continuous state s_i = [x_i, x̄_c(i)] (flax + optax).

Algorithm: parallel Q-learning in the manner of PQN (arXiv 2407.04811) with one-step targets
(lambda = 0) and a Double-DQN target network:

  * no replay buffer: every env step gives B x N fresh transitions from many parallel worlds,
    which decorrelates the batch; one gradient step per env step on their masked mean loss;
  * target y = r + gamma (1 - terminal) Q_target(s', argmax_a Q(s', a)), a hard copy of the online
    parameters every `target_every` steps (Double DQN);
  * an MLP with LayerNorm after every hidden layer (PQN's stabiliser), parameters shared by all
    robots; optional learned robot-community embedding is left out;
  * Adam with global-norm gradient clipping and a linearly decaying learning rate;
  * epsilon-greedy with the same linear schedule as the tabular learner.

The learner only sees arrays: `init(cfg, obs_size, num_actions, key)` and `update` on any
batched discrete-action problem, so it can be checked on a known MDP.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Deep Q-network settings."""

    hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths."""
    lr: float = 1e-3
    """Initial Adam learning rate."""
    lr_end_frac: float = 0.1
    """Learning rate at the end of `lr_decay_steps`, as a fraction of `lr`."""
    lr_decay_steps: int = 5000
    """Steps of the linear learning-rate decay."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    gamma: float = 0.95
    """Discount factor."""
    target_every: int = 50
    """Steps between hard target-network updates."""
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_steps: int = 2000

    def __post_init__(self):
        from commq_mjx.config import _require

        _require(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden),
                 "hidden", self.hidden, "one or more positive layer widths")
        _require(self.lr > 0, "lr", self.lr, "a number > 0")
        _require(0 < self.lr_end_frac <= 1, "lr_end_frac", self.lr_end_frac, "in (0, 1]")
        _require(0 <= self.gamma < 1, "gamma", self.gamma, "in [0, 1)")
        for name in ("lr_decay_steps", "target_every", "eps_decay_steps"):
            v = getattr(self, name)
            _require(isinstance(v, int) and v >= 1, name, v, "an integer >= 1")
        _require(self.max_grad_norm > 0, "max_grad_norm", self.max_grad_norm, "a number > 0")


class QNetwork(nn.Module):
    hidden: Sequence[int]
    num_actions: int

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.Dense(h)(x)
            x = nn.LayerNorm()(x)
            x = nn.relu(x)
        return nn.Dense(self.num_actions)(x)


@struct.dataclass
class DQNState:
    params: dict
    target_params: dict
    opt_state: optax.OptState
    step: jax.Array


def _net(cfg: DQNConfig, num_actions: int) -> QNetwork:
    return QNetwork(tuple(cfg.hidden), num_actions)


def _optimizer(cfg: DQNConfig) -> optax.GradientTransformation:
    sched = optax.linear_schedule(cfg.lr, cfg.lr * cfg.lr_end_frac, cfg.lr_decay_steps)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(sched))


def init(cfg: DQNConfig, obs_size: int, num_actions: int, key: jax.Array) -> DQNState:
    params = _net(cfg, num_actions).init(key, jnp.zeros((1, obs_size)))
    target = jax.tree.map(jnp.copy, params)  # its own buffers: the training chunk donates its input
    return DQNState(params=params, target_params=target, opt_state=_optimizer(cfg).init(params),
                    step=jnp.zeros((), jnp.int32))


def epsilon(cfg: DQNConfig, step: jax.Array) -> jax.Array:
    frac = jnp.clip(step / cfg.eps_decay_steps, 0.0, 1.0)
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


def act(cfg: DQNConfig, ts: DQNState, obs: jax.Array, key: jax.Array, num_actions: int,
        greedy: bool = False) -> jax.Array:
    """epsilon-greedy (or greedy) actions (…, N) for observations (…, N, D)."""
    best = jnp.argmax(_net(cfg, num_actions).apply(ts.params, obs), axis=-1).astype(jnp.int32)
    if greedy:
        return best
    k1, k2 = jax.random.split(key)
    explore = jax.random.uniform(k1, best.shape) < epsilon(cfg, ts.step)
    return jnp.where(explore, jax.random.randint(k2, best.shape, 0, num_actions, jnp.int32), best)


def update(cfg: DQNConfig, ts: DQNState, obs, a, r, next_obs, terminal, mask,
           num_actions: int) -> tuple[DQNState, dict]:
    """One gradient step on the masked mean squared TD error of a batch (…, N)."""
    net = _net(cfg, num_actions)
    q_next_online = net.apply(ts.params, next_obs)
    q_next_target = net.apply(ts.target_params, next_obs)
    a_star = jnp.argmax(q_next_online, axis=-1)
    boot = jnp.take_along_axis(q_next_target, a_star[..., None], -1)[..., 0]
    target = jax.lax.stop_gradient(r + cfg.gamma * jnp.where(terminal, 0.0, boot))
    w = mask.astype(jnp.float32)

    def loss_fn(params):
        q = jnp.take_along_axis(net.apply(params, obs), a[..., None], -1)[..., 0]
        td = (q - target) * w
        return jnp.sum(td * td) / jnp.maximum(jnp.sum(w), 1.0), td

    (loss, td), grads = jax.value_and_grad(loss_fn, has_aux=True)(ts.params)
    updates, opt_state = _optimizer(cfg).update(grads, ts.opt_state, ts.params)
    params = optax.apply_updates(ts.params, updates)
    step = ts.step + 1
    target_params = jax.tree.map(lambda t, p: jnp.where(step % cfg.target_every == 0, p, t),
                                 ts.target_params, params)
    metrics = {"train/loss": loss, "train/td_abs": jnp.sum(jnp.abs(td)) / jnp.maximum(jnp.sum(w), 1.0),
               "train/grad_norm": optax.global_norm(grads), "train/epsilon": epsilon(cfg, ts.step)}
    return DQNState(params=params, target_params=target_params, opt_state=opt_state, step=step), metrics
