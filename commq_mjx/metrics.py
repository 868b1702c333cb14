"""Metrics, each defined once: per-step quantities inside the jitted step, and the table of
evaluation metrics (`METRICS`) that evaluation, training's logs, the comparison, its reports and
the figures read. Formulas are in docs/METRICS.md."""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Union

import jax
import jax.numpy as jnp
import numpy as np

from commq_mjx.communication import segment_mean
from commq_mjx.reward import TERMS as REWARD_TERMS


def formation_error(pos: jax.Array, labels: jax.Array, offsets: jax.Array, num_labels: int) -> jax.Array:
    """Mean over non-empty communities of the RMS over members of ||(p_i - p̄_c) - d_i*||.

    Invariant to translating a whole community; 0 when every member sits at its place.
    """
    centroid, counts = segment_mean(pos, labels, num_labels)
    dev = jnp.sum(((pos - centroid[labels]) - offsets) ** 2, axis=-1)
    ms, _ = segment_mean(dev, labels, num_labels)
    present = counts > 0
    return jnp.sum(jnp.where(present, jnp.sqrt(ms), 0.0)) / jnp.maximum(jnp.sum(present), 1.0)


def _pairs(n):
    """Pairs among n items, for counts n >= 0 (scipy.special.comb(n, 2))."""
    return n * (n - 1) / 2


def adjusted_rand_index(a, b) -> float:
    """Adjusted Rand index of two labelings (host-side numpy; 1 = same partition, ~0 = chance)."""
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(table, (ai, bi), 1)
    sum_ij = _pairs(table).sum()
    sum_a = _pairs(table.sum(1)).sum()
    sum_b = _pairs(table.sum(0)).sum()
    expected = sum_a * sum_b / _pairs(len(a))
    top = 0.5 * (sum_a + sum_b) - expected
    return float((sum_ij - expected) / top) if top > 0 else 1.0


# ----------------------------------------------------------------------------- episode summaries
# Host-side (numpy) summaries of greedy evaluation episodes; the formulas are in docs/METRICS.md.


def community_success(arrived, labels, num_communities):
    """(E, K) bool: every robot of community k reached its goal in episode e."""
    arrived = np.asarray(arrived, bool)
    return np.stack([arrived[:, labels == k].all(axis=1) for k in range(num_communities)], 1)


def completion_times(arrival_step, labels, num_communities, dt):
    """(E, K) seconds until the last robot of each community arrived (NaN where one never did)."""
    a = np.asarray(arrival_step, float)
    a[a < 0] = np.nan
    return np.stack([a[:, labels == k].max(axis=1) for k in range(num_communities)], 1) * dt


def path_efficiency(start, goal, path_length, arrived, goal_radius):
    """Per arrived robot: straight-line distance to the goal disc over the path driven, in (0, 1]."""
    straight = np.maximum(np.linalg.norm(np.asarray(goal) - np.asarray(start), axis=-1) - goal_radius, 0.0)
    ok = np.asarray(arrived, bool) & (np.asarray(path_length) > 1e-6)
    return np.where(ok, straight / np.maximum(np.asarray(path_length), 1e-6), np.nan)


def stays_from(values, threshold: float) -> int | None:
    """The index of the first evaluation after which `values` stay >= `threshold` to the end of
    the curve (None when the last one is below it): "solved and stays solved"."""
    v = np.asarray(values, float)
    below = np.flatnonzero(~(v >= threshold))  # NaN counts as below
    if len(v) == 0 or (len(below) and below[-1] == len(v) - 1):
        return None
    return int(below[-1] + 1) if len(below) else 0


def flattened(values, k: int, tol: float) -> bool:
    """The stop rule `loop.stop flat` applies per seed: the last `k` greedy evaluations lie within
    `tol` of each other and of the best of `values` (so a curve still rising, or fallen from a
    higher level, has not flattened)."""
    v = np.asarray(values, float)
    if len(v) < k or not np.isfinite(v[-k:]).all():
        return False
    last = v[-k:]
    return bool(last.max() - last.min() <= tol + 1e-12 and np.nanmax(v) - last.min() <= tol + 1e-12)


