"""A whole experiment as GPU jobs (`python -m eval.compare --plan paper`): every (setting,
arm) with its steps and estimated seconds, the generalisation evaluations, packed in priority
order into calls (jobs) under a job time limit; the measured wall time of each call beside
the estimate once they ran (`--merge ... --walls`). `docs/gpu_run.sh paper K` runs call K.

The estimate is a stated model fitted to measured arms (comparison.json reports of one arm,
each with its wall time and a greedy curve with the wall clock at each point, e.g. the committed
docs/results/gpu-h200-n40-k5-lam0.6/arms):

    arm seconds = fixed(family) + per_step(family) x steps x robots x worlds x seeds + ARM_PROCESS_S
    generalisation seconds = ARM_PROCESS_S + variations x variation(family)
    call seconds = CALL_S + its items (+ INSTALL_S for the first call, on a fresh machine)

A learner's system, its fair baseline and its baseline system (and its learner-only pair) train
as one program (`driver.train_arms`; `programs` groups them by `driver.fusable`, as the comparison
does), and the plan prices them so where a fused program of the family was measured (a report of
several arms, each program's arms sharing one timed curve):

    program seconds = fixed_p(family) + per_step_p(family) x steps x robots x worlds x seeds x m
                      + m x tail_p(family) + ARM_PROCESS_S

for a program of m arms, 1/m of it on each of its items (which go into one call); fixed_p is the program's
start to its first curve point (compilation and the step-0 evaluation), per_step_p its training
span per arm-robot-world-seed step, tail_p each arm's part after the last point (its held-out
evaluation), read from where the next program of the report began. A family with no measured
program is priced arm by arm (the program shares one compilation; its baseline-system lane also
runs the formation term and the exchange that its arm alone skips, so this is not a strict upper
bound).

fixed: the arm's wall time less its training span (the curve's first to last point): process
set-up, compilation, the first greedy evaluation, the final evaluation and the report; tail: the
part after the last curve point (the final evaluation of 64 episodes per seed and the report),
which one more evaluation costs. per_step: the training span (greedy evaluations during training
included) per robot-world-seed step, i.e. linear in robots, worlds and seeds. Costs are per arm
family (`arms.arm_family`: tabular, qlambda, dqn, pqn, ippo, controller), so the table's
Q(lambda) over rollouts is not taken for the table of Formula 3. variation: one held-out world
of a generalisation (its evaluation program compiled for the world's own shapes, then run), the
mean of the timed ones (`costs.measured_generalise_costs`); a family never timed takes the larger
of the largest timed and its tail, or its tail where none was (an underestimate: the tail compiles
nothing new).

A family with no measured arm is assumed (and marked so): fixed and tail the largest measured;
per_step the largest measured learner's (the DQN's) times (1 - u) + u x passes, where u is the
share of the DQN's training step its update takes (measured by `bench train`,
docs/bench_train_h100.json) and passes how many times the family's update goes over each
transition through a network, relative to the DQN's one gradient step per transition
(`UPDATE_PASSES`, from the learners' declared epochs). The tabular families take the DQN's
per-step cost unchanged: an upper bound, the same benchmark ran the tabular training step faster
than the DQN's (docs/BENCHMARKS.md, "Training throughput").
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from typing import Optional

from commq_mjx import agents
from commq_mjx.checkpoint import write_text_atomic
from commq_mjx.experiment.arms import ARMS, EXPERIMENTS, Experiment, arm_family, arm_steps, family_names
from commq_mjx.experiment.costs import (  # noqa: F401  (plan.*: the model the plan prices with)
    ARM_PROCESS_S,
    ASSUMED,
    CALL_S,
    INSTALL_S,
    MEASURED,
    ROOT,
    UPDATE_PASSES,
    Cost,
    arm_costs_from_programs,
    cost_of,
    measured_costs,
    measured_generalise_costs,
    measured_program_costs,
    program_measurements,
    update_share,
)


def tag(n: int, k: int, lam: float) -> str:
    return f"n{n}-k{k}-lam{lam:g}"


def setting_arg(n: int, k: int, lam: float) -> str:
    return f"{n},{k},{lam:g}"


def _items(exp: Experiment) -> list[dict]:
    """Every (setting, arm) and generalisation evaluation in priority order: per setting the
    fixed policy and each learner's fair system pair (the claims read them) in one program with
    the system arms that fuse with them (its baseline system); then the system arms that fuse
    with neither; then the learner-only arms where the experiment runs them; then the
    generalisation of one setting's system arms."""
    families = family_names()
    fixed = [names[0] for learns, names in families if not learns]
    learning = [names for learns, names in families if learns]
    items = []

    def arm(setting, name, pair=None):
        over = ARMS[name]
        learner = over.get("learner.name")
        learns = learner not in agents.SPECS or agents.learns(learner)
        items.append({"kind": "arm", "setting": tag(*setting), "settings_arg": setting_arg(*setting), "arm": name,
                      "learner": learner, "family": arm_family(name), "steps": arm_steps(name) if learns else None,
                      "robots": setting[0], "program": program_name(tag(*setting), pair) if pair else None})

    # tiers: 1-2 every setting's controller and each learner's system with its fair baseline (one
    # program, with every other system arm that fuses with them: the baseline system), hardest
    # setting first; 3 the baseline systems that fuse with neither, the learner-only pairs and the
    # generalisation
    later = []
    for setting in exp.settings:
        for name in fixed:
            arm(setting, name)
        for names in learning:
            groups = programs(setting, names[2:])
            first = next(g for g in groups if names[2] in g)
            for name in first:
                arm(setting, name, first)
            later += [(setting, g) for g in groups if g is not first]
    for setting, group in later:
        for name in group:
            arm(setting, name, group)
    for setting in exp.learner_only_at:
        for names in learning:
            for group in programs(setting, names[:2]):
                for name in group:
                    arm(setting, name, group)
    if exp.generalise_from is not None:
        s = exp.generalise_from
        for name in fixed + [names[2] for names in learning]:
            learner = ARMS[name].get("learner.name")
            learns = learner not in agents.SPECS or agents.learns(learner)
            items.append({"kind": "generalise", "setting": tag(*s), "settings_arg": setting_arg(*s), "arm": name,
                          "learner": learner, "family": arm_family(name), "steps": arm_steps(name) if learns else None,
                          "variations": list(exp.generalise), "robots": s[0]})
    return items


