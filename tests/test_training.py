"""Training loop, checkpoints, resume, sharding and the CLI's handling of bad input."""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from commq_mjx import training
from commq_mjx.agents import tabular
from commq_mjx.checkpoint import CheckpointError, RunCheckpoints
from commq_mjx.experiment import TrainArgs, build
from train import train as train_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The smallest scenario: 4 robots in 2 communities on parallel 14 m paths in a 20 m arena.
TINY = dict(scenario="formation", num_robots=4, num_communities=2, arena_size=20.0, region_half_size=2.0,
            episode_steps=200, eps_decay_steps=750, progress=False)


def tiny(tmp, **kw):
    return TrainArgs(**{**TINY, "num_worlds": 16, "steps": 200, "chunk": 50, "checkpoint_every": 100,
                        "out": str(tmp), **kw})


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        return [json.loads(line) for line in f]


def restore_final(args):
    env, agent = build(args)
    template = training.pack(training.init_carry(env, agent, args.num_worlds, jax.random.PRNGKey(0)))
    ck = RunCheckpoints(args.run_dir, create=False)
    state, meta = ck.restore(training.to_host(template))
    ck.close()
    return state, meta


def _returns(run_dir):
    """(first, last) mean episode return: the first chunk that finished episodes, the last 3."""
    r = [x["train/episode_return"] for x in rows(run_dir) if x["train/episode_return"] is not None]
    return r[0], float(np.mean(r[-3:]))


def test_short_training_improves_over_first_chunk(tmp_path, monkeypatch):
    """Both learners improve the mean episode return, and end well above the same learner with
    its update switched off (whose greedy policy, from an all-zero table, spins in place and so
    also "improves" on random exploration by avoiding penalties)."""
    kw = dict(num_worlds=64, steps=1600, chunk=100, checkpoint_every=1600)
    res = {}
    for agent in ("baseline", "community"):
        train_cli.train(tiny(tmp_path / agent, agent=agent, **kw))
        res[agent] = _returns(tmp_path / agent)
    monkeypatch.setattr(tabular, "update", lambda cfg, ts, *a: (ts.replace(step=ts.step + 1), {}))
    for agent in ("baseline", "community"):
        train_cli.train(tiny(tmp_path / f"broken-{agent}", agent=agent, **kw))
        res[f"broken-{agent}"] = _returns(tmp_path / f"broken-{agent}")
    print("\n(first, last) episode return:", res)
    for agent in ("baseline", "community"):
        first, last = res[agent]
        assert last - first > 10.0, agent
        assert last > res[f"broken-{agent}"][1] + LEARNING_MARGIN[agent], agent


LEARNING_MARGIN = {"baseline": 5.0, "community": 5.0}  # observed: 14 and 15


def test_resume_equals_uninterrupted(tmp_path):
    full = tiny(tmp_path / "full")
    train_cli.train(full)
    part = tiny(tmp_path / "part", steps=100)
    train_cli.train(part)
    train_cli.train(dataclasses.replace(part, steps=200, resume=True))
    a, ma = restore_final(full)
    b, mb = restore_final(dataclasses.replace(part, steps=200))
    assert ma["step"] == mb["step"] == 200
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    ra, rb = rows(full.run_dir), rows(part.run_dir)
    assert [r["train/env_steps"] for r in rb] == [50, 100, 150, 200]
    assert ra == rb