def convergence(values, steps, plateau_frac: float = 0.2, level: float = 0.9) -> dict:
    """Convergence of a learning curve (greedy evaluations `values` at training `steps`).

    plateau: the mean of the last `plateau_frac` of the evaluations (at least one);
    steps_to_convergence: the first step from which the curve stays, to the end of the run, at
      least `level` (90 %) of the way from its first value to that plateau (None when it never
      rises, or falls, toward it): a curve that touches the level and falls back has not converged
      there;
    first_touch: the first step at which the curve reaches that level at all;
    auc: the curve's time-average, the trapezoid area over the training steps divided by their span;
    spread_last: max - min of the evaluations in the last `plateau_frac` of the training steps (at
      least two evaluations): a learner that solves and then forgets has a large spread.
    """
    v = np.asarray([np.nan if x is None else x for x in values], float)
    s = np.asarray(steps, float)
    ok = np.isfinite(v)
    v, s = v[ok], s[ok]
    if len(v) < 2:
        return {"plateau": float(v[-1]) if len(v) else None, "steps_to_convergence": None, "first_touch": None,
                "auc": None, "spread_last": None}
    late = s >= s[-1] - plateau_frac * (s[-1] - s[0]) - 1e-9
    late[-2:] = True
    spread = float(v[late].max() - v[late].min())
    tail = max(1, int(round(plateau_frac * len(v))))
    plateau = float(v[-tail:].mean())
    rise = plateau - v[0]
    first = touch = None
    if abs(rise) >= 1e-9:
        progress = (v - v[0]) / rise
        stays = stays_from(progress, level)
        first = None if stays is None else int(s[stays])
        touch = int(s[np.argmax(progress >= level)]) if (progress >= level).any() else None
    auc = float(np.trapezoid(v, s) / (s[-1] - s[0]))
    return {"plateau": plateau, "steps_to_convergence": first, "first_touch": touch, "auc": auc,
            "spread_last": spread}


# ----------------------------------------------------------------------------- the table
# One declaration per metric: its name, what it reads, how one seed's greedy episodes reduce to
# it, which direction is better and where it is shown. Evaluation (`evaluation.summarize` and the
# rollout's kept keys), the training driver's curve and summary, the comparison's statistics, the
# reports, the figures and `eval.evaluate`'s printout read it; none of them names a metric.

# Where a metric can be shown; every episode metric is in metrics.json (per seed and their mean).
PLACES = {
    "curve": "the greedy learning curve during training: curve.jsonl, as eval/<name> (driver)",
    "run_summary": "a training run's closing summary.json and its table, as greedy_<name> (driver)",
    "comparison": "the comparison's statistics and pair tests: comparison.md and .json (comparison)",
    "sweep": "a column of the summary across settings, summary.md (experiment.report)",
    "bars": "a panel of comparison.png, the means with their intervals (experiment.figures)",
    "curve_panels": "a panel of learning_curves.png, the greedy curves of a comparison (experiment.figures)",
    "printed": "what `python -m eval.evaluate` prints",
}


