"""The run configuration's schema: one nested, frozen dataclass, the only place a setting is declared.

    RunConfig(scenario, community, control, discretizer, learner, loop)

Each field has its docstring and, where its values are names, a `Literal` that is the one
spelling of them (the tuples below are read from it). Each part checks its own fields on
construction (`checks`); checks spanning parts, the layout and the devices are `validation`'s,
files and dicts `loading`'s. The training CLI is generated from
these classes (tyro: nested flags such as `--community.collision-penalty`, with short aliases
such as `--num-robots` for the common ones), and a checkpoint stores the resolved config as the
run's identity. Defaults follow the paper's Table 1 (50 m x 50 m arena, 30 robots, 3
communities, v <= 1 m/s, omega <= 1 rad/s, decisions every 0.1 s, lambda 0.3-0.6, alpha 0.1,
gamma 0.95).

The world's parts (scenario, community, control, discretizer) are `parts`'s; this module adds
the learner and the loop and puts them together. It needs neither brax nor MuJoCo nor JAX.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Annotated, Any, Literal, Optional, Union, get_args, get_origin, get_type_hints

import tyro

from commq_mjx import agents
from commq_mjx.checks import (
    Part,
    check_part,
    counts,
    deferred_checks,
    fail,
    is_integer,
    is_number,
    one_of,
    require,
    short,
    unit,
)
from commq_mjx.config.parts import (
    INT32_MAX,
    CommunityConfig,
    ControlConfig,
    DiscretizerConfig,
    ScenarioConfig,
    ScenarioName,  # noqa: F401 (read as schema.ScenarioName)
)
from commq_mjx.geometry import Obstacle

# A run's control layer by default (`RunConfig.control`): the community system's (the experiment's
# arms switch parts of it off).
FULL_CONTROL = {"formation_blend": 0.1, "safety_filter": True, "exchange": True}

State = Literal["community", "independent"]
StopRule = Literal["budget", "flat"]
STATES = get_args(State)

# The learners a run may name, each declared by its module (`agents.SPECS`, with their aliases):
# the learner config below is made of their parts.
LEARNERS = agents.SPECS


def _learners_help() -> str:
    """--help of learner.name, from the learners' declarations."""
    def one(s):
        own = f" (rollouts of {s.rollout_steps}, td_lambda {s.td_lambda:g})" if s.learns else ""
        return f"'{s.name}': {s.describe}{own}"
    return "Registered learner, each declared by its module: " + "; ".join(map(one, LEARNERS.values())) + "."