def program_name(setting_tag: str, arms) -> str | None:
    """An item's program: its setting and its arms (None for an arm that trains alone)."""
    return f"{setting_tag} {' + '.join(arms)}" if len(arms) > 1 else None


def program_size(program: str) -> int:
    """The arms of a program named by `program_name`."""
    return program.count(" + ") + 1


def programs(setting: tuple[int, int, float], names: list[str]) -> list[list[str]]:
    """`names` of one setting in the groups the comparison trains as one program: by
    `driver.fusable` on their run configs at the setting and the family's budget, as
    `pipeline.fused_groups` groups them (a fixed policy alone)."""
    from commq_mjx.config import RunConfig, apply_overrides
    from commq_mjx.driver import fusable

    n, k, lam = setting
    base = RunConfig().replace(**{"scenario.num_robots": n, "scenario.num_communities": k, "community.lam": lam})
    runs = {a: apply_overrides(base, {**ARMS[a], "loop.steps": arm_steps(a)}) for a in names}
    groups: list[list[str]] = []
    for a, run in runs.items():
        learns = agents.learns(run.learner.name)
        home = next((g for g in groups if learns and fusable(runs[g[0]], run)), None)
        if home is None:
            groups.append([a])
        else:
            home.append(a)
    return groups


def variation_cost(family: str, costs: dict[str, Cost], variation: dict[str, tuple[float, str]]) -> tuple[float, str]:
    """(seconds, source) of one held-out variation of the family's arm: measured where a timed
    generalisation report of the family is (`measured_generalise_costs`); else the larger of the
    largest measured of any family and the family's tail, or where none was timed the tail (its own
    evaluation, whose shapes are compiled already: an underestimate)."""
    if family in variation:
        return variation[family]
    tail = cost_of(family, costs).tail
    if variation:
        other, (s, _) = max(variation.items(), key=lambda kv: kv[1][0])
        if s >= tail:
            return s, f"assumed: no timed generalisation of this family; the largest measured variation ({other})"
        return tail, "assumed: no timed generalisation of this family; its tail, above every measured variation"
    return tail, "assumed: no timed generalisation; the family's tail (an underestimate: no new shapes compiled)"


