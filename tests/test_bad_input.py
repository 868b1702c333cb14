"""The bad-input catalogue: every command line (train, evaluate, compare, controller, bench) and
the env API, fed out-of-range and wrong-type values, unknown names, bad paths, damaged
checkpoints and logs, and NaN / Inf: each answer is a one-line error with exit status 2 (no
traceback), or a fault that is contained and logged; no file outside the command's own output
changes."""

import dataclasses
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import typing

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest
import yaml
from jax.interpreters import mlir

from bench import bench
from commq_mjx import _mjx, cli, compile_cache, config, devices, driver, runs, training
from commq_mjx.checkpoint import FILE_LIST, RunCheckpoints
from commq_mjx.config import (
    INT32_MAX,
    MAX_ROBOTS,
    ControlConfig,
    RunConfig,
    ScenarioConfig,
    dump_yaml,
    from_dict,
    resolve,
    validate,
)
from commq_mjx.env import CommqNavEnv
from commq_mjx.runlock import LOCK_FILE, RunLock, in_use
from commq_mjx.runs import RunError, plan_run_dir, stored_run
from commq_mjx.stages import physics
from eval import compare, controller
from eval import evaluate as ev
from eval.compare import CompareArgs
from eval.evaluate import EvalCLI
from tests.conftest import ROOT, SMALL, rows, snapshot, tiny_run, train_tiny
from train import train as train_cli
from train.train import TrainArgs

TRAIN_BASE = ["--agent", "community", "--formation-blend", "0", "--safety-filter", "False", "--scenario", "formation",
              "--num-robots", "4", "--num-communities", "2", "--arena-size", "20",
              "--region-half-size", "2", "--episode-steps", "100", "--num-worlds", "4", "--steps", "50",
              "--chunk", "50", "--checkpoint-every", "50", "--eval-every", "0", "--no-progress", "--no-tensorboard"]


@pytest.fixture(scope="module")
def run_dir(four_world_run):
    """The session's 4-world, 50-step tiny run (conftest.four_world_run; loop.eval_every is the
    tiny run's 0): tests read it, or copy it before writing."""
    return four_world_run


def _one_line_error(main, argv, capsys, word=None):
    capsys.readouterr()
    code = main(argv)
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ln.strip()]
    assert code == 2, (argv, code, err)
    assert len(err) >= 1 and err[-1].startswith("error:"), (argv, err)
    assert not any("Traceback" in ln for ln in err), (argv, err)
    assert len([ln for ln in err if ln.startswith("error:")]) == 1 and err[-1] == err[-1].strip(), (argv, err)
    if word is not None:
        assert word in err[-1], (argv, err[-1])
    return err[-1]


TRAIN_BAD = [
    (["--num-robots", "1"], "num_robots=1"), (["--num-robots", "x"], "--num-robots"), (["--lam", "-1"], "lam=-1"),
    (["--lam", "nan"], "lam=nan"), (["--arena-size", "inf"], "arena_size=inf"), (["--steps", "0"], "steps=0"),
    (["--chunk", "0"], "chunk=0"), (["--alpha", "2"], "alpha=2"), (["--gamma", "1"], "gamma=1"),
    (["--eps-end", "2"], "eps_end=2"), (["--hidden", "0"], "hidden"), (["--agent", "x"], "'x'"),
    (["--scenario", "Crossing"], "Crossing"), (["--learner.name", "sarsa"], "sarsa"), (["--bogus", "1"], "bogus"),
    (["--num-seeds", "0"], "num_seeds=0"), (["--control.yield-share", "0.9"], "yield_share"),
    (["--community.link-drop-prob", "1"], "link_drop_prob"), (["--discretizer.close-gap", "2"], "close_gap"),
]


@pytest.mark.parametrize("bad,word", TRAIN_BAD)
def test_train_rejects_bad_values_in_one_line(tmp_path, capsys, bad, word):
    _one_line_error(train_cli.main, TRAIN_BASE + ["--out", str(tmp_path / "run")] + bad, capsys, word)
    assert not (tmp_path / "run").exists()


def test_train_rejects_bad_paths_and_files(tmp_path, capsys, run_dir):
    a_file = tmp_path / "notes.txt"
    a_file.write_text("keep")
    before = snapshot(tmp_path)
    bad_yaml = tmp_path / "bad.yaml"
    for argv, word in (
        (["--out", str(a_file)], "file"),
        (["--out", str(a_file / "run")], "file"),
        (["--out", "/proc/commq-test/run"], None),  # a read-only place
        (["--out", str(tmp_path / "missing"), "--resume"], "no run"),
        (["--config", str(tmp_path / "missing.yaml")], "config="),
        (["--config", str(a_file)], "config="),
        (["--out", run_dir, "--resume", "--num-robots", "6"], "num_robots"),
    ):
        _one_line_error(train_cli.main, TRAIN_BASE + argv, capsys, word)
    assert snapshot(tmp_path) == before
    bad_yaml.write_text("scenario: [1, 2\n")
    _one_line_error(train_cli.main, TRAIN_BASE + ["--config", str(bad_yaml)], capsys, "YAML")
    bad_yaml.write_text("community:\n  lam: lots\n")
    _one_line_error(train_cli.main, TRAIN_BASE + ["--config", str(bad_yaml), "--print-config"], capsys, "lam")
    bad_yaml.write_text("scenario:\n  obstacles: [{kind: cone, center: [1, 2], size: [1]}]\n")
    _one_line_error(train_cli.main, TRAIN_BASE + ["--config", str(bad_yaml), "--print-config"], capsys, "cone")


@pytest.mark.parametrize("argv,line", [
    (["--safety-filter", "maybe"], "--safety-filter='maybe' is invalid: allowed True or False"),
    (["--exchange=no"], "--exchange='no' is invalid: allowed True or False"),
    (["--num-robots", "abc"], "--num-robots/--scenario.num-robots: 'abc' is invalid: allowed an integer"),
    (["--lam", "x"], "--lam/--community.lam: 'x' is invalid: allowed a number"),
    (["--agent", "foo"], "invalid choice 'foo' for --agent: allowed one of ('baseline', 'community', 'controller', "
                         "'dqn', 'dqn-baseline', 'ippo', 'ippo-baseline', 'pqn', 'pqn-baseline')"),
    (["--num-robot", "3"], "unrecognized options: --num-robot 3 (did you mean --num-robots?)"),
    (["--no-safety-filte"], "unrecognized options: --no-safety-filte (did you mean --no-safety-filter?)"),
    (["--bogus", "1"], "unrecognized options: --bogus 1"),  # nothing close: no guess
])
def test_a_bad_flag_is_named_with_what_it_allows_or_what_was_meant(capsys, argv, line):
    """Issue 37: "unrecognized options: maybe", "invalid literal for int() with base 10",
    choices in a set's order with 'None', and no "did you mean" for a typo."""
    assert _one_line_error(train_cli.main, argv + ["--print-config"], capsys) == f"error: {line}"