@dataclasses.dataclass(frozen=True)
class LearnerSettings(Part):
    """What every learner shares; `LearnerConfig` adds each registered learner's own part."""

    name: Annotated[str, tyro.conf.arg(help=_learners_help())] = "pqn"
    """A registered learner (`agents.SPECS`); --help lists them from their declarations."""
    state: State = "community"
    """'community': s_i = [x_i, x̄_c(i)] (Formula 1) and, by default, the community reward;
    'independent': x_i only and r_ind only (the paper's baseline)."""
    gamma: Annotated[float, short("--gamma")] = 0.99
    """Discount factor gamma in [0, 1), read by the learner and by the env's formation shaping.
    Default 0.99 (a 10 s horizon at 0.1 s per decision); Table 1's 0.95 is a 2 s horizon,
    shorter than waiting at the filter (`--config table1`)."""
    td_lambda: Annotated[Optional[float], short("--td-lambda")] = None
    """The trace decay of the learner's lambda-returns in [0, 1] (Q(lambda) for 'tabular' and
    'pqn', GAE(lambda) for 'ippo'; not community.lam, the paper's community reward weight). 0 is
    the one-step target (Formula 3). None: the learner's own default (learner.name's help)."""
    eps_start: Annotated[float, short("--eps-start")] = 1.0
    """Exploration rate at step 0."""
    eps_end: Annotated[float, short("--eps-end")] = 0.05
    """Exploration rate after the decay."""
    eps_decay_frac: float = 0.4
    """Fraction of the run's env steps (loop.steps) over which epsilon falls linearly from
    eps_start to eps_end, when eps_decay_steps is None. Resolved into eps_decay_steps when the run
    starts (`config.resolve`), so a resumed run that extends loop.steps keeps its schedule."""
    eps_decay_steps: Annotated[Optional[int], short("--eps-decay-steps")] = None
    """Env steps of that decay; None (default): eps_decay_frac * loop.steps."""

    def _check(self):
        require(self.name in LEARNERS, "name", self.name, f"one of {tuple(LEARNERS)}")
        one_of(self, "state", STATES)
        require(is_number(self.gamma) and 0.0 <= self.gamma < 1.0, "gamma", self.gamma, "in [0, 1)")
        require(self.td_lambda is None or (is_number(self.td_lambda) and 0.0 <= self.td_lambda <= 1.0), "td_lambda",
                self.td_lambda, "None (the learner's default) or a number in [0, 1]")
        if LEARNERS[self.name].check is not None:  # the learner's own rules of these settings
            LEARNERS[self.name].check(self)
        unit(self, ("eps_start", "eps_end"))
        unit(self, ("eps_decay_frac",), lo_open=True)
        require(self.eps_decay_steps is None or (is_integer(self.eps_decay_steps) and self.eps_decay_steps >= 1),
                "eps_decay_steps", self.eps_decay_steps, "None (eps_decay_frac of the run) or an integer >= 1")
        for f in dataclasses.fields(self):
            if f.name not in _SETTINGS:
                check_part(getattr(self, f.name), f.name)

    @property
    def agent(self) -> str:
        """The familiar name of this (learner, state) pair, or 'learner-state'."""
        for alias, pair in agents.aliases().items():
            if pair == (self.name, self.state):
                return alias
        return f"{self.name}-{self.state}"


_SETTINGS = {f.name for f in dataclasses.fields(LearnerSettings)}
# One part per registered learner that has options (learner.tabular, learner.dqn, ...).
LearnerConfig = dataclasses.make_dataclass(
    "LearnerConfig", [(s.name, s.config, dataclasses.field(default_factory=s.config))
                      for s in LEARNERS.values() if s.config is not None],
    bases=(LearnerSettings,), frozen=True)
LearnerConfig.__module__ = __name__  # (make_dataclass takes `module` only from Python 3.12)
LearnerConfig.__doc__ = ("The learner and the state it sees: two separate axes (`agents.SPECS` x STATES), "
                         "and each learner's own options.")
LEARNER_PARTS = tuple(f.name for f in dataclasses.fields(LearnerConfig) if f.name not in _SETTINGS)


