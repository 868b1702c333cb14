"""The comparison's reports, statistics and device plan on synthetic data (no training): the
headline and summary with the paper's claims, differences with intervals, the plan's model and
packing, merging reports, and the figures' reference lines."""

import inspect
import json
import os
import re
import shutil
import subprocess
import sys
import types

import matplotlib.axes
import matplotlib.figure
import matplotlib.pyplot
import numpy as np
import pytest
from PIL import Image
from scipy import stats as sps

from commq_mjx import agents
from commq_mjx import metrics as M
from commq_mjx.experiment import figures, merge, pipeline, report, statistics
from commq_mjx.experiment import plan as P
from commq_mjx.experiment.arms import ARMS, CLAIMS, EXPERIMENTS, STEPS, arm_family, claim_pairs, family_names
from eval import compare
from tests.conftest import ROOT

PAIR = ("dqn-system", "dqn-fair-baseline-system")


def _seeds(base: float, n: int = 6, **shift) -> list[dict]:
    """n seeds of every compared metric at `base` + 0.01 i, with `shift` added to named metrics."""
    return [{m: base + shift.get(m, 0.0) + 0.01 * i for m in statistics.METRICS} for i in range(n)]


def test_difference_and_its_interval_by_hand():
    d = statistics.difference([1.0, 2.0, 3.0, 4.0], [0.0, 0.5, 1.0, 1.5])
    assert d["diff"] == pytest.approx(1.75) and d["ci95"][0] < 1.75 < d["ci95"][1]
    assert statistics.difference([0.0, 0.0], [0.0, 0.0]) == {"diff": 0.0, "ci95": [0.0, 0.0]}
    assert statistics.difference([], [1.0])["diff"] is None
    far = statistics.difference([10.0, 10.1, 10.2, 10.3], [0.0, 0.1, 0.2, 0.3])
    assert far["ci95"][0] > 9.5  # well-separated arms: the interval excludes 0 by far


def test_p_floor_is_the_monte_carlo_floor_beyond_the_exact_test():
    assert statistics.p_floor(5, 5) == pytest.approx(2 / 252)  # exact: C(10, 5) = 252 relabellings
    assert statistics.p_floor(10, 10) == pytest.approx(2 / (statistics.PERMUTATIONS + 1))  # C(20, 10) > 20000
    p = statistics.permutation_p(list(range(10, 20)), list(range(10)))
    assert p == pytest.approx(statistics.p_floor(10, 10))


def test_best_arm_follows_each_metrics_direction():
    results = {"a": _seeds(1.0, formation_error=2.0), "b": _seeds(2.0), "c": _seeds(2.0)}
    best = statistics.statistics(results, [])["best"]
    assert best["success_rate"]["best"] == ["b", "c"] and best["success_rate"]["runner_up"] == "a"  # a tie named
    assert best["formation_error"]["best"] == ["b", "c"]  # a's 3.0 is worse: lower is better
    assert best["collision_events"]["best"] == ["a"]  # 1.0 against 2.0: lower is better


def _two_settings():
    """Synthetic statistics at two settings: at n40 the community system keeps formation better
    (lower) and converges slower; at n20 nothing differs."""
    found = {}
    for tag, gap in (("n40-k5-lam0.6", 1.0), ("n20-k3-lam0.3", 0.0)):
        results = {PAIR[0]: _seeds(2.0, formation_error=-gap, steps_to_convergence_success=500 * gap),
                   PAIR[1]: _seeds(2.0)}
        found[tag] = statistics.statistics(results, [PAIR])
    return found


def test_claims_reproduced_not_tied_and_not_run_with_q_over_the_claims():
    found = _two_settings()
    expected = {t: [PAIR] for t in found} | {"n30-k3-lam0.4": [PAIR]}
    rows = statistics.claims(found, CLAIMS, claim_pairs(), expected)
    by = {(r["claim"], r["setting"]): r for r in rows}
    assert by[("formation deviation", "n40-k5-lam0.6")]["verdict"] == "reproduced"  # lower error, aware arm
    assert by[("convergence", "n40-k5-lam0.6")]["verdict"] == "not"  # the baseline converges sooner
    assert by[("formation deviation", "n20-k3-lam0.3")]["verdict"] == "tied"
    assert by[("collision events", "n30-k3-lam0.4")]["verdict"] == "not run"
    assert len(rows) == len(CLAIMS) * 3  # every claim at every expected setting, the one pair
    tested = [r for r in rows if r.get("p") is not None]
    q = sps.false_discovery_control([r["p"] for r in tested])
    assert [r["q"] for r in tested] == pytest.approx(list(q))  # BH over the claims' family
    r = by[("formation deviation", "n40-k5-lam0.6")]
    assert r["diff"] == pytest.approx(-1.0) and r["ci95"][1] < 0 and r["family"] == "dqn"


def test_summary_has_best_arms_claims_and_pairs_with_intervals(tmp_path):
    found = _two_settings()
    text = report.write_summary(str(tmp_path), [PAIR], found, expected={t: [PAIR] for t in found})
    assert "lower is better for" in text and "formation_error" in text.split("lower is better for")[1]
    best = next(ln for ln in text.splitlines() if ln.startswith("| n40-k5-lam0.6 | "))
    cells = dict(zip(M.names("sweep"), (c.strip() for c in best.split("|")[2:])))
    assert cells["formation_error"] == "dqn-system 1.02"  # formation error: the lower mean is best
    assert cells["success_rate"] == "2 arms tied at 2.02"
    claim = next(ln for ln in text.splitlines() if ln.startswith("| formation deviation | n40"))
    assert claim.endswith("| reproduced |") and "-1 [" in claim
    assert "not reproduced (the baseline better)" in next(ln for ln in text.splitlines()
                                                         if ln.startswith("| convergence | n40"))
    pairs = text.split(f"### {PAIR[0]} vs {PAIR[1]}")[1]
    row = next(ln for ln in pairs.splitlines() if ln.startswith("| n40-k5-lam0.6 | "))
    cells = dict(zip(M.names("sweep"), (c.strip() for c in row.split(" | ")[1:])))
    assert cells["formation_error"].startswith("1.02 vs 2.02; Δ **-1 [")  # bold, saying better
    assert cells["formation_error"].endswith("better**") and "**" not in cells["success_rate"]
    assert text.count("Smallest two-sided permutation p") == 1
    rec = json.loads((tmp_path / "summary.json").read_text())
    assert {r["verdict"] for r in rec["claims"]} == {"reproduced", "not", "tied"}