def test_a_broken_config_file_is_named_with_its_line_and_column(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario:\n  num_robots: [1\n")
    line = _one_line_error(train_cli.main, ["--config", str(bad), "--print-config"], capsys)
    assert line.endswith("allowed a YAML file (ParserError at line 3, column 1: expected ',' or ']', but got "
                         "'<stream end>')"), line
    bad.write_text("scenario:\n  name: a: b\n")
    line = _one_line_error(train_cli.main, ["--config", str(bad), "--print-config"], capsys)
    assert "(ScannerError at line 2, column 10: mapping values are not allowed here)" in line, line


def _config_fields(cls, prefix=""):
    """(dotted name, annotation) of every field of a config tree, its parts included."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        yield prefix + f.name, hints[f.name]
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _config_fields(hints[f.name], prefix + f.name + ".")


def _nested(path, value):
    for key in reversed(path.split(".")):
        value = {key: value}
    return value


def test_wrong_shapes_in_config_files_get_the_one_line_error_flags_get(tmp_path, capsys):
    """Every field of the run config, given in a file a shape it cannot take (a mapping, a list
    where one value goes, a string where a list goes, a value where a part goes): a ValueError
    naming the field, in one line, never a TypeError or a string split into characters. One
    number where a list goes is taken as the flag takes it (`--hidden 128`: (128,))."""
    seen = set()
    for path, hint in _config_fields(RunConfig):
        if path == "scenario.obstacles":  # its own shape: test_train_rejects_bad_paths_and_files
            continue
        optional = type(None) in typing.get_args(hint)
        kind = next((h for h in typing.get_args(hint) if h is not type(None)), hint) if optional else hint
        is_tuple = typing.get_origin(kind) is tuple
        part = dataclasses.is_dataclass(kind)
        bad = [[[1]], None] if part or not optional else [[[1]]]
        bad += [7, [7], "x"] if part else [{"a": 1}]
        bad += ["128", "x", True] if is_tuple else [] if part else [[1, 2]]
        bad += ["yes", 1] if kind is bool else []
        seen.add("tuple" if is_tuple else "part" if part else "optional" if optional else
                 "literal" if typing.get_origin(kind) is typing.Literal else kind.__name__)
        for value in bad:
            with pytest.raises(ValueError) as e:
                validate(from_dict(_nested(path, value)))
            msg = str(e.value)
            assert msg.startswith(f"{path}=") and " is invalid: allowed " in msg and "\n" not in msg, (path, value, msg)
        if is_tuple:
            got = validate(from_dict(_nested(path, 3)))
            for key in path.split("."):
                got = getattr(got, key)
            assert got == (3,) and type(got[0]) is typing.get_args(kind)[0], (path, got)
    assert seen == {"tuple", "part", "optional", "literal", "bool", "int", "float", "str"}, seen
    for text, word in (("learner:\n  dqn:\n    hidden: '128'\n", "learner.dqn.hidden='128' is invalid: allowed a list"),
                       ("control: 7\n", "control=7 is invalid: allowed a mapping"),
                       ("community:\n  lam: {a: 1}\n", "community.lam={'a': 1} is invalid: allowed a number")):
        (tmp_path / "run.yaml").write_text(text)
        _one_line_error(train_cli.main, ["--config", str(tmp_path / "run.yaml"), "--print-config"], capsys, word)
    (tmp_path / "run.yaml").write_text("learner:\n  dqn:\n    hidden: 128\n")
    capsys.readouterr()
    assert train_cli.main(["--config", str(tmp_path / "run.yaml"), "--print-config"]) == 0
    from_file = capsys.readouterr().out
    assert train_cli.main(["--hidden", "128", "--print-config"]) == 0
    assert capsys.readouterr().out == from_file and "hidden: [128]" in from_file


def test_evaluate_rejects_bad_input_in_one_line(tmp_path, capsys, run_dir):
    before = snapshot(os.path.dirname(run_dir))
    a_file = tmp_path / "f.txt"
    a_file.write_text("keep")
    foreign = tmp_path / "shared"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("keep")
    for argv, word in (
        ([str(tmp_path / "missing")], "no run directory"),
        ([str(a_file)], "it is a file, not a folder"),  # as train says it
        ([run_dir, "--episodes", "0"], "episodes=0"),
        ([run_dir, "--episodes", "x"], "--episodes"),
        ([run_dir, "--eval-seeds", "0"], "eval_seeds=0"),
        ([run_dir, "--out", run_dir], "write over"),
        ([run_dir, "--out", os.path.join(run_dir, "latest")], "write over"),
        ([run_dir, "--out", str(a_file)], "file"),
        ([run_dir, "--out", str(foreign)], "did not write"),
        ([run_dir, "--num-robots", "1"], "num_robots=1"),
        ([run_dir, "--learner.name", "dqn"], "learner.name"),
        ([run_dir, "--device", "gpu"], "gpu"),
        ([run_dir, "--lam", "inf"], "lam=inf"),
    ):
        _one_line_error(ev.main, argv + ["--no-figures"], capsys, word)
    assert snapshot(os.path.dirname(run_dir)) == before
    assert (foreign / "mine.txt").read_text() == "keep" and a_file.read_text() == "keep"


def test_damaged_runs_fail_in_one_line_or_are_read_past(tmp_path, capsys, run_dir):
    """A half-written last line of metrics.jsonl (a kill mid-write) is read past by resume and
    evaluation; a damaged line inside it, a damaged checkpoint meta or truncated array files
    give one line naming the file."""
    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    with open(d / "metrics.jsonl", "a") as f:
        f.write('{"train/env_steps": 100, "seed": 0, "train/mean_re')
    assert ev.main([str(d), "--no-figures", "--episodes", "1", "--out", str(tmp_path / "ev")]) == 0
    assert train_cli.main(["--out", str(d), "--resume", "--steps", "100", "--no-progress", "--no-tensorboard"]) == 0
    rows = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
    assert [r["train/env_steps"] for r in rows] == [50, 100]
    lines = (d / "metrics.jsonl").read_text().splitlines()
    (d / "metrics.jsonl").write_text(lines[0][:20] + "\n" + lines[1] + "\n")
    _one_line_error(ev.main, [str(d), "--no-figures", "--out", str(tmp_path / "ev2")], capsys, "metrics.jsonl: line 1")
    meta = d / "latest" / "100" / "meta" / "metadata"
    meta.write_text(meta.read_text()[:30])
    _one_line_error(ev.main, [str(d), "--no-figures", "--out", str(tmp_path / "ev3")], capsys, "meta")
    d2 = tmp_path / "run2"
    shutil.copytree(run_dir, d2)
    for root, _, files in os.walk(d2 / "latest" / "50" / "state"):
        for f in files:
            if f not in ("_METADATA", "commit_success.txt", "_sharding", "manifest.ocdbt"):
                with open(os.path.join(root, f), "r+b") as fh:
                    fh.truncate(8)
    _one_line_error(ev.main, [str(d2), "--no-figures", "--out", str(tmp_path / "ev4")], capsys, "damaged")


def test_a_failed_save_leaves_no_temporary_folder_and_loses_no_best_score(tmp_path, monkeypatch, capsys):
    """Disk full during the save of step 100: the run stops with one line, no *.orbax-checkpoint-tmp
    stays behind, the line names the last checkpoint and the command that continues the run, and
    the resumed run saves step 100 to best/ when it is the best."""
    out = tmp_path / "run"
    argv = TRAIN_BASE + ["--out", str(out), "--steps", "100"]
    real = ocp.CheckpointManager.save

    def full_disk(self, step, *a, **k):
        if step == 100:
            os.makedirs(os.path.join(str(self.directory), f"{step}.orbax-checkpoint-tmp-1"), exist_ok=True)
            raise OSError(28, "No space left on device")
        return real(self, step, *a, **k)

    monkeypatch.setattr(ocp.CheckpointManager, "save", full_disk)
    line = _one_line_error(train_cli.main, argv, capsys, "No space left")
    leftovers = [p for p in (list((out / "latest").iterdir()) + list((out / "best").iterdir())) if "tmp" in p.name]
    assert leftovers == []
    # the line says what was kept and how to go on, as the Ctrl-C line does
    tail = f"; stopped at step 100 of 100; the last checkpoint is step 50 in {out / 'latest' / '50'}; continue with: "
    assert tail in line, line
    cmd = shlex.split(line.split(tail)[1])
    assert cmd[:3] == ["python", "-m", "train.train"] and cmd[-1] == "--resume", cmd
    monkeypatch.setattr(ocp.CheckpointManager, "save", real)
    assert train_cli.main(cmd[3:] + ["--no-progress", "--no-tensorboard"]) == 0  # the command it printed
    assert sorted(int(p.name) for p in (out / "latest").iterdir()) == [50, 100]
    assert len(list((out / "best").iterdir())) == 1


def test_other_commands_reject_bad_values_in_one_line(tmp_path, capsys):
    for main, argv, word in (
        (bench.main, ["nonsense"], "nonsense"),
        (bench.main, ["env", "--batch", "x"], "--batch"),
        (bench.main, ["env", "--batch", "0"], "batch"),
        (bench.main, ["env", "--robots"], "robots=()"),
        (bench.main, ["env", "--robots", "1"], "num_robots=1"),
        (bench.main, ["env", "--neighbors", "kdtree"], "invalid choice"),
        (bench.main, ["env", "--robots-total", "0"], "robots_total=0"),
        (bench.main, ["env", "--robots", "30", "500", "--robots-total", "100"], "robots_total=100"),
        (bench.main, ["solution", "--arm", "bogus"], "arm='bogus'"),
        (bench.main, ["solution", "--seeds", "0"], "seeds=0"),
        (bench.main, ["solution", "--robots", "1"], "num_robots=1"),
        (bench.main, ["solution", "--eval-every", "0"], "eval_every=0"),
        (bench.main, ["solution", "--target", "2"], "target=2"),
        (bench.main, ["solution", "--out", str(tmp_path / "missing" / "x.json")], "missing"),
        (bench.main, ["env", "--out", str(tmp_path / "missing" / "y.json")], "out="),  # refused before timing
        (controller.main, ["--episodes", "0"], "episodes=0"),
        (controller.main, ["--num-robots", "1"], "num_robots=1"),
        (compare.main, ["--runs-dir", str(tmp_path / "r"), "--num-seeds", "0"], "num_seeds=0"),
    ):
        _one_line_error(main, argv, capsys, word)
    assert not (tmp_path / "r").exists() and not (tmp_path / "missing").exists()


def test_an_unwritable_compile_cache_is_turned_off_in_one_line(tmp_path, monkeypatch, capsys):
    """JAX warned at every program ("Error reading persistent compilation cache entry", for a
    folder it could not write): the commands say once that the cache is off, why, and which
    variable to set. A command's process, then the other places the folder may come from."""
    (tmp_path / "a_file").write_text("")
    bad = str(tmp_path / "a_file" / "cache")
    line = "compile cache off: {} is not writable (Not a directory); set {} a writable folder or 'off'"
    script = ("from commq_mjx import cli\n"
              "cli.enable_compilation_cache(), cli.enable_compilation_cache()  # as two commands in one process\n"
              "import jax, jax.numpy as jnp\n"
              "jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((64, 64))).block_until_ready()\n")
    env = {k: v for k, v in os.environ.items() if k not in ("COMMQ_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR")}
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**env, "JAX_PLATFORMS": "cpu", "COMMQ_COMPILE_CACHE": bad})
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 0 and err == [line.format(f"COMMQ_COMPILE_CACHE={bad}", "it to")], p.stderr[-2000:]
    # JAX's own variable, and the default folder under $HOME: named as such (here, in this process)
    session_cache = jax.config.jax_compilation_cache_dir
    try:
        for var, value, named in (("JAX_COMPILATION_CACHE_DIR", bad, f"JAX_COMPILATION_CACHE_DIR={bad}"),
                                  ("HOME", str(tmp_path / "a_file"),
                                   f"the default folder {tmp_path / 'a_file' / '.cache' / 'commq_mjx' / 'jax'}")):
            monkeypatch.setattr(compile_cache, "_CACHE_REPORTED", [])
            monkeypatch.delenv("COMMQ_COMPILE_CACHE", raising=False)
            monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
            monkeypatch.setenv(var, value)
            capsys.readouterr()
            assert cli.enable_compilation_cache() is None and jax.config.jax_compilation_cache_dir is None
            assert capsys.readouterr().err.splitlines() == [line.format(named, "COMMQ_COMPILE_CACHE to")]
    finally:
        jax.config.update("jax_compilation_cache_dir", session_cache)  # the test session's cache
    assert os.listdir(tmp_path) == ["a_file"]


