"""The learner protocol: what the training loop gives a learner and what it gets back.

A learner is an `Agent`: pure `init / act / update / epsilon` functions over a learner state
pytree of its own, built by a factory `make(learner_config, shape)`. It sees arrays only (an
`Observation`, a `Transition`), never the environment or the loop, so it can be checked on any
batched discrete-action problem. Arrays carry the robots on their last batch axis: (..., N).

The loop collects a rollout of T steps of every world (`loop.rollout_steps`), then calls
`update` once on it: every field of the `Transition` is stacked (..., T, N, ...), with at least
one axis of worlds before T (`rollout_steps` checks it). T = 1 is a learner that learns from one
step at a time.

What a learner is (its names, its config part, what it needs per step, whether it learns) is
declared once, in its own module, as a `LearnerSpec`; `commq_mjx.agents` registers the modules.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, NamedTuple, Optional

import jax
import jax.numpy as jnp

# Per-step quantities a learner may ask the loop to keep beside today's fields, returned by its
# `explore` with the actions: its value estimate V(s_t) and the log-probability of the action.
EXTRAS = ("value", "log_prob")

# The `cfg` every learner function takes: the run's `config.LearnerConfig` (the shared settings
# and each learner's part). The config is made of the learners' parts, so they cannot import it.
LearnerConfig = Any


class EnvShape(NamedTuple):
    """What a learner needs to know of the world it acts in."""

    num_robots: int
    num_actions: int
    num_states: int  # size of the discrete state (tabular index range)
    observation_size: int  # length of the continuous observation
    arena_size: float = 50.0  # metres (the observation's distance scale)
    max_speed: float = 1.0  # m/s
    max_turn_rate: float = 1.0  # rad/s


class Observation(NamedTuple):
    """What each robot perceives: the continuous observation and its discretized index."""

    features: jax.Array  # (..., N, D) float
    state: jax.Array  # (..., N) int32 in [0, num_states)


class Transition(NamedTuple):
    """Experience, every field (..., N, ...): one step, or a rollout stacked (..., T, N, ...)."""

    obs: Observation
    a: jax.Array
    r: jax.Array
    next_obs: Observation  # after the step and before any reset: a truncated episode bootstraps from it
    terminal: jax.Array  # reached the goal in this step: no bootstrap
    mask: jax.Array  # the robot was still active (had not arrived before this step)
    # The world's episode ended at this step (time limit or every robot in): the next step of the
    # rollout belongs to a fresh episode, so no return runs across it.
    last: jax.Array
    extras: dict = {}  # the `LearnerSpec.needs` of this step, as `Agent.explore` returned them


class Agent(NamedTuple):
    """A learner as pure functions (configs closed over, so they are static under jit)."""

    name: str
    describe: str  # one line for the start of a run: what the learner sees and holds
    init: Callable[[jax.Array], Any]  # key -> learner state
    # (state, obs, key, greedy) -> (..., N) int32 action indices, or (..., N, 2) float (v, omega)
    # commands (a scripted policy); the env takes either
    act: Callable[[Any, Observation, jax.Array, bool], jax.Array]
    update: Callable[[Any, Transition], tuple[Any, dict]]  # rollout (..., T, N) -> (state, metrics)
    epsilon: Callable[[Any], jax.Array]  # state -> current exploration rate
    learns: bool = True  # False: a fixed policy (its training run is one chunk, for the record)
    # (state, obs, key) -> (actions, {need: (..., N)}): how it acts while training, when that is
    # more than `act(..., greedy=False)` (a policy that also reports its value and log-probability)
    explore: Optional[Callable[[Any, Observation, jax.Array], tuple[jax.Array, dict]]] = None
    exploration: str = "epsilon-greedy"  # how it explores, for the line a run starts with


@dataclasses.dataclass(frozen=True)
class LearnerSpec:
    """What a learner is, declared once in its module; the config, the loop and the experiments
    read it. Arms (`experiment.arms`): each family is a stem and the overrides it adds to the
    learner's defaults; stem S gives the arms S, S-baseline, S-system, S-fair-baseline-system and
    S-baseline-system (stem "" the paper's: community, baseline, community-system,
    fair-baseline-system, baseline-system), a fixed policy's stem one arm, its system."""

    name: str  # learner.name
    make: Callable[..., Agent]  # (learner_config, EnvShape) -> Agent
    aliases: Mapping[str, str]  # --agent NAME -> the state it sees ("community" or "independent")
    config: Optional[type] = None  # its own part of the learner config, learner.<name>
    needs: tuple[str, ...] = ()  # per-step extras (of EXTRAS) its `explore` returns
    learns: bool = True
    rollout_steps: int = 1  # loop.rollout_steps where the run leaves it None
    td_lambda: float = 0.0  # learner.td_lambda where the run leaves it None
    arms: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=dict)
    # arm stem -> its training budget in the paper's experiment: the most steps an arm of that
    # family trains (the experiment's loop.stop flat may end it earlier); each learner's module says
    # which committed learning curve sets it. A stem not named here takes `DEFAULT_MAX_STEPS`.
    max_steps: Mapping[str, int] = dataclasses.field(default_factory=dict)
    # (arm, reference arm) pairs the comparison tests beside each family's own (what a learner
    # changes against the form it replaces)
    pairs: tuple[tuple[str, str], ...] = ()
    # (run config) -> {dotted field: value}: what the learner derives from the run's length when
    # it starts (after loop.rollout_steps and learner.td_lambda are resolved)
    resolve: Optional[Callable[[Any], dict]] = None
    describe: str = ""  # one line for --help
    # (learner config) -> None: its own checks of the shared settings, raising as `checks.require`
    # does (run in the learner config's validate, after the shared settings' own)
    check: Optional[Callable[[Any], None]] = None
    # (learner config) -> why the learner holds one thing per robot (evaluated only on the robot
    # count it trained on), or None where it does not
    per_robot: Optional[Callable[[Any], Optional[str]]] = None
    # arm stem -> (passes, why): how many times its update goes over each transition through a
    # network, relative to the DQN's one gradient step per transition (`experiment.plan`'s cost of a
    # family without a measured arm; a stem not named is taken as one pass)
    update_passes: Mapping[str, tuple[float, str]] = dataclasses.field(default_factory=dict)
    # the dotted field of the share of worlds it updates per step, swept by `bench train
    # --update-fraction`; None: it updates every world
    update_fraction: Optional[str] = None

    def fill(self, learner):
        """The learner config with what it leaves None taken from this spec (learner.td_lambda)."""
        if learner.td_lambda is None:
            learner = dataclasses.replace(learner, td_lambda=float(self.td_lambda))
        return learner

    def __post_init__(self):
        unknown = set(self.needs) - set(EXTRAS)
        if unknown:
            raise ValueError(f"needs={self.needs!r} of learner {self.name!r} is invalid: allowed names of {EXTRAS}")
        unknown = (set(self.max_steps) | set(self.update_passes)) - set(self.arms)
        if unknown:
            raise ValueError(f"max_steps or update_passes of learner {self.name!r} names stems {sorted(unknown)} that "
                             f"are not its arms: allowed {sorted(self.arms)}")
        if sorted(self.aliases.values()) not in ([], ["community"], ["community", "independent"]):
            raise ValueError(f"aliases={dict(self.aliases)!r} of learner {self.name!r} is invalid: allowed at "
                             f"most one alias per state (community, independent)")