def test_comparison_md_headline_defines_better_links_figures_and_says_the_floor_once():
    results = {PAIR[0]: _seeds(2.0, formation_error=-1.0), PAIR[1]: _seeds(2.0),
               "dqn-baseline-system": _seeds(1.0, formation_error=2.0)}
    pairs = [PAIR, ("dqn-system", "dqn-baseline-system")]
    stats = statistics.statistics(results, pairs)
    md = report.markdown(stats, list(results), ["comparison.png", "learning_curves.png"])
    head = md.split("## Figures")[0]
    assert "## Headline" in head and "higher is better for success_rate" in head
    assert "| formation_error (lower is better) | dqn-system: 1.02 | dqn-fair-baseline-system: 2.02 |" in head
    assert "| collision_events (lower is better) | dqn-baseline-system: 1.02 |" in head
    assert "| dqn-system vs dqn-fair-baseline-system | " in head and "-1 [" in head
    assert md.count("Smallest two-sided permutation p") == 1
    assert "[learning_curves.png](learning_curves.png)" in md and "success_wallclock" not in md


# ----------------------------------------------------------------------------- the device plan


def _arm_report(folder, arm: str, wall: float, times: list[float], steps=1000, robots=4, worlds=2, seeds=1):
    """A one-arm comparison.json as `eval.compare` writes it, with a timed curve."""
    os.makedirs(folder, exist_ok=True)
    rec = {"setting": "n4-k2-lam0.4", "runs": {arm: [{"seed": 0}] * seeds}, "arms": {arm: ARMS[arm]},
           "wall_s": wall, "device": "test device", "episodes": 8,
           "run_config": {"loop": {"steps": steps, "num_worlds": worlds, "num_seeds": seeds},
                          "scenario": {"num_robots": robots}},
           "curves": {arm: [{"env_steps": [0, steps], "time/wall_s": times}] * seeds}}
    with open(os.path.join(folder, "comparison.json"), "w") as f:
        json.dump(rec, f)


def test_plan_model_by_hand(tmp_path):
    _arm_report(tmp_path / "m" / "a", "dqn-system", 200.0, [50.0, 150.0])  # span 100 s over 8000 robot-steps
    _arm_report(tmp_path / "m" / "b", "controller", 80.0, [60.0, 61.0], steps=50)
    costs = P.measured_costs([str(tmp_path / "m")])
    c = costs["dqn"]
    assert c.fixed == pytest.approx(100.0) and c.per_step == pytest.approx(100.0 / 8000) and c.tail == 50.0
    exp = EXPERIMENTS["paper"]
    item = {"kind": "arm", "learner": "dqn", "steps": 10_000, "robots": 40}
    s, source = P.estimate(item, exp, costs)
    assert s == pytest.approx(100.0 + 100.0 / 8000 * 10_000 * 40 * exp.num_worlds * exp.num_seeds + P.ARM_PROCESS_S)
    assert source.startswith("measured")
    # a family never measured: the largest measured fixed cost, the DQN's per step scaled by its passes
    pqn = P.cost_of("pqn", costs, share=(0.5, "by hand"))
    assert pqn.source.startswith("assumed") and pqn.fixed == 100.0
    assert pqn.per_step == pytest.approx(c.per_step * (0.5 + 0.5 * P.UPDATE_PASSES["pqn"][0]))
    assert P.cost_of("tabular", costs, share=(0.5, "by hand")).per_step == pytest.approx(c.per_step)
    assert set(costs) == {"dqn", "controller"}  # keyed by arm family, not by learner
    assert P.cost_of("controller", costs).fixed == pytest.approx(79.0)  # 80 s less its 1 s span
    g, _ = P.estimate({"kind": "generalise", "learner": "dqn", "variations": ["a", "b"], "robots": 40}, exp, costs)
    assert g == pytest.approx(P.ARM_PROCESS_S + 2 * 50.0)


def test_plan_prices_a_generalisation_by_its_timed_variations(tmp_path):
    """A variation costs what timed generalisation reports measured for the family (fresh cells
    only: not the arm's own world, not reused); a family never timed takes the largest timed (or
    its own tail where that is larger), and with no timed report at all its tail."""
    d = tmp_path / "m" / "generalise-dqn-system"
    d.mkdir(parents=True)
    cells = {"trained": {"wall_s": 500.0}, "a": {"wall_s": 60.0}, "b": {"wall_s": 80.0},
             "c": {"wall_s": 0.1, "reused": True}, "d": {"error": "cannot"}}
    (d / "generalisation.json").write_text(json.dumps(
        {"setting": "n40-k5-lam0.6", "episodes": 64, "arms": {"dqn-system": {"variations": cells, "device": "GPU"}}}))
    timed = P.measured_generalise_costs([str(tmp_path / "m")])
    assert timed["dqn"][0] == pytest.approx(70.0) and "2 variation(s) on GPU" in timed["dqn"][1]
    costs = {"dqn": P.Cost(100.0, 1e-6, 50.0, "measured"), "pqn": P.Cost(40.0, 1e-6, 12.0, "measured"),
             "ippo": P.Cost(40.0, 1e-6, 90.0, "measured")}
    exp = EXPERIMENTS["paper"]
    item = {"kind": "generalise", "variations": ["a", "b", "c"], "robots": 40}
    dqn, source = P.estimate({**item, "learner": "dqn"}, exp, costs, variation=timed)
    assert dqn == pytest.approx(P.ARM_PROCESS_S + 3 * 70.0) and source.startswith("measured")
    pqn, source = P.estimate({**item, "learner": "pqn"}, exp, costs, variation=timed)
    assert pqn == pytest.approx(P.ARM_PROCESS_S + 3 * 70.0) and "largest measured variation (dqn)" in source
    assert P.estimate({**item, "learner": "ippo"}, exp, costs, variation=timed)[0] == pytest.approx(
        P.ARM_PROCESS_S + 3 * 90.0)
    assert P.estimate({**item, "learner": "pqn"}, exp, costs, variation={})[0] == pytest.approx(
        P.ARM_PROCESS_S + 3 * 12.0)
    # the plan prices its generalisation rows so: the timed report beside the committed measurements
    plan = P.make_plan("paper", 540, 1800, measured=P.MEASURED + (str(tmp_path / "m"),))
    assert plan["variation_costs"]["dqn"]["s"] == pytest.approx(70.0)
    row = next(i for c in plan["calls"] for i in c["items"] if i["kind"] == "generalise" and i["arm"] == "dqn-system")
    assert row["est_s"] == pytest.approx(P.ARM_PROCESS_S + len(row["variations"]) * 70.0, abs=0.1)


