"""Run configs in and out: nested dicts, YAML / TOML files and the shipped presets, the env's flat
keywords, and a stored run's identity with the policy of what may change when it resumes.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from typing import Any

import yaml

from commq_mjx import agents
from commq_mjx.checks import require
from commq_mjx.config.schema import (
    LEARNER_PARTS,
    CommunityConfig,
    ControlConfig,
    DiscretizerConfig,
    RunConfig,
    ScenarioConfig,
    apply_overrides,
)

# The shipped presets: run configs as YAML files in `commq_mjx/presets/` (`--config table1`).
PRESETS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "presets")


def presets() -> tuple[str, ...]:
    """The shipped presets' names."""
    return tuple(sorted(os.path.splitext(f)[0] for f in os.listdir(PRESETS_DIR) if f.endswith(".yaml")))


def preset_path(name: str) -> str | None:
    """The file of a shipped preset, or None when `name` is not one."""
    path = os.path.join(PRESETS_DIR, f"{name}.yaml")
    return path if os.path.isfile(path) else None


# ----------------------------------------------------------------------------- dicts and files


def to_dict(cfg) -> dict:
    """A config as a JSON- and YAML-safe nested dict (tuples as lists, obstacles as dicts)."""
    return _plain(dataclasses.asdict(cfg))


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def from_dict(d: dict, base: RunConfig | None = None) -> RunConfig:
    """A RunConfig from a nested mapping (a config file, a checkpoint's identity), each given
    field replacing the one in `base` (default: the defaults). An `agent` key is the alias.
    Unknown keys and wrong types raise ValueError naming the field."""
    d = dict(d)
    agent = d.pop("agent", None)
    base = RunConfig() if base is None else base
    flat = flatten(d)
    if agent is not None:
        known = agents.aliases()
        require(agent in known, "agent", agent, f"one of {tuple(known)}")
        flat.setdefault("learner.name", known[agent][0])
        flat.setdefault("learner.state", known[agent][1])
    return apply_overrides(base, flat)


def flatten(d: dict, prefix: str = "") -> dict:
    """{'scenario': {'num_robots': 30}} -> {'scenario.num_robots': 30}; obstacles stay whole."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and k != "obstacles":
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def read_file(path: str) -> dict:
    """The mapping in a YAML (.yaml, .yml) or TOML (.toml) file, or in a shipped preset named
    without extension (`table1`: `presets()`)."""
    ext = os.path.splitext(path)[1].lower()
    if not ext and not os.path.exists(path):
        preset = preset_path(path)
        require(preset is not None, "config", path,
                f"a .yaml, .yml or .toml file or a preset: one of {presets()}")
        path, ext = preset, ".yaml"
    require(ext in (".yaml", ".yml", ".toml"), "config", path,
            f"a .yaml, .yml or .toml file or a preset: one of {presets()}")
    try:
        if ext == ".toml":
            with open(path, "rb") as f:
                d = tomllib.load(f)
        else:
            with open(path) as f:
                d = yaml.safe_load(f) or {}
    except OSError as e:
        raise ValueError(f"config={path!r} is invalid: allowed a readable file ({e.strerror})") from None
    except Exception as e:  # a parser's error: the file is not YAML / TOML
        raise ValueError(f"config={path!r} is invalid: allowed a {ext[1:].upper()} file "
                         f"({_parse_error(e)[:240]})") from None
    require(isinstance(d, dict), "config", path, "a file holding a mapping of run-config parts")
    return d


def _parse_error(e: Exception) -> str:
    """A parser's error in one line: a YAML error's problem at its line and column (1-based; its
    first message line is the context, and names no place), else the first line (TOML's names
    the place itself)."""
    mark = getattr(e, "problem_mark", None) if isinstance(e, yaml.MarkedYAMLError) else None
    if mark is not None:
        return f"{type(e).__name__} at line {mark.line + 1}, column {mark.column + 1}: {e.problem or e.context}"
    return f"{type(e).__name__}: {str(e).splitlines()[0]}"


def load_file(path: str, base: RunConfig | None = None) -> RunConfig:
    """A RunConfig from a YAML or TOML file; fields not in it keep `base`'s."""
    return from_dict(read_file(path), base)