# The budget of an arm family with no curve of its own to set it: the paper's 10 000 steps.
DEFAULT_MAX_STEPS = 10_000


def linear_epsilon(start: float, end: float, decay_steps: int, step: jax.Array) -> jax.Array:
    """Linear decay from `start` to `end` over `decay_steps`, constant afterwards."""
    if decay_steps is None:
        raise ValueError("learner.eps_decay_steps is unresolved: build the learner from config.resolve(run)")
    frac = jnp.clip(step / decay_steps, 0.0, 1.0)
    return start + frac * (end - start)


def epsilon_greedy(best: jax.Array, eps: jax.Array, num_actions: int, key: jax.Array) -> jax.Array:
    """`best` (..., N) int32 actions, each replaced with probability eps by a uniform random one."""
    k_explore, k_action = jax.random.split(key)
    explore = jax.random.uniform(k_explore, best.shape) < eps
    rand = jax.random.randint(k_action, best.shape, 0, num_actions, jnp.int32)
    return jnp.where(explore, rand, best)


def rollout_steps(tr: Transition) -> int:
    """T of a rollout (B..., T, N), checked from its static shapes (so at trace time): every
    field has the shape of `r` (a trailing feature or command axis aside), and there is an axis
    of worlds before T. A one-step batch (B, N) has no T axis, and would read as B steps of
    one world."""
    shape = tuple(tr.r.shape)
    if len(shape) < 3:
        raise ValueError(f"a rollout is (..., T, N): worlds, steps, robots; got r of shape {shape}: a one-step "
                         f"batch (B, N) needs its T axis (x[:, None] on every field: (B, 1, N))")
    fields = {"obs.state": tr.obs.state.shape, "next_obs.state": tr.next_obs.state.shape, "terminal": tr.terminal.shape,
              "mask": tr.mask.shape, "last": tr.last.shape, "obs.features": tr.obs.features.shape[:-1],
              "next_obs.features": tr.next_obs.features.shape[:-1], "a": tr.a.shape[:len(shape)],
              **{f"extras[{k!r}]": v.shape[:len(shape)] for k, v in tr.extras.items()}}
    for name, got in fields.items():
        if tuple(got) != shape:
            raise ValueError(f"a rollout is (..., T, N) in every field: {name} is {tuple(got)} where r is {shape}")
    return shape[-2]


def masked_mean(x: jax.Array, w: jax.Array) -> jax.Array:
    """Mean of x over the entries where w > 0 (0 when there are none)."""
    return jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)


def observation(es) -> Observation:
    """What a learner sees of an env state (`brax.envs.base.State` of `CommqNavEnv`)."""
    return Observation(features=es.obs, state=es.info["world"].state_index)
