"""Run configuration (the training CLI's options) and what is built from it: env and agent.

Shared by `train/` (to train) and `eval/` (to rebuild a run from a checkpoint's stored options).
"""

from __future__ import annotations

import contextvars
import dataclasses
from typing import Literal, Optional

from commq_mjx import agents
from commq_mjx.agents import dqn, tabular
from commq_mjx.config import CommunityConfig, ControlConfig, ScenarioConfig, _require
from commq_mjx.env import CommqNavEnv
from commq_mjx.training import Agent, config_dict

AGENTS = ("community", "baseline", "dqn", "dqn-baseline")
COMMUNITY_AWARE = ("community", "dqn")
# Off only while a CLI parser builds TrainArgs, so that the CLI can report a bad value in one line.
_VALIDATE = contextvars.ContextVar("validate_train_args", default=True)


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train a community-aware (or baseline) Q-learner on batched MJX worlds."""

    agent: Literal["community", "baseline", "dqn", "dqn-baseline"] = "community"
    """Learner: 'community' (tabular, state [x_i, x̄_c], reward r_ind + lambda r_com),
    'baseline' (tabular independent Q-learning: x_i only, lambda = 0), 'dqn' / 'dqn-baseline'
    (a deep Q-network on the continuous state, with or without the community part)."""
    scenario: Literal["formation", "crossing", "dense"] = "crossing"
    """Named layout of deployment and goal regions."""
    num_robots: int = 30
    """Robots per world."""
    num_communities: int = 3
    """Task communities per world."""
    num_worlds: int = 32
    """Worlds simulated in parallel (B); split over all visible devices."""
    steps: int = 8000
    """Batched env steps to train for (each is B x N robot decisions)."""
    chunk: int = 50
    """Env steps per jitted chunk (one lax.scan); steps and checkpoint_every are multiples of it."""
    lam: float = 0.4
    """Community reward weight lambda (paper: 0.3-0.6); ignored by the baseline."""
    seed: int = 0
    """Seed of everything random in the run."""
    out: Optional[str] = None
    """Run directory; default checkpoints/<agent>-<scenario>-n<N>-k<K>-s<seed>."""
    checkpoint_every: int = 500
    """Env steps between checkpoints (the last step is always saved)."""
    keep: int = 3
    """Latest checkpoints kept (the best, by mean reward, is kept apart)."""
    resume: bool = False
    """Continue the run in `out` from its latest checkpoint."""
    overwrite: bool = False
    """Delete an existing run directory at `out` and start afresh."""
    episode_steps: int = 600
    """Decisions per episode before the time limit."""
    arena_size: float = 50.0
    """Arena side in metres (Table 1: 50)."""
    region_half_size: float = 5.0
    """Half side of each deployment region in metres."""
    contact_mode: Literal["none", "obstacles"] = "none"
    """'none': no MJX contacts (fast); 'obstacles': robot-obstacle and wall contacts simulated."""
    label_source: Literal["assigned", "detected"] = "assigned"
    """Community labels: task communities, or detected on the communication graph in the loop."""
    formation_blend: float = 0.0
    """Weight in [0, 1] of the formation-keeping term blended into the learned command (0 = off)."""
    safety_filter: bool = False
    """Pass every command through the barrier safety filter (robots, obstacles, walls)."""
    exchange: bool = True
    """Communities exchange aggregates (centroid, velocity, radius, priority) over bridges."""
    tables: Literal["shared", "per_robot"] = "shared"
    """One Q-table for all robots, or one per robot index (Q_i)."""
    alpha: float = 0.1
    """Learning rate (Table 1: 0.1)."""
    gamma: float = 0.95
    """Discount factor (Table 1: 0.95)."""
    eps_start: float = 1.0
    """Initial exploration rate."""
    eps_end: float = 0.05
    """Final exploration rate."""
    eps_decay_steps: int = 3000
    """Env steps of the linear epsilon decay (independent of `steps`, so a resumed run that
    extends `steps` keeps the schedule it started with)."""
    hidden: tuple[int, ...] = (128, 128)
    """dqn: hidden layer widths of the Q-network."""
    lr: float = 1e-3
    """dqn: initial Adam learning rate (decays linearly to a tenth over lr_decay_steps)."""
    lr_decay_steps: int = 5000
    """dqn: steps of the learning-rate decay."""
    target_every: int = 50
    """dqn: steps between target-network updates."""
    progress: bool = True
    """Show a progress bar."""
    distributed: bool = False
    """Call jax.distributed.initialize() first, for one process per host of a multi-host run."""

    def __post_init__(self):
        if _VALIDATE.get():
            self.validate()

    @classmethod
    def from_cli(cls, argv=None) -> "TrainArgs":
        """Parses the command line (tyro), then validates; a bad value raises ValueError."""
        import tyro

        token = _VALIDATE.set(False)
        try:
            args = tyro.cli(cls, args=argv)
        finally:
            _VALIDATE.reset(token)
        args.validate()
        return args

    def validate(self) -> None:
        for name in ("num_worlds", "steps", "chunk", "checkpoint_every", "keep"):
            v = getattr(self, name)
            _require(isinstance(v, int) and v >= 1, name, v, "an integer >= 1")
        _require(self.agent in AGENTS, "agent", self.agent, f"one of {AGENTS}")
        _require(self.steps % self.chunk == 0, "steps", self.steps, f"a multiple of chunk={self.chunk}")
        _require(self.checkpoint_every % self.chunk == 0, "checkpoint_every", self.checkpoint_every,
                 f"a multiple of chunk={self.chunk}")
        _require(not (self.resume and self.overwrite), "overwrite", self.overwrite,
                 "False when resume is True")
        # Building the configs validates every world and learner option now, before any work.
        self.scenario_config()
        self.community_config()
        self.control_config().check_against(self.scenario_config())
        self.learner_config()

    @property
    def run_name(self) -> str:
        return f"{self.agent}-{self.scenario}-n{self.num_robots}-k{self.num_communities}-s{self.seed}"

    @property
    def run_dir(self) -> str:
        return self.out or f"checkpoints/{self.run_name}"

    def scenario_config(self) -> ScenarioConfig:
        return ScenarioConfig(scenario=self.scenario, num_robots=self.num_robots,
                              num_communities=self.num_communities, episode_steps=self.episode_steps,
                              arena_size=self.arena_size, region_half_size=self.region_half_size,
                              contact_mode=self.contact_mode)

    def community_config(self) -> CommunityConfig:
        return CommunityConfig(aware=self.agent in COMMUNITY_AWARE, lam=self.lam, label_source=self.label_source)

    def control_config(self) -> ControlConfig:
        return ControlConfig(formation_blend=self.formation_blend, safety_filter=self.safety_filter,
                             exchange=self.exchange)

    def learner_config(self):
        if self.agent.startswith("dqn"):
            return dqn.DQNConfig(hidden=tuple(self.hidden), lr=self.lr, lr_decay_steps=self.lr_decay_steps,
                                 gamma=self.gamma, target_every=self.target_every, eps_start=self.eps_start,
                                 eps_end=self.eps_end, eps_decay_steps=self.eps_decay_steps)
        return self.tabular_config()

    def tabular_config(self) -> tabular.TabularConfig:
        return tabular.TabularConfig(alpha=self.alpha, gamma=self.gamma, tables=self.tables,
                                     eps_start=self.eps_start, eps_end=self.eps_end,
                                     eps_decay_steps=self.eps_decay_steps)


# Options that may differ between a run and its resumption.
RESUMABLE = ("steps", "checkpoint_every", "keep", "resume", "overwrite", "progress", "out", "distributed")


def differing_options(stored: dict, args: TrainArgs, ignore: tuple[str, ...] = ()) -> list[tuple[str, object, object]]:
    """(name, stored, now) for every option of `args` that differs from a run's stored options.
    Options added after the run was written take their defaults (what that run used)."""
    mine = config_dict(args)
    stored = {**config_dict(TrainArgs()), **stored}
    return [(k, stored.get(k), mine[k]) for k in sorted(mine) if k not in ignore and stored.get(k) != mine[k]]


def build(args: TrainArgs, scenario: ScenarioConfig | None = None,
          control: ControlConfig | None = None) -> tuple[CommqNavEnv, Agent]:
    """The env and agent a run trains (or, with another `scenario` or `control`, is evaluated on)."""
    env = CommqNavEnv(scenario or args.scenario_config(), args.community_config(),
                      control=control or args.control_config())
    if args.agent.startswith("dqn"):
        return env, agents.make_dqn_agent(args.learner_config(), env)
    return env, agents.make_tabular_agent(args.tabular_config(), env)


def args_from_dict(d: dict) -> TrainArgs:
    """TrainArgs from a checkpoint's stored options; unknown keys are an error."""
    names = {f.name for f in dataclasses.fields(TrainArgs)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"stored options {unknown} are not options of this version: allowed {sorted(names)}")
    if "hidden" in d:
        d = {**d, "hidden": tuple(d["hidden"])}
    return TrainArgs(**d)