def dump_yaml(run: RunConfig) -> str:
    """The run as YAML (--print-config, RUN_DIR/run.yaml). scenario.neighbors 'auto' stays as
    asked, so another device resolves it to its own cut; a closing comment says what it takes on
    the backend in use here, and why."""
    text = yaml.safe_dump(to_dict(run), sort_keys=False, default_flow_style=None)
    if run.scenario.neighbors == "auto":
        structure, why = run.scenario.neighbor_choice()
        text += f"# scenario.neighbors auto takes {structure} here ({why})\n"
    return text


# ----------------------------------------------------------------------------- a run's identity


def resolve(run: RunConfig) -> RunConfig:
    """The run with what its learner defaults to and what it derives from its own length fixed:
    loop.rollout_steps and learner.td_lambda (None -> the learner's own, `LearnerSpec`),
    eps_decay_steps (None -> eps_decay_frac * loop.steps), with the 'decay' step size
    then what the learner's spec resolves (a learning rate's schedule, the table's
    alpha_decay_steps). Training stores the resolved config, so resuming with a longer loop.steps
    keeps the schedule the run started with."""
    spec = agents.SPECS.get(run.learner.name)
    if spec is not None:
        if run.loop.rollout_steps is None:
            run = run.replace(**{"loop.rollout_steps": spec.rollout_steps})
        if run.learner.td_lambda is None:
            run = run.replace(**{"learner.td_lambda": spec.fill(run.learner).td_lambda})
    if run.learner.eps_decay_steps is None:
        steps = max(1, round(run.learner.eps_decay_frac * run.loop.steps))
        run = run.replace(**{"learner.eps_decay_steps": steps})
    if spec is not None and spec.resolve is not None:
        derived = spec.resolve(run)
        if derived:
            run = run.replace(**derived)
    return run


def differing(stored: dict, run: RunConfig, ignore: tuple[str, ...] = ()) -> list[tuple[str, Any, Any]]:
    """(field, stored, now) for every dotted field where `run` differs from a stored identity.
    Fields the stored config lacks (added after it was written) take their defaults, resolved as
    the run's learner resolves them (a run from before rollouts has T = 1 and lambda 0)."""
    mine = flatten(identity(resolve(run)))
    try:
        theirs = flatten(identity(resolve(from_dict(stored))))
    except ValueError:  # a field this version no longer has: compare what is there
        theirs = {**flatten(identity(RunConfig())), **flatten(stored)}
    return [(k, theirs.get(k), mine[k]) for k in sorted(mine)
            if k not in ignore and theirs.get(k) != mine[k]]


def identity(run: RunConfig) -> dict:
    """The resolved config that makes a run what it is: the run config, with the settings of the
    learners it does not use left out."""
    d = to_dict(run)
    for other in LEARNER_PARTS:
        if other != run.learner.name:
            d["learner"].pop(other, None)
    return d


# Fields that may differ between a run and its resumption (they change how long it runs and what
# it keeps, not what it learns step by step).
RESUMABLE = ("loop.steps", "loop.checkpoint_every", "loop.keep", "loop.stop", "loop.flat_evals", "loop.flat_tol")
# Fields that change what a run records, not what it learns: a finished run that differs from
# a requested one only in these (and loop.steps equal) is the same run.
RECORDING = ("loop.checkpoint_every", "loop.keep")


# ----------------------------------------------------------------------------- the env's flat keywords

ENV_PARTS = {"scenario": ScenarioConfig, "community": CommunityConfig, "control": ControlConfig,
             "discretizer": DiscretizerConfig}


def env_field_names() -> dict[str, str]:
    """Field name -> env part, for the flat keywords `brax.envs.get_environment` passes."""
    out = {}
    for part, cls in ENV_PARTS.items():
        for f in dataclasses.fields(cls):
            assert f.name not in out, f"field {f.name} is declared in two env parts"
            out[f.name] = part
    return out


def split_overrides(parts: dict, **kwargs) -> dict:
    """The env parts with flat keywords applied ({'num_robots': 40} -> scenario.num_robots);
    `scenario` may also be a scenario name."""
    names = env_field_names()
    unknown = sorted(set(kwargs) - set(names))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown}: allowed {sorted(names)}")
    out = {}
    for part, cls in ENV_PARTS.items():
        base = parts.get(part)
        mine = {k: v for k, v in kwargs.items() if names[k] == part}
        if base is None:
            out[part] = cls(**mine)
        else:
            out[part] = dataclasses.replace(base, **mine) if mine else base
    return out
