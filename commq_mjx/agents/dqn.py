"""Deep Q-learning on the continuous state s_i = [x_i, x̄_c(i)] (flax + optax).

Algorithm: parallel Q-learning in the manner of PQN (arXiv 2407.04811) with one-step targets
(lambda = 0) and a Double-DQN target network:

  * no replay buffer: every env step gives B x N fresh transitions from many parallel worlds,
    which decorrelates the batch; one gradient step per env step on their masked mean loss (or
    on a slice of the worlds that rotates from step to step: `dqn.update_fraction`);
  * target y = r + gamma (1 - terminal) Q_target(s', argmax_a Q(s', a)), a hard copy of the online
    parameters every `target_every` steps (Double DQN);
  * an MLP with LayerNorm after every hidden layer (PQN's stabiliser), parameters shared by all
    robots;
  * Adam with global-norm gradient clipping and a linearly decaying learning rate;
  * epsilon-greedy with the same linear schedule as the tabular learner.

The learner only sees arrays: `init(cfg, obs_size, num_actions, key)` and `update` on any
batched discrete-action problem, so it can be checked on a known MDP.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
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
from commq_mjx.checks import Part, counts, positive, require, short, unit, widths


@dataclasses.dataclass(frozen=True)
class DQNConfig(Part):
    """Deep Q-network, one-step Double-DQN targets (the form before PQN: learner.name=pqn)."""

    hidden: Annotated[tuple[int, ...], short("--hidden")] = (128, 128)
    """Hidden layer widths."""
    lr: Annotated[float, short("--lr")] = 1e-3
    """Initial Adam learning rate."""
    lr_end_frac: float = 0.1
    """Learning rate at the end of `lr_decay_steps`, as a fraction of `lr`."""
    lr_decay_steps: Annotated[int, short("--lr-decay-steps")] = 5000
    """Steps of the linear learning-rate decay."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    target_every: Annotated[int, short("--target-every")] = 50
    """Steps between hard target-network updates."""
    update_fraction: float = 1.0
    """Fraction of the worlds whose transitions one gradient step reads: a slice that rotates
    from step to step, so every world is read once every 1 / fraction steps. 1 reads all (every
    env step gives B x N transitions; a smaller slice trades samples per step for a cheaper update)."""

    def _normalize(self):
        object.__setattr__(self, "hidden", tuple(self.hidden))

    def _check(self):
        widths(self)
        positive(self, ("lr", "max_grad_norm"))
        unit(self, ("lr_end_frac", "update_fraction"), lo_open=True)
        counts(self, ("lr_decay_steps", "target_every"))


class QNetwork(nn.Module):
    """An MLP with LayerNorm after every hidden layer (PQN's stabiliser)."""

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


def _net(cfg: LearnerConfig, num_actions: int) -> QNetwork:
    return QNetwork(tuple(cfg.dqn.hidden), num_actions)


def _optimizer(cfg: LearnerConfig) -> optax.GradientTransformation:
    d = cfg.dqn
    sched = optax.linear_schedule(d.lr, d.lr * d.lr_end_frac, d.lr_decay_steps)
    return optax.chain(optax.clip_by_global_norm(d.max_grad_norm), optax.adam(sched))


def init(cfg: LearnerConfig, obs_size: int, num_actions: int, key: jax.Array) -> DQNState:
    params = _net(cfg, num_actions).init(key, jnp.zeros((1, obs_size)))
    target = jax.tree.map(jnp.copy, params)  # its own buffers: the training chunk donates its input
    return DQNState(params=params, target_params=target, opt_state=_optimizer(cfg).init(params),
                    step=jnp.zeros((), jnp.int32))


def epsilon(cfg: LearnerConfig, step: jax.Array) -> jax.Array:
    return linear_epsilon(cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps, step)


def act(cfg: LearnerConfig, ts: DQNState, obs: jax.Array, key: jax.Array, num_actions: int,
        greedy: bool = False) -> jax.Array:
    """epsilon-greedy (or greedy) actions (…, N) for observations (…, N, D)."""
    best = jnp.argmax(_net(cfg, num_actions).apply(ts.params, obs), axis=-1).astype(jnp.int32)
    if greedy:
        return best
    return epsilon_greedy(best, epsilon(cfg, ts.step), num_actions, key)