def test_plan_prices_a_fused_pair_from_its_measured_program(tmp_path):
    """A report of two programs of one process, each a system and its fair baseline sharing one
    timed curve: the program's fixed, per-step and tail seconds; the last program's tail runs to
    the end of the process's clock (`wall_s`), and in a merged report (no `wall_s`) it takes the
    others' tail; each arm of a pair is priced at half its program, and a family measured only in
    programs prices an arm alone as a program of one."""
    arms = ["pqn-system", "pqn-fair-baseline-system", "dqn-system", "dqn-fair-baseline-system"]
    # pqn's program starts 10 s after launch (points 30 and 130 s into it), dqn's at 180 s
    curve = lambda start, t: [{"env_steps": [0, 1000], "time/wall_s": t, "time/since_launch_s": [start + x for x in t]}]
    rec = {"setting": "n4-k2-lam0.4", "runs": {a: [{"seed": 0}] for a in arms}, "arms": {a: ARMS[a] for a in arms},
           "wall_s": 400.0, "device": "test device", "episodes": 8, "steps": {a: 1000 for a in arms},
           "run_config": {"loop": {"steps": 1000, "num_worlds": 2, "num_seeds": 1}, "scenario": {"num_robots": 4}},
           "curves": {a: curve(10.0, [30.0, 130.0]) if a.startswith("pqn") else curve(180.0, [20.0, 60.0])
                      for a in arms}}
    os.makedirs(tmp_path / "m" / "group")
    path = tmp_path / "m" / "group" / "comparison.json"
    path.write_text(json.dumps(rec))
    got = {m["learner"]: m for m in P.program_measurements(str(path))}
    assert sorted(got["pqn"]["arms"]) == sorted(arms[:2])
    assert got["pqn"]["fixed"] == 30.0 and got["pqn"]["per_step"] == pytest.approx(100.0 / (1000 * 4 * 2 * 1 * 2))
    assert got["pqn"]["tail"] == pytest.approx((170.0 - 130.0) / 2)
    assert got["dqn"]["tail"] == pytest.approx((400.0 - 180.0 - 60.0) / 2)  # to the process's end
    alone = P.arm_costs_from_programs(P.measured_program_costs([str(tmp_path / "m")]), {})
    assert alone["dqn"].fixed == pytest.approx(20.0 + 80.0) and alone["dqn"].per_step == got["dqn"]["per_step"]
    assert "program of one" in alone["dqn"].source
    assert set(P.arm_costs_from_programs(P.measured_program_costs([str(tmp_path / "m")]), {"dqn": None})) == {"pqn"}
    del rec["wall_s"]  # as a merged report: the last program takes the others' tail
    path.write_text(json.dumps(rec))
    assert {m["learner"]: m for m in P.program_measurements(str(path))}["dqn"]["tail"] is None
    costs = P.measured_program_costs([str(tmp_path / "m")])
    assert costs["dqn"].tail == pytest.approx(20.0) and "fused program" in costs["dqn"].source
    exp = EXPERIMENTS["paper"]
    item = {"kind": "arm", "family": "pqn", "learner": "pqn", "steps": 6000, "robots": 40, "program": "a + b"}
    s, _ = P.estimate(item, exp, {}, costs)
    size = 6000 * 40 * exp.num_worlds * exp.num_seeds
    assert s == pytest.approx((30.0 + P.ARM_PROCESS_S) / 2 + costs["pqn"].per_step * size + 20.0)
    # the paper's plan: every pair in one call, priced below the same arms one by one
    plan, alone = _plan(), _plan(fused=False)
    for c in plan["calls"]:
        programs = [i["program"] for i in c["items"] if i.get("program")]
        assert all(programs.count(x) == P.program_size(x) for x in programs)
    assert plan["est_total_s"] < alone["est_total_s"] and plan["program_costs"]


def _plan(**kw) -> dict:
    """The paper's plan under the command line's default job limit and GPU budget."""
    return P.make_plan("paper", **{"limit_s": compare.CompareArgs.job_limit,
                                   "budget_s": compare.CompareArgs.gpu_budget, **kw})


def test_paper_plan_covers_every_arm_once_in_priority_order_under_the_call_limit():
    plan = _plan()
    exp = EXPERIMENTS["paper"]
    items = [i for c in plan["calls"] for i in c["items"]]
    arms = [(i["setting"], i["arm"]) for i in items if i["kind"] == "arm"]
    assert len(arms) == len(set(arms))
    systems = [a for a in ARMS if a.endswith("system")] + ["controller"]
    learners_only = [a for a in ARMS if not a.endswith("system") and a != "controller"]
    settings = [P.tag(*s) for s in exp.settings]
    assert set(arms) == {(t, a) for t in settings for a in systems} | {(settings[0], a) for a in learners_only}
    bare = [a for a in systems if a.endswith("baseline-system") and "fair" not in a]
    fused = lambda i: i["arm"] not in bare or i.get("program")  # a baseline system fused with its fair pair
    order = [(settings.index(i["setting"]) if i["kind"] == "arm" and i["arm"] in systems and fused(i)
              else len(settings) if i["kind"] == "arm" and i["arm"] in bare else
              len(settings) + 1 if i["kind"] == "arm" else len(settings) + 2) for i in items]
    # tiers: 40/5, 30/3, 20/3 controller and fair pairs (with their baseline systems: one program); the
    # baseline systems that fuse with none; the learners alone; generalisation
    assert order == sorted(order)
    assert all(i["program"] for i in items if i["kind"] == "arm" and i["arm"] in bare)
    first = [i["arm"] for i in items if i["setting"] == settings[0] and i["kind"] == "arm"][:3]
    assert first == ["controller", "community-system", "fair-baseline-system"]  # the fair pair before its ablation
    for i in items:
        if i["kind"] == "arm" and i["arm"] != "controller":
            assert i["steps"] == STEPS[arm_family(i["arm"])]
    steps = {i["arm"]: i["steps"] for i in items}
    assert steps["qlambda-system"] == steps["community-system"] == steps["dqn-system"] == 10_000
    assert steps["pqn-system"] == steps["pqn-fair-baseline-system"] == agents.SPECS["pqn"].max_steps["pqn"]
    assert steps["ippo-system"] == steps["ippo-baseline-system"] == agents.SPECS["ippo"].max_steps["ippo"]
    assert items[[i["arm"] for i in items].index("controller")]["steps"] is None  # one chunk
    gen = [i for i in items if i["kind"] == "generalise"]
    assert {i["arm"] for i in gen} == {"controller"} | {a for a, _ in claim_pairs() if a.endswith("-system")}
    assert all(set(i["variations"]) == set(exp.generalise) for i in gen)
    for c in plan["calls"]:
        assert c["est_s"] <= compare.CompareArgs.job_limit or len(c["items"]) == 1
        own = P.CALL_S + P.INSTALL_S * (c["call"] == 1)
        assert c["est_s"] == pytest.approx(own + sum(i["est_s"] for i in c["items"]), abs=0.2)
    total = np.cumsum([c["est_s"] for c in plan["calls"]])
    assert [c["within_budget"] for c in plan["calls"]] == list(total <= compare.CompareArgs.gpu_budget + 1e-6)
    assert plan["est_total_s"] == pytest.approx(total[-1], abs=0.5)


