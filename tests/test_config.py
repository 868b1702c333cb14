"""The config package's shape: allowed values spelled once (the schema's Literals), every named
setting checked against them, and imports that keep the schema under the layout."""

import ast
import dataclasses
import glob
import os
import subprocess
import sys
import typing

import pytest

from commq_mjx import agents, config
from commq_mjx.config import schema
from tests.conftest import ROOT

PARTS = (schema.ScenarioConfig, schema.CommunityConfig, schema.ControlConfig, schema.DiscretizerConfig,
         *(s.config for s in config.LEARNERS.values() if s.config is not None), schema.LearnerConfig,
         schema.LoopConfig)


def _literal_fields():
    for cls in PARTS:
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in dataclasses.fields(cls):
            t = hints[f.name]
            if typing.get_origin(t) is typing.Annotated:
                t = typing.get_args(t)[0]
            if typing.get_origin(t) is typing.Literal:
                yield cls, f.name, typing.get_args(t)


LITERALS = list(_literal_fields())


def test_every_named_setting_has_its_literal():
    assert {name for _, name, _ in LITERALS} >= {"name", "contact_mode", "mjx_layout", "neighbors", "formation_shape",
                                                 "goal_assignment", "label_source", "formation_reward",
                                                 "action_frame", "scheme", "tables", "step_size", "state"}
    assert config.SCENARIOS == typing.get_args(schema.ScenarioName) and config.STATES == ("community", "independent")


@pytest.mark.parametrize("cls,name,allowed", LITERALS, ids=[f"{c.__name__}.{n}" for c, n, _ in LITERALS])
def test_a_value_outside_the_literal_names_the_field_and_the_literal(cls, name, allowed):
    with pytest.raises(ValueError) as e:
        cls(**{name: "nonsense"})
    assert str(e.value) == f"{name}='nonsense' is invalid: allowed one of {allowed}"


def test_learner_names_are_the_registry():
    assert agents.SPECS is config.LEARNERS
    assert config.LEARNER_PARTS == tuple(s.name for s in agents.SPECS.values() if s.config is not None)
    for name in config.LEARNERS:
        schema.LearnerConfig(name=name)
    with pytest.raises(ValueError, match=r"name='sarsa' is invalid: allowed one of \('tabular', 'dqn', 'scripted'"):
        schema.LearnerConfig(name="sarsa")


def _imports(path):
    tree = ast.parse(open(os.path.join(ROOT, path)).read())
    out = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    return out + [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]


def test_the_schema_stands_under_the_layout_and_the_face_defines_nothing():
    project = lambda path: {m for m in _imports(path) if m.startswith(("commq_mjx", "train", "eval"))}
    assert project("commq_mjx/checks.py") == set()
    # the learners declare their own parts (agents), which stand on the checks alone
    assert project("commq_mjx/config/schema.py") == {"commq_mjx", "commq_mjx.checks", "commq_mjx.geometry",
                                                      "commq_mjx.config.parts"}
    assert project("commq_mjx/config/parts.py") == {"commq_mjx.checks", "commq_mjx.geometry"}  # schema's world parts
    assert project("commq_mjx/layout.py") == set()  # the package's validation imports layout
    face = ast.parse(open(os.path.join(ROOT, "commq_mjx/config/__init__.py")).read())
    assert all(isinstance(n, (ast.ImportFrom, ast.Expr)) for n in face.body)


def test_the_config_imports_no_experiment():
    """The experiment stands on the config (its arms are overrides of a run config), never under
    it: the config's defaults and presets are its own."""
    code = ("import sys, commq_mjx.config; "
            "print(sorted(m for m in sys.modules if m.startswith(('commq_mjx.experiment', 'eval', 'commq_mjx.eval'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_no_library_module_imports_an_app():
    """train/, eval/ and bench/ stand on the library, never under it (by either name: a checkout's
    `eval`, or `commq_mjx.eval` where the wheel installs it)."""
    apps = ("train", "eval", "bench")
    for path in glob.glob(os.path.join(ROOT, "commq_mjx", "**", "*.py"), recursive=True):
        rel = os.path.relpath(path, ROOT)
        tree = ast.parse(open(path).read())
        names = _imports(rel) + [f"{n.module or ''}.{a.name}".lstrip(".") for n in ast.walk(tree)
                                 if isinstance(n, ast.ImportFrom) for a in n.names]  # `from commq_mjx import eval`
        bad = {m for m in names if m.split(".")[0] in apps or m.removeprefix("commq_mjx.").split(".")[0]
               in apps and m.startswith("commq_mjx.")}
        assert not bad, (rel, bad)


def test_no_library_module_is_over_500_lines():
    """Issue 30's limit: a module that grows past it is split by what it owns."""
    long = {}
    for path in glob.glob(os.path.join(ROOT, "commq_mjx", "**", "*.py"), recursive=True):
        with open(path) as f:
            n = sum(1 for _ in f)
        if n > 500:
            long[os.path.relpath(path, ROOT)] = n
    assert not long, long


def test_the_apps_together_are_at_most_700_lines():
    """Issue 35's limit: eval/ holds command lines (parsing, calling the library, printing); the
    experiment and the evaluations are the library's."""
    counts = {}
    for path in glob.glob(os.path.join(ROOT, "eval", "*.py")):
        with open(path) as f:
            counts[os.path.basename(path)] = sum(1 for _ in f)
    assert sum(counts.values()) <= 700, counts
