"""PQN: parallel Q-learning with λ-returns (Gallici et al., "Simplifying Deep Temporal Difference
Learning", ICLR 2025), as its authors run it (purejaxql), on s_i = [x_i, x̄_c(i)].

Per rollout of T steps of every parallel world (`loop.rollout_steps`):

  * act epsilon-greedily with the current network (no replay buffer: the many worlds decorrelate
    the data);
  * Peng's Q(λ) targets by a reverse scan over the rollout (`agents.rollouts`), bootstrapping
    from max_a Q(s', a) of the network that acted (a time-limit truncation from the state it
    was cut in; an arrival does not bootstrap) and from max_a Q(s_T, a) at the rollout's end;
  * E epochs of M shuffled minibatches of the rollout's robot transitions, each a gradient step
    on 0.5 (Q(s, a) - G)^2 (masked: a parked robot's steps are left out);
  * a LayerNorm MLP shared by all robots, RAdam with global-norm clipping and a learning rate
    falling linearly to 0 over the run; no target network (a hard-copied one, with Double-DQN
    bootstraps, with `pqn.target_every` > 0).

With λ = 0, T = 1, E = M = 1 and a target network this is the one-step deep Q-network
(`learner.name=dqn`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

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
    masked_mean,
    rollout_steps,
)
from commq_mjx.agents.dqn import QNetwork
from commq_mjx.agents.rollouts import flat_samples, gradient_steps, lambda_returns, minibatch_epochs, trace_lambdas
from commq_mjx.checks import Part, count_or_none, counts, positive, unit, widths


@dataclasses.dataclass(frozen=True)
class PQNConfig(Part):
    """PQN: Q(lambda) over rollouts, epochs of minibatches, no target network."""

    hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths (LayerNorm and ReLU after each)."""
    lr: float = 1e-3
    """Initial RAdam learning rate."""
    lr_end_frac: float = 0.0
    """Learning rate at the end of the run, as a fraction of `lr` (linear decay)."""
    lr_decay_steps: Optional[int] = None
    """Gradient steps of that decay; None: every gradient step of the run (loop.steps / T x
    epochs x minibatches), resolved when it starts."""
    epochs: int = 2
    """Passes over each rollout."""
    minibatches: int = 16
    """Minibatches each pass is cut into (each a gradient step)."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    target_every: int = 0
    """0: no target network (PQN). k > 0: a target network, hard-copied every k gradient steps,
    giving Double-DQN bootstraps."""

    def _normalize(self):
        object.__setattr__(self, "hidden", tuple(self.hidden))

    def _check(self):
        widths(self)
        positive(self, ("lr", "max_grad_norm"))
        unit(self, ("lr_end_frac",))
        counts(self, ("epochs", "minibatches"))
        counts(self, ("target_every",), low=0)
        count_or_none(self, "lr_decay_steps", "the run's gradient steps")


@struct.dataclass
class PQNState:
    params: Any
    target_params: Any  # None without a target network
    opt_state: optax.OptState
    step: jax.Array  # env steps learnt from (int32): drives epsilon
    grad_steps: jax.Array  # int32
    key: jax.Array  # for the minibatches' shuffles


def _net(cfg: LearnerConfig, num_actions: int) -> QNetwork:
    return QNetwork(tuple(cfg.pqn.hidden), num_actions)


def _optimizer(cfg: LearnerConfig) -> optax.GradientTransformation:
    p = cfg.pqn
    if p.lr_decay_steps is None:
        raise ValueError("learner.pqn.lr_decay_steps is unresolved: build the learner from config.resolve(run)")
    sched = optax.linear_schedule(p.lr, p.lr * p.lr_end_frac, p.lr_decay_steps)
    return optax.chain(optax.clip_by_global_norm(p.max_grad_norm), optax.radam(sched))


def init(cfg: LearnerConfig, obs_size: int, num_actions: int, key: jax.Array) -> PQNState:
    k_net, k_loop = jax.random.split(key)
    params = _net(cfg, num_actions).init(k_net, jnp.zeros((1, obs_size)))
    target = jax.tree.map(jnp.copy, params) if cfg.pqn.target_every > 0 else None
    return PQNState(params=params, target_params=target, opt_state=_optimizer(cfg).init(params),
                    step=jnp.zeros((), jnp.int32), grad_steps=jnp.zeros((), jnp.int32), key=k_loop)


def epsilon(cfg: LearnerConfig, step: jax.Array) -> jax.Array:
    return linear_epsilon(cfg.eps_start, cfg.eps_end, cfg.eps_decay_steps, step)


def act(cfg: LearnerConfig, ts: PQNState, obs: jax.Array, key: jax.Array, num_actions: int,
        greedy: bool = False) -> jax.Array:
    """epsilon-greedy (or greedy) actions (…, N) for observations (…, N, D)."""
    best = jnp.argmax(_net(cfg, num_actions).apply(ts.params, obs), axis=-1).astype(jnp.int32)
    if greedy:
        return best
    return epsilon_greedy(best, epsilon(cfg, ts.step), num_actions, key)


def bootstrap(cfg: LearnerConfig, ts: PQNState, next_obs: jax.Array, num_actions: int) -> jax.Array:
    """max_a Q(s', a) (…) of the network that acted, or with a target network Q_target(s',
    argmax_a Q(s', a)) (Double DQN)."""
    net = _net(cfg, num_actions)
    q_next = net.apply(ts.params, next_obs)
    if ts.target_params is None:
        return jnp.max(q_next, axis=-1)
    a_star = jnp.argmax(q_next, axis=-1)
    return jnp.take_along_axis(net.apply(ts.target_params, next_obs), a_star[..., None], -1)[..., 0]


def lambda_targets(cfg: LearnerConfig, ts: PQNState, tr: Transition, num_actions: int) -> jax.Array:
    """Peng's Q(λ) return G_t (…, T, N) of every step of a rollout."""
    tm = lambda x: jnp.moveaxis(x, -2, 0)
    boot = bootstrap(cfg, ts, tr.next_obs.features, num_actions)
    lam = trace_lambdas(tm(tr.last), cfg.td_lambda) if cfg.td_lambda > 0 else 0.0
    g = lambda_returns(tm(tr.r), tm(boot), tm(tr.terminal), cfg.gamma, lam)
    return jax.lax.stop_gradient(jnp.moveaxis(g, 0, -2))


def update(cfg: LearnerConfig, ts: PQNState, tr: Transition, num_actions: int) -> tuple[PQNState, dict]:
    """A rollout (…, T, N): Q(λ) targets, then epochs x minibatches of gradient steps."""
    t = rollout_steps(tr)  # first: it checks the shapes
    net, opt = _net(cfg, num_actions), _optimizer(cfg)
    g = lambda_targets(cfg, ts, tr, num_actions)
    data = {"obs": flat_samples(tr.obs.features, 1), "a": flat_samples(tr.a), "g": flat_samples(g),
            "w": flat_samples(tr.mask).astype(jnp.float32)}
    key, k_mb = jax.random.split(ts.key)

    def grad_step(c, mb):
        params, opt_state, target, n = c

        def loss_fn(p):
            q = jnp.take_along_axis(net.apply(p, mb["obs"]), mb["a"][:, None], -1)[:, 0]
            td = q - mb["g"]
            return 0.5 * masked_mean(td * td, mb["w"]), (td, q)

        (loss, (td, q)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        n = n + 1
        if target is not None:
            target = jax.tree.map(lambda t, p: jnp.where(n % cfg.pqn.target_every == 0, p, t), target, params)
        m = {"train/loss": loss, "train/td_abs": masked_mean(jnp.abs(td), mb["w"]),
             "train/q_mean": masked_mean(q, mb["w"]), "train/grad_norm": optax.global_norm(grads)}
        return (params, opt_state, target, n), m

    c0 = (ts.params, ts.opt_state, ts.target_params, ts.grad_steps)
    (params, opt_state, target, n), m = minibatch_epochs(k_mb, data, cfg.pqn.epochs, cfg.pqn.minibatches,
                                                         grad_step, c0)
    m["train/lambda_return"] = masked_mean(data["g"], data["w"])
    return PQNState(params=params, target_params=target, opt_state=opt_state, step=ts.step + t, grad_steps=n,
                    key=key), m


def make(cfg: LearnerConfig, shape: EnvShape) -> Agent:
    """PQN on the continuous observation `Observation.features`."""
    a = shape.num_actions
    width = "x".join(map(str, cfg.pqn.hidden))
    target = (f"target network every {cfg.pqn.target_every} gradient steps" if cfg.pqn.target_every
              else "no target network")
    return Agent(
        name="pqn",
        describe=(f"PQN: Q-network {shape.observation_size} -> {width} (LayerNorm) -> {a} actions, shared by all "
                  f"robots; Peng's Q({cfg.td_lambda:g}) targets, {cfg.pqn.epochs} epochs x {cfg.pqn.minibatches} "
                  f"minibatches per rollout, {target}"),
        init=lambda key: init(cfg, shape.observation_size, a, key),
        act=lambda ts, obs, key, greedy: act(cfg, ts, obs.features, key, a, greedy),
        update=lambda ts, tr: update(cfg, ts, tr, a),
        epsilon=lambda ts: epsilon(cfg, ts.step),
    )


def resolve(run) -> dict:
    """The learning-rate decay over every gradient step of the run."""
    p, loop = run.learner.pqn, run.loop
    if p.lr_decay_steps is not None:
        return {}
    return {"learner.pqn.lr_decay_steps": gradient_steps(loop, p.epochs, p.minibatches)}


# The budget (`LearnerSpec.max_steps`): read from the pqn-system curves at 40/5 on the GPU
# (docs/bench/worlds_h100/, docs/results/gpu/n40-k5-lam0.6; what they showed: docs/LEARNERS.md,
# "Budgets").
SPEC = LearnerSpec(
    name="pqn", make=make, config=PQNConfig, aliases={"pqn": "community", "pqn-baseline": "independent"},
    rollout_steps=25, td_lambda=0.65, arms={"pqn": {}}, max_steps={"pqn": 6000},
    pairs=(("pqn-system", "dqn-system"),), resolve=resolve,
    update_passes={"pqn": (2, "2 epochs over each rollout (learner.pqn.epochs)")},
    describe="PQN: a deep Q-network with Q(lambda) targets over rollouts, no target network",
)
