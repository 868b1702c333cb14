"""Fused arms: a learner's community and independent arms as lanes of one program."""

import os

import jax
import numpy as np
import pytest

from commq_mjx import driver
from commq_mjx.runs import CURVE_FILE, RunError, read_metrics
from tests.conftest import restore_final, rows, tiny_run

KW = {"loop.steps": 50, "loop.checkpoint_every": 50, "loop.num_worlds": 8, "loop.num_seeds": 2,
      "loop.eval_every": 25, "loop.chunk": 25, "loop.eval_episodes": 2}


def _close(x, y, what):
    x, y = np.asarray(x), np.asarray(y)
    if np.issubdtype(x.dtype, np.floating):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6, err_msg=what)
    else:
        np.testing.assert_array_equal(x, y, err_msg=what)


def test_a_fused_arm_is_the_arm_run_alone_and_resumes_with_its_partner(tmp_path):
    """The paper's table with its independent baseline x two seeds in one program: each arm's run
    directory holds what the arm writes alone: its checkpoint, training metrics and greedy
    curve, to float rounding (the fused program is another XLA program than the arm's own,
    fused differently on some CPUs: the test allows rounding, not bit equality); the arms
    differ from each other; resumed together to a longer budget, both go on from the step they
    reached. (PQN's zeros in x̄_c's place: tests/test_features_reward.py; the fused PQN pair
    against its arms alone on the GPU: docs/BENCHMARKS.md.)"""
    runs = [tiny_run("community", **KW), tiny_run("baseline", **KW)]
    fused = [tmp_path / "fused" / a for a in ("community", "baseline")]
    out = driver.train_arms(runs, [str(d) for d in fused], progress=False)
    assert len(out) == 2 and len(out[0]) == 2
    alone = [tmp_path / "alone" / a for a in ("community", "baseline")]
    for run, d in zip(runs, alone):
        driver.train(run, str(d), progress=False)
    for run, f, a in zip(runs, fused, alone):
        (pf, mf), (pa, ma) = restore_final(run, f), restore_final(run, a)
        assert mf["num_seeds"] == ma["num_seeds"] == 2 and mf["run"] == ma["run"]
        for x, y in zip(jax.tree.leaves(pf), jax.tree.leaves(pa)):
            _close(x, y, str(f))
        for name in ("metrics.jsonl", CURVE_FILE):
            rf, ra = read_metrics(os.path.join(f, name)), read_metrics(os.path.join(a, name))
            assert [(r["seed"], r["train/env_steps"]) for r in rf] == [(r["seed"], r["train/env_steps"]) for r in ra]
            for x, y in zip(rf, ra):
                for k, v in y.items():
                    if isinstance(v, float) and not k.startswith("time/"):
                        assert x[k] == pytest.approx(v, rel=1e-5, abs=1e-6), (name, k)
    qa = jax.tree.leaves(restore_final(runs[0], fused[0])[0]["agent"])[0]
    qb = jax.tree.leaves(restore_final(runs[1], fused[1])[0]["agent"])[0]
    assert np.abs(np.asarray(qa) - np.asarray(qb)).max() > 1e-3
    driver.train_arms([r.replace(**{"loop.steps": 100}) for r in runs], [str(d) for d in fused], resume=True,
                      progress=False)
    for d in fused:
        assert [r["train/env_steps"] for r in rows(d, 0)] == [25, 50, 75, 100]


def test_arms_that_differ_in_shape_do_not_fuse(tmp_path):
    a = tiny_run("community", **KW)
    b = tiny_run("baseline", **{**KW, "scenario.num_robots": 6})
    with pytest.raises(RunError, match="cannot run as one program: they differ in scenario.num_robots"):
        driver.train_arms([a, b], [str(tmp_path / "a"), str(tmp_path / "b")], progress=False)
    with pytest.raises(RunError, match="one folder per arm"):
        driver.train_arms([a, a], [str(tmp_path / "a")] * 2, progress=False)
    assert not os.listdir(tmp_path)