class Episodes:
    """One seed's greedy episodes as a reduction sees them (host-side numpy): the running mask
    (T, E) (a step counts while its episode runs), the world reward (T, E), the per-step metrics
    `steps` (key -> (T, E)) and the end-of-episode world fields `final` (field -> (E, ...)), and
    the scenario config. `only(metric)` narrows steps and final to what the metric declares."""

    def __init__(self, scenario, running, reward, steps: dict, final: dict):
        self.scenario, self.running, self.reward, self.steps, self.final = scenario, running, reward, steps, final

    @classmethod
    def of(cls, scenario, traj: dict, final: dict) -> "Episodes":
        """From a rollout's traj (running, reward, metrics: (T, E, ...)) and final (E, ...)."""
        return cls(scenario, traj["running"].astype(float), traj["reward"], traj["metrics"], final)

    def holds(self, metric: "Metric") -> bool:
        """Whether every per-step key `metric` reads is here."""
        return all(k in self.steps for k in metric.reads)

    def only(self, metric: "Metric") -> "Episodes":
        """The view `metric`'s reduction gets: its declared reads and final fields and nothing else."""
        missing = [k for k in metric.reads if k not in self.steps] + [k for k in metric.final if k not in self.final]
        if missing:
            raise KeyError(f"metric {metric.name!r} reads {missing}, which these episodes do not hold")
        return Episodes(self.scenario, self.running, self.reward, {k: self.steps[k] for k in metric.reads},
                        {k: self.final[k] for k in metric.final})

    @property
    def episodes(self) -> int:
        return self.running.shape[1]

    @property
    def running_steps(self):
        return self.running.sum()

    @property
    def robot_steps(self):
        return self.running.sum() * self.scenario.num_robots

    def total(self, key: str) -> float:
        """Sum of a per-step metric over the steps that ran."""
        return float((self.steps[key] * self.running).sum())

    @property
    def arrived(self) -> np.ndarray:
        return np.asarray(self.final["arrived"], bool)  # (E, N)

    @property
    def success(self) -> np.ndarray:
        """(E, K): every member of community k arrived in episode e (the task labels of episode 0)."""
        return community_success(self.arrived, self.final["task_labels"][0], self.scenario.num_communities)

    @property
    def completion_time(self) -> np.ndarray:
        """(E, K) seconds until the last member of each community arrived, NaN where one never did."""
        f, s = self.final, self.scenario
        return completion_times(f["arrival_step"], f["task_labels"][0], s.num_communities, s.decision_dt)

    @property
    def arrival_time(self) -> np.ndarray:
        """(E, N) seconds until each robot arrived, NaN where it never did."""
        step = np.asarray(self.final["arrival_step"])
        return np.where(step >= 0, self.final["arrival_step"], np.nan) * self.scenario.decision_dt

    @property
    def efficiency(self) -> np.ndarray:
        """(E, N) path efficiency of each arrived robot, NaN for the others (`path_efficiency`)."""
        f = self.final
        return path_efficiency(f["start_pos"], f["goal"], f["path_length"], self.arrived, self.scenario.goal_radius)

    @property
    def min_separation(self) -> np.ndarray:
        """(E,) the smallest pairwise distance seen in each episode."""
        return np.where(self.running > 0, self.steps["env/min_separation"], np.inf).min(axis=0)


def _nanmean(x) -> Optional[float]:
    return float(np.nanmean(x)) if np.isfinite(x).any() else None


# The named reductions: the sum of the metric's reads over the steps that ran, divided out.
def per_episode(ep: Episodes) -> float:
    """The reads' sum over running steps, per episode."""
    return sum(ep.total(k) for k in ep.steps) / ep.episodes


def per_step(ep: Episodes) -> float:
    """The reads' sum over running steps, per running step (the reads' mean over steps)."""
    return sum(ep.total(k) for k in ep.steps) / ep.running_steps


def per_robot_step(ep: Episodes) -> float:
    """The reads' sum over running steps, per robot-step."""
    return sum(ep.total(k) for k in ep.steps) / ep.robot_steps


def per_1000_robot_steps(ep: Episodes) -> float:
    """The reads' sum over running steps, per 1000 robot-steps."""
    return 1000.0 * sum(ep.total(k) for k in ep.steps) / ep.robot_steps


@dataclasses.dataclass(frozen=True)
class Convergence:
    """A statistic of a curve metric's greedy learning curve (`convergence`, read by
    `experiment.statistics.convergence_of`): `of` names the curve metric, `statistic` one of convergence()'s
    keys; `learned`: None for a policy that learns nothing (it converges at step 0)."""

    of: str
    statistic: str
    learned: bool = False