def estimate(item: dict, exp: Experiment, costs: dict[str, Cost],
             programs: dict[str, Cost] | None = None,
             variation: dict[str, tuple[float, str]] | None = None) -> tuple[float, str]:
    """(seconds, the source of the costs) of one item, by the model in this module's docstring:
    an arm of a fused program of m arms whose family has a measured program takes 1/m of the
    program's own cost, and its own steps and tail; a generalisation its variations' measured cost."""
    family = item.get("family") or item["learner"]
    size = (item.get("steps") or 0) * item["robots"] * exp.num_worlds * exp.num_seeds
    p = (programs or {}).get(family)
    if item["kind"] == "arm" and item.get("program") and p is not None:
        return (p.fixed + ARM_PROCESS_S) / program_size(item["program"]) + p.per_step * size + p.tail, p.source
    c = cost_of(family, costs)
    if item["kind"] == "generalise":
        v, source = variation_cost(family, costs, variation or {})
        return ARM_PROCESS_S + len(item["variations"]) * v, source
    return c.fixed + c.per_step * size + ARM_PROCESS_S, c.source


def make_plan(name: str, limit_s: float, budget_s: float, measured=MEASURED, done=(), fused: bool = True) -> dict:
    """The experiment `name` (`arms.EXPERIMENTS`) as GPU jobs: its items in priority order,
    each with its estimate, packed greedily (in that order) into calls whose estimate stays
    under `limit_s` (the most seconds one job may run: a cluster's job time limit, a device's
    per-command limit); the calls whose running total fits `budget_s` (the GPU seconds to
    spend) marked. Items whose report is already in one of the folders `done` (the plan's
    seeds, worlds, steps and episodes) are listed as done and in no call. `fused`: the arms of a
    program (`programs`: those `driver.fusable` joins) priced as one program where its family's
    program was measured, and packed together."""
    for what, v in (("job_limit", limit_s), ("gpu_budget", budget_s)):
        if not (isinstance(v, (int, float)) and 0 < v < float("inf")):
            raise ValueError(f"{what}={v!r} is invalid: allowed seconds > 0")
    exp = EXPERIMENTS[name]
    measured_only = measured_costs(measured)
    share = update_share()
    items = _items(exp)
    programs = measured_program_costs(measured)
    variation = measured_generalise_costs(measured)
    measured_only.update(arm_costs_from_programs(programs, measured_only))
    # every family the plan runs, measured or assumed
    costs = {f: cost_of(f, measured_only, share)
             for f in dict.fromkeys(i.get("family") or i["learner"] for i in items)}
    programs = programs if fused else {}
    index = index_reports(done)
    loop = {"num_seeds": exp.num_seeds, "num_worlds": exp.num_worlds, "episodes": exp.episodes}
    calls, current, already = [], [], []
    overhead = lambda: CALL_S + (INSTALL_S if not calls else 0)
    found_in = [_done_in(index, item, loop) for item in items]
    left: dict[str, list[str]] = {}  # each program's arms still to train
    for i, f in zip(items, found_in):
        if i.get("program") and not f:
            left.setdefault(i["program"], []).append(i["arm"])
    priced = []
    for item, found in zip(items, found_in):
        if item.get("program") and not found:  # partners done: the others train (alone, or fused still)
            item = {**item, "program": program_name(item["setting"], left[item["program"]])}
        s, source = estimate(item, exp, costs, programs, variation)
        priced.append({**item, "est_s": round(s, 1), "cost": source})
    for n, (item, found) in enumerate(zip(priced, found_in)):
        if found:
            already.append({**item, "done_in": found})
            continue
        if item["kind"] == "generalise" and any(d["kind"] == "arm" and d["setting"] == item["setting"]
                                                and d["arm"] == item["arm"] for d in already):
            # its arm's report came from elsewhere: no checkpoint on the device, so it trains first
            arm_s, _ = estimate({**item, "kind": "arm"}, exp, costs)  # in the same process: its start once
            item = {**item, "est_s": round(item["est_s"] + arm_s - ARM_PROCESS_S, 1), "trains_first": True}
        # a program's first arm opens a new call unless all its arms fit (they train as one program)
        partner = [j for j in priced[n + 1:] if item.get("program") and j.get("program") == item["program"]]
        need = item["est_s"] + sum(j["est_s"] for j in partner)
        if current and overhead() + sum(i["est_s"] for i in current) + need > limit_s and not (
                item.get("program") and current[-1].get("program") == item["program"]):
            calls.append(current)
            current = []
        current.append(item)
    if current:
        calls.append(current)
    # of the estimate, the training itself (per_step x size); the rest is per arm and per call
    rate = lambda i: (programs[i["family"]] if i.get("program") and i.get("family") in programs
                      else cost_of(i.get("family") or i["learner"], costs)).per_step
    train = sum(rate(i) * (i["steps"] or 0) * i["robots"] * exp.num_worlds * exp.num_seeds
                for c in calls for i in c if i["kind"] == "arm")
    out, total = [], 0.0
    for k, items in enumerate(calls, 1):
        est = CALL_S + (INSTALL_S if k == 1 else 0) + sum(i["est_s"] for i in items)
        total += est
        out.append({"call": k, "items": items, "est_s": round(est, 1), "cumulative_est_s": round(total, 1),
                    "within_budget": total <= budget_s, "over_limit": est > limit_s})
    rel = lambda m: os.path.relpath(m, ROOT) if os.path.abspath(m).startswith(ROOT + os.sep) else m
    return {"experiment": name, "settings": [tag(*s) for s in exp.settings], "loop": loop,
            "limit_s": limit_s, "budget_s": budget_s, "call_s": CALL_S, "install_s": INSTALL_S,
            "arm_process_s": ARM_PROCESS_S, "costs": {k: dataclasses.asdict(v) for k, v in costs.items()},
            "program_costs": {k: dataclasses.asdict(v) for k, v in programs.items()},
            "variation_costs": {f: dict(zip(("s", "source"), variation_cost(f, costs, variation))) for f in costs},
            "assumed": ASSUMED,
            "measured_from": [rel(m) for m in measured], "done_from": [rel(d) for d in done], "done": already,
            "calls": out, "est_total_s": round(total, 1), "est_training_s": round(train, 1)}