@dataclasses.dataclass(frozen=True)
class LoopConfig(Part):
    """The batched training loop."""

    num_worlds: Annotated[int, short("--num-worlds")] = 32
    """Worlds simulated in parallel (B); split over all visible devices."""
    steps: Annotated[int, short("--steps")] = 6000
    """Batched env steps to train for (each is B x N robot decisions)."""
    chunk: Annotated[int, short("--chunk")] = 50
    """Env steps per jitted chunk (one lax.scan); steps and checkpoint_every are multiples of it,
    and it is a multiple of rollout_steps."""
    rollout_steps: Annotated[Optional[int], short("--rollout-steps")] = None
    """T: env steps of every world collected before each learner update (the update reads them
    stacked, (B, T, N)); 1 updates every step. None: the learner's own default (learner.name's
    help). chunk is a multiple of it."""
    seed: Annotated[int, short("--seed")] = 0
    """Seed of everything random in the run; seed k of a multi-seed run is `seed + k`."""
    num_seeds: Annotated[int, short("--num-seeds")] = 1
    """Independent seeds trained side by side in one compiled program (each its own learner,
    RNG and worlds); seed k gives exactly the one-seed run with seed + k."""
    checkpoint_every: Annotated[int, short("--checkpoint-every")] = 1000
    """Env steps between checkpoints (the last step is always saved)."""
    keep: Annotated[int, short("--keep")] = 3
    """Latest checkpoints kept (the best, by mean reward, is kept apart)."""
    eval_every: Annotated[int, short("--eval-every")] = 1000
    """Env steps between greedy evaluations on held-out layouts during training, which also
    evaluates before the first step and at the last (the learning curve of success, arrival,
    collisions and formation error; 0 = none). A multiple of chunk."""
    eval_episodes: int = 8
    """Held-out layouts (episodes) of each greedy evaluation during training; the same for every
    seed, learner and evaluation (drawn from `eval_layout_seed`)."""
    eval_layout_seed: int = 2_000_003
    """Seed of those held-out layouts (no training world is drawn from it)."""
    stop: Annotated[StopRule, short("--stop")] = "budget"
    """When the run ends. budget: at loop.steps. flat: as soon as every seed's greedy success has
    flattened (its last flat_evals evaluations within flat_tol of each other and of the seed's
    best), counted only from the end of exploration (learner.eps_decay_steps), else at
    loop.steps, which is then the maximum; summary.json says which ended it and at what step.
    flat needs eval_every > 0."""
    flat_evals: int = 4
    """With stop flat: how many consecutive greedy evaluations must agree."""
    flat_tol: float = 0.05
    """With stop flat: how far (in success rate) those evaluations may lie from each other and
    from the seed's best."""

    def _check(self):
        counts(self, ("num_worlds", "steps", "chunk", "checkpoint_every", "keep", "num_seeds", "eval_episodes",
                      "flat_evals"))
        one_of(self, "stop", get_args(StopRule))
        require(is_number(self.flat_tol) and 0.0 <= self.flat_tol <= 1.0, "flat_tol", self.flat_tol,
                "a success rate in [0, 1]")
        require(self.rollout_steps is None or (is_integer(self.rollout_steps) and self.rollout_steps >= 1),
                "rollout_steps", self.rollout_steps, "None (the learner's default) or an integer >= 1")
        require(self.steps <= INT32_MAX, "steps", self.steps,
                f"an integer in [1, {INT32_MAX}] (the step counter is int32)")
        counts(self, ("eval_every", "eval_layout_seed"), low=0)
        require(is_integer(self.seed) and self.seed >= 0, "seed", self.seed, "an integer >= 0")


@dataclasses.dataclass(frozen=True)
class RunConfig(Part):
    """Everything a training run is: the world, the community layer, the controller, the
    discretizer, the learner and the loop."""

    scenario: ScenarioConfig = dataclasses.field(default_factory=ScenarioConfig)
    community: CommunityConfig = dataclasses.field(default_factory=CommunityConfig)
    control: ControlConfig = dataclasses.field(default_factory=ControlConfig)
    """The control layer; a run has the full one by default, ControlConfig's own defaults
    (formation term, safety filter with community priority, exchange: the paper's method is the
    learner with it); `ControlConfig.off()` is none."""
    discretizer: DiscretizerConfig = dataclasses.field(default_factory=DiscretizerConfig)
    learner: LearnerConfig = dataclasses.field(default_factory=LearnerConfig)
    loop: LoopConfig = dataclasses.field(default_factory=LoopConfig)

    def _check(self):
        pass  # parts and cross-part checks run in `validate`

    @property
    def run_name(self) -> str:
        s = self.scenario
        return f"{self.learner.agent}-{s.name}-n{s.num_robots}-k{s.num_communities}-s{self.loop.seed}"

    def replace(self, **parts) -> "RunConfig":
        """This config with whole parts or dotted fields replaced: replace(**{'loop.steps': 100})."""
        return apply_overrides(self, parts)


PARTS = ("scenario", "community", "control", "discretizer", "learner", "loop")


# Dotted overrides stay with the classes they replace fields of: `RunConfig.replace` is made of
# them, and files, CLIs and experiment arms all change a config through them.