def test_turning_the_compile_cache_on_makes_no_folder(tmp_path, monkeypatch):
    """Every command turns the cache on before it parses its options: that made the default
    folder (and wrote a probe file in it) even for --help and bad input. JAX makes the folder
    at its first compilation."""
    monkeypatch.delenv("COMMQ_COMPILE_CACHE", raising=False)
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    session_cache = jax.config.jax_compilation_cache_dir
    try:
        assert cli.enable_compilation_cache() == str(tmp_path / ".cache" / "commq_mjx" / "jax")
    finally:
        jax.config.update("jax_compilation_cache_dir", session_cache)
    assert os.listdir(tmp_path) == []


def test_env_api_rejects_bad_values_and_contains_nan_commands():
    with pytest.raises(ValueError, match="num_robots"):
        CommqNavEnv(num_robots=1)
    with pytest.raises(ValueError, match="nonsense"):
        CommqNavEnv(nonsense=1)
    with pytest.raises(ValueError, match="num_robots"):
        CommqNavEnv(num_robots="30")
    with pytest.raises(ValueError, match="state"):
        CommqNavEnv(state="global")
    env = CommqNavEnv(ScenarioConfig(**SMALL), control=ControlConfig.off())  # the stop alone, no formation term
    n = env.num_robots
    s = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="action"):
        env.step(s, jnp.zeros((n + 1,), jnp.int32))
    with pytest.raises(ValueError, match="action"):
        env.step(s, jnp.zeros((n, 3)))
    step = jax.jit(env.step)
    for bad in (jnp.nan, jnp.inf, -jnp.inf):
        cmd = jnp.tile(jnp.asarray([[1.0, 0.2]]), (n, 1)).at[0, 1].set(bad)
        t = s
        for _ in range(5):
            t = step(t, cmd)
        w = t.info["world"]
        assert float(t.metrics["env/nonfinite_commands"]) == 1.0
        for leaf in jax.tree.leaves((t.obs, t.reward, w.robot_reward, w.pos, w.heading, w.exchange.centroid,
                                     w.exchange.radius, t.metrics)):
            assert bool(jnp.all(jnp.isfinite(leaf))), bad
        np.testing.assert_allclose(np.asarray(w.pos[0]), np.asarray(s.info["world"].pos[0]), atol=1e-4)  # it stopped


