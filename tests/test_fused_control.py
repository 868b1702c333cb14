"""Fused control: a learner's system and its baseline system (another formation blend, no
exchange) as lanes of one program, each lane computing what its arm computes alone."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import control, driver
from commq_mjx.config import ControlConfig, RunConfig
from commq_mjx.experiment.arms import BASELINE_SYSTEM, COMMUNITY_SYSTEM
from commq_mjx.runs import CURVE_FILE, read_metrics
from commq_mjx.stages.world_spec import variant_of
from tests.conftest import restore_final, tiny_run
from tests.test_fused import _close

# a short episode so that worlds reset inside the run; a greedy curve point mid-run and at the end
KW = {"scenario.episode_steps": 12, "loop.steps": 20, "loop.chunk": 10, "loop.checkpoint_every": 20,
      "loop.num_worlds": 4, "loop.num_seeds": 1, "loop.eval_every": 10, "loop.eval_episodes": 1,
      "scenario.neighbors": "all_pairs"}


def test_a_baseline_system_fused_with_its_system_is_each_arm_alone(tmp_path):
    """The community system (blend 0.1, exchange) and the independent baseline system (blend 0,
    no exchange) train as one program: its env holds the formation term and the exchange, and
    each lane selects by its own variant, so each arm's checkpoint, training metrics and greedy
    curve equal the arm's own run (the baseline lane never runs a term it selects): bit for bit
    on this project's CPU, to float rounding here (as tests/test_fused.py: the fused program is
    another XLA program, fused differently on some CPUs). Forced to fuse with the formation
    term's weight in the program, the baseline lane's table differed from its run alone in 170 of
    72 960 entries by up to 0.01, far above that rounding."""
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
            _close(x, y, str(f))
        for name in ("metrics.jsonl", CURVE_FILE):
            rf, ra = read_metrics(os.path.join(f, name)), read_metrics(os.path.join(a, name))
            assert len(rf) == len(ra) > 0
            for x, y in zip(rf, ra):
                assert set(x) == set(y), (f, name)
                for k, v in y.items():
                    if not k.startswith("time/"):
                        assert x[k] == (pytest.approx(v, rel=1e-5, abs=1e-6) if isinstance(v, float) else v), (
                            f, name, k)
    qa, qb = (np.asarray(jax.tree.leaves(restore_final(r, d)[0]["agent"])[0]) for r, d in zip(runs, fused))
    assert np.abs(qa - qb).max() > 0  # the lanes did differ


@pytest.mark.parametrize("beta", [0.1, 0.33, 0.6, 0.99])
def test_a_lanes_blend_is_the_arms_own_to_the_last_bit(beta):
    """A lane's formation mix equals the static mix of its arm alone for every beta: 1 - beta is
    rounded once on the host (`Variant.keep`), as the float config rounds it; float32(1 - 0.33)
    is not 1 - float32(0.33)."""
    v = variant_of(RunConfig().community, RunConfig().learner, ControlConfig(formation_blend=beta))
    learned, form = jax.random.uniform(jax.random.PRNGKey(0), (2, 64, 2), minval=-1.0, maxval=1.0)
    np.testing.assert_array_equal(np.asarray(control.blend(learned, form, v.blend, v.keep)),
                                  np.asarray(control.blend(learned, form, beta)))
    assert np.array_equal(np.asarray(control.blend(learned, form, jnp.float32(0.0), jnp.float32(1.0))),
                          np.asarray(learned))