def _convert(hint, value, path: str):
    """A file's value (lists, dicts, YAML numbers) into the type of the field (`hint`, its
    annotation): a list or one number where a tuple is expected (as the flag takes it), never a
    string split into characters, and a one-line error for a shape the field cannot take."""
    if path.endswith("scenario.obstacles") and value is not None:
        require(isinstance(value, (list, tuple)), path, value, "a list of {kind, center, size}")
        try:
            return tuple(o if isinstance(o, Obstacle) else Obstacle(**o) for o in value)
        except TypeError as e:
            raise ValueError(f"{path}={value!r} is invalid: allowed a list of {{kind, center, size}} ({e})") from None
    if value is None and _is_optional(hint):
        return None
    kinds = [h for h in get_args(hint) if h is not type(None)] if _is_optional(hint) else [hint]
    seq = next((h for h in kinds if get_origin(h) is tuple), None)
    if seq is not None:
        elem = get_args(seq)[0] if get_args(seq) else Any
        if isinstance(value, (list, tuple)):
            return tuple(_scalar(elem, v) for v in value)
        if is_number(value) or (isinstance(value, str) and elem is str):  # `hidden: 128`, like `--hidden 128`
            return (_scalar(elem, value),)
        fail(path, value, _describe(hint))
    if isinstance(value, (list, tuple, dict)):
        fail(path, value, _describe(hint))
    return _scalar(kinds[0] if len(kinds) == 1 else Any, value)


def _scalar(kind, value):
    """YAML's 3 for a float field is 3.0, its 3.0 for an int field 3; anything else as it is."""
    if isinstance(value, bool):
        return value
    if kind is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if kind is float and isinstance(value, int):
        return float(value)
    return value


def _is_optional(hint) -> bool:
    return get_origin(hint) is Union and type(None) in get_args(hint)


def _describe(hint) -> str:
    """What a field takes, by its annotation (the field's own check says the range)."""
    if _is_optional(hint):
        rest = [h for h in get_args(hint) if h is not type(None)]
        return "None or " + _describe(rest[0] if len(rest) == 1 else Any)
    if get_origin(hint) is Literal:
        return f"one of {get_args(hint)}"
    if get_origin(hint) is tuple:
        elem = get_args(hint)[0] if get_args(hint) else Any
        return f"a list of {_NAMES.get(elem, 'values')} or a single one"
    return {bool: "True or False", int: "an integer", float: "a number", str: "a name"}.get(hint, "a value")


_NAMES = {int: "integers", float: "numbers", str: "names"}


@functools.lru_cache(maxsize=None)
def _hints(cls) -> dict:
    return get_type_hints(cls)


def apply_overrides(cfg, overrides: dict, prefix: str = ""):
    """`cfg` with dotted fields replaced ({'community.lam': 0.5, 'loop': LoopConfig(...)})."""
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    mine, nested = {}, {}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        if head not in fields:
            where = prefix.rstrip(".") or "run config"
            raise ValueError(f"{prefix}{head} is not an option of the {where}: allowed {sorted(fields)}")
        part = dataclasses.is_dataclass(getattr(cfg, head))
        if rest:
            if not part:  # a mapping given to a plain field (`lam: {a: 1}`)
                fail(prefix + head, {k[len(head) + 1:]: v for k, v in overrides.items() if k.startswith(head + ".")},
                     _describe(_hints(type(cfg))[head]))
            nested.setdefault(head, {})[rest] = value
        elif part and not dataclasses.is_dataclass(value):
            fail(prefix + head, value, "a mapping of its fields")
        else:
            mine[head] = _convert(_hints(type(cfg))[head], value, prefix + head)
    for head, sub in nested.items():
        mine[head] = apply_overrides(mine.get(head, getattr(cfg, head)), sub, f"{prefix}{head}.")
    with deferred_checks():
        return dataclasses.replace(cfg, **mine)