def test_the_plan_groups_the_papers_arms_into_programs_as_the_comparison_trains_them(tmp_path):
    """At every setting of the paper's experiment, `plan.programs` groups the arms into programs
    as `pipeline.fused_groups` groups the run configs the comparison makes of them (with the
    options `docs/gpu_run.sh paper K` gives it: the experiment's seeds, worlds and episodes, each
    family's budget); each learner's system, fair baseline system and baseline system are one
    program of three; and the plan's items at the setting are whole programs of those groups,
    each arm's item naming its program. The two loops are apart on purpose: this keeps them
    alike."""
    exp = EXPERIMENTS["paper"]
    args, file_arms = compare._parse([
        "--num-seeds", str(exp.num_seeds), "--num-worlds", str(exp.num_worlds), "--episodes", str(exp.episodes),
        "--settings", *(P.setting_arg(*s) for s in exp.settings), "--arms", "paper", "--family-budgets",
        "--runs-dir", str(tmp_path / "runs"), "--out", str(tmp_path / "report")])
    plan = pipeline.make_plan(args, file_arms)
    as_sets = lambda groups: {frozenset(g) for g in groups}
    systems = {frozenset(names[2:]) for learns, names in family_names() if learns}
    items = [i for i in P._items(exp) if i["kind"] == "arm"]
    for s in exp.settings:
        runs = plan.settings[P.tag(*s)]
        assert set(runs) == set(ARMS)
        fused = as_sets(pipeline.fused_groups(runs))
        assert as_sets(P.programs(s, list(runs))) == fused
        assert {g for g in fused if len(g) == 3} == systems and len(systems) >= 1
        planned = {i["arm"]: set(i["program"].split(" ", 1)[1].split(" + ") if i["program"] else [i["arm"]])
                   for i in items if i["setting"] == P.tag(*s)}  # each arm the plan trains: its program's arms
        assert set(planned) == set().union(*(g for g in fused if g & set(planned)))  # whole programs
        assert all(planned[arm] == g for g in fused for arm in g & set(planned)), s


def test_plan_costs_every_learner_family_and_says_which_costs_are_measured():
    """The plan's cost table has a row per arm family it runs (the table's Q(lambda) apart from
    the table; PQN and IPPO), the committed device arms measured (the tables from their fused
    programs: none of their arms ran alone), the rest assumed and scaled by the update passes
    the learners declare."""
    h200 = (os.path.join(ROOT, "docs", "results", "gpu-h200-n40-k5-lam0.6", "arms"),)
    measured = _plan()["costs"]  # the committed reports of both devices
    assert {f for f, c in measured.items() if c["source"].startswith("measured")} == {
        "controller", "tabular", "dqn", "qlambda", "pqn", "ippo"}
    assert "program of one" in measured["tabular"]["source"]
    plan = _plan(measured=h200)  # the H200's alone: the rest assumed, as scaled below
    costs = plan["costs"]
    assert set(costs) == {"controller", "tabular", "qlambda", "dqn", "pqn", "ippo"}
    assert {f for f, c in costs.items() if c["source"].startswith("measured")} == {"controller", "dqn"}
    u, where = P.update_share()
    assert 0 < u < 1 and "bench_train_h100.json" in where
    dqn = costs["dqn"]["per_step"]
    assert costs["tabular"]["per_step"] == costs["qlambda"]["per_step"] == pytest.approx(dqn)
    assert costs["pqn"]["per_step"] == pytest.approx(dqn * (1 + u))  # 2 epochs
    assert costs["ippo"]["per_step"] == pytest.approx(dqn * (1 + 7 * u))  # 4 epochs x 2 trunks
    families = {i["family"] for c in plan["calls"] for i in c["items"]}
    assert families == set(costs)
    text = P.markdown(plan)
    for f in costs:
        assert f"| {f} | " in text
    assert "Assumed: a call's own start" in text and "is training" in text
    assert 0 < plan["est_training_s"] < plan["est_total_s"]


def test_plan_skips_what_is_done_and_the_merge_writes_measured_walls(tmp_path):
    plan = _plan()
    first = plan["calls"][0]["items"][0]
    runs = tmp_path / "runs"
    assert P.call_lines(plan, 1, str(runs))[0] == (f"arm {first['settings_arg']} {first['setting']} {first['arm']} "
                                                   f"{first['steps'] or '-'}")
    # its report, as docs/gpu_run.sh writes it: the item is done; another step count is not
    _arm_report(os.path.dirname(P.report_path(str(runs), first)), first["arm"], 90.0, [60.0, 61.0],
                steps=first["steps"] or 50, robots=first["robots"], worlds=EXPERIMENTS["paper"].num_worlds, seeds=10)
    rec_path = P.report_path(str(runs), first)
    rec = json.load(open(rec_path))
    rec["setting"], rec["episodes"] = first["setting"], 64
    json.dump(rec, open(rec_path, "w"))
    assert all(first["arm"] not in line.split() for line in P.call_lines(plan, 1, str(runs)))
    again = _plan(done=[str(runs / "reports")])
    assert [d["arm"] for d in again["done"]] == [first["arm"]]
    assert all(i["arm"] != first["arm"] or i["setting"] != first["setting"] or i["kind"] != "arm"
               for c in again["calls"] for i in c["items"])
    rec["episodes"] = 16
    json.dump(rec, open(rec_path, "w"))
    assert not _plan(done=[str(runs / "reports")])["done"]  # other episodes: not this plan's
    with pytest.raises(ValueError, match="call=0 is invalid"):
        P.call_lines(plan, 0, str(runs))
    walls = [{"call": "1", "kind": "arm", "setting": first["setting"], "arm": first["arm"], "rc": 0, "wall_s": 93.5},
             {"call": "1", "kind": "call", "setting": "-", "arm": "-", "rc": 0, "wall_s": 170.0}]
    m = P.with_measured(plan, walls)
    assert m["calls"][0]["items"][0]["measured_s"] == 93.5 and m["calls"][0]["items"][0]["status"] == "done"
    assert len(plan["calls"][0]["items"]) > 1 and m["calls"][0]["items"][1]["status"] == "not run"
    assert m["measured_total_s"] == 170.0 and m["calls_to_run"] == [c["call"] for c in plan["calls"]]
    text = P.markdown(m)
    assert "| 93.5 | done |" in text and "Measured: 170 s, the sum of the calls run" in text
    assert "calls still to run:" in text and "Incomplete" in P.missing_note(m)


# ----------------------------------------------------------------------------- merging reports


