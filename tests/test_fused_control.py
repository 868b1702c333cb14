"""Fused control: a learner's system and its baseline system (another formation blend, no
exchange) as lanes of one program, each lane computing what its arm computes alone."""

import os

import jax
import numpy as np

from commq_mjx import driver
from commq_mjx.experiment.arms import BASELINE_SYSTEM, COMMUNITY_SYSTEM
from commq_mjx.runs import CURVE_FILE, read_metrics
from tests.conftest import restore_final, tiny_run

# a short episode so that worlds reset inside the run; a greedy curve point mid-run and at the end
KW = {"scenario.episode_steps": 12, "loop.steps": 20, "loop.chunk": 10, "loop.checkpoint_every": 20,
      "loop.num_worlds": 4, "loop.num_seeds": 1, "loop.eval_every": 10, "loop.eval_episodes": 1,
      "scenario.neighbors": "all_pairs"}


def test_a_baseline_system_fused_with_its_system_is_each_arm_alone_bit_for_bit(tmp_path):
    """The community system (blend 0.1, exchange) and the independent baseline system (blend 0,
    no exchange) train as one program: its env holds the formation term and the exchange, and
    each lane selects by its own variant, so each arm's checkpoint, training metrics and greedy
    curve equal the arm's own run bit for bit (the baseline lane never runs a term it selects)."""
    runs = [tiny_run("community", **COMMUNITY_SYSTEM, **KW), tiny_run("baseline", **BASELINE_SYSTEM, **KW)]
    assert driver.fusable(*runs)
    names = ("system", "baseline-system")
    fused = [tmp_path / "fused" / n for n in names]
    driver.train_arms(runs, [str(d) for d in fused], progress=False)
    alone = [tmp_path / "alone" / n for n in names]
    for run, d in zip(runs, alone):
        driver.train(run, str(d), progress=False)
    for run, f, a in zip(runs, fused, alone):
        (pf, mf), (pa, ma) = restore_final(run, f), restore_final(run, a)
        assert mf["run"] == ma["run"]
        for x, y in zip(jax.tree.leaves(pf), jax.tree.leaves(pa)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=str(f))
        for name in ("metrics.jsonl", CURVE_FILE):
            rf, ra = read_metrics(os.path.join(f, name)), read_metrics(os.path.join(a, name))
            assert len(rf) == len(ra) > 0
            for x, y in zip(rf, ra):
                assert {k: v for k, v in x.items() if not k.startswith("time/")} == {
                    k: v for k, v in y.items() if not k.startswith("time/")}, (f, name)
    qa, qb = (np.asarray(jax.tree.leaves(restore_final(r, d)[0]["agent"])[0]) for r, d in zip(runs, fused))
    assert np.abs(qa - qb).max() > 0  # the lanes did differ