# ----------------------------------------------------------------------------- what is done


def report_path(runs_dir: str, item: dict) -> str:
    """Where `docs/gpu_run.sh` puts the report of one item."""
    if item["kind"] == "generalise":
        return os.path.join(runs_dir, "reports", "generalise", item["arm"], "generalisation.json")
    return os.path.join(runs_dir, "reports", item["setting"], item["arm"], "comparison.json")


def _episodes(rec: dict) -> Optional[int]:
    if "episodes" in rec:
        return rec["episodes"]
    m = re.search(r"(\d+) greedy episodes per seed", rec.get("budget", ""))  # a report written before "episodes"
    return int(m.group(1)) if m else None


def index_reports(folders) -> dict:
    """(kind, setting, arm) -> [(path, what it holds)] of every report under `folders`: a
    comparison.json per arm it holds (its seeds, worlds, steps, episodes), a generalisation.json
    per arm (its variations)."""
    index: dict = {}
    for folder in folders:
        for root, _, files in sorted(os.walk(folder)):
            for name in ("comparison.json", "generalisation.json"):
                if name not in files:
                    continue
                path = os.path.join(root, name)
                with open(path) as f:
                    rec = json.load(f)
                if name == "generalisation.json":
                    for arm, row in rec.get("arms", {}).items():
                        index.setdefault(("generalise", rec["setting"], arm), []).append(
                            (path, {"variations": sorted(row.get("variations", {}))}))
                    continue
                loop = rec.get("run_config", {}).get("loop", {})
                for arm, runs in rec.get("runs", {}).items():
                    index.setdefault(("arm", rec["setting"], arm), []).append(
                        (path, {"num_seeds": len(runs), "num_worlds": loop.get("num_worlds"),
                                "steps": (rec.get("steps") or {}).get(arm, loop.get("steps")),
                                "episodes": _episodes(rec)}))
    return index


def _done_in(index: dict, item: dict, loop: dict) -> Optional[str]:
    """The first report in `index` that holds the item as the plan wants it, or None."""
    for path, held in index.get((item["kind"], item["setting"], item["arm"]), []):
        if item["kind"] == "generalise":
            ok = set(item["variations"]) <= set(held["variations"])
        else:
            ok = (held["num_seeds"] == loop["num_seeds"] and held["num_worlds"] == loop["num_worlds"]
                  and held["episodes"] == loop["episodes"]
                  and (item["steps"] is None or held["steps"] == item["steps"]))
        if ok:
            return path
    return None