def test_merge_warns_about_an_arm_in_several_reports_and_keeps_the_one_with_more_seeds(tmp_path, capsys):
    src = os.path.join(ROOT, "docs", "results", "cpu-n20-k3-lam0.3-systems", "comparison.json")
    for name, drop in (("a", 0), ("b", 1)):
        os.makedirs(tmp_path / name)
        rec = json.load(open(src))
        rec["runs"] = {"controller": rec["runs"]["controller"], "dqn-system": rec["runs"]["dqn-system"][drop:]}
        rec["curves"] = {a: rec["curves"][a][:len(rec["runs"][a])] for a in rec["runs"]}
        json.dump(rec, open(tmp_path / name / "comparison.json", "w"))
    found = merge.merge_reports((str(tmp_path / "a"), str(tmp_path / "b")), str(tmp_path / "out"))
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(lines) == 2, err  # controller and dqn-system
    dqn = next(ln for ln in lines if " dqn-system " in ln)
    assert f"kept {tmp_path / 'a' / 'comparison.json'} (5 seeds)" in dqn and "more seeds" in dqn
    assert "the later one given" in next(ln for ln in lines if " controller " in ln)
    rec = json.loads((tmp_path / "out" / "comparison.json").read_text())
    assert len(rec["runs"]["dqn-system"]) == 5 and len(rec["merge_duplicates"]) == 2
    assert found["n20-k3-lam0.3"]["table"]["success_rate"]["dqn-system"]["n"] == 5
    assert "was in several reports" in (tmp_path / "out" / "comparison.md").read_text()
    # one report named twice (a folder given to --merge and --done, or one holding the other) is one report
    merge.merge_reports((str(tmp_path / "a"), str(tmp_path / "a") + "/", str(tmp_path / "a" / ".")),
                        str(tmp_path / "again"))
    assert "warning:" not in capsys.readouterr().err
    assert len(json.loads((tmp_path / "again" / "comparison.json").read_text())["runs"]["dqn-system"]) == 5


def test_merge_keeps_one_arm_at_two_budgets_as_two_rows_paired_only_at_equal_budgets(tmp_path):
    """Issue 34 item 1: an arm run at two budgets is two columns (ARM@STEPS), never one replacing
    the other; pairs are tested only at one budget; the claims take the longest; the Arms table
    names each one's steps, device, commit and whether it converged."""
    src = os.path.join(ROOT, "docs", "results", "cpu-n20-k3-lam0.3-systems", "comparison.json")
    for name, steps in (("short", 2000), ("long", 4000)):
        os.makedirs(tmp_path / name)
        rec = json.load(open(src))
        keep = ("dqn-system", "dqn-fair-baseline-system")
        rec["runs"] = {a: rec["runs"][a] for a in keep}
        rec["curves"] = {a: rec["curves"][a] for a in keep}
        rec["steps"] = {a: steps for a in keep}
        rec["run_config"]["loop"]["steps"] = steps
        rec.pop("devices", None), rec.pop("device", None)
        json.dump(rec, open(tmp_path / name / "comparison.json", "w"))
        json.dump({"device": f"card {name}", "commit": f"c{steps}"}, open(tmp_path / name / "provenance.json", "w"))
    found = merge.merge_reports((str(tmp_path / "short"), str(tmp_path / "long")), str(tmp_path / "out"))
    st = found["n20-k3-lam0.3"]
    assert set(st["table"]["success_rate"]) == {"dqn-system@2000", "dqn-system@4000", "dqn-fair-baseline-system@2000",
                                                "dqn-fair-baseline-system@4000"}
    assert set(st["p_floor"]) == {"dqn-system@2000 vs dqn-fair-baseline-system@2000",
                                  "dqn-system@4000 vs dqn-fair-baseline-system@4000"}
    rows = statistics.claims({"n20-k3-lam0.3": st}, CLAIMS, claim_pairs())
    assert {(r["aware"], r["base"]) for r in rows} == {("dqn-system@4000", "dqn-fair-baseline-system@4000")}
    md = (tmp_path / "out" / "comparison.md").read_text()
    table = md.split("## Arms")[1].split("## Figures")[0]
    spread = st["table"]["spread_last20_success"]
    for arm, steps in (("dqn-system@2000", 2000), ("dqn-fair-baseline-system@4000", 4000)):
        line = next(ln for ln in table.splitlines() if ln.startswith(f"| {arm} |"))
        flag = "**not converged**" if spread[arm]["mean"] > report.CONVERGED_SPREAD else "| yes |"
        assert f"| {steps} | budget ({steps}; no stop rule recorded) | 64 | card " in line and f"c{steps}" in line
        assert flag in line
    assert any(spread[a]["mean"] > report.CONVERGED_SPREAD for a in spread)  # the flag is exercised


def test_merge_takes_the_wall_clock_of_an_old_one_arm_report_from_its_curve(tmp_path):
    arms = os.path.join(ROOT, "docs", "results", "gpu-h200-n40-k5-lam0.6", "arms")
    for arm in ("controller", "dqn-system"):
        shutil.copytree(os.path.join(arms, arm), tmp_path / "in" / arm)
    merge.merge_reports((str(tmp_path / "in"),), str(tmp_path / "out"))
    rec = json.loads((tmp_path / "out" / "comparison.json").read_text())
    t = rec["curves"]["dqn-system"][3]["time/wall_s"]
    assert len(t) == len(rec["curves"]["dqn-system"][3]["env_steps"]) and t == sorted(t) and t[0] > 0
    assert (tmp_path / "out" / "success_wallclock.png").stat().st_size > 1000
    assert "[success_wallclock.png](success_wallclock.png)" in (tmp_path / "out" / "comparison.md").read_text()


# ----------------------------------------------------------------------------- figures


def _recording(monkeypatch, name):
    calls = []
    real = getattr(matplotlib.axes.Axes, name)

    def record(ax, *a, **k):
        calls.append((ax, a, k))
        return real(ax, *a, **k)

    monkeypatch.setattr(matplotlib.axes.Axes, name, record)
    return calls


def test_a_fixed_policy_is_a_reference_line_across_the_learning_curves(tmp_path, monkeypatch):
    curve = lambda steps, v: {"env_steps": steps, **{f"eval/{m}": [v] * len(steps) for m in M.names("curve")},
                              "time/since_launch_s": [10.0 + s / 100 for s in steps]}
    results = {"controller": [{"curve": curve([0, 50], 0.9)}] * 2,
               "dqn-system": [{"curve": curve([0, 500, 1000], 0.5)}] * 2}
    lines = _recording(monkeypatch, "axhline")
    plots = _recording(monkeypatch, "plot")
    figures.comparison_curves(results, str(tmp_path / "c.png"), fixed={"controller"})
    assert len(lines) == len(M.names("curve_panels")) and all(a[0] == pytest.approx(0.9) for _, a, _ in lines)
    assert all(list(a[0]) == [0, 500, 1000] for _, a, _ in plots)  # only the learner is a curve
    lines.clear(), plots.clear()
    assert figures.success_against_wallclock(results, str(tmp_path / "w.png"), fixed={"controller"})
    assert len(lines) == 1 and list(plots[0][1][0]) == pytest.approx([10.0, 15.0, 20.0])
    assert not figures.success_against_wallclock({"dqn-system": [{"curve": {"env_steps": [0, 1]}}]},
                                                 str(tmp_path / "none.png"))
    assert not (tmp_path / "none.png").exists()