def world_slice(step: jax.Array, batch: int, fraction: float) -> jax.Array:
    """Indices of the ceil(fraction x batch) worlds a gradient step reads at `step`: consecutive,
    starting where the last step's slice ended (wrapping), so all are read in turn."""
    m = min(batch, max(1, math.ceil(fraction * batch - 1e-9)))
    return (step * m + jnp.arange(m)) % batch


def update(cfg: LearnerConfig, ts: DQNState, obs, a, r, next_obs, terminal, mask,
           num_actions: int, steps: int = 1) -> tuple[DQNState, dict]:
    """One gradient step on the masked mean squared TD error of a batch (B, …): of the slice of
    its leading axis that `dqn.update_fraction` selects (all of it by default). `steps`: the env
    steps the batch holds (the step counter, hence epsilon and the target copies, counts them)."""
    if cfg.dqn.update_fraction < 1.0:
        idx = world_slice(ts.step, obs.shape[0], cfg.dqn.update_fraction)
        obs, a, r, next_obs, terminal, mask = (jnp.take(x, idx, axis=0)
                                               for x in (obs, a, r, next_obs, terminal, mask))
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
    step = ts.step + steps
    copy = (step // cfg.dqn.target_every) > (ts.step // cfg.dqn.target_every)  # a multiple was passed
    target_params = jax.tree.map(lambda t, p: jnp.where(copy, p, t),
                                 ts.target_params, params)
    metrics = {"train/loss": loss, "train/td_abs": jnp.sum(jnp.abs(td)) / jnp.maximum(jnp.sum(w), 1.0),
               "train/grad_norm": optax.global_norm(grads)}
    return DQNState(params=params, target_params=target_params, opt_state=opt_state, step=step), metrics


def update_rollout(cfg: LearnerConfig, ts: DQNState, tr: Transition, num_actions: int) -> tuple[DQNState, dict]:
    """A rollout (B, T, N): its T steps of every world as one batch of one gradient step."""
    t = rollout_steps(tr)
    merge = lambda x, k: x.reshape((-1,) + x.shape[x.ndim - 1 - k:])  # (B, T, N, ...) -> (B T, N, ...)
    return update(cfg, ts, merge(tr.obs.features, 1), merge(tr.a, 0), merge(tr.r, 0), merge(tr.next_obs.features, 1),
                  merge(tr.terminal, 0), merge(tr.mask, 0), num_actions, t)


def make(cfg: LearnerConfig, shape: EnvShape) -> Agent:
    """Deep Q-learning on the continuous observation `Observation.features`."""
    a = shape.num_actions
    width = "x".join(map(str, cfg.dqn.hidden))
    return Agent(
        name="dqn",
        describe=f"deep Q-network {shape.observation_size} -> {width} (LayerNorm) -> {a} actions, shared by all robots",
        init=lambda key: init(cfg, shape.observation_size, a, key),
        act=lambda ts, obs, key, greedy: act(cfg, ts, obs.features, key, a, greedy),
        update=lambda ts, tr: update_rollout(cfg, ts, tr, a),
        epsilon=lambda ts: epsilon(cfg, ts.step),
    )


# The budget (`LearnerSpec.max_steps`): read from the dqn-system curve at 40/5 on the GPU
# (docs/results/gpu/n40-k5-lam0.6, from docs/results/gpu-h200-n40-k5-lam0.6; what it showed:
# docs/LEARNERS.md, "Budgets").
def check(cfg: LearnerConfig) -> None:
    """One-step targets only: a trace decay would be read by no update."""
    require(cfg.td_lambda in (None, 0, 0.0), "td_lambda", cfg.td_lambda,
            "0 or None for learner.name='dqn' (one-step targets; 'pqn' learns from lambda-returns)")


SPEC = LearnerSpec(
    name="dqn", make=make, config=DQNConfig, aliases={"dqn": "community", "dqn-baseline": "independent"},
    arms={"dqn": {}}, max_steps={"dqn": 10_000}, check=check, update_fraction="learner.dqn.update_fraction",
    describe="a deep Q-network with one-step Double-DQN targets and a target network",
)
