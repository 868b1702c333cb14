"""The bad-input catalogue: every command line (train, evaluate, compare, controller, bench) and
the env API, fed out-of-range and wrong-type values, unknown names, bad paths, damaged
checkpoints and logs, and NaN / Inf: each answer is a one-line error with exit status 2 (no
traceback), or a fault that is contained and logged; no file outside the command's own output
changes."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx.config import ScenarioConfig
from commq_mjx.env import CommqNavEnv
from tests.conftest import ROOT, SMALL, snapshot, train_tiny

TRAIN_BASE = ["--agent", "community", "--formation-blend", "0", "--safety-filter", "False", "--scenario", "formation", "--num-robots", "4", "--num-communities", "2", "--arena-size", "20",
              "--region-half-size", "2", "--episode-steps", "100", "--num-worlds", "4", "--steps", "50",
              "--chunk", "50", "--checkpoint-every", "50", "--eval-every", "0", "--no-progress", "--no-tensorboard"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad") / "run"
    train_tiny(d, **{"loop.steps": 50, "loop.checkpoint_every": 50, "loop.eval_every": 0, "loop.num_worlds": 4})
    return str(d)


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
    from train import train as train_cli

    _one_line_error(train_cli.main, TRAIN_BASE + ["--out", str(tmp_path / "run")] + bad, capsys, word)
    assert not (tmp_path / "run").exists()


def test_train_rejects_bad_paths_and_files(tmp_path, capsys, run_dir):
    from train import train as train_cli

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


def test_evaluate_rejects_bad_input_in_one_line(tmp_path, capsys, run_dir):
    from eval import evaluate as ev

    before = snapshot(os.path.dirname(run_dir))
    a_file = tmp_path / "f.txt"
    a_file.write_text("keep")
    foreign = tmp_path / "shared"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("keep")
    for argv, word in (
        ([str(tmp_path / "missing")], "no run directory"),
        ([str(a_file)], "no run directory"),
        ([run_dir, "--episodes", "0"], "episodes=0"),
        ([run_dir, "--episodes", "x"], "--episodes"),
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
    import shutil

    from eval import evaluate as ev
    from train import train as train_cli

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
    stays behind, and the resumed run saves step 100 to best/ when it is the best."""
    import orbax.checkpoint as ocp

    from train import train as train_cli

    out = tmp_path / "run"
    argv = TRAIN_BASE + ["--out", str(out), "--steps", "100"]
    real = ocp.CheckpointManager.save

    def full_disk(self, step, *a, **k):
        if step == 100:
            os.makedirs(os.path.join(str(self.directory), f"{step}.orbax-checkpoint-tmp-1"), exist_ok=True)
            raise OSError(28, "No space left on device")
        return real(self, step, *a, **k)

    monkeypatch.setattr(ocp.CheckpointManager, "save", full_disk)
    _one_line_error(train_cli.main, argv, capsys, "No space left")
    leftovers = [p for p in (list((out / "latest").iterdir()) + list((out / "best").iterdir())) if "tmp" in p.name]
    assert leftovers == []
    monkeypatch.setattr(ocp.CheckpointManager, "save", real)
    assert train_cli.main(["--out", str(out), "--resume", "--steps", "100", "--no-progress", "--no-tensorboard"]) == 0
    assert sorted(int(p.name) for p in (out / "latest").iterdir()) == [50, 100]
    assert len(list((out / "best").iterdir())) == 1


def test_other_commands_reject_bad_values_in_one_line(tmp_path, capsys):
    from commq_mjx import bench
    from eval import compare, controller

    for main, argv, word in (
        (bench.main, ["nonsense"], "invalid choice"),
        (bench.main, ["env", "--batch", "x"], "invalid int"),
        (bench.main, ["env", "--batch", "0"], "batch"),
        (bench.main, ["env", "--robots", "1"], "num_robots=1"),
        (bench.main, ["env", "--neighbors", "kdtree"], "invalid choice"),
        (bench.main, ["solution", "--arm", "bogus"], "arm='bogus'"),
        (bench.main, ["solution", "--seeds", "0"], "seeds=0"),
        (bench.main, ["solution", "--robots", "1"], "num_robots=1"),
        (bench.main, ["solution", "--eval-every", "0"], "eval_every=0"),
        (bench.main, ["solution", "--target", "2"], "target=2"),
        (bench.main, ["solution", "--out", str(tmp_path / "missing" / "x.json")], "missing"),
        (controller.main, ["--episodes", "0"], "episodes=0"),
        (controller.main, ["--num-robots", "1"], "num_robots=1"),
        (compare.main, ["--runs-dir", str(tmp_path / "r"), "--num-seeds", "0"], "num_seeds=0"),
    ):
        _one_line_error(main, argv, capsys, word)
    assert not (tmp_path / "r").exists()


def test_env_api_rejects_bad_values_and_contains_nan_commands():
    with pytest.raises(ValueError, match="num_robots"):
        CommqNavEnv(num_robots=1)
    with pytest.raises(ValueError, match="nonsense"):
        CommqNavEnv(nonsense=1)
    with pytest.raises(ValueError, match="num_robots"):
        CommqNavEnv(num_robots="30")
    with pytest.raises(ValueError, match="state"):
        CommqNavEnv(state="global")
    env = CommqNavEnv(ScenarioConfig(**SMALL))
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


def test_commands_run_from_any_folder(tmp_path):
    import subprocess
    import sys

    for module in ("train.train", "eval.evaluate", "eval.compare"):
        p = subprocess.run([sys.executable, "-m", module, "--help"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300, env={**os.environ, "JAX_PLATFORMS": "cpu"})
        assert p.returncode == 0 and "usage" in p.stdout.lower(), (module, p.stderr[-500:])
        assert "warp" not in p.stdout + p.stderr