def _texts(fig) -> str:
    """Every text of a figure: its suptitle and texts, its axes' titles, labels and legends."""
    out = [t.get_text() for t in fig.texts] + ([fig._suptitle.get_text()] if fig._suptitle else [])
    for ax in fig.axes:
        out += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
        if ax.get_legend():
            out += [t.get_text() for t in ax.get_legend().get_texts()]
    return "\n".join(out)


def test_learning_curves_name_their_episodes_apart_from_the_tables(tmp_path, monkeypatch):
    """Issue 37 item 7: the controller's line (0.5) and the curves' ends disagreed with the same
    report's table (0.875) with nothing saying why: the curves are training's evaluations
    (loop.eval_episodes), the table the held-out episodes (--episodes)."""
    curve = lambda steps, v: {"env_steps": steps, **{f"eval/{m}": [v] * len(steps) for m in M.names("curve")}}
    results = {"controller": [{**_seeds(0.875, 1)[0], "curve": curve([0, 50], 0.5)}] * 2,
               "dqn-system": [{**_seeds(0.7, 1)[0], "curve": curve([0, 500, 1000], 0.25)}] * 2}
    record = {"episodes": 16, "run_config": {"loop": {"eval_episodes": 4}},
              "arms": {"controller": ARMS["controller"], "dqn-system": ARMS["dqn-system"]}}
    drawn = []
    real = figures.curves_figure
    monkeypatch.setattr(figures, "curves_figure", lambda *a, **k: drawn.append(real(*a, **k)) or drawn[-1])
    stats = report.write_report(str(tmp_path), "", record, results, [])
    text = _texts(drawn[0])
    assert "loop.eval_episodes: 4 episodes per seed" in text and "--episodes: 16 episodes per seed" in text
    assert "during training" in text and "held-out evaluation after training" in text
    assert stats["table"]["success_rate"]["controller"]["mean"] == pytest.approx(0.875)
    line = [t for t in drawn[0].axes[0].get_legend().get_texts() if t.get_text().startswith("controller")]
    assert line[0].get_text() == "controller (fixed policy: 0.5 during training; table 0.875)"
    assert report.curve_episodes({"arms": {"a": {"loop.eval_episodes": 8}, "b": {}}}, ["a", "b"]) == \
        {"a": 8, "b": None}
    assert "episodes per seed: 8 (a), 4 (b)" in figures.curve_sources({"a": 8, "b": 4}, None)[1]
    assert "not recorded" in figures.curve_sources({"a": None}, None)[1]


def test_each_arm_of_success_against_wallclock_starts_at_its_own_training(tmp_path, monkeypatch):
    """A comparison trains its arms one after another in one process: since_launch grew across
    them, so the arm that ran second was drawn as if it had cost the first arm's time too."""
    def curve(before):  # the same arm's evaluations, after `before` s of the arms that ran first
        wall = [5.0, 10.0, 15.0]
        return {"env_steps": [0, 500, 1000], "eval/success_rate": [0.0, 0.5, 1.0], "time/wall_s": wall,
                "time/since_launch_s": [before + 2.0 + w for w in wall]}
    results = {"first": [{"curve": curve(0.0)}] * 2, "second": [{"curve": curve(100.0)}] * 2}
    plots = _recording(monkeypatch, "plot")
    labels = _recording(monkeypatch, "set_xlabel")
    assert figures.success_against_wallclock(results, str(tmp_path / "w.png"))
    assert [list(a[0]) for _, a, _ in plots] == [[5.0, 10.0, 15.0]] * 2
    assert "each arm's own training began" in labels[0][1][0]


def test_a_runs_learning_curve_shows_its_greedy_evaluations(tmp_path, monkeypatch):
    result = {"agent": "dqn",
              "greedy_curves": {"0": {"env_steps": [0, 100, 200], "eval/success_rate": [0.0, 0.5, 1.0]}},
              "learning_curves": {"0": {"env_steps": [50, 100, 150, 200], "episode_return": [-3.0, -1.0, None, 2.0]}}}
    plots = _recording(monkeypatch, "plot")
    figures.learning_curve(result, str(tmp_path / "lc.png"))
    (ax0, a0, _), (ax1, a1, _) = plots
    assert list(a0[1]) == [0.0, 0.5, 1.0] and "greedy success" in ax0.get_ylabel()
    assert list(a1[0]) == [50, 100, 200] and "training" in ax1.get_ylabel()
    assert (tmp_path / "lc.png").stat().st_size > 1000


def test_episode_gif_is_larger_with_goals_and_a_legend_and_cooperation_labels_both_axes(small, tmp_path, monkeypatch):
    """Issue 31 item 12: the GIF was 240 x 240 with no goals and no legend; the right panel of
    cooperation.png had no y-label."""
    n, t = small.env.scenario.num_robots, 12
    rng = np.random.default_rng(0)
    first = {"pos": rng.uniform(2, 8, (1, n, 2))}
    traj = {"pos": rng.uniform(2, 8, (t, 1, n, 2)), "running": np.ones((t, 2), bool),
            "metrics": {k: rng.uniform(0, 1, (t, 2))
                        for k in ("env/formation_error", "env/conflicts", "env/collisions")}}
    final = {"task_labels": np.arange(n)[None] % 2, "goal": rng.uniform(2, 8, (1, n, 2))}
    scatters = _recording(monkeypatch, "scatter")
    legends = _recording(monkeypatch, "legend")
    figures.episode_animation(small.env, first, traj, final, str(tmp_path / "e.gif"), every=4)
    assert Image.open(tmp_path / "e.gif").size == (480, 480)
    goals = [a for _, a, k in scatters if k.get("marker") == "x" and len(a[0]) == n]  # the legend's are empty
    assert goals and np.allclose(np.stack(goals[0][:2], -1), final["goal"][0])
    labels = [h.get_label() for _, _, k in legends for h in k.get("handles", ())]
    assert "community 0" in labels and "community 1" in labels and "goals" in labels
    labels_y = _recording(monkeypatch, "set_ylabel")
    figures.cooperation_figure(small.env, traj, str(tmp_path / "c.png"))
    assert len({id(ax) for ax, _, _ in labels_y}) == 2 and all(a[0] for _, a, _ in labels_y)


def test_cooperations_right_label_keeps_out_of_the_left_panel():
    """Issue 37 item 11: the right panel's y label ran into the left panel."""
    t, rng = 12, np.random.default_rng(0)
    env = types.SimpleNamespace(scenario=types.SimpleNamespace(decision_dt=0.1))
    traj = {"running": np.ones((t, 2), bool),
            "metrics": {k: rng.uniform(0, s, (t, 2)) for k, s in (("env/formation_error", 10.0),
                                                                   ("env/conflicts", 1000.0), ("env/collisions", 1.0))}}
    fig = figures._cooperation(env, traj)
    fig.draw_without_rendering()
    r = fig.canvas.get_renderer()
    label = fig.axes[1].yaxis.label.get_window_extent(r)
    assert label.width > 0 and not label.overlaps(fig.axes[0].get_tightbbox(r))
    matplotlib.pyplot.close(fig)


