"""IPPO: independent PPO with parameters shared by all robots (de Witt et al. 2020; the MARL
baseline as JaxMARL and PureJaxRL run it), on the same observation as the Q-learners.

Per rollout of T steps of every parallel world (`loop.rollout_steps`):

  * each robot samples its action from a categorical policy; the loop keeps the policy's
    log-probability and the critic's value of every step (`LearnerSpec.needs`);
  * GAE(λ) advantages and value targets by a reverse scan (`agents.rollouts`), bootstrapping
    from V(s') of the state a time-limit truncation cut (an arrival does not bootstrap) and from
    V(s_T) at the rollout's end;
  * E epochs of M shuffled minibatches of robot transitions, each a gradient step on the clipped
    surrogate, the clipped value loss and an entropy bonus, advantages normalised per
    minibatch; a parked robot's steps are left out;
  * separate actor and critic MLPs (tanh, orthogonal initialisation: JaxMARL's `ActorCritic`),
    Adam with global-norm clipping and a learning rate annealed linearly to 0.

Greedy evaluation takes the policy's most probable action.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from flax.linen.initializers import constant, orthogonal

from commq_mjx.agents.base import (
    Agent,
    EnvShape,
    LearnerConfig,
    LearnerSpec,
    Observation,
    Transition,
    masked_mean,
    rollout_steps,
)
from commq_mjx.agents.rollouts import flat_samples, gae, gradient_steps, minibatch_epochs, trace_lambdas
from commq_mjx.checks import Part, count_or_none, counts, flags, nonnegative, positive, unit, widths


@dataclasses.dataclass(frozen=True)
class IPPOConfig(Part):
    """IPPO: a shared actor-critic, GAE(lambda = learner.td_lambda), clipped surrogate."""

    hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths of the actor and of the critic (tanh after each)."""
    lr: float = 5e-4
    """Initial Adam learning rate (JaxMARL: 2.5e-4 on MPE, 5e-4 on Robotarium navigation)."""
    anneal_lr: bool = True
    """Anneal the learning rate linearly to 0 over the run's gradient steps."""
    lr_decay_steps: Optional[int] = None
    """Gradient steps of that annealing; None: every gradient step of the run, resolved when it starts."""
    epochs: int = 4
    """Passes over each rollout."""
    minibatches: int = 4
    """Minibatches each pass is cut into (each a gradient step)."""
    clip_eps: float = 0.2
    """PPO's ratio clip (and the value clip)."""
    ent_coef: float = 0.01
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""

    def _normalize(self):
        object.__setattr__(self, "hidden", tuple(self.hidden))

    def _check(self):
        widths(self)
        positive(self, ("lr", "max_grad_norm", "vf_coef"))
        nonnegative(self, ("ent_coef",))
        unit(self, ("clip_eps",), lo_open=True)
        counts(self, ("epochs", "minibatches"))
        flags(self, ("anneal_lr",))
        count_or_none(self, "lr_decay_steps", "the run's gradient steps")


class ActorCritic(nn.Module):
    """Policy logits (…, A) and value (…) from observations (…, D)."""

    hidden: Sequence[int]
    num_actions: int

    @nn.compact
    def __call__(self, x):
        def trunk(h):
            for width in self.hidden:
                h = nn.tanh(nn.Dense(width, kernel_init=orthogonal(np.sqrt(2)), bias_init=constant(0.0))(h))
            return h

        logits = nn.Dense(self.num_actions, kernel_init=orthogonal(0.01), bias_init=constant(0.0))(trunk(x))
        value = nn.Dense(1, kernel_init=orthogonal(1.0), bias_init=constant(0.0))(trunk(x))
        return logits, value[..., 0]


@struct.dataclass
class IPPOState:
    params: Any
    opt_state: optax.OptState
    step: jax.Array  # env steps learnt from (int32)
    key: jax.Array  # for the minibatches' shuffles


def _net(cfg: LearnerConfig, num_actions: int) -> ActorCritic:
    return ActorCritic(tuple(cfg.ippo.hidden), num_actions)


def _optimizer(cfg: LearnerConfig) -> optax.GradientTransformation:
    p = cfg.ippo
    lr = p.lr
    if p.anneal_lr:
        if p.lr_decay_steps is None:
            raise ValueError("learner.ippo.lr_decay_steps is unresolved: build the learner from config.resolve(run)")
        lr = optax.linear_schedule(p.lr, 0.0, p.lr_decay_steps)
    return optax.chain(optax.clip_by_global_norm(p.max_grad_norm), optax.adam(lr, eps=1e-5))


def init(cfg: LearnerConfig, obs_size: int, num_actions: int, key: jax.Array) -> IPPOState:
    k_net, k_loop = jax.random.split(key)
    params = _net(cfg, num_actions).init(k_net, jnp.zeros((1, obs_size)))
    return IPPOState(params=params, opt_state=_optimizer(cfg).init(params), step=jnp.zeros((), jnp.int32), key=k_loop)


def act(cfg: LearnerConfig, ts: IPPOState, obs: jax.Array, key: jax.Array, num_actions: int,
        greedy: bool = False) -> jax.Array:
    """Sampled (or most probable) actions (…, N) for observations (…, N, D)."""
    logits, _ = _net(cfg, num_actions).apply(ts.params, obs)
    if greedy:
        return jnp.argmax(logits, axis=-1).astype(jnp.int32)
    return jax.random.categorical(key, logits).astype(jnp.int32)


def explore(cfg: LearnerConfig, ts: IPPOState, obs: Observation, key: jax.Array,
            num_actions: int) -> tuple[jax.Array, dict]:
    """Sampled actions with the policy's log-probability and the critic's value."""
    logits, value = _net(cfg, num_actions).apply(ts.params, obs.features)
    a = jax.random.categorical(key, logits).astype(jnp.int32)
    log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), a[..., None], -1)[..., 0]
    return a, {"value": value, "log_prob": log_prob}