def call_lines(plan: dict, k: int, runs_dir: str) -> list[str]:
    """The items of call `k` still to run, one shell-readable line each:
    `arm SETTINGS TAG ARM STEPS` (STEPS '-' for a fixed policy) or `generalise SETTINGS TAG ARM -`."""
    if not 1 <= k <= len(plan["calls"]):
        raise ValueError(f"call={k} is invalid: allowed 1 to {len(plan['calls'])} (this plan's calls)")
    index = index_reports([os.path.join(runs_dir, "reports")])
    return [f"{i['kind']} {i['settings_arg']} {i['setting']} {i['arm']} {i.get('steps') or '-'}"
            for i in plan["calls"][k - 1]["items"] if _done_in(index, i, plan["loop"]) is None]


# ----------------------------------------------------------------------------- the written plan


def expected_pairs(plan: dict, pairs) -> dict[str, list[tuple[str, str]]]:
    """Per setting of the plan, the `pairs` whose two arms it runs (in a call or done before)."""
    items = [i for c in plan["calls"] for i in c["items"]] + plan["done"]
    arms: dict[str, set] = {}
    for i in items:
        if i["kind"] == "arm":
            arms.setdefault(i["setting"], set()).add(i["arm"])
    return {t: [p for p in pairs if p[0] in a and p[1] in a] for t, a in arms.items()}


def missing_note(plan: dict) -> str:
    """The line a report shows while some of the plan's calls have not run (empty when all ran)."""
    if not plan.get("calls_to_run"):
        return ""
    left = [i for c in plan["calls"] if c["call"] in plan["calls_to_run"] for i in c["items"] if i["status"] != "done"]
    return (f"**Incomplete**: {len(left)} of the plan's items have not run (calls {_ranges(plan['calls_to_run'])} of "
            f"`docs/gpu_run.sh paper K`; plan.md lists them); their rows below say \"not run\".")