def test_a_runs_learning_curve_says_it_is_trainings_when_evaluated_on_another_world(tmp_path, monkeypatch):
    """Issue 37 item 11: an evaluation on another scenario drew the training's curve unmarked."""
    note = "learning curves: the training's, on formation (4 robots, 2 communities), not of this evaluation's world"
    result = {"agent": "dqn", "curves_note": note,
              "greedy_curves": {"0": {"env_steps": [0, 100], "eval/success_rate": [0.0, 0.5]}}}
    titles = []
    real = matplotlib.figure.Figure.suptitle
    monkeypatch.setattr(matplotlib.figure.Figure, "suptitle", lambda f, t, **k: titles.append(t) or real(f, t, **k))
    figures.learning_curve(result, str(tmp_path / "lc.png"))
    figures.learning_curve({**result, "curves_note": None}, str(tmp_path / "same.png"))
    assert note in titles[0] and titles[1] == "Learning curve (dqn)"


FAKE_ARM = r'''
"""Stands in for `python -m eval.compare` on one arm or one generalisation: writes the report
docs/gpu_run.sh expects, of the plan's seeds, worlds, steps and episodes."""
import json, os, sys
from commq_mjx.experiment.arms import arm_steps
a = sys.argv[3:]  # after -m eval.compare
get = lambda k, d=None: a[a.index(k) + 1] if k in a else d
n, k, lam = get("--settings").split(",")
tag, arm, steps, out = f"n{n}-k{k}-lam{float(lam):g}", get("--arms"), int(get("--steps", 50)), get("--out")
names = a[a.index("--arms") + 1:]
names = names[:next((i for i, x in enumerate(names) if x.startswith("--")), len(names))]
os.makedirs(out, exist_ok=True)
if "--family-budgets" in a:  # the arms of one setting in one process, each at its family's budget
    steps = {x: 50 if x == "controller" else arm_steps(x) for x in names}
    loop = {"num_worlds": int(get("--num-worlds")), "steps": max(steps.values())}
    rec = {"setting": tag, "runs": {x: [{"seed": s} for s in range(10)] for x in names}, "steps": steps,
           "episodes": 64, "run_config": {"loop": loop}}
    json.dump(rec, open(os.path.join(out, "comparison.json"), "w"))
    print("fake", *names, tag)
    sys.exit(0)
if "--generalise" in a:
    rec = {"setting": tag, "arms": {arm: {"variations": {"trained": {}, "dense": {}, "formation": {}, "n30-k3": {},
                                                         "n60-k6": {}, "detected": {}}}}}
    name = "generalisation.json"
else:
    rec = {"setting": tag, "runs": {arm: [{"seed": s} for s in range(10)]}, "steps": {arm: steps}, "episodes": 64,
           "run_config": {"loop": {"num_worlds": int(get("--num-worlds")), "steps": steps}}}
    name = "comparison.json"
json.dump(rec, open(os.path.join(out, name), "w"))
print("fake", arm, tag)
'''


def test_gpu_run_paper_call_runs_its_items_records_walls_archives_and_skips_what_is_done(tmp_path):
    """docs/gpu_run.sh paper K on a stand-in for the arms' eval.compare (the plan itself is the
    real one): the call's arms of each setting in one process at their family's budgets, each
    generalisation alone, a wall-time row per process and one for the call, the archive copied
    out; run again, the call finds nothing left to do."""
    work = tmp_path / "work"
    work.mkdir()
    for name in ("commq_mjx", "eval", "docs"):
        (work / name).symlink_to(os.path.join(ROOT, name))
    fake = tmp_path / "fake_arm.py"
    fake.write_text(FAKE_ARM)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "python").write_text(f'#!/usr/bin/env bash\ncase " $* " in *" --plan "*) exec {sys.executable} "$@";; '
                                    f'esac\nexec {sys.executable} {fake} "$@"\n')
    (bin_dir / "python").chmod(0o755)
    home, out, whl = tmp_path / "home", tmp_path / "out", tmp_path / "whl"
    for d in (home / "site", out, whl):
        d.mkdir(parents=True)
    stamp = subprocess.run(f"ls {whl}/*.whl 2>/dev/null | xargs -n1 basename 2>/dev/null | sort | md5sum "
                           "| cut -d' ' -f1", shell=True, capture_output=True, text=True).stdout.strip()
    (home / "site" / ".wheels").write_text(stamp + "\n")  # the wheels count as installed
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "HOME": str(home), "OUT": str(out),
           "WHL": str(whl), "JAX_PLATFORMS": "cpu"}
    run = lambda: subprocess.run(["bash", os.path.join(ROOT, "docs", "gpu_run.sh"), "paper", "1"], cwd=work, env=env,
                                 capture_output=True, text=True, timeout=600)
    p = run()
    assert p.returncode == 0, p.stdout + p.stderr
    items = _plan()["calls"][0]["items"]
    assert f"call 1: {len(items)} item(s) to run" in p.stdout
    walls = P.read_walls(str(work / "runs" / "gpu" / "logs" / "walls.jsonl"))
    arms = [i for i in items if i["kind"] == "arm"]
    settings = list(dict.fromkeys(i["setting"] for i in arms))
    assert [(w["kind"], w["arm"]) for w in walls] == (
        [("group", " ".join(i["arm"] for i in arms if i["setting"] == t)) for t in settings]
        + [("generalise", i["arm"]) for i in items if i["kind"] == "generalise"] + [("call", "-")])
    assert all(w["rc"] == 0 and w["wall_s"] >= 0 for w in walls)
    index = P.index_reports([str(work / "runs" / "gpu" / "reports")])
    for i in arms:
        (path, held), = index[("arm", i["setting"], i["arm"])]
        assert path.endswith(os.path.join(i["setting"], "call-1", "comparison.json"))
        assert held["steps"] == (i["steps"] or 50)
    m = P.with_measured(_plan(), walls)
    first = m["calls"][0]["items"][0]
    assert first["status"] == "done" and first["measured_with"] == len([i for i in arms if i["setting"] == settings[0]])
    assert (out / "results-call-1.tgz").stat().st_size > 0
    assert (work / "runs" / "gpu" / "report" / "plan.md").exists()
    again = run()
    assert again.returncode == 0 and "call 1: 0 item(s) to run" in again.stdout, again.stdout + again.stderr