def test_save_restore_round_trip_and_contents(tmp_path):
    args = tiny(tmp_path / "run", steps=100)
    train_cli.train(args)
    state, meta = restore_final(args)
    assert meta["train_args"]["num_robots"] == 4 and meta["agent"] == "community"
    assert meta["code_version"].startswith("commq_mjx")
    assert {"agent", "env", "key", "env_steps"} <= set(state)
    assert int(state["env_steps"]) == 100 and int(state["agent"].step) == 100
    # round trip of a live carry is exact
    env, agent = build(args)
    carry = training.init_carry(env, agent, args.num_worlds, jax.random.PRNGKey(3))
    ck = RunCheckpoints(str(tmp_path / "rt"), keep=2)
    host = training.to_host(training.pack(carry))
    ck.save(7, host, {"note": "x"})
    back, _ = ck.restore(host)
    for x, y in zip(jax.tree.leaves(host), jax.tree.leaves(back)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert type(back["agent"]) is type(host["agent"])


def _snapshot(d):
    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            p = os.path.join(root, f)
            out[p] = (os.path.getsize(p), os.path.getmtime(p))
    return out


def test_existing_run_dir_is_never_overwritten_unasked(tmp_path):
    args = tiny(tmp_path / "run", steps=50, checkpoint_every=50)
    train_cli.train(args)
    before = _snapshot(args.run_dir)
    with pytest.raises(train_cli.RunError, match="already exists"):
        train_cli.train(args)
    assert _snapshot(args.run_dir) == before
    with pytest.raises(train_cli.RunError, match="no run to resume"):
        train_cli.train(tiny(tmp_path / "nothing", resume=True))


def test_corrupted_or_mismatched_checkpoint_raises_and_writes_nothing(tmp_path):
    args = tiny(tmp_path / "run", steps=50, checkpoint_every=50)
    train_cli.train(args)
    # mismatched options on resume
    before = _snapshot(args.run_dir)
    with pytest.raises(train_cli.RunError, match="num_robots"):
        train_cli.train(dataclasses.replace(args, num_robots=6, steps=100, resume=True))
    assert _snapshot(args.run_dir) == before
    # a target of another shape
    env, agent = build(dataclasses.replace(args, num_robots=6))
    other = training.to_host(training.pack(training.init_carry(env, agent, 16, jax.random.PRNGKey(0))))
    with pytest.raises(CheckpointError):
        RunCheckpoints(args.run_dir, create=False).restore(other)
    # damaged array data
    state_dir = os.path.join(args.run_dir, "latest", "50", "state")
    for root, _, files in os.walk(state_dir):
        for f in files:
            if f not in ("_METADATA", "commit_success.txt", "_sharding", "manifest.ocdbt"):
                with open(os.path.join(root, f), "r+b") as fh:
                    fh.truncate(8)
    before = _snapshot(args.run_dir)
    with pytest.raises(CheckpointError):
        train_cli.train(dataclasses.replace(args, steps=100, resume=True))
    assert _snapshot(args.run_dir) == before
    with pytest.raises(CheckpointError, match="no checkpoints"):
        RunCheckpoints(str(tmp_path / "missing"), create=False)


def test_cli_rejects_bad_values_with_one_line(capsys, tmp_path):
    assert train_cli.main(["--num-robots", "1", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]  # earlier tests may leave warnings
    assert err.startswith("error: num_robots=1 is invalid: allowed")
    assert train_cli.main(["--steps", "130", "--chunk", "50", "--out", str(tmp_path / "y")]) == 2
    assert "steps=130" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x") and not os.path.exists(tmp_path / "y")
    with pytest.raises(SystemExit) as e:
        train_cli.main(["--agent", "nonsense"])
    assert e.value.code != 0


_SHARD_SCRIPT = """
import json, sys, jax, numpy as np
sys.path.insert(0, {root!r})
from commq_mjx.experiment import TrainArgs
from train.train import train
from tests.test_training import restore_final, TINY
args = TrainArgs(**{{**TINY, "num_worlds": 8, "steps": 100, "chunk": 50, "checkpoint_every": 100,
                    "out": {out!r}}})
last = train(args)
state, _ = restore_final(args)
np.save({out!r} + ".q.npy", np.asarray(state["agent"].q))
print(json.dumps({{"devices": jax.device_count(), "reward": last["train/mean_reward"]}}))
"""


def _run_sharded(tmp_path, n):
    out = str(tmp_path / f"dev{n}")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}"}
    p = subprocess.run([sys.executable, "-c", _SHARD_SCRIPT.format(root=ROOT, out=out)], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    return res, np.load(out + ".q.npy")


def test_two_devices_give_the_same_result_as_one(tmp_path):
    r1, q1 = _run_sharded(tmp_path, 1)
    r2, q2 = _run_sharded(tmp_path, 2)
    assert r1["devices"] == 1 and r2["devices"] == 2
    np.testing.assert_allclose(q2, q1, rtol=1e-5, atol=1e-6)
    assert abs(r1["reward"] - r2["reward"]) < 1e-5