def read_walls(path: Optional[str]) -> list[dict]:
    """The wall-time rows `docs/gpu_run.sh` appends (JSON lines); none when there is no file."""
    if not path or not os.path.isfile(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def with_measured(plan: dict, walls: list[dict]) -> dict:
    """The plan with each item's and call's measured wall time (the last row of each) and status."""
    arms = {(w["setting"], w["arm"], w["kind"]): w for w in walls if w.get("kind") in ("arm", "generalise")}
    for w in walls:  # a process of several arms (docs/gpu_run.sh run_group): its wall for all of them
        if w.get("kind") == "group":
            names = w["arm"].split()
            arms.update({(w["setting"], a, "arm"): {**w, "shared_by": len(names)} for a in names})
    calls = {str(w["call"]): w for w in walls if w.get("kind") == "call"}
    out = json.loads(json.dumps(plan))
    for c in out["calls"]:
        for i in c["items"]:
            w = arms.get((i["setting"], i["arm"], i["kind"]))
            i["measured_s"] = None if w is None else w["wall_s"]
            i["measured_with"] = None if w is None else w.get("shared_by")
            i["status"] = "not run" if w is None else ("done" if w.get("rc") == 0 else f"failed (rc {w.get('rc')})")
        w = calls.get(str(c["call"]))
        c["measured_s"] = None if w is None else w["wall_s"]
    ran = [c["measured_s"] for c in out["calls"] if c["measured_s"] is not None]
    out["measured_total_s"] = sum(ran) if ran else None
    out["calls_to_run"] = [c["call"] for c in out["calls"] if any(i["status"] != "done" for i in c["items"])]
    return out


def markdown(plan: dict) -> str:
    """plan.md: the model, every call and its items with estimated (and, once run, measured)
    seconds, the totals against the budget, and the calls still to run."""
    measured = "measured_total_s" in plan
    lines = [f"# GPU plan: {plan['experiment']}", "",
             f"Settings {', '.join(plan['settings'])}; every arm {plan['loop']['num_seeds']} seeds x "
             f"{plan['loop']['num_worlds']} worlds, {plan['loop']['episodes']} held-out episodes per seed. Jobs "
             f"packed in priority order under {plan['limit_s']} s each (--job-limit); budget {plan['budget_s']} s of "
             f"GPU time (--gpu-budget; a job's wait in a queue and its machine's start are not counted).", "",
             "Estimate: arm = fixed(family) + per_step(family) x steps x robots x worlds x seeds + "
             f"{plan['arm_process_s']} s process start; generalisation = {plan['arm_process_s']} s + variations x "
             f"variation(family); call = {plan['call_s']} s + its items, the first also {plan['install_s']} s to "
             "install the dependencies (commq_mjx/experiment/plan.py). Costs per arm family (the learner's arm "
             "stem):", "",
             "| family | fixed s | per step (µs per robot-world-seed step) | tail s | source | variation s | source |",
             "|---|---|---|---|---|---|---|"]
    for name, c in plan["costs"].items():
        v = plan.get("variation_costs", {}).get(name) or {"s": c["tail"], "source": "the tail"}
        lines.append(f"| {name} | {c['fixed']:.0f} | {c['per_step'] * 1e6:.4f} | {c['tail']:.0f} | {c['source']} "
                     f"| {v['s']:.0f} | {v['source']} |")
    assumed = plan.get("assumed", "see commq_mjx/experiment/plan.py")
    lines += ["", f"Measured: the costs whose source says so. Assumed: {assumed}.", "",
              "| call | item | steps | est. s | " + ("measured s | status | " if measured else "") + "cost from |",
              "|---|---|---|---|" + ("---|---|" if measured else "") + "---|"]
    for c in plan["calls"]:
        for i in c["items"]:
            what = (f"{i['setting']} {i['arm']}" if i["kind"] == "arm" else
                    f"generalise {i['setting']} {i['arm']} on {', '.join(i['variations'])}")
            m = ""
            if measured:
                shared = f" (one process, {i['measured_with']} arms)" if i.get("measured_with") else ""
                m = f"{'—' if i['measured_s'] is None else i['measured_s']}{shared} | {i['status']} | "
            if i.get("trains_first"):
                what += " (trains the arm first: its report came from elsewhere)"
            lines.append(f"| {c['call']} | {what} | {i.get('steps') or ('one chunk' if i['kind'] == 'arm' else '—')} "
                         f"| {i['est_s']:.0f} | {m}{'assumed' if i['cost'].startswith('assumed') else 'measured'} |")
    lines += ["", "| call | est. s | cumulative est. s | within budget | " + ("measured s |" if measured else ""),
              "|---|---|---|---|" + ("---|" if measured else "")]
    for c in plan["calls"]:
        m = f" {'—' if c['measured_s'] is None else c['measured_s']} |" if measured else ""
        flag = " (over the call limit)" if c["over_limit"] else ""
        lines.append(f"| {c['call']} | {c['est_s']:.0f}{flag} | {c['cumulative_est_s']:.0f} | "
                     f"{'yes' if c['within_budget'] else 'no'} |{m}")
    if plan["done"]:
        lines += ["", f"Done before this plan (in {', '.join(plan['done_from'])}), in no call:", ""]
        rel = lambda p: os.path.relpath(p, ROOT) if p.startswith(ROOT) else p
        lines += [f"- {i['setting']} {i['arm']}: {rel(i['done_in'])}" for i in plan["done"]]
    fits = [c["call"] for c in plan["calls"] if c["within_budget"]]
    lines += ["", f"Estimated total: {plan['est_total_s']:.0f} s in {len(plan['calls'])} calls; the budget of "
              f"{plan['budget_s']} s holds calls {_ranges(fits) or 'none'}."]
    if plan.get("est_training_s") is not None and plan["est_total_s"]:
        share = plan["est_training_s"] / plan["est_total_s"]
        lines.append(f"Of the estimate, {plan['est_training_s']:.0f} s ({share:.0%}) is training; the rest is each "
                     "arm's own process, compilation, evaluations and report, and each call's start.")
    if measured:
        total = plan["measured_total_s"]
        lines.append(f"Measured: {'no call has run' if total is None else f'{total:.0f} s, the sum of the calls run'}; "
                     f"calls still to run: {_ranges(plan['calls_to_run']) or 'none'}.")
    return "\n".join(lines) + "\n"


def _ranges(ks: list[int]) -> str:
    """[1, 2, 3, 5] -> '1-3, 5'."""
    out, start = [], None
    for i, k in enumerate(ks):
        if start is None:
            start = k
        if i + 1 == len(ks) or ks[i + 1] != k + 1:
            out.append(str(start) if start == k else f"{start}-{k}")
            start = None
    return ", ".join(out)


def write(plan: dict, out: str) -> None:
    """plan.json and plan.md in `out`."""
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "plan.json"), json.dumps(plan, indent=1))
    write_text_atomic(os.path.join(out, "plan.md"), markdown(plan))