def test_commands_run_from_any_folder_and_claim_no_top_level_name(tmp_path):
    """Installed, the commands are commq_mjx.train/eval/bench (and commq-*); `train`, `eval` and
    `bench` are names of a checkout only (issue 31, item 13)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": ""}
    for module in ("commq_mjx.train.train", "commq_mjx.eval.evaluate", "commq_mjx.eval.compare", "commq_mjx.bench"):
        p = subprocess.run([sys.executable, "-m", module, "--help"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300, env=env)
        assert p.returncode == 0 and "usage" in p.stdout.lower(), (module, p.stderr[-500:])
        assert p.stdout.startswith(f"usage: python -m {module} [-h]"), p.stdout[:200]  # the command, not its file
        assert "warp" not in p.stdout + p.stderr
    probe = "import importlib.util as u; print([n for n in ('train', 'eval', 'bench') if u.find_spec(n)])"
    p = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, env=env)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr
    p = subprocess.run([sys.executable, "-m", "train.train", "--help"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, env=env)
    assert p.returncode == 0 and p.stdout.startswith("usage: python -m train.train [-h]"), p.stderr[-500:]


# ----------------------------------------------------------------------------- huge sizes, Ctrl-C, damage (issue 25)
# Training tests below share one compiled chunk (and with the failed-save test above): TRAIN_BASE
# with its exploration decay fixed, so that --steps does not change the program.
FIXED_DECAY = ["--eps-decay-steps", "40"]


@pytest.fixture(scope="module")
def run100(tmp_path_factory):
    """A run with checkpoints at steps 50 and 100 (the best kept apart)."""
    d = tmp_path_factory.mktemp("r100") / "run"
    train_tiny(d, **{"loop.steps": 100, "loop.checkpoint_every": 50, "loop.eval_every": 0, "loop.num_worlds": 4})
    return str(d)


def test_huge_sizes_are_refused_in_one_line_before_any_work(tmp_path, capsys, run_dir):
    """A billion robots (numpy ran out of memory), a trillion worlds (XLA ran out after 14 s),
    10^21 steps, 10^11 episodes (a hang at 0 % CPU) and 10^9 episodes: one line naming the fields
    and the bound, within seconds, nothing written."""
    before = snapshot(os.path.dirname(run_dir))
    t0 = time.perf_counter()
    for argv, words in (
        (["--num-robots", "1000000000"], ("num_robots=1000000000", str(MAX_ROBOTS))),
        (["--num-worlds", "1000000000000"], ("loop.num_worlds x loop.num_seeds x scenario.num_robots", "GiB")),
        (["--num-worlds", "100000", "--num-seeds", "100000"], ("100000 x 100000 x 4", "physical RAM")),
        (["--steps", "1000000000000000000000"], ("steps=", str(INT32_MAX))),
    ):
        line = _one_line_error(train_cli.main, TRAIN_BASE + ["--out", str(tmp_path / "run")] + argv, capsys)
        assert all(w in line for w in words), (argv, line)
    for argv, words in (
        (["--num-robots", "1000000000"], ("num_robots=1000000000", str(MAX_ROBOTS))),
        (["--episodes", "100000000000"], ("episodes=100000000000", str(INT32_MAX))),
        (["--episodes", "1000000000"], ("episodes x seeds x scenario.num_robots = 1000000000 x 1 x 4", "GiB")),
    ):
        line = _one_line_error(ev.main, [run_dir, "--no-figures"] + argv, capsys)
        assert all(w in line for w in words), (argv, line)
    for argv, word in ((["--num-worlds", "1000000000000"], "loop.num_worlds x loop.num_seeds"),
                       (["--episodes", "100000000000"], "episodes=100000000000")):
        _one_line_error(compare.main, ["--quick", "--runs-dir", str(tmp_path / "cmp")] + argv, capsys, word)
    assert time.perf_counter() - t0 < 30
    assert os.listdir(tmp_path) == [] and snapshot(os.path.dirname(run_dir)) == before


def test_the_memory_bound_is_the_devices(run_dir):
    """The estimate scales with worlds x seeds x robots and is checked against what it is given."""
    run = RunConfig()
    need = (run.loop.num_worlds * config.world_bytes(run, True)  # with the learner's rollout of T steps
            + run.loop.eval_episodes * config.episode_bytes(run, False))
    shape = f"{run.loop.num_worlds} x {run.loop.num_seeds} x {run.scenario.num_robots}"
    with pytest.raises(ValueError, match=rf"{shape} is invalid: allowed what fits in the .* of a small device"):
        validate(run, memory=(int(need) - 1, "a small device"))
    validate(run, memory=(int(need) + 1, "a small device"))
    bigger = run.replace(**{"scenario.num_robots": 60})
    assert config.world_bytes(bigger) > 2 * config.world_bytes(run)  # pairs grow as N^2
    limit, what = devices.memory()
    assert limit > 2**28 and what == "physical RAM"  # the CPU devices of the tests


# Python code run in place of the training command (`_train_process(runner=...)`): from its chunk
# number `chunks` on, a program of minutes runs ahead of each chunk (XLA's CPU runs one program at a
# time), so that the command waits on XLA as behind a large run's chunk without compiling one.
_AFTER_CHUNKS = """
import jax, jax.numpy as jnp
from commq_mjx import training
from train import train

real, chunks = training.compile_chunk, {chunks}
busy = jax.jit(lambda x: jax.lax.fori_loop(0, 10_000_000, lambda i, a: jnp.tanh(a @ a), x))

def compile_chunk(*a, **k):
    step, calls = real(*a, **k), [0]

    def behind(carry):
        calls[0] += 1
        if calls[0] > chunks:
            busy(jnp.ones((64, 64)))
        return step(carry)
    return behind

