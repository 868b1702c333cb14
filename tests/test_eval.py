"""Evaluation: metrics by hand, a tiny run evaluated in a fresh process, and robustness."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from commq_mjx import cli, run_evaluation
from commq_mjx import metrics as M
from commq_mjx.benchmarks import solution_point
from commq_mjx.experiment import merge, pipeline, report, statistics
from commq_mjx.experiment.arms import ARMS, GENERALISE
from commq_mjx.experiment.statistics import p_floor, permutation_p, summarize
from commq_mjx.metrics import convergence
from commq_mjx.runs import RunError
from eval import compare as cmp
from eval import evaluate as ev
from tests.conftest import ROOT, snapshot

KEY = jax.random.PRNGKey(0)


def test_two_robots_crossing_give_known_conflicts(small):
    """Robots of two communities pass head-on 1 m apart at 1 m/s each: one conflict onset,
    and ceil(2 sqrt(1.5^2 - 1^2) / 0.2) - 1 or so steps in conflict; no collision."""
    env = small.env
    n = env.num_robots
    park = [[5.0 + 3 * i, 45.0] for i in range(n - 2)]
    pos = jnp.asarray([[20.0, 25.0], [30.0, 26.0]] + park)
    heading = jnp.asarray([0.0, jnp.pi] + [0.0] * (n - 2))
    labels = jnp.asarray([0, 1] + [0] * (n - 2))
    goal = jnp.asarray([[45.0, 25.0], [5.0, 26.0]] + park)
    s = small.reset_to(KEY, pos, heading, goal, labels)
    act = jnp.asarray([12, 12] + [2] * (n - 2), jnp.int32)
    onsets = steps = collisions = 0.0
    for _ in range(80):
        s = small.step(s, act)
        onsets += float(s.metrics["env/conflict_onsets"])
        steps += float(s.metrics["env/conflicts"])
        collisions += float(s.metrics["env/collisions"])
    assert onsets == 1.0
    assert 10 <= steps <= 12  # the pair is within 1.5 m over 2.24 m of relative travel (0.2 m/step)
    assert collisions == 0.0


def test_episode_summaries_by_hand():
    labels = np.asarray([0, 0, 1])
    arrived = np.asarray([[True, True, False], [True, True, True]])
    assert M.community_success(arrived, labels, 2).tolist() == [[True, False], [True, True]]
    t = M.completion_times(np.asarray([[10, 30, -1], [5, 6, 7]]), labels, 2, 0.1)
    np.testing.assert_allclose(t, [[3.0, np.nan], [0.6, 0.7]])
    eff = M.path_efficiency(np.zeros((1, 2, 2)), np.asarray([[[10.5, 0.0], [0.0, 5.5]]]),
                            np.asarray([[10.0, 20.0]]), np.asarray([[True, True]]), 0.5)
    np.testing.assert_allclose(eff, [[1.0, 0.25]])


@pytest.fixture(scope="module")
def trained(tiny100):
    """The session's 100-step tiny run (conftest.tiny100): the tests below only read it."""
    return tiny100