@pytest.mark.parametrize("argv", [[], ["nope"], ["paper"], ["paper", "0"], ["paper", "x"]])
def test_gpu_run_refuses_a_bad_step_before_it_installs_or_writes(tmp_path, argv):
    """A step the script does not have, or `paper` without a call number, is one line and exit
    status 2, with nothing installed, written to $OUT or made under runs/."""
    out = tmp_path / "out"
    out.mkdir()
    p = subprocess.run(["bash", os.path.join(ROOT, "docs", "gpu_run.sh"), *argv], cwd=tmp_path, capture_output=True,
                       text=True, env={**os.environ, "OUT": str(out), "HOME": str(tmp_path / "home")}, timeout=60)
    assert p.returncode == 2 and p.stderr.startswith("error: ") and len(p.stderr.splitlines()) == 1, p.stderr
    assert sorted(os.listdir(tmp_path)) == ["out"] and os.listdir(out) == []


def test_the_plan_packs_under_the_job_limit_it_is_given_and_refuses_a_bad_one(tmp_path):
    """A cluster's job time limit and a GPU budget are options of the plan, not constants."""
    short, long = _plan(limit_s=540), _plan(limit_s=3600, budget_s=7200)
    assert len(long["calls"]) < len(short["calls"])
    assert all(c["est_s"] <= 3600 for c in long["calls"] if len(c["items"]) > 1)
    with pytest.raises(ValueError, match=r"job_limit=0.0 is invalid: allowed seconds > 0"):
        compare._parse(["--plan", "paper", "--job-limit", "0", "--runs-dir", str(tmp_path)])
    with pytest.raises(ValueError, match=r"gpu_budget=-1 is invalid: allowed seconds > 0"):
        _plan(budget_s=-1)
    # the library holds no default of either: the command line gives them
    params = inspect.signature(P.make_plan).parameters
    assert all(params[k].default is inspect.Parameter.empty for k in ("limit_s", "budget_s"))
    assert not [n for n in vars(P) if re.search(r"LIMIT|BUDGET", n)]


def test_the_plan_speaks_of_gpu_jobs_not_of_how_machines_are_lent():
    """Issue 37 item 1: the plan is read by a user with a GPU or a cluster."""
    text = P.markdown(_plan())
    assert "# GPU plan: paper" in text and "--job-limit" in text and "--gpu-budget" in text
    for word in ("lent", "session", "device tool", "carried wheels", "device time"):
        assert word not in text, word


def test_comparison_bars_have_labels_units_and_no_band_around_zero(tmp_path, monkeypatch):
    """Issue 37 item 11: each panel is titled by the metric's label and direction, its y axis says
    what and in which unit, and a metric at 0 for every arm is drawn from 0, not as +-0.04."""
    titles, ylabels, ylims = (_recording(monkeypatch, n) for n in ("set_title", "set_ylabel", "set_ylim"))
    results = {a: [{m: (0.0 if m == "collision_events" else 0.5 + 0.1 * k) for m in statistics.METRICS}
                   for k in range(3)] for a in ("controller", "pqn-system")}
    stats = statistics.statistics(results, [])
    figures.comparison_bars(stats, list(results), str(tmp_path / "comparison.png"))
    shown = M.shown_in("bars")
    assert [a[0] for _, a, _ in titles] == [m.label + (" (higher is better)" if m.higher_is_better else
                                                       " (lower is better)") for m in shown]
    assert len(ylabels) == len(shown) and all(a[0].startswith("mean over seeds") for _, a, _ in ylabels)
    formation = next(a[0] for (_, a, _), m in zip(ylabels, shown) if m.name == "formation_error")
    assert formation == "mean over seeds, m"
    assert [a for _, a, _ in ylims if len(a) == 2] == [(0.0, 1.0)]  # collision events alone: 0 for both arms


def test_budget_pairs_pair_a_fixed_policy_with_every_budget_and_claims_find_a_budget_on_either_side():
    names = {("community-system", 5000): "community-system@5000", ("community-system", 2000): "community-system@2000",
             ("controller", 100): "controller", ("fair-baseline-system", 5000): "fair-baseline-system"}
    pairs = [("community-system", "controller"), ("community-system", "fair-baseline-system")]
    assert merge.budget_pairs(pairs, names, fixed={"controller"}) == (
        ("community-system@5000", "controller"), ("community-system@2000", "controller"),
        ("community-system@5000", "fair-baseline-system"))
    assert merge.budget_pairs(pairs[:1], names) == ()  # a learner pairs only at an equal budget
    st = {"p_floor": {"community-system vs fair-baseline-system@2000": 0.1,
                      "community-system vs fair-baseline-system@5000": 0.1}}
    assert statistics._longest_budget(st, "community-system", "fair-baseline-system") == (
        "community-system", "fair-baseline-system@5000")


def test_bench_worlds_reads_the_committed_sweep_and_picks_the_cheapest_size_of_the_same_success():
    """`bench worlds --read`: each size's solution counted anew where it stays solved, and the
    fewest whole-run seconds within tol of the largest size's plateau (512 of the H100 sweep)."""
    import glob

    from commq_mjx.benchmarks import worlds

    paths = tuple(sorted(glob.glob(os.path.join(ROOT, "docs", "bench", "worlds_h100", "solution_pqn_system_w*.json"))))
    rows = worlds._rows_from(paths, 0.95)
    assert [r["batch"] for r in rows] == [128, 256, 512, 1024]
    for r in rows:
        after = r["curve_success"][r["curve_steps"].index(r["at_step"]):]
        assert r["at_step"] >= r["first_touch_step"] and min(after) >= 0.95
    assert worlds.cheapest(rows, 0.01)["batch"] == 512
    assert worlds.cheapest(rows, 0.02)["batch"] == 128  # a looser tolerance takes the cheapest run
    assert worlds.cheapest(rows, 0.0)["batch"] == 1024


def test_merged_generalisation_names_its_episodes_and_says_when_reports_disagree(tmp_path):
    """A merged generalisation.md gives the episodes per seed of its reports ("None" before the
    fix), and reports of one setting that name different counts give each count once."""
    def write(name, episodes):
        d = tmp_path / name
        d.mkdir()
        cell = {"per_seed": [{"success_rate": 0.9, "formation_error": 2.0},
                             {"success_rate": 1.0, "formation_error": 2.2}]}
        (d / "generalisation.json").write_text(json.dumps(
            {"setting": "n4-k2-lam0.5", "episodes": episodes, "eval_seed": 7, "variations": {"trained": {}},
             "arms": {f"arm-{name}": {"variations": {"trained": cell}}}}))
        return str(d)
    folders = [write("a", 64), write("b", 32), write("c", 32)]
    _, alone = merge._read_reports(tuple(folders[:1]))
    assert alone["n4-k2-lam0.5"]["episodes"] == 64 and alone["n4-k2-lam0.5"]["eval_seed"] == 7
    _, mixed = merge._read_reports(tuple(folders))
    assert mixed["n4-k2-lam0.5"]["episodes"] == "64 or 32"
    report.write_generalisation(str(tmp_path / "out"), alone)
    assert "; 64 episodes per seed." in (tmp_path / "out" / "generalisation.md").read_text()
