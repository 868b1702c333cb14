"""Fused control: a learner's system and its baseline system (another formation blend, no
exchange) as lanes of one program, each lane computing what its arm computes alone."""

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import control, driver, training
from commq_mjx.config import ControlConfig, RunConfig, differing, identity
from commq_mjx.experiment.arms import BASELINE_SYSTEM, COMMUNITY_SYSTEM
from commq_mjx.runs import CURVE_FILE, RunError, read_metrics
from commq_mjx.stages.world_spec import neighbourhood, variant_of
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
    72 960 entries by up to 0.01, far above that rounding. The fused program runs in two parts
    (stopped at step 10, resumed to 20), so resuming a control-fused program is checked too."""
    runs = [tiny_run("community", **COMMUNITY_SYSTEM, **KW), tiny_run("baseline", **BASELINE_SYSTEM, **KW)]
    assert driver.fusable(*runs)
    names = ("system", "baseline-system")
    fused = [tmp_path / "fused" / n for n in names]
    # the fused program stops half way and resumes: its lanes' variants come back with the run
    driver.train_arms([r.replace(**{"loop.steps": 10}) for r in runs], [str(d) for d in fused], progress=False)
    driver.train_arms(runs, [str(d) for d in fused], resume=True, progress=False)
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


def _grid(run) -> float:
    """The width of the near grid's cells an arm's own env looks for pairs on."""
    return neighbourhood(run.scenario, run.control).near_grid.size


def test_arms_whose_grids_would_differ_do_not_fuse_and_the_error_names_the_field_and_values():
    """On the grid, the system and its baseline system (differing in all of `FUSED_FIELDS`) fuse:
    both look for pairs on the filter's grid. Arms that differ in a field that decides the grid
    (scenario.neighbors, a grid's capacity) do not, and the error names the field and both
    values. Nor do they when the formation term's repulsion range reaches past the filter's,
    so that the system's near grid (the program's) is wider than the baseline system's own:
    the error names the arm, the fields and both grids (cell widths)."""
    grid = {"scenario.neighbors": "grid"}
    system, bare = tiny_run("community", **COMMUNITY_SYSTEM, **grid), tiny_run("baseline", **BASELINE_SYSTEM, **grid)
    assert driver.fusable(system, bare) and driver.fusable(bare, system) and _grid(system) == _grid(bare)
    driver.check_fusable([system, bare])
    for field, theirs in (("scenario.neighbors", "all_pairs"), ("scenario.grid_near_capacity", 16)):
        other = bare.replace(**{field: theirs})
        ours = system.scenario.neighbors if field == "scenario.neighbors" else system.scenario.grid_near_capacity
        assert ours != theirs and not driver.fusable(system, other) and not driver.fusable(other, system)
        with pytest.raises(RunError, match=re.escape(f"they differ in {field}: {ours!r} vs {theirs!r}")):
            driver.check_fusable([system, other])
    wide = {"control.repulsion_range": 3.0}
    system, bare = system.replace(**wide), bare.replace(**wide)
    fair = tiny_run("baseline", **COMMUNITY_SYSTEM, **grid, **wide)
    assert not driver.fusable(system, bare) and not driver.fusable(bare, system) and driver.fusable(system, fair)
    own, program = _grid(bare), _grid(system)
    assert program > own
    with pytest.raises(RunError) as e:
        driver.check_fusable([system, fair, bare])
    msg = str(e.value)
    assert msg.startswith("arms 'baseline' cannot run in one program with the others"), msg
    for part in ("control.formation_blend 0.1 in the program, 0 alone", "control.repulsion_range 3",
                 f"(near cells {program:.3g} m wide in the program, {own:.3g} m alone)"):
        assert part in msg, (part, msg)
    assert {k for k, _, _ in differing(identity(system), bare)} == set(driver.FUSED_FIELDS)  # in each of them


def test_a_fused_programs_lanes_and_control_do_not_depend_on_the_order_of_its_arms(monkeypatch, tmp_path, capsys):
    """A learner's system, fair baseline system and baseline system as one program
    (`driver._Trainer.prepare`, its carry's initialisation left out), their arms in three
    orders: each arm's lanes get the arm's own variant (that of its env alone) and its seeds'
    keys, and the program's env has the same control (blend the largest, exchange where any
    arm's) and grid whichever arm comes first. The program's config (`program_run`) is the first
    arm's: it differs between orders in learner.state alone, which the lanes do not read (the
    env's step reads each lane's `Variant`), and the start line names each arm's own state,
    lambda, blend and exchange, never the first arm's as the program's."""
    kw = {"loop.num_seeds": 2, "loop.num_worlds": 2, "scenario.neighbors": "grid"}
    runs = {"system": tiny_run("community", **COMMUNITY_SYSTEM, **kw),
            "fair-baseline-system": tiny_run("baseline", **COMMUNITY_SYSTEM, **kw),
            "baseline-system": tiny_run("baseline", **BASELINE_SYSTEM, **kw)}
    alone = {n: training.build(r)[0].spec.default_variant() for n, r in runs.items()}
    assert len({tuple(map(float, v)) for v in alone.values()}) == 3  # the arms' variants differ
    keys = np.asarray(training.seed_keys(0, 2))
    got, seen = {}, {}
    monkeypatch.setattr(training, "init_carry", lambda env, agent, worlds, k, variants: seen.update(keys=k))
    for order in (["fair-baseline-system", "system", "baseline-system"],
                  ["system", "fair-baseline-system", "baseline-system"],
                  ["baseline-system", "fair-baseline-system", "system"]):
        arms = [driver._Arm(runs[n], str(tmp_path / n), False) for n in order]
        trainer = driver._Trainer(arms, None, started=0.0, launched=0.0)
        trainer.prepare()
        line = capsys.readouterr().err.splitlines()[0]
        assert "state:" not in line and "; lambda" not in line, line
        assert ("fair-baseline-system: independent state, lambda 0, blend 0.1, exchange on" in line
                and "system: community state, lambda 0.4, blend 0.1, exchange on" in line
                and "baseline-system: independent state, lambda 0, blend 0, exchange off" in line), line
        for n, arm in zip(order, arms):
            assert len(arm.lanes) == 2
            for k, lane in enumerate(arm.lanes):
                for field, x, y in zip(alone[n]._fields, trainer.variants, alone[n]):
                    assert np.asarray(x[lane]).tolist() == np.asarray(y).tolist(), (order, n, field)
                np.testing.assert_array_equal(np.asarray(seen["keys"][lane]), keys[k], err_msg=f"{order} {n}")
        program = driver.program_run([runs[n] for n in order])
        assert trainer.env.control == program.control and trainer.env.spec.learner.state == program.learner.state
        got[tuple(order)] = (trainer.env.control, trainer.env.spec.neighbourhood, program)
    (ctl, nb, first), *others = got.values()
    # the union: the system's control (blend 0.1, exchange), which the baseline system's is not
    assert ctl == runs["system"].control != runs["baseline-system"].control
    assert ctl.formation_blend == max(r.control.formation_blend for r in runs.values()) > 0 and ctl.exchange
    assert nb.near_grid is not None and nb == neighbourhood(runs["baseline-system"].scenario,
                                                            runs["baseline-system"].control)
    assert all(c == ctl and n == nb for c, n, _ in others)
    # what does depend on the order: the program's config is the first arm's, learner.state and all
    assert set().union(*({k for k, _, _ in differing(identity(first), p)} for _, _, p in others)) == {"learner.state"}


def test_a_fused_program_stops_flat_only_when_every_arms_lanes_have_flattened(tmp_path):
    """`loop.stop flat` over a fused program's lanes (`driver._Trainer._flat`): an arm whose lanes
    have flattened trains on while another arm's lane still moves (the documented exception to
    'a fused arm is its arm alone'); once the last lane flattens the program stops. Before the
    end of exploration nothing stops."""
    kw = {"loop.num_seeds": 2, "loop.stop": "flat", "loop.flat_evals": 3, "loop.flat_tol": 0.05, "loop.eval_every": 50,
          "learner.eps_decay_steps": 100}
    runs = [tiny_run("community", **COMMUNITY_SYSTEM, **kw), tiny_run("baseline", **BASELINE_SYSTEM, **kw)]
    arms = [driver._Arm(r, str(tmp_path / n), False) for r, n in zip(runs, ("system", "baseline-system"))]
    trainer = driver._Trainer(arms, None, started=0.0, launched=0.0)
    assert len(trainer.lanes) == 4
    flat, rising = [0.5, 0.9, 0.91, 0.9, 0.92], [0.2, 0.4, 0.6, 0.8, 0.9]
    trainer.steps = 500
    trainer.greedy = [list(enumerate(c)) for c in (flat, flat, flat, rising)]  # system flat, baseline seed 1 not
    assert not trainer._flat()
    trainer.greedy[3] = list(enumerate(flat))
    assert trainer._flat()
    trainer.steps = 99  # still exploring
    assert not trainer._flat()