def test_evaluate_in_fresh_process_writes_metrics_and_figures(trained, tmp_path):
    out = tmp_path / "ev"
    before = snapshot(trained)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    p = subprocess.run([sys.executable, "-m", "eval.evaluate", trained, "--episodes", "3", "--out", str(out)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "warp" not in p.stdout + p.stderr
    assert snapshot(trained) == before  # the checkpoint is only read
    m = json.loads((out / "metrics.json").read_text())
    for k in ("success_rate", "completion_time", "path_length", "path_efficiency", "path_efficiency_arrived",
              "formation_error", "collision_events", "collision_pair_steps", "conflict_rate", "min_separation",
              "episode_return", "messages_per_step", "agent", "scenario", "eval_seed", "train_seeds"):
        assert k in m, k
    assert 0.0 <= m["success_rate"] <= 1.0 and m["path_length"] >= 0.0
    assert m["path_efficiency_arrived"] is None or 0.0 < m["path_efficiency_arrived"] <= 1.0 + 1e-6
    assert 0.0 <= m["path_efficiency"] <= (m["path_efficiency_arrived"] or 0.0) + 1e-9
    assert m["formation_error"] >= 0.0 and m["min_separation"] > 0.0
    assert 0.0 <= m["collision_events"] <= m["collision_pair_steps"] + 1e-9
    assert 0 < m["messages_per_step"] <= m["messages_per_step_all_to_all"]
    # the community learner's return adds lambda r_com to r_ind; both are recorded
    assert m["agent"] == "community" and np.isfinite(m["individual_return"]) and np.isfinite(m["episode_return"])
    assert m["episodes"] == 3 and len(m["per_seed"]) == 1
    for f in run_evaluation.FIGURES:
        assert (out / f).stat().st_size > 1000, f
    assert oct(os.stat(out).st_mode & 0o777) == "0o755"


def test_evaluate_rejects_missing_and_corrupted_runs_writing_nothing(trained, tmp_path, capsys):
    out = tmp_path / "none"
    assert ev.main([str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "no run directory" in capsys.readouterr().err
    bogus = tmp_path / "bogus"
    bogus.mkdir()
    (bogus / "latest").mkdir()
    assert ev.main([str(bogus), "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith("error:")
    assert not out.exists()
    assert ev.main([trained, "--episodes", "0"]) == 2


def test_evaluate_never_writes_over_the_run_or_a_foreign_folder(trained, tmp_path, capsys):
    before = snapshot(trained)
    for out in (trained, os.path.join(trained, "latest"), os.path.dirname(trained)):
        assert ev.main([trained, "--out", out, "--figures", "False"]) == 2
        assert "invalid" in capsys.readouterr().err
    assert snapshot(trained) == before
    shared = tmp_path / "results"
    shared.mkdir()
    (shared / "other.txt").write_text("keep")
    assert ev.main([trained, "--out", str(shared), "--no-figures"]) == 2
    assert (shared / "other.txt").read_text() == "keep"
    # an earlier evaluation folder is replaced
    again = tmp_path / "again"
    assert ev.main([trained, "--out", str(again), "--no-figures", "--episodes", "1"]) == 0
    assert ev.main([trained, "--out", str(again), "--no-figures", "--episodes", "1"]) == 0


def test_no_figures_keeps_the_figures_of_the_evaluation_it_replaces_and_says_so(trained, tmp_path, capsys):
    """Issue 37 item 5: --no-figures after a plain evaluation removed that evaluation's figures and
    GIF. They stay, metrics.json says which evaluation drew them, and one line says what is replaced."""
    out = tmp_path / "ev"
    assert ev.main([trained, "--episodes", "1", "--out", str(out)]) == 0
    drawn = {f: (out / f).read_bytes() for f in run_evaluation.FIGURES}
    assert "replacing" not in capsys.readouterr().err
    assert ev.main([trained, "--episodes", "2", "--seed", "7", "--no-figures", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    said = [line for line in err.splitlines() if "replacing" in line]
    assert said == [f"replacing the earlier evaluation in {out} (checkpoint step 100, 1 episode x 1 layout seed "
                    f"from 12345); its figures are kept (--no-figures)"], err
    assert {f: (out / f).read_bytes() for f in run_evaluation.FIGURES} == drawn
    m = json.loads((out / "metrics.json").read_text())
    assert m["episodes"] == 2 and m["eval_seed"] == 7
    assert m["figures"] == {"files": list(run_evaluation.FIGURES), "of": {"checkpoint_step": 100, "best": False,
                                                              "eval_seed": 12345, "episodes": 1,
                                                              "scenario": "formation"}}
    assert sorted(os.listdir(tmp_path)) == ["ev"]  # nothing staged is left beside it
    fresh = tmp_path / "fresh"
    assert ev.main([trained, "--episodes", "1", "--no-figures", "--out", str(fresh)]) == 0
    assert json.loads((fresh / "metrics.json").read_text())["figures"] is None and os.listdir(fresh) == [
        "metrics.json"]


def test_evaluate_prints_a_short_table_with_units_and_says_it_compiles(trained, tmp_path, capsys):
    """Issue 37 item 10: the printout was one seed's raw JSON (16-digit floats, no units, no
    episode count) after a silent compilation. A table from the metric table: label, value, 95 %
    interval where there is one, unit and episodes; the JSON stays in metrics.json."""
    capsys.readouterr()
    assert ev.main([trained, "--episodes", "2", "--eval-seeds", "2", "--no-figures", "--out",
                    str(tmp_path / "two")]) == 0
    out, err = capsys.readouterr()
    assert "compiling the evaluation (once per command)... " in err and "layout seeds: 100%" in err
    assert err.index("compiling") < err.index("layout seeds") < err.index("wrote ")
    lines = out.strip().splitlines()
    assert not out.lstrip().startswith("{")
    assert lines[0] == ("community, checkpoint step 100, on formation (4 robots, 2 communities): 2 greedy episodes "
                        "x 2 layout seeds from 12345 x 1 training seed")
    assert lines[1].split() == ["metric", "value", "95", "%", "interval", "unit", "episodes"]
    m = json.loads((tmp_path / "two" / "metrics.json").read_text())
    rows = dict(zip([x.name for x in M.shown_in("printed")], lines[2:-1]))
    assert len(rows) == len(lines) - 3 == len(M.shown_in("printed"))
    for metric in M.shown_in("printed"):
        row = rows[metric.name]
        assert row.startswith(metric.label) and row.endswith(" 4"), row  # 2 episodes x 2 layout seeds
        value = m[metric.name]
        assert (f" {value:.3g} " if value is not None else " n/a ") in row
        low, high = m["interval_95"][metric.name]
        if low is not None:
            assert f"[{low:.3g}, {high:.3g}]" in row
        if metric.unit:
            assert f" {metric.unit} " in row
    assert M.METRICS[[x.name for x in M.METRICS].index("formation_error")].unit == "m"
    assert " m " in rows["formation_error"] and "per 1000 robot-steps" in rows["conflict_rate"]
    assert lines[-1] == "value: the mean over the 2 layout seeds; interval: 95 % bootstrap over them"
    assert ev.main([trained, "--episodes", "1", "--no-figures", "--out", str(tmp_path / "one")]) == 0
    out = capsys.readouterr().out
    assert "[" not in out and out.strip().splitlines()[-1].startswith("one layout seed: no interval")


def test_evaluate_overrides_the_world_where_the_learner_allows(trained, tmp_path, capsys):
    assert ev.main([trained, "--num-robots", "6", "--num-communities", "3", "--episodes", "2", "--no-figures",
                    "--out", str(tmp_path / "six")]) == 0
    m = json.loads((tmp_path / "six" / "metrics.json").read_text())
    assert m["num_robots"] == 6 and m["num_communities"] == 3
    # issue 37 item 11: the curves beside it are training's, and it says so
    assert m["curves_note"].startswith("learning curves: the training's, on formation (4 robots, 2 communities)")
    assert "scenario.num_robots 6" in m["curves_note"] and m["learning_curves"]
    assert capsys.readouterr().out.strip().splitlines()[-1] == m["curves_note"]
    assert ev.main([trained, "--safety-filter", "True", "--exchange", "False", "--episodes", "1", "--no-figures",
                    "--out", str(tmp_path / "f")]) == 0
    m = json.loads((tmp_path / "f" / "metrics.json").read_text())
    assert m["control"]["safety_filter"] is True and m["control"]["exchange"] is False


def test_shipped_default_checkpoint_evaluates(tmp_path):
    """checkpoints/default (made by the documented command) restores into this code, also on a
    larger world than it was trained on."""
    d = os.path.join(ROOT, "checkpoints", "default")
    res = run_evaluation.evaluate(run_evaluation.EvalArgs(d, episodes=1, figures=False, out=str(tmp_path / "ev")))
    assert res["agent"] == "pqn" and res["num_robots"] == 30 and res["checkpoint_step"] == 6000
    assert res["robot_arrival_rate"] > 0.9
    assert ev.main([d, "--num-robots", "40", "--num-communities", "5", "--episodes", "1", "--no-figures",
                    "--out", str(tmp_path / "big")]) == 0


QUICKER = ["--quick", "--steps", "200", "--checkpoint-every", "200", "--eval-every", "100", "--episode-steps", "100"]
QUICK_ARMS = ["--arms", "controller", "community-system", "fair-baseline-system"]


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """(argv, plan, statistics per setting) of the quick form of three arms, shortened further by
    flags, run once for the tests below (they reuse its runs)."""
    argv = QUICKER + QUICK_ARMS + ["--runs-dir", str(tmp_path_factory.mktemp("quick") / "runs")]
    args, arms = cmp._parse(argv)
    plan = pipeline.make_plan(args, arms)
    return argv, plan, pipeline.compare(plan)


@pytest.mark.xdist_group("quick")  # one worker makes the quick comparison once
def test_compare_quick_runs_reuses_and_reports(quick, tmp_path, monkeypatch):
    """The quick form (shortened further by flags, which it honours) trains each arm's seeds in
    one program (a system and its fair baseline in one program together), reports intervals,
    convergence and curves, reuses finished runs, and a comparison cut short leaves a report of
    the arms it finished."""
    argv, plan, found = quick
    args, _ = cmp._parse(argv)
    assert args.run.loop.steps == 200 and args.run.loop.num_seeds == 2 and args.episodes == 4
    runs_dir = args.runs_dir
    assert plan.out == os.path.join(runs_dir, "report")
    assert set(plan.pairs) == {("community-system", "fair-baseline-system"), ("community-system", "controller")}
    runs = plan.settings[next(iter(plan.settings))]
    ctl, sysc, fair = (runs[a][0] for a in ("controller", "community-system", "fair-baseline-system"))
    assert ctl.learner.name == "scripted" and ctl.loop.steps == ctl.loop.chunk == 100  # learns nothing: one chunk
    assert sysc.control == fair.control == ctl.control and sysc.control.safety_filter  # the fair pair
    assert sysc.learner.state == "community" and fair.learner.state == "independent"
    out = Path(plan.out)
    md = (out / "comparison.md").read_text()
    assert "community-system vs fair-baseline-system: collision_events" in md and "IQM" in md
    assert "partial" not in md
    assert "trained in one program with fair-baseline-system" in md and "trained controller" in md
    st = found[next(iter(found))]
    s = st["table"]["individual_return"]["community-system"]
    assert s["n"] == 2 and s["ci95"][0] <= s["mean"] <= s["ci95"][1]
    t = st["table"]
    assert t["individual_return"]["fair-baseline-system"]["mean"] == pytest.approx(
        t["episode_return"]["fair-baseline-system"]["mean"], rel=1e-4, abs=1e-4)  # lambda = 0
    assert t["spread_last20_success"]["controller"]["mean"] == 0.0
    rec = json.loads((out / "comparison.json").read_text())
    assert set(rec["runs"]) == {"controller", "community-system", "fair-baseline-system"}
    ctl_runs = rec["runs"]["controller"]
    assert ctl_runs[0]["success_rate"] == ctl_runs[1]["success_rate"]  # deterministic
    assert ctl_runs[0]["steps_to_convergence_success"] is None  # nothing to converge
    assert len(rec["runs"]["community-system"]) == 2 and rec["runs"]["community-system"][0]["auc_r_ind"] is not None
    assert len(rec["curves"]["community-system"][0]["env_steps"]) == 3  # greedy evaluations at 0, 100, 200
    for f in ("comparison.png", "learning_curves.png"):
        assert (out / f).stat().st_size > 1000
    # finished runs are reused, also when they differ only in what they record
    tag = next(iter(plan.settings))
    run, run_dir = plan.settings[tag]["community-system"]
    before = snapshot(os.path.join(run_dir, "latest"))
    assert not pipeline.train_or_reuse(run, run_dir)
    assert not pipeline.train_or_reuse(run.replace(**{"loop.keep": 1}), run_dir)
    assert snapshot(os.path.join(run_dir, "latest")) == before
    # cut short after the first arm: a valid report of that arm, marked partial
    real = pipeline.run_arm

    def cut(run, run_dir, *a, **k):
        if run.learner.state == "independent":
            raise KeyboardInterrupt
        return real(run, run_dir, *a, **k)

    monkeypatch.setattr(pipeline, "run_arm", cut)
    cut_args, _ = cmp._parse(argv + ["--out", str(tmp_path / "cut")])
    with pytest.raises(KeyboardInterrupt):
        pipeline.compare(pipeline.make_plan(cut_args))
    assert "(partial: 2 of 3 arms so far)" in (tmp_path / "cut" / "comparison.md").read_text()
    assert list(json.loads((tmp_path / "cut" / "comparison.json").read_text())["runs"]) == ["controller",
                                                                                           "community-system"]


@pytest.mark.xdist_group("quick")  # one worker makes the quick comparison once
def test_a_fused_programs_arms_are_evaluated_as_one_program_to_the_numbers_of_each_alone(quick, tmp_path,
                                                                                         monkeypatch):
    """Issue 35 item 3: the system and its fair baseline, trained as one program, are evaluated as
    one (one compilation, one rollout: their lanes side by side, each in its arm's variant); each
    arm's metrics are those of its evaluation alone, to the bit on the CPU (no lane reads another).
    The comparison hands a group trained now to it, whole. A fused evaluation that cannot be one
    program says which field and what is allowed, and a refusal writes nothing."""
    argv, plan, found = quick
    tag = next(iter(plan.settings))
    arms = plan.settings[tag]
    names = ["community-system", "fair-baseline-system"]
    ep, seed = plan.args.episodes, plan.args.eval_seed
    args = lambda n, **k: run_evaluation.EvalArgs(arms[n][1], **{"episodes": ep, "seed": seed, "figures": False,
                                                                 "out": str(tmp_path / "fused" / n), **k})
    fused = run_evaluation.evaluate_fused([args(n) for n in names], [arms[n][0] for n in names])
    for name, f in zip(names, fused):
        run, run_dir = arms[name]
        alone = run_evaluation.evaluate(run_evaluation.EvalArgs(
            run_dir, episodes=ep, seed=seed, figures=False, out=str(tmp_path / name)), trained=run)
        assert f["per_seed"] == alone["per_seed"] and f["lam"] == alone["lam"], name
        assert json.loads((tmp_path / "fused" / name / "metrics.json").read_text())["per_seed"] == alone["per_seed"]
    assert fused[0]["per_seed"] != fused[1]["per_seed"]  # two arms, not one twice
    # the comparison: a group trained now goes to the fused evaluation whole, none of it alone
    calls = []
    monkeypatch.setattr(pipeline, "evaluate_fused", lambda a, t: calls.append([x.checkpoint for x in a]) or [
        {"stub": x.checkpoint} for x in a])
    monkeypatch.setattr(pipeline, "_record", lambda *a: None)
    got = pipeline.evaluate_group(arms, names, set(names), ep, seed)
    assert calls == [[arms[n][1] for n in names]] and [got[n][1] for n in names] == [False, False]
    assert pipeline.evaluate_group(arms, ["controller"], {"controller"}, ep, seed) == {}  # alone: run_arm's
    (sysc, _), (fair, _), (ctl, _) = (arms[n] for n in ("community-system", "fair-baseline-system", "controller"))
    bad = lambda n, **k: args(n, **{"out": str(tmp_path / "bad" / n), **k})
    with pytest.raises(ValueError, match=r"episodes=3 is invalid .* allowed the first arm's"):
        run_evaluation.evaluate_fused([bad(names[0]), bad(names[1], episodes=3)], [sysc, fair])
    with pytest.raises(ValueError, match="figures=True.*allowed no figures"):
        run_evaluation.evaluate_fused([bad(names[0]), bad(names[1], figures=True)], [sysc, fair])
    with pytest.raises(ValueError, match="differs from the first arm's in more than per-lane data"):
        run_evaluation.evaluate_fused([bad(names[0]), bad("controller")], [sysc, ctl])
    with pytest.raises(ValueError, match="allowed one output folder per arm"):
        run_evaluation.evaluate_fused([bad(names[0]), bad(names[1], out=str(tmp_path / "bad" / names[0]))],
                                      [sysc, fair])
    foreign = tmp_path / "bad" / names[1]
    foreign.mkdir(parents=True)
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(RunError):  # the second arm's folder holds what an evaluation may not replace
        run_evaluation.evaluate_fused([bad(names[0]), bad(names[1])], [sysc, fair])
    assert sorted(os.listdir(tmp_path / "bad")) == [names[1]] and os.listdir(foreign) == ["notes.txt"]


@pytest.mark.xdist_group("quick")  # one worker makes the quick comparison once
def test_rerunning_a_finished_comparison_reuses_every_evaluation_and_says_so(quick, monkeypatch, capsys):
    """Issue 31: a rerun re-evaluated every arm. Now the evaluations made with the same parameters
    of the same checkpoint by the same code are read back (nothing is evaluated), the report says
    which arms were reused and its numbers are the first run's; an evaluation written over since
    is not taken for it."""
    argv, plan, found = quick

    def evaluated(*a, **k):
        raise AssertionError("evaluated again")

    monkeypatch.setattr(pipeline, "evaluate", evaluated)
    monkeypatch.setattr(pipeline, "evaluate_fused", evaluated)
    again = pipeline.compare(pipeline.make_plan(cmp._parse(argv)[0]))
    tag = next(iter(again))
    assert again[tag]["table"] == found[tag]["table"]
    err = capsys.readouterr().err
    assert err.count("(reused run and evaluation)") == 3, err
    md = (Path(plan.out) / "comparison.md").read_text()
    assert "reused run and evaluation controller, community-system, fair-baseline-system" in md
    rec = json.loads((Path(plan.out) / "comparison.json").read_text())
    assert set(rec["done"].values()) == {"reused run and evaluation"}
    # an evaluation changed since it was recorded is made afresh
    run, run_dir = plan.settings[tag]["fair-baseline-system"]
    metrics = Path(run_dir) / "eval" / "metrics.json"
    metrics.write_text(metrics.read_text().replace("{", '{"edited": 1, ', 1))
    with pytest.raises(AssertionError, match="evaluated again"):
        pipeline.run_arm(run, run_dir, plan.args.episodes, plan.args.eval_seed)


@pytest.mark.xdist_group("quick")  # one worker makes the quick comparison once
def test_generalise_evaluates_finished_runs_on_held_out_worlds_without_training(quick, tmp_path, monkeypatch):
    """Issue 29 item 4: a finished arm's policy evaluated, without retraining, on worlds it was not
    trained on, beside its own evaluation (reused); a variation the learner cannot take is a cell
    that says why; generalisation.{md,json} written and merged beside the comparison; the shipped
    variations are ones evaluation takes for every arm the paper's plan generalises."""
    argv, quick_plan, _ = quick

    def trained(*a, **k):
        raise AssertionError("trained again")

    monkeypatch.setattr(pipeline, "train", trained)
    gen = tmp_path / "gen"
    args, _ = cmp._parse(QUICKER + ["--arms", "community-system", "--generalise", "--runs-dir",
                                    quick_plan.args.runs_dir, "--out", str(gen)])
    plan = pipeline.make_plan(args)
    variations = {"six": {"scenario.num_robots": 6, "scenario.num_communities": 3}, "gamma": {"learner.gamma": 0.9}}
    found = pipeline.generalise(plan, variations)
    tag = next(iter(found))
    row = found[tag]["arms"]["community-system"]
    cells = row["variations"]
    assert row["trained_here"] is False and cells["trained"]["reused"] and cells["trained"]["num_robots"] == 4
    assert cells["six"]["num_robots"] == 6 and cells["six"]["num_communities"] == 3 and not cells["six"]["reused"]
    # the plan prices a variation by its wall time (compilation included), on the device named
    assert cells["six"]["wall_s"] > 0 and row["device"] and row["train_s"] >= 0
    assert len(cells["six"]["per_seed"]) == 2 and 0.0 <= cells["six"]["per_seed"][0]["success_rate"] <= 1.0
    assert "learner.gamma cannot change at evaluation" in cells["gamma"]["error"]
    md = (gen / "generalisation.md").read_text()
    line = next(ln for ln in md.splitlines() if ln.startswith("| community-system"))
    assert line.count(" | ") == 3 and "n/a: learner.gamma cannot change" in line
    assert json.loads((gen / "generalisation.json").read_text())["arms"]["community-system"]["variations"]["six"]
    assert pipeline.generalise(plan, variations)[tag]["arms"]["community-system"]["variations"]["six"]["reused"]
    # merged with the comparison (a folder of generalisation reports alone is taken too)
    merge.merge_reports((quick_plan.out, str(gen)), str(tmp_path / "merged"))
    merged_md = (tmp_path / "merged" / "generalisation.md").read_text()
    assert "| community-system |" in merged_md
    episodes = json.loads((gen / "generalisation.json").read_text())["episodes"]
    assert isinstance(episodes, int) and f"; {episodes} episodes per seed." in merged_md  # not "None"
    # the paper's variations at the setting it generalises from: every arm takes each of them
    paper, _ = cmp._parse(["--settings", "40,5,0.6", "--num-worlds", "1024", "--episodes", "64", "--runs-dir",
                           str(tmp_path / "p"), "--arms", "controller"] + [a for a in ARMS if a.endswith("-system")
                                                                           and "baseline" not in a])
    for run, _ in pipeline.make_plan(paper).settings["n40-k5-lam0.6"].values():
        for over in GENERALISE.values():
            run_evaluation.eval_run(run, over)  # raises where the learner cannot take the world


def test_compare_rejects_bad_options_before_training(tmp_path, capsys):
    r = ["--runs-dir", str(tmp_path / "r")]
    for bad, word in ((["--settings", "30,3"], "settings='30,3' is invalid"),
                      (["--settings", "20,3,0.3", "2,5,0.3"], "num_communities"),
                      (["--arms", "nonsense"], "arms='nonsense' is invalid"),
                      (["--steps", "30"], "steps=30"), (["--episodes", "0"], "episodes=0"),
                      (["--arm", "x:learner.nonsense=1"], "nonsense"), (["--pair", "community:nope"], "pair=")):
        assert cmp.main(bad + r) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0], (bad, err)
    assert not (tmp_path / "r").exists()


def test_arms_are_run_config_overrides(tmp_path):
    """Built-in arms and groups, an arm from the command line and one from a config file."""
    (tmp_path / "c.yaml").write_text("loop:\n  steps: 400\narms:\n  lam6: {community.lam: 0.6}\n")
    args, arms = cmp._parse(["--arms", "full", "lam6", "--arm", "tight:control.safety_margin=0.3",
                             "--pair", "lam6:tight", "--config", str(tmp_path / "c.yaml"),
                             "--runs-dir", str(tmp_path / "r"), "--settings", "20,3,0.3", "40,5,0.6"])
    plan = pipeline.make_plan(args, arms)
    assert set(plan.settings) == {"n20-k3-lam0.3", "n40-k5-lam0.6"}
    runs = plan.settings["n40-k5-lam0.6"]
    systems = [f"{stem}{x}" for stem in ("", "qlambda-", "dqn-", "pqn-", "ippo-")
               for x in ("system", "fair-baseline-system", "baseline-system")]
    systems[0] = "community-system"  # the paper's learner's arms carry the paper's names
    assert list(runs) == ["controller", *systems, "lam6", "tight"]
    sysc, sysb = runs["community-system"][0], runs["baseline-system"][0]
    assert sysc.control.safety_filter and sysb.control.safety_filter
    assert sysc.control.exchange and not sysb.control.exchange and sysb.control.formation_blend == 0.0
    assert sysc.learner.state == "community" and sysb.learner.state == "independent"
    assert runs["lam6"][0].community.lam == 0.6 and runs["tight"][0].control.safety_margin == 0.3
    assert all(r.loop.steps == 400 and r.loop.num_seeds == 10 for a, (r, _) in runs.items() if a != "controller")
    assert runs["controller"][0].loop.steps == runs["controller"][0].loop.chunk  # learns nothing: one chunk
    assert runs["tight"][0].scenario.num_robots == 40
    assert ("lam6", "tight") in plan.pairs and ("community-system", "baseline-system") in plan.pairs


def test_repeated_list_options_add_up_instead_of_replacing(tmp_path):
    """`--arm A --arm B` (and --pair, --arms) keep both: the parser alone would keep the last."""
    args, arms = cmp._parse(["--arms", "controller", "--arms", "dqn-system", "--arm", "g95:learner.gamma=0.95",
                             "--steps", "400", "--arm", "e60:scenario.episode_steps=600", "--pair", "dqn-system:g95",
                             "--pair", "dqn-system:e60", "--runs-dir", str(tmp_path)])
    plan = pipeline.make_plan(args, arms)
    runs = plan.settings[next(iter(plan.settings))]
    assert list(runs) == ["controller", "dqn-system", "g95", "e60"] and args.run.loop.steps == 400
    assert ("dqn-system", "g95") in plan.pairs and ("dqn-system", "e60") in plan.pairs
    assert runs["g95"][0].learner.gamma == 0.95 and runs["e60"][0].scenario.episode_steps == 600


def test_convergence_finds_a_plateau_at_40_percent():
    steps = np.arange(0, 10001, 250)
    curve = np.minimum(steps / 4000.0, 1.0) * 0.8 + 0.1  # rises linearly, flat from 40 % of training
    rng = np.random.default_rng(0)
    c = convergence(curve + rng.normal(0, 0.005, len(steps)), steps)
    assert 3000 <= c["steps_to_convergence"] <= 4000 and c["plateau"] == pytest.approx(0.9, abs=0.01)
    assert c["auc"] == pytest.approx(np.trapezoid(curve, steps) / 10000, abs=0.01)
    assert convergence([0.5] * 10, range(10))["steps_to_convergence"] is None  # nothing to converge to
    dip = [0.0, 0.95, 0.2, 0.92, 0.95, 0.96, 0.95]  # touches 90 % early, falls back, stays from 300
    c = convergence(dip, [0, 100, 200, 300, 400, 500, 600])
    assert c["first_touch"] == 100 and c["steps_to_convergence"] == 300
    late = np.minimum(steps / 9500.0, 1.0)
    assert convergence(late, steps)["steps_to_convergence"] >= 8000  # a late rise is found late


def test_sweep_summary_marks_significant_cells(tmp_path):
    args, _ = cmp._parse(["--arms", "tabular", "--settings", "20,3,0.3", "40,5,0.6", "--runs-dir", str(tmp_path)])
    plan = pipeline.make_plan(args)
    found = {}
    for tag in plan.settings:  # stands in for training: the aware arm wins clearly at n40 only
        shift = 0.5 if tag.startswith("n40") else 0.0
        results = {"community": [{m: 0.2 + shift + 0.01 * i for m in statistics.METRICS} for i in range(5)],
                   "baseline": [{m: 0.2 + 0.01 * i for m in statistics.METRICS} for i in range(5)]}
        found[tag] = statistics.statistics(results, plan.pairs)
    text = report.write_summary(plan.out, plan.pairs, found)
    pairs = text.split("### community vs baseline")[1]
    rows = {line.split(" |")[0]: line for line in pairs.splitlines() if line.startswith("| n")}
    cells = dict(zip(M.names("sweep"), rows["| n40-k5-lam0.6"].split(" | ")[1:]))
    assert cells["success_rate"].startswith("0.72 vs 0.22; Δ **+0.5 [") and cells["success_rate"].endswith("better**")
    assert cells["collision_events"].endswith("worse**")  # more collision events are worse
    assert "p 0.0079" in cells["success_rate"] and "**" not in rows["| n20-k3-lam0.3"]
    t = found["n40-k5-lam0.6"]["tests"]["community vs baseline: success_rate"]
    assert t["p"] < 0.05 and t["q"] >= t["p"] and t["better"] == "community"


def test_permutation_p_floor_matches_the_test():
    assert p_floor(3, 3) == pytest.approx(0.1) and p_floor(5, 5) == pytest.approx(2 / 252)
    # fully separated samples reach the floor, and never go below it
    assert permutation_p([10, 11, 12], [1, 2, 3]) == pytest.approx(p_floor(3, 3), abs=0.01)
    assert permutation_p([10, 11, 12, 13, 14], [1, 2, 3, 4, 5]) >= p_floor(5, 5) - 1e-9


def test_bootstrap_summary_by_hand():
    s = summarize([1.0, 2.0, 3.0, 4.0, 100.0])
    assert s["mean"] == 22.0 and 2.0 <= s["iqm"] <= 3.5 and s["ci95"][0] < 22.0 < s["ci95"][1]
    assert summarize([None, float("nan")])["n"] == 0
    assert permutation_p([0.0, 0.1, 0.2, 0.1], [5.0, 5.1, 5.2, 5.0]) < 0.05
    assert permutation_p([1.0, 2.0, 3.0], [1.5, 2.5, 2.0]) > 0.2


def test_time_to_solution_reads_the_mean_curve_and_never_counts_a_decline():
    def curve(success_by_seed):  # {step: [success of each seed]}, wall clock 10 s per evaluation
        return [{"train/env_steps": s, "seed": k, "eval/success_rate": v, "time/wall_s": 30.0 + 10 * i + k}
                for i, (s, vs) in enumerate(sorted(success_by_seed.items())) for k, v in enumerate(vs)]

    up = curve({0: [0, 0], 100: [0.5, 0.7], 200: [0.9, 1.0], 300: [1.0, 1.0]})
    p = solution_point(up, 0.95)
    assert p["at_step"] == 200 and p["success_there"] == pytest.approx(0.95) and p["wall_s_to_solution"] == 51.0
    assert p["curve_success"] == pytest.approx([0, 0.6, 0.95, 1.0])
    # never reaching the target: 90 % of the way to the plateau (mean of the last 20 %, here the last point)
    mid = curve({0: [0.0], 100: [0.2], 200: [0.5], 300: [0.55], 400: [0.6]})
    p = solution_point(mid, 0.95)
    assert p["reached"] == "90 % of the plateau to the end" and p["at_step"] == 300
    # touching the target and falling back is not a solution there; the first touch is kept beside
    dip = curve({0: [0.0], 100: [0.96], 200: [0.7], 300: [0.97], 400: [0.99]})
    p = solution_point(dip, 0.95)
    assert p["at_step"] == 300 and p["first_touch_step"] == 100 and p["wall_s_to_solution"] == 60.0
    assert p["reached"] == "success >= 0.95 to the end"
    fell = solution_point(curve({0: [0.0], 100: [0.96], 200: [0.5]}), 0.95)  # ends below: its own plateau only
    assert fell["reached"] == "90 % of the plateau to the end" and fell["first_touch_step"] == 100
    for flat_or_down in ({0: [0.5], 100: [0.4], 200: [0.2], 300: [0.1], 400: [0.1]},
                         {0: [0.0], 100: [0.0], 200: [0.02], 300: [0.02], 400: [0.02]}):
        p = solution_point(curve(flat_or_down), 0.95)
        assert p["reached"] == "never" and p["at_step"] is None


def test_quick_form_defaults_to_a_fair_system_pair_and_its_help_names_the_scenario(tmp_path, capsys):
    """Issue 31 item 11: --quick showed every learner at 0.00 beside the controller. Its default
    arms are now a learner's fair system pair that learns at the quick size (measured, README)
    and the controller; the help says it runs on the formation scenario."""
    args, _ = cmp._parse(["--quick", "--runs-dir", str(tmp_path)])
    assert args.arms == ("controller", "ippo-system", "ippo-fair-baseline-system")
    assert ("ippo-system", "ippo-fair-baseline-system") in pipeline.make_plan(args).pairs
    assert args.run.scenario.name == "formation" and args.episodes == 4
    with pytest.raises(SystemExit):
        cli.parse(cmp.CompareArgs, ["--help"])
    assert "on the formation scenario" in " ".join(capsys.readouterr().out.split())