@dataclasses.dataclass(frozen=True)
class Metric:
    """One metric, declared once (docs/METRICS.md defines each).

    name: its key in metrics.json, per-seed results and reports (eval/<name> in curve.jsonl).
    reduce: the episode reduction, a function of `Episodes` (a named one above, or its own) to a
      number or None; or a `Convergence` statistic of a learning curve.
    reads: the per-step keys (state.metrics) it reads; a rollout keeps exactly the declared reads.
    final: the end-of-episode world fields it reads (`env.World` names); a rollout keeps these.
    higher_is_better: the direction a comparison's "better" takes; None: a count of how episodes
      ran, with no direction (such a metric cannot be compared).
    label: what it is, without its unit; unit: the unit of its value ('m', 's', 'per episode'; ''
      for a share or a ratio); `titled` joins the two for axes and column heads. fmt: its number
      format in the run summary table.
    shown: the PLACES it appears in.
    optional: its reads are emitted only in some configurations (the safety filter's); without
      them it is left out, where a missing read of any other metric is an error.
    """

    name: str
    reduce: Union[Callable[[Episodes], Optional[float]], Convergence]
    reads: tuple[str, ...] = ()
    final: tuple[str, ...] = ()
    higher_is_better: Optional[bool] = None
    label: str = ""
    unit: str = ""
    fmt: str = ".3g"
    shown: tuple[str, ...] = ()
    optional: bool = False

    def __post_init__(self):
        def bad(why: str):
            raise ValueError(f"metric {self.name!r}: {why}")

        if set(self.shown) - set(PLACES):
            bad(f"shown={self.shown!r} is invalid: allowed places of {tuple(PLACES)}")
        if "comparison" in self.shown and self.higher_is_better is None:
            bad("a compared metric needs higher_is_better (which arm is better)")
        if {"sweep", "bars"} & set(self.shown) and "comparison" not in self.shown:
            bad("sweep and bars show the comparison's statistics: shown needs 'comparison'")
        if {"curve_panels", "run_summary"} & set(self.shown) and "curve" not in self.shown:
            bad("curve_panels and run_summary read the curve: shown needs 'curve'")
        if self.of_curve and (self.reads or self.final or "curve" in self.shown):
            bad("a learning-curve statistic reads no episode and is no curve itself")
        if not self.label:
            object.__setattr__(self, "label", self.name.replace("_", " "))

    @property
    def titled(self) -> str:
        """The label with its unit: 'formation error (m)', 'collision events per episode'."""
        if not self.unit:
            return self.label
        return f"{self.label} {self.unit}" if self.unit.startswith("per ") else f"{self.label} ({self.unit})"

    @property
    def of_curve(self) -> bool:
        """A statistic of a learning curve (comparison), not of episodes (evaluation)."""
        return isinstance(self.reduce, Convergence)


_EVERYWHERE = ("curve", "run_summary", "comparison", "sweep", "bars", "curve_panels", "printed")
_ARRIVAL = ("arrived", "task_labels")
_PATHS = ("start_pos", "goal", "path_length", "arrived")