def update(cfg: LearnerConfig, ts: IPPOState, tr: Transition, num_actions: int) -> tuple[IPPOState, dict]:
    """A rollout (…, T, N): GAE(λ), then epochs x minibatches of PPO gradient steps."""
    t = rollout_steps(tr)  # first: it checks the shapes
    p, net, opt = cfg.ippo, _net(cfg, num_actions), _optimizer(cfg)
    tm = lambda x: jnp.moveaxis(x, -2, 0)
    _, next_value = net.apply(ts.params, tr.next_obs.features)
    lam = trace_lambdas(tm(tr.last), cfg.td_lambda)
    adv, target = gae(tm(tr.r), tm(tr.extras["value"]), tm(next_value), tm(tr.terminal), cfg.gamma, lam)
    back = lambda x: jax.lax.stop_gradient(jnp.moveaxis(x, 0, -2))
    data = {"obs": flat_samples(tr.obs.features, 1), "a": flat_samples(tr.a),
            "log_prob": flat_samples(tr.extras["log_prob"]), "value": flat_samples(tr.extras["value"]),
            "adv": flat_samples(back(adv)), "target": flat_samples(back(target)),
            "w": flat_samples(tr.mask).astype(jnp.float32)}
    key, k_mb = jax.random.split(ts.key)

    def grad_step(c, mb):
        params, opt_state = c
        w = mb["w"]

        def loss_fn(prm):
            logits, value = net.apply(prm, mb["obs"])
            logp_all = jax.nn.log_softmax(logits)
            logp = jnp.take_along_axis(logp_all, mb["a"][:, None], -1)[:, 0]
            v_clipped = mb["value"] + jnp.clip(value - mb["value"], -p.clip_eps, p.clip_eps)
            v_loss = 0.5 * masked_mean(jnp.maximum((value - mb["target"]) ** 2, (v_clipped - mb["target"]) ** 2), w)
            mu = masked_mean(mb["adv"], w)
            sd = jnp.sqrt(masked_mean((mb["adv"] - mu) ** 2, w))
            a_n = (mb["adv"] - mu) / (sd + 1e-8)
            ratio = jnp.exp(logp - mb["log_prob"])
            surrogate = jnp.minimum(ratio * a_n, jnp.clip(ratio, 1 - p.clip_eps, 1 + p.clip_eps) * a_n)
            pg_loss = -masked_mean(surrogate, w)
            entropy = masked_mean(-jnp.sum(jnp.exp(logp_all) * logp_all, -1), w)
            total = pg_loss + p.vf_coef * v_loss - p.ent_coef * entropy
            clipped = masked_mean((jnp.abs(ratio - 1) > p.clip_eps).astype(jnp.float32), w)
            return total, {"train/loss": total, "train/policy_loss": pg_loss, "train/value_loss": v_loss,
                           "train/entropy": entropy, "train/clip_fraction": clipped}

        (_, m), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        m["train/grad_norm"] = optax.global_norm(grads)
        return (optax.apply_updates(params, updates), opt_state), m

    (params, opt_state), m = minibatch_epochs(k_mb, data, p.epochs, p.minibatches, grad_step,
                                              (ts.params, ts.opt_state))
    m["train/value_target"] = masked_mean(data["target"], data["w"])
    return IPPOState(params=params, opt_state=opt_state, step=ts.step + t, key=key), m


def make(cfg: LearnerConfig, shape: EnvShape) -> Agent:
    """IPPO on the continuous observation `Observation.features`."""
    a, p = shape.num_actions, cfg.ippo
    width = "x".join(map(str, p.hidden))
    return Agent(
        name="ippo",
        describe=(f"IPPO: actor and critic {shape.observation_size} -> {width} (tanh) shared by all robots, "
                  f"{a} actions; GAE({cfg.td_lambda:g}), clip {p.clip_eps:g}, {p.epochs} epochs x {p.minibatches} "
                  f"minibatches per rollout"),
        init=lambda key: init(cfg, shape.observation_size, a, key),
        act=lambda ts, obs, key, greedy: act(cfg, ts, obs.features, key, a, greedy),
        update=lambda ts, tr: update(cfg, ts, tr, a),
        epsilon=lambda ts: jnp.zeros(()),
        explore=lambda ts, obs, key: explore(cfg, ts, obs, key, a),
        exploration=f"a stochastic policy (entropy bonus {p.ent_coef:g})",
    )


def resolve(run) -> dict:
    """The learning-rate annealing over every gradient step of the run."""
    p, loop = run.learner.ippo, run.loop
    if p.lr_decay_steps is not None or not p.anneal_lr:
        return {}
    return {"learner.ippo.lr_decay_steps": gradient_steps(loop, p.epochs, p.minibatches)}


# The budget (`LearnerSpec.max_steps`): read from the ippo-system curves at 40/5 on the GPU
# (docs/results/gpu/n40-k5-lam0.6, ippo-system@3000 and @10000; what they showed:
# docs/LEARNERS.md, "Budgets").
SPEC = LearnerSpec(
    name="ippo", make=make, config=IPPOConfig, aliases={"ippo": "community", "ippo-baseline": "independent"},
    needs=("value", "log_prob"), rollout_steps=25, td_lambda=0.95, arms={"ippo": {}}, max_steps={"ippo": 10_000},
    pairs=(("ippo-system", "pqn-system"),), resolve=resolve,
    update_passes={"ippo": (8, "4 epochs over each rollout (learner.ippo.epochs) through two trunks (actor and "
                               "critic)")},
    describe="IPPO: a shared actor-critic with GAE(lambda) and PPO's clipped surrogate",
)