training.compile_chunk = compile_chunk
train.command()
"""


def _train_process(out, *extra, log_compiles=False, runner=None):
    """The training command on TRAIN_BASE in a process of its own; `runner`: Python code run in
    its place (`-c`), which ends in the command. `log_compiles`: JAX logs each compilation as it
    starts ("CACHE MISS for 'jit_chunk'") and ends ("'jit_chunk' took"), or its program's load
    from the cache ("cache hit for 'jit_chunk'")."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    if log_compiles:
        env["JAX_DEBUG_LOG_MODULES"] = "jax._src.compiler"
    command = ["-c", runner] if runner else ["-m", "train.train"]
    return subprocess.Popen([sys.executable, *command, *TRAIN_BASE, *FIXED_DECAY, "--out", str(out), *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _until_compiling(p, *texts):
    """Reads the process's stderr up to "compiling" (that line ends only once it compiled), or
    up to any of `texts`."""
    seen, texts = "", texts or ("compiling",)
    while not seen.endswith(texts):
        ch = p.stderr.read(1)
        assert ch, seen
        seen += ch
    return seen


def _ctrl_c(p, seen="", signum=None):
    """Sends SIGINT (Ctrl-C), or `signum`, to the process; (exit status, its stderr lines,
    seconds from the signal to the process's end)."""
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT if signum is None else signum)
    rest = p.stderr.read()  # through the text buffer that _until_compiling filled (communicate would skip it)
    p.stdout.read()
    p.wait(timeout=300)
    return p.returncode, [ln for ln in (seen + rest).splitlines() if ln.strip()], time.perf_counter() - t0


def test_ctrl_c_while_training_says_where_it_stopped_and_how_to_continue(tmp_path, capsys):
    """Ctrl-C while the command waits for a chunk's results (the second chunk, queued behind a
    long program): within seconds, one line naming the last checkpoint and the command that
    continues it."""
    out = tmp_path / "run"
    p = _train_process(out, "--steps", "300", "--checkpoint-every", "50", runner=_AFTER_CHUNKS.format(chunks=1))
    deadline = time.time() + 120
    while not (out / "latest" / "50" / FILE_LIST).exists() and p.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # the command is waiting for the second chunk
    code, err, took = _ctrl_c(p)
    assert code == 130 and took < 5 and err[-1].startswith("error: interrupted (Ctrl-C) at step 50 of"), (took, err)
    assert not any("Traceback" in ln or "Exception ignored" in ln for ln in err), err
    m = re.search(r"the last checkpoint is step (\d+) in (\S+); continue with: (.+)$", err[-1])
    assert m and m[2] == str(out / "latest" / m[1]) and os.path.isdir(m[2]), err[-1]
    cmd = shlex.split(m[3])
    assert cmd[:4] == ["python", "-m", "train.train", "--out"] and cmd[-1] == "--resume"
    assert train_cli.main(cmd[3:]) == 0  # exactly the command it printed
    steps = [r["train/env_steps"] for r in rows(out)]
    assert steps == list(range(50, 301, 50))


def test_ctrl_c_before_the_first_checkpoint_leaves_nothing_in_the_way(tmp_path, run_dir):
    """SIGTERM while compiling (a new run) and Ctrl-C while the step-0 greedy evaluation's result
    waits behind a long program (an --overwrite run): within seconds, one line and exit status
    143 or 130; the run folder it created is gone (so the same command runs again), and a run it
    was to replace is exactly as it was. Before issue 31 SIGTERM killed the process and left a
    run folder that blocked the same command, and this Ctrl-C was heard only once the program
    ahead had ended (200 s here)."""
    old = tmp_path / "old"
    shutil.copytree(run_dir, old)
    before = snapshot(old)
    far = ["--steps", "1000", "--checkpoint-every", "1000"]  # stopped long before its first save
    new = _train_process(tmp_path / "new", *far)
    over = _train_process(old, *far, "--overwrite", "--eval-every", "500", "--loop.eval-episodes", "1",
                          log_compiles=True, runner=_AFTER_CHUNKS.format(chunks=0))
    evaluation = ("'jit_one_seed' took", "cache hit for 'jit_one_seed'")  # its result is waited for next
    for p, stage, signum, kept in ((new, ("compiling",), signal.SIGTERM, f"nothing was kept in {tmp_path / 'new'}"),
                                   (over, evaluation, signal.SIGINT, f"the run in {old} is as it was")):
        seen = _until_compiling(p, *stage)
        time.sleep(0.5)
        code, err, took = _ctrl_c(p, seen, signum)
        by = "Ctrl-C" if signum == signal.SIGINT else "SIGTERM"
        assert code == 128 + signum and took < 5, (code, took, err[-3:])
        assert [ln for ln in err if ln.startswith("error:")] == [
            f"error: interrupted ({by}) at step 0 of 1000, before the first checkpoint (step 1000): {kept}; "
            "run the same command again to start over"], err[-3:]
        assert not any("Traceback" in ln or "Exception ignored" in ln for ln in err), err
    assert sorted(os.listdir(tmp_path)) == ["old"] and snapshot(old) == before
    plan_run_dir(str(tmp_path / "new"), resume=False, overwrite=False)


def test_ctrl_c_swallowed_while_compiling_still_stops_an_overwrite(tmp_path, monkeypatch, capsys, run_dir):
    """XLA calls back into Python while it compiles, and a KeyboardInterrupt raised there is
    printed and dropped: the run went on and replaced the old one. Here SIGINT is handled inside
    such a callback (a __del__) as the chunk is built for compiling: exit 130, one line, the old
    run as it was."""
    old = tmp_path / "old"
    shutil.copytree(run_dir, old)
    before = snapshot(old)
    real = training.make_chunk

    class Callback:
        def __del__(self):
            signal.raise_signal(signal.SIGINT)  # its handler runs here, where exceptions are dropped

    def make_chunk(*a, **k):
        Callback()
        return real(*a, **k)

    monkeypatch.setattr(training, "make_chunk", make_chunk)
    capsys.readouterr()
    code = train_cli.main(TRAIN_BASE + FIXED_DECAY + ["--out", str(old), "--overwrite", "--steps", "100"])
    err = capsys.readouterr().err
    assert code == 130 and err.strip().splitlines()[-1].startswith("error: interrupted (Ctrl-C) at step 0"), err
    assert "Traceback" not in err and "Exception ignored" not in err
    assert snapshot(old) == before and sorted(os.listdir(tmp_path)) == ["old"]


def test_ctrl_c_before_the_first_checkpoint_empties_a_folder_it_did_not_create(tmp_path, monkeypatch, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "compile_chunk", interrupted)
    capsys.readouterr()
    try:
        code = train_cli.main(TRAIN_BASE + ["--out", str(empty)])
    except KeyboardInterrupt:  # not handled: it would end the test session
        code = "KeyboardInterrupt raised"
    assert code == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: interrupted (Ctrl-C) at step 0 of 50, before the first checkpoint"), err
    assert empty.is_dir() and os.listdir(empty) == []


def test_a_run_stopped_before_its_first_checkpoint_removes_the_parents_it_made(tmp_path, monkeypatch, capsys):
    """--out a/b/run made a/ and a/b/ for the run; stopped before its first checkpoint, the run
    removed its own folder only and left the two behind."""
    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "compile_chunk", interrupted)
    assert train_cli.main(TRAIN_BASE + ["--out", str(tmp_path / "a" / "b" / "run")]) == 130
    assert os.listdir(tmp_path) == []
    with RunLock(str(tmp_path / "kept" / "run")):  # a parent holding anything else stays
        (tmp_path / "kept" / "note").write_text("")
    assert os.listdir(tmp_path) == ["kept"] and os.listdir(tmp_path / "kept") == ["note"]


def test_a_run_directory_is_written_by_one_command_at_a_time(tmp_path, capsys):
    """Two trainings on one --out corrupted it (duplicated rows, a FileExistsError in orbax):
    while one runs, a second (new, --overwrite or --resume) is refused in one line naming the
    first one's pid, and writes nothing; the lock a killed run leaves is taken over with a note."""
    out = tmp_path / "run"
    p = _train_process(out, "--steps", "1000", "--checkpoint-every", "1000")
    try:
        deadline = time.time() + 120
        while (in_use(str(out)) or {}).get("pid") != p.pid:  # the training holds the lock from its first check on
            assert p.poll() is None and time.time() < deadline, p.communicate()
            time.sleep(0.05)
        p.send_signal(signal.SIGSTOP)  # held, and writing nothing while the others are refused
        before = snapshot(out)
        for extra in ([], ["--overwrite"]):
            line = _one_line_error(train_cli.main, TRAIN_BASE + FIXED_DECAY + ["--out", str(out)] + extra, capsys,
                                   f"run directory {str(out)!r} is in use by pid {p.pid} (since ")
            assert "pass another --out" in line, line
        _one_line_error(train_cli.main, ["--out", str(out), "--resume"], capsys,
                        f"being trained by pid {p.pid} (since ")
        assert snapshot(out) == before
    finally:
        p.send_signal(signal.SIGKILL)  # the way a run dies that cannot clean up
        p.communicate(timeout=120)
    assert json.loads((out / LOCK_FILE).read_text())["pid"] == p.pid  # left behind, no longer held
    # the checks of a new command pass, and its lock takes the stale one over (as train() does)
    plan_run_dir(str(out), resume=False, overwrite=True)
    capsys.readouterr()
    with RunLock(str(out)):
        assert json.loads((out / LOCK_FILE).read_text())["pid"] == os.getpid()
    err = capsys.readouterr().err
    assert f"note: took over the lock of {str(out)!r} left by pid {p.pid} (since " in err and "no longer running" in err
    assert not (out / LOCK_FILE).exists() and out.is_dir()  # released; the folder was not the lock's to remove