METRICS: tuple[Metric, ...] = (
    Metric("success_rate", lambda ep: float(ep.success.mean()), final=_ARRIVAL, higher_is_better=True,
           label="success", fmt=".2f", shown=_EVERYWHERE),
    Metric("robot_arrival_rate", lambda ep: float(ep.arrived.mean()), final=("arrived",), higher_is_better=True,
           label="robots arrived", shown=("curve", "comparison", "sweep", "bars", "printed")),
    Metric("completion_time", lambda ep: _nanmean(np.where(ep.success, ep.completion_time, np.nan)),
           final=_ARRIVAL + ("arrival_step",), higher_is_better=False, label="completion time", unit="s",
           shown=("comparison", "printed")),
    Metric("path_length", lambda ep: float(np.mean(ep.final["path_length"])), final=("path_length",),
           label="path length", unit="m"),
    Metric("path_efficiency", lambda ep: float(np.mean(np.where(ep.arrived, np.nan_to_num(ep.efficiency), 0.0))),
           final=_PATHS, higher_is_better=True, shown=("curve", "comparison", "sweep", "bars", "printed")),
    Metric("path_efficiency_arrived", lambda ep: _nanmean(ep.efficiency), final=_PATHS, higher_is_better=True,
           shown=("comparison",)),
    Metric("formation_error", per_step, reads=("env/formation_error",), higher_is_better=False,
           label="formation error", unit="m", fmt=".2f", shown=_EVERYWHERE),
    Metric("collision_events", per_episode, reads=("env/collision_onsets",), higher_is_better=False,
           label="collision events", unit="per episode", fmt=".1f", shown=_EVERYWHERE),
    Metric("collision_events_within", per_episode, reads=("env/collision_onsets_within",), higher_is_better=False,
           unit="per episode", shown=("comparison",)),
    Metric("collision_events_between", per_episode, reads=("env/collision_onsets_between",),
           higher_is_better=False, unit="per episode", shown=("comparison",)),
    Metric("collision_pair_steps", per_episode, reads=("env/collisions",), higher_is_better=False,
           unit="per episode", shown=("comparison",)),
    Metric("collision_pair_steps_within", per_episode, reads=("env/collisions_within",), higher_is_better=False,
           unit="per episode"),
    Metric("collision_pair_steps_between", per_episode, reads=("env/collisions_between",), higher_is_better=False,
           unit="per episode"),
    Metric("conflict_events", per_episode, reads=("env/conflict_onsets",), higher_is_better=False,
           label="conflict events", unit="per episode", shown=("curve", "comparison")),
    Metric("conflict_rate", per_1000_robot_steps, reads=("env/conflict_onsets",), higher_is_better=False,
           label="conflict onsets", unit="per 1000 robot-steps", shown=("comparison", "sweep", "bars", "printed")),
    Metric("conflict_steps_per_1000", per_1000_robot_steps, reads=("env/conflicts",), higher_is_better=False,
           label="conflict steps", unit="per 1000 robot-steps"),
    Metric("obstacle_contacts", per_episode, reads=("env/obstacle_contacts", "env/wall_contacts"),
           higher_is_better=False, label="obstacle and wall contacts", unit="per episode"),
    Metric("min_separation", lambda ep: float(ep.min_separation.mean()), reads=("env/min_separation",),
           higher_is_better=True, label="min separation", unit="m", shown=("comparison", "printed")),
    Metric("min_separation_overall", lambda ep: float(ep.min_separation.min()), reads=("env/min_separation",),
           higher_is_better=True, unit="m"),
    # r_ind alone: the part of the reward every learner optimises, so it compares them fairly
    Metric("individual_return", per_episode, reads=("reward/individual",), higher_is_better=True,
           label="r_ind", unit="per episode", shown=("curve", "comparison", "sweep", "curve_panels", "printed")),
    Metric("episode_return", lambda ep: float((ep.reward * ep.running).sum() / ep.episodes), higher_is_better=True,
           shown=("comparison",)),
    Metric("messages_per_step", per_step, reads=("env/messages_community",), higher_is_better=False,
           label="messages", unit="per step", shown=("comparison", "printed")),
    Metric("messages_per_step_all_neighbours", per_step, reads=("env/messages_all_neighbours",),
           higher_is_better=False),
    Metric("messages_per_step_all_to_all", per_step, reads=("env/messages_all_to_all",), higher_is_better=False),
    Metric("nonfinite_commands", per_episode, reads=("env/nonfinite_commands",), higher_is_better=False,
           unit="per episode"),
    Metric("mean_episode_steps", lambda ep: float(ep.running.sum(axis=0).mean()), label="mean episode length",
           unit="steps"),
    Metric("episode_limit", lambda ep: int(ep.running.shape[0]), label="episode limit", unit="steps"),
    Metric("mean_arrival_time_s", lambda ep: _nanmean(ep.arrival_time), final=("arrival_step",),
           higher_is_better=False, label="mean arrival time", unit="s"),
    Metric("last_arrival_time_s", lambda ep: float(np.nanmax(ep.arrival_time)) if np.isfinite(ep.arrival_time).any()
           else None, final=("arrival_step",), higher_is_better=False, label="last arrival time", unit="s"),
    Metric("filter_interventions_per_robot_step", per_robot_step, reads=("env/filter_interventions",),
           optional=True),
    Metric("filter_speed_cut_per_robot_step", per_robot_step, reads=("env/filter_speed_cut",), optional=True),
    Metric("filter_waiting_per_robot_step", per_robot_step, reads=("env/filter_waiting",), optional=True),
    # statistics of the greedy learning curves of success and r_ind (experiment.statistics.convergence_of)
    Metric("steps_to_convergence_success", Convergence("success_rate", "steps_to_convergence", learned=True),
           higher_is_better=False, unit="steps", shown=("comparison", "sweep")),
    Metric("auc_success", Convergence("success_rate", "auc", learned=True), higher_is_better=True,
           shown=("comparison",)),
    Metric("steps_to_convergence_r_ind", Convergence("individual_return", "steps_to_convergence", learned=True),
           higher_is_better=False, unit="steps", shown=("comparison",)),
    Metric("auc_r_ind", Convergence("individual_return", "auc", learned=True), higher_is_better=True,
           shown=("comparison",)),
    Metric("spread_last20_success", Convergence("success_rate", "spread_last"), higher_is_better=False,
           shown=("comparison", "sweep")),
    Metric("plateau_success", Convergence("success_rate", "plateau"), higher_is_better=True),
    Metric("plateau_r_ind", Convergence("individual_return", "plateau"), higher_is_better=True),
    Metric("spread_last20_r_ind", Convergence("individual_return", "spread_last"), higher_is_better=False),
)