def test_a_run_before_its_first_checkpoint_is_named_as_such(tmp_path, capsys, run_dir):
    """Evaluating (or resuming) a run that has not saved yet said `no checkpoint None under ...;
    have []`: now it says whether the run is being trained (by which pid) or was stopped before its
    first checkpoint, and what to do; a run with checkpoints in only one of latest/ and best/ is
    told where the others are."""
    d = tmp_path / "run"
    d.mkdir()
    RunCheckpoints(str(d), create=True).close()  # what a run has written before its first save
    (d / "run.yaml").write_text(dump_yaml(tiny_run(**{"loop.steps": 100, "loop.checkpoint_every": 50})))
    before = snapshot(d)
    with RunLock(str(d)):
        for main, argv in ((ev.main, [str(d)]), (train_cli.main, ["--out", str(d), "--resume"])):
            line = _one_line_error(main, argv, capsys, f"{str(d)!r} has no checkpoint yet: it is being trained by "
                                                       f"pid {os.getpid()} (since ")
            assert "its first checkpoint (step 50)" in line and "once" in line, line
    line = _one_line_error(ev.main, [str(d)], capsys, f"{str(d)!r} has no checkpoint: its training stopped before "
                                                      f"the first one (step 50)")
    assert f"--config {d / 'run.yaml'} --out {d} --overwrite" in line, line
    assert snapshot(d) == before and sorted(os.listdir(d)) == ["best", "latest", "run.yaml"]
    for empty, argv, word in (("best", ["--best"], "no checkpoint in best/ under {!r}; latest/ holds [50] (--step N)"),
                              ("latest", [], "no checkpoint in latest/ under {!r}; best/ holds [50] (--best)")):
        one = tmp_path / empty
        shutil.copytree(run_dir, one)
        shutil.rmtree(one / empty / "50")
        _one_line_error(ev.main, [str(one)] + argv, capsys, word.format(str(one)))


# ----------------------------------------------------------------------------- issue 31
# 1 024 worlds of 30 robots slept at 0 % CPU forever on the project's 2-core CPU, deaf to Ctrl-C,
# and SIGTERM left a run folder that blocked the same command.

_TWO_CHAINS = """
import os
os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:2])  # XLA's pool: two threads, as on a 2-core CPU
import jax, jax.numpy as jnp
import commq_mjx._mjx  # noqa: F401  (what the env imports first)

def body(i, x):  # MJX's step: two independent factor-and-solve chains
    a, b = x
    out = 0.0
    for k in (1.0, 2.0):
        c = jax.scipy.linalg.cho_factor(jnp.exp(jnp.sin(a * k) * 0.01) * jnp.eye(3) + jnp.eye(3))
        out = out + jax.scipy.linalg.cho_solve(c, b[..., None])[..., 0]
    return a + 1e-3, out / 2

n = 1024 * 30  # one 3x3 mass matrix per robot of 1 024 worlds
x = (jnp.broadcast_to(2 * jnp.eye(3), (n, 3, 3)), jnp.ones((n, 3)))
jax.block_until_ready(jax.jit(lambda x: jax.lax.fori_loop(0, 10, body, x))(x))
"""


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="a pool of one thread never splits a batch")
def test_batched_cholesky_solves_finish_on_a_two_thread_pool():
    """The hang: jaxlib's LAPACK kernels split a batch of 22 223 3x3 matrices or more over
    XLA's thread pool and block a pool thread until the pieces are done; MJX's step runs two of
    them at once, and on two threads nothing is left to run the pieces (without the project's
    lowering this program hung 3 times of 3, at ~0 % CPU). With the project's MJX import it
    finishes in seconds."""
    try:
        p = subprocess.run([sys.executable, "-c", _TWO_CHAINS], cwd=ROOT, capture_output=True, text=True,
                           timeout=120, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    except subprocess.TimeoutExpired:
        pytest.fail("the batched Cholesky solves deadlocked: still waiting after 120 s")
    assert p.returncode == 0, p.stderr[-2000:]


def test_the_physics_calls_no_lapack_kernel_on_the_cpu():
    """A decision's MJX substeps lower their Cholesky factorisations and triangular solves (the
    integrator's and, with contacts, the constraint solver's) to XLA's own ops, never to a
    LAPACK kernel (the ones that deadlocked, or any other that splits its batch the same way)."""
    env, _ = training.build(tiny_run("community", **{"scenario.contact_mode": "obstacles"}))
    data = jax.eval_shape(lambda k: env.reset(k).pipeline_state, jax.random.PRNGKey(0))
    cmd = jax.ShapeDtypeStruct((env.num_robots, 2), jnp.float32)
    text = jax.jit(lambda d, c: physics.advance(env.spec, env.mjx_model, d, c)).lower(data, cmd).as_text()
    assert "stablehlo.cholesky" in text and "stablehlo.triangular_solve" in text
    assert "lapack" not in text


def test_the_gpu_keeps_its_own_cholesky():
    """Only the CPU's lowering is replaced (on importing commq_mjx._mjx): on CUDA the
    factorisation still calls cuSOLVER."""
    def solve(a, b):
        return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b)

    args = (jnp.broadcast_to(2 * jnp.eye(3), (8, 3, 3)), jnp.ones((8, 3, 1)))
    gpu = jax.export.export(jax.jit(solve), platforms=["cuda"])(*args).mlir_module()
    cpu = jax.export.export(jax.jit(solve), platforms=["cpu"])(*args).mlir_module()
    assert "cusolver_potrf" in gpu and "stablehlo.cholesky" not in gpu
    assert "stablehlo.cholesky" in cpu and "lapack" not in cpu


def test_a_jax_without_the_generic_lowering_fails_at_import(monkeypatch):
    """The override reads JAX's private table of generic lowerings; where it is missing (on a
    jax of 0.11.0 or before, whose jaxlib splits the batch) the import fails in one message
    instead of letting a large run hang."""
    monkeypatch.setattr(jax, "__version__", "0.10.2")
    monkeypatch.setattr(mlir, "_lowerings", {})
    with pytest.raises(RuntimeError, match=r"no longer has the generic lowering of cholesky.*deadlock"):
        _mjx.cpu_linear_algebra_without_lapack()
    monkeypatch.delattr(mlir, "_lowerings")
    with pytest.raises(RuntimeError, match="_lowerings"):
        _mjx.cpu_linear_algebra_without_lapack()


def _cut(path, size):
    with open(path, "r+b") as f:
        f.truncate(size)


def _alter(path):
    with open(path, "r+b") as f:
        data = f.read()
        f.seek(len(data) // 2)
        f.write(bytes([data[len(data) // 2] ^ 0xFF]))


DAMAGE = {
    "data-file-cut-short": lambda step: _cut(sorted((step / "state" / "ocdbt.process_0" / "d").iterdir())[0], 8),
    "manifest-cut-short": lambda step: _cut(step / "state" / "manifest.ocdbt", 10),
    "manifest-altered": lambda step: _alter(step / "state" / "ocdbt.process_0" / "manifest.ocdbt"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_damaged_checkpoint_is_named_with_the_intact_steps(tmp_path, capsys, run100, damage):
    """A truncated array file (900-3200 lines of asyncio and orbax tracebacks), a truncated or
    altered manifest.ocdbt (unnoticed): evaluation and --resume name the damaged step, the
    intact ones and how to use them, in one line, and write nothing; the step named works."""
    d = tmp_path / "run"
    shutil.copytree(run100, d)
    DAMAGE[damage](d / "latest" / "100")
    before = snapshot(d)
    ev_out = ["--no-figures", "--episodes", "1", "--out", str(tmp_path / "ev")]
    line = _one_line_error(ev.main, [str(d)] + ev_out, capsys, "checkpoint latest/100 under")
    assert "is damaged" in line and "intact: latest [50], best " in line and "--step 50" in line and "--best" in line
    line = _one_line_error(train_cli.main, ["--out", str(d), "--resume", "--steps", "150", "--no-progress"], capsys,
                           "checkpoint latest/100 under")
    assert "intact: latest [50]" in line and "to resume from step 50" in line and "--resume" in line
    assert snapshot(d) == before and not (tmp_path / "ev").exists()
    if damage == "data-file-cut-short":
        _one_line_error(ev.main, [str(d), "--step", "70"] + ev_out, capsys, "have [50, 100]")
        _one_line_error(ev.main, [str(d), "--step", "50", "--best"] + ev_out, capsys, "step=50 is invalid with --best")
        capsys.readouterr()
        assert ev.main([str(d), "--step", "50"] + ev_out) == 0
        assert json.loads((tmp_path / "ev" / "metrics.json").read_text())["checkpoint_step"] == 50


def test_resume_to_fewer_steps_than_reached_is_refused_before_any_work(tmp_path, capsys, run100):
    d = tmp_path / "run"
    shutil.copytree(run100, d)
    before = snapshot(d)
    capsys.readouterr()
    assert train_cli.main(["--out", str(d), "--resume", "--steps", "50", "--no-progress"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("error: loop.steps=50 is invalid with --resume: allowed >= 100"), err
    assert snapshot(d) == before  # run.yaml included


def test_a_run_directory_in_the_way_is_met_with_what_works(tmp_path, capsys, monkeypatch, run_dir):
    """"already exists: pass --resume to continue it" was said to a run with other options, whose
    --resume is refused: --resume is offered only where the options are the run's; --out and
    --overwrite always, and --resume --steps N where only loop.steps differs. A --resume without
    --out looks where the run with those options went."""
    stored, _ = stored_run(run_dir)
    before = snapshot(run_dir)
    for run, words in ((stored.replace(**{"loop.steps": 100}), " already exists with the same options: pass --resume "
                                                               "to continue it, --out DIR for a new run or "
                                                               "--overwrite to replace it"),
                       (stored.replace(**{"community.lam": 0.6}), " already exists and holds a run with other options "
                                                                  "(community.lam 0.4 there, 0.6 here): pass --out DIR "
                                                                  "for a new run or --overwrite to replace it")):
        with pytest.raises(RunError) as e:
            plan_run_dir(run_dir, resume=False, overwrite=False, run=run)
        assert str(e.value) == f"run directory {run_dir!r}{words}", str(e.value)
    line = _one_line_error(train_cli.main, TRAIN_BASE + ["--out", run_dir, "--lam", "0.6"], capsys, "other options")
    assert "--resume" not in line and "--out DIR" in line and "--overwrite" in line, line
    assert snapshot(run_dir) == before
    # the same run with more steps differs only in what it derives from them (its epsilon
    # schedule): --resume --steps N lengthens it, and is offered
    same = resolve(train_cli._parse(TRAIN_BASE).run)  # as the run there would have stored it
    monkeypatch.setattr(runs, "stored_run", lambda d, *a, **k: (same, {"step": 50, "run": {}}))
    line = _one_line_error(train_cli.main, TRAIN_BASE + ["--out", run_dir, "--steps", "400"], capsys,
                           f"run directory {run_dir!r} already exists and holds this run at loop.steps 50: pass "
                           f"--resume --steps 400 to continue it to 400 steps")
    assert "--out DIR" in line and "--overwrite" in line, line
    assert snapshot(run_dir) == before
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    _one_line_error(train_cli.main, ["--agent", "community", "--lam", "0.6", "--resume"], capsys,
                    "no run directory at 'checkpoints/community-crossing-n30-k3-s0-c")


def test_resume_refuses_a_run_yaml_edited_or_deleted_since(tmp_path, capsys, run100):
    """--resume read the checkpoint's config, ignored a run.yaml edited or deleted by hand and
    wrote it over: now it refuses, naming the fields, and says how to write the checkpoint's back."""
    d = tmp_path / "run"
    shutil.copytree(run100, d)
    written = (d / "run.yaml").read_text()
    edited = yaml.safe_load(written)
    edited["community"]["lam"], edited["loop"]["steps"] = 0.6, 400  # loop.steps may change on --resume
    resume = ["--out", str(d), "--resume", "--steps", "150", "--no-progress", "--no-tensorboard"]
    for text, word in ((yaml.safe_dump(edited), "differs from the run's checkpoint in 1 field(s) (community.lam: "
                                                "checkpoint 0.4, run.yaml 0.6)"),
                       ("community:\n  lam: lots\n", "differs from the run's checkpoint (community.lam='lots' is"),
                       (None, "run.yaml is missing")):
        if text is None:
            (d / "run.yaml").unlink()
        else:
            (d / "run.yaml").write_text(text)
        before = snapshot(d)
        line = _one_line_error(train_cli.main, resume, capsys, word)
        assert f"--out {d} --resume --print-config > {d / 'run.yaml'}` writes the checkpoint's back" in line, line
        assert snapshot(d) == before
    (d / "run.yaml").write_text("")  # the shell's `> run.yaml` empties it before the command runs
    assert train_cli.main(["--out", str(d), "--resume", "--print-config"]) == 0  # the command it gives
    (d / "run.yaml").write_text(capsys.readouterr().out)
    stored, _ = stored_run(str(d))
    assert driver._resumable_step(stored.replace(**{"loop.steps": 150}), str(d)) == 100
    assert yaml.safe_load((d / "run.yaml").read_text()) == yaml.safe_load(written)


def _read_only(path, monkeypatch):
    """Makes the folder read-only for this process: chmod, and (as root, whom modes do not stop)
    the immutable attribute where the file system has one, else os.access answering so. Returns
    the undo."""
    os.chmod(path, 0o555)
    immutable = False
    if os.access(path, os.W_OK):
        try:
            immutable = subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0
        except OSError:
            pass
    if os.access(path, os.W_OK):
        real = os.access
        monkeypatch.setattr(os, "access", lambda p, mode, *a, **k:
                            False if os.path.abspath(p) == str(path) and mode & os.W_OK else real(p, mode, *a, **k))

    def undo():
        if immutable:
            subprocess.run(["chattr", "-i", str(path)], check=True)
        os.chmod(path, 0o755)

    return undo


def test_a_read_only_out_folder_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    undo = _read_only(ro, monkeypatch)
    try:
        capsys.readouterr()
        code = train_cli.main(TRAIN_BASE + ["--out", str(ro)])
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    finally:
        undo()
    assert code == 2 and len(err) == 1, err  # before the env was built (it prints what it built)
    assert err[0].startswith(f"error: out={str(ro)!r} is invalid: the folder is read-only"), err
    assert os.listdir(ro) == []


def test_training_closes_with_a_short_table_and_writes_summary_json(tmp_path, capsys):
    out = tmp_path / "run"
    capsys.readouterr()
    assert train_cli.main(TRAIN_BASE + FIXED_DECAY + ["--out", str(out), "--steps", "100", "--eval-every", "50",
                                                      "--loop.eval-episodes", "1"]) == 0
    table = capsys.readouterr().out.strip().splitlines()
    s = json.loads((out / "summary.json").read_text())
    greedy = [json.loads(x) for x in (out / "curve.jsonl").read_text().splitlines()][-1]
    seed = s["seeds"][0]
    assert greedy["train/env_steps"] == seed["greedy_at_step"] == seed["steps"] == 100
    assert seed["greedy_success_rate"] == greedy["eval/success_rate"]
    assert seed["greedy_collision_events"] == greedy["eval/collision_events"]
    assert seed["episodes"] == sum(r["train/episodes"] for r in rows(out)) > 0
    up = s["startup"]  # the time-to-solution benchmark reads these
    assert 0 <= up["launch_to_train_s"] < up["launch_to_first_step_s"] and 0 < up["compile_chunk_s"]
    assert greedy["time/since_launch_s"] > greedy["time/wall_s"] > 0
    assert 3 <= len(table) <= 6 and "greedy success" in table[0] and "collision events" in table[0], table
    cells = table[1].split()
    assert cells[:3] == ["0", "100", str(seed["episodes"])] and cells[4] == f"{greedy['eval/success_rate']:.2f}"
    assert "at step 100" in table[-2] and table[-1].startswith(f"wrote {out} (summary.json")


def test_evaluate_and_compare_say_where_they_wrote(tmp_path, capsys, monkeypatch, run_dir):
    capsys.readouterr()
    assert ev.main([run_dir, "--no-figures", "--episodes", "1", "--out", str(tmp_path / "ev")]) == 0
    assert f"wrote {tmp_path / 'ev'} (metrics.json;" in capsys.readouterr().err
    src = os.path.join(ROOT, "docs", "results", "cpu-n20-k3-lam0.3-regime")
    assert compare.main(["--merge", src, "--out", str(tmp_path / "merged")]) == 0
    assert f"wrote {tmp_path / 'merged' / 'comparison.md'}" in capsys.readouterr().err
    monkeypatch.setattr(compare, "compare", lambda plan: {})  # what --quick reports, without the training
    assert compare.main(["--quick", "--runs-dir", str(tmp_path / "q"), "--settings", "4,2,0.4", "6,2,0.4"]) == 0
    report = tmp_path / "q" / "report"
    assert (f"wrote {report / 'n4-k2-lam0.4' / 'comparison.md'}, {report / 'n6-k2-lam0.4' / 'comparison.md'}, "
            f"{report / 'summary.md'}") in capsys.readouterr().err


def _mid_sentence_breaks(text: str) -> list[tuple[str, str]]:
    """Pairs of help-text lines where the next line's first word would have fitted on the first."""
    lines = [ln.rstrip() for ln in text.splitlines()]
    desc = {ln for ln in lines if re.match(r"^ {6,}\S", ln) and not ln.lstrip().startswith("-")}
    width = max(len(ln) for ln in desc)
    return [(a, b) for a, b in zip(lines, lines[1:]) if a in desc and b in desc
            and len(a) + 1 + len(b.split()[0]) < width]


def test_help_is_wrapped_by_the_terminal_not_by_the_source_lines(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "80")
    for cls in (TrainArgs, EvalCLI, CompareArgs):
        with pytest.raises(SystemExit):
            cli.parse(cls, ["--help"])
        text = capsys.readouterr().out
        assert "usage" in text and _mid_sentence_breaks(text) == [], (cls.__name__, _mid_sentence_breaks(text)[:3])


def test_evaluation_says_a_learner_option_cannot_be_overridden(capsys, run_dir):
    for argv, field in ((["--discretizer.goal-sectors", "4"], "a learner option (discretizer.goal_sectors=8 "),
                        (["--learner.dqn.lr=0.1"], "a learner option (learner.dqn.lr="),
                        (["--steps", "100"], "a training-loop option (loop.steps=50 ")):
        line = _one_line_error(ev.main, [run_dir] + argv, capsys, "cannot be overridden at evaluation")
        assert field in line and line.startswith(f"error: {argv[0].split('=')[0]} is "), line


def test_gitignore_names_only_files_that_exist():
    with open(os.path.join(ROOT, ".gitignore")) as f:
        kept = [ln[1:].strip().strip("/") for ln in f if ln.startswith("!")]
    assert kept and all(os.path.exists(os.path.join(ROOT, k)) for k in kept), kept


def test_the_last_error_lines_of_issue_37_are_one_clear_line(tmp_path, capsys, monkeypatch, run_dir):
    """Issue 37 item 13: a string in a config file's integer field printed two lines of tyro's
    warning first; --out /proc/x and /sys/x gave raw errno lines (root passes os.access there),
    and evaluate compiled for a minute before it failed; a read-only run without --out did not
    suggest --out; a file given as RUN_DIR said "no run directory"."""
    import warnings

    from commq_mjx import evaluation

    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario:\n  num_robots: abc\n")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        _one_line_error(train_cli.main, ["--config", str(bad), "--print-config"], capsys, "num_robots='abc'")
    assert not [w for w in seen if "default value" in str(w.message)], [str(w.message) for w in seen]

    def compiled(*a, **k):
        raise AssertionError("evaluate compiled before it checked where it writes")

    monkeypatch.setattr(evaluation, "make_rollout", compiled)
    for place in ("/proc/commq-x", "/sys/commq-x"):
        for main, argv in ((train_cli.main, TRAIN_BASE + ["--out", place]), (ev.main, [run_dir, "--out", place])):
            line = _one_line_error(main, argv, capsys, f"out={place!r} is invalid: nothing can be created under")
            assert "Errno" not in line, line

    ro = tmp_path / "ro"
    shutil.copytree(run_dir, ro)
    undo = _read_only(ro, monkeypatch)
    try:
        line = _one_line_error(ev.main, [str(ro)], capsys, "pass --out DIR")
    finally:
        undo()
    assert line.startswith(f"error: out={str(ro / 'eval')!r} is invalid"), line

    a_file = tmp_path / "notes.txt"
    a_file.write_text("keep")
    for main, argv in ((ev.main, [str(a_file)]), (train_cli.main, ["--out", str(a_file), "--resume"])):
        _one_line_error(main, argv, capsys, "it is a file, not a folder")
    assert sorted(os.listdir(tmp_path)) == ["bad.yaml", "notes.txt", "ro"]