# Per-step keys the env emits that no metric above reduces: training logs every step key (means
# over worlds in metrics.jsonl and TensorBoard), and these are logged only. With the table they
# name every key a step emits, and a test holds them to it, so a new key is not dropped unseen.
STEP_ONLY: dict[str, str] = {
    "env/arrivals": "robots arriving this step (the arrival metrics read the end of the episode)",
    "env/arrived_fraction": "fraction of robots arrived so far",
    "env/mean_goal_distance": "mean distance to the goal",
    "env/modularity": "Newman modularity of the current labels on the communication graph",
    "env/num_communities": "non-empty communities of the current labels",
    "env/bridge_robots": "robots linked to another community",
    "env/grid_overflow": "robots beyond a grid cell's capacity (0 with all_pairs)",
    "env/grid_overflow_near": "the short-range grid's part of env/grid_overflow",
    **{f"reward/{t}": "a Formula 2 term, the mean over robots (reward.TERMS)" for t in REWARD_TERMS
       if f"reward/{t}" not in {k for m in METRICS for k in m.reads}},
}


def shown_in(place: str) -> tuple[Metric, ...]:
    """The metrics shown in `place` (a key of PLACES), in table order."""
    if place not in PLACES:
        raise ValueError(f"place={place!r} is invalid: allowed one of {tuple(PLACES)}")
    return tuple(m for m in METRICS if place in m.shown)


def names(place: str) -> tuple[str, ...]:
    """The names of the metrics shown in `place`."""
    return tuple(m.name for m in shown_in(place))


def episode_metrics() -> tuple[Metric, ...]:
    """The metrics evaluation computes from episodes (every metric but the curve statistics)."""
    return tuple(m for m in METRICS if not m.of_curve)


def step_reads(emitted) -> tuple[str, ...]:
    """The per-step keys a rollout keeps: every read of an episode metric, those of an optional
    metric only where `emitted` (the step's metric keys) has them."""
    keys = [k for m in episode_metrics() if not m.optional or all(r in emitted for r in m.reads) for k in m.reads]
    return tuple(dict.fromkeys(keys))


def final_reads() -> tuple[str, ...]:
    """The end-of-episode world fields a rollout keeps: every one an episode metric reads."""
    return tuple(dict.fromkeys(k for m in episode_metrics() for k in m.final))


def reduce_episodes(ep: Episodes) -> dict:
    """Every episode metric of one seed's episodes, by name in table order (an optional metric
    without its reads left out)."""
    return {m.name: m.reduce(ep.only(m)) for m in episode_metrics() if not m.optional or ep.holds(m)}
