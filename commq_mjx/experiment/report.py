"""The written reports of a comparison: per setting comparison.{md,json,png}, learning_curves.png
and success_wallclock.png, and summary.md across settings (statistics: `commq_mjx.experiment.statistics`)."""

from __future__ import annotations

import json
import os

from commq_mjx import agents
from commq_mjx import metrics as M
from commq_mjx.checkpoint import write_text_atomic
from commq_mjx.experiment.arms import CLAIMS, claim_pairs
from commq_mjx.experiment.statistics import claims, statistics, summarize

FIGURES = ("comparison.png", "learning_curves.png", "success_wallclock.png")
REPORT_NAMES = ("comparison.md", "comparison.json", *FIGURES, "summary.md", "summary.json", "plan.json", "plan.md",
                "generalisation.md", "generalisation.json")


def _num(x, fmt: str = ".3g", sign: bool = False) -> str:
    if x is None:
        return "n/a"
    return format(x, ("+" if sign else "") + fmt)


def _fmt(s: dict) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.3g} (IQM {s['iqm']:.3g}; [{s['ci95'][0]:.3g}, {s['ci95'][1]:.3g}])"


def better_defined(metrics=None) -> str:
    """The sentence that says which way "better" points for each compared metric."""
    ms = metrics or M.shown_in("comparison")
    up = [m.name for m in ms if m.higher_is_better]
    down = [m.name for m in ms if m.higher_is_better is False]
    return ("\"Better\" follows each metric's direction (the metric table, `commq_mjx.metrics.METRICS`): "
            f"higher is better for {', '.join(up)}; lower is better for {', '.join(down)}.")


def p_floor_line(floors: dict) -> str:
    """One line for the smallest p the seed counts allow (`statistics.p_floor`), each value once
    with what it holds for (a pair, or "every pair" where all share it)."""
    if not floors:
        return ""
    by: dict[float, list[str]] = {}
    for k, v in floors.items():
        by.setdefault(round(v, 12), []).append(k)
    low = " (no difference can reach 0.05)" if max(by) >= 0.05 else ""
    if len(by) == 1:
        return f"Smallest two-sided permutation p at these seed counts, for every pair: {next(iter(by)):.3g}{low}."
    return ("Smallest two-sided permutation p at these seed counts: "
            + "; ".join(f"{v:.3g} ({', '.join(ks)})" for v, ks in by.items()) + f"{low}.")


VERDICTS = {"reproduced": "reproduced", "not": "not reproduced (the baseline better)", "tied": "tied",
            "not run": "**not run**"}


def _diff_cell(t: dict, aware: str) -> str:
    """Δ (aware − base) [95 % interval], p and q; bold, saying better or worse, where q < 0.05."""
    if t.get("diff") is None:
        return "n/a"
    lo, hi = t["ci95"]
    cell = f"{_num(t['diff'], sign=True)} [{_num(lo)}, {_num(hi)}], p {_num(t['p'], '.2g')}"
    if "q" in t:
        cell += f", q {t['q']:.2g}"
    if t.get("q", 1.0) < 0.05 and t["better"] is not None:
        cell = f"**{cell} {'better' if t['better'] == aware else 'worse'}**"
    return cell


def _pairs_of(stats: dict) -> list[tuple[str, str]]:
    return [tuple(k.split(" vs ")) for k in stats["p_floor"]]


def headline(stats: dict, arms: list[str]) -> str:
    """The headline of one setting: the best arm per metric shown in the summary, and each pair's
    difference on those metrics with its interval, p and q."""
    columns = M.shown_in("sweep")
    lines = ["## Headline", "", better_defined(), "",
             "| metric | best arm: mean | next best: mean |", "|---|---|---|"]
    for m in columns:
        b = stats.get("best", {}).get(m.name)
        if b is None:
            continue
        nxt = "—" if b["runner_up"] is None else f"{b['runner_up']}: {_num(b['runner_up_mean'])}"
        tie = f" (tied: {len(b['best'])} arms)" if len(b["best"]) > 1 else ""
        lines.append(f"| {m.name} ({'higher' if m.higher_is_better else 'lower'} is better) | "
                     f"{', '.join(b['best'])}: {_num(b['mean'])}{tie} | {nxt} |")
    pairs = _pairs_of(stats)
    if pairs:
        lines += ["", "Each pair: difference of means (first arm − second) [95 % bootstrap interval], permutation "
                  "p, Benjamini-Hochberg q over the pair's metrics; **bold** where q < 0.05, saying whether the "
                  "first arm is better or worse.", "",
                  "| pair | " + " | ".join(m.name for m in columns) + " |", "|---|" + "---|" * len(columns)]
        for aware, base in pairs:
            cells = [_diff_cell(stats["tests"][f"{aware} vs {base}: {m.name}"], aware) for m in columns]
            lines.append(f"| {aware} vs {base} | " + " | ".join(cells) + " |")
        lines += ["", p_floor_line(stats["p_floor"])]
    return "\n".join(lines) + "\n"


# An arm whose greedy success moves by more than this over the last 20 % of its training (the mean
# over seeds of `spread_last20_success`) is flagged "not converged": its budget was not enough.
CONVERGED_SPREAD = 0.1


def _commit(version) -> str:
    """The commit of a `code_version` line ("commq_mjx 0.2.0 (0d84548)" -> 0d84548), else the line."""
    if not version:
        return "not recorded"
    v = str(version)
    return v[v.index("(") + 1:v.index(")")] if "(" in v and ")" in v else v


def _ended(stop: dict, steps) -> str:
    if not stop:
        return f"budget ({steps}; no stop rule recorded)"
    if stop.get("ended_by") == "flat":
        return f"flat at step {stop['at_step']} (of at most {stop.get('max_steps', steps)})"
    return f"budget ({stop.get('at_step', steps)}; rule {stop.get('rule', 'budget')})"


def converged(spread) -> bool | None:
    """Whether an arm's mean spread of the last 20 % is within `CONVERGED_SPREAD` (None: unknown)."""
    return None if spread is None else spread <= CONVERGED_SPREAD


def arms_table(record: dict, stats: dict, arms: list[str]) -> str:
    """One row per arm: its training steps, what ended its training, the device and commit it ran
    at, and whether its greedy curve had flattened (the spread of its last 20 %)."""
    fixed = fixed_arms(record.get("arms", {}))
    lines = ["## Arms", "",
             f"Spread: max − min of each seed's greedy success over the last 20 % of its training, mean over seeds; "
             f"an arm above {CONVERGED_SPREAD:g} is **not converged** (its budget was not enough).", "",
             "| arm | steps | ended by | worlds per seed | device | commit | seeds | spread of the last 20 % "
             "| converged |",
             "|---|---|---|---|---|---|---|---|---|"]
    spread = stats["table"].get("spread_last20_success", {})
    for a in arms:
        steps = (record.get("steps") or {}).get(a)
        sp = (spread.get(a) or {}).get("mean")
        if a in fixed:
            ended, conv = "one chunk (a fixed policy)", "— (learns nothing)"
        else:
            ended = _ended((record.get("stops") or {}).get(a) or {}, steps)
            c = converged(sp)
            conv = "n/a" if c is None else "yes" if c else "**not converged**"
        worlds = (record.get("worlds") or {}).get(a) or "not recorded"
        device = (record.get("devices") or {}).get(a) or "not recorded"
        commit = _commit((record.get("commits") or {}).get(a))
        lines.append(f"| {a} | {steps} | {ended} | {worlds} | {device} | {commit} "
                     f"| {stats['table']['success_rate'][a]['n']} | {_num(sp)} | {conv} |")
    return "\n".join(lines) + "\n"


def markdown(stats: dict, arms: list[str], figures=FIGURES, record: dict | None = None) -> str:
    """The report of one setting: the headline, the arms (budgets, stops, provenance,
    convergence), the figures, every metric per arm, every pair's tests."""
    table, tests = stats["table"], stats["tests"]
    lines = [headline(stats, arms)]
    if record is not None:
        lines += [arms_table(record, stats, arms)]
    lines += ["## Figures", ""]
    lines += [f"- [{f}]({f})" for f in figures]
    lines += ["", "## Every metric", "",
              "| metric | " + " | ".join(arms) + " |", "|---|" + "---|" * len(arms)]
    for m in table:
        lines.append(f"| {m} | " + " | ".join(_fmt(table[m][a]) for a in arms) + " |")
    lines += ["", "Mean over seeds (interquartile mean; 95 % bootstrap interval of the mean).", "",
              "| comparison | better mean | difference [95 % interval] | p (permutation) | significant at 0.05 "
              "| q (BH over the pair's metrics) |", "|---|---|---|---|---|---|"]
    for k, t in tests.items():
        p = "n/a" if t["p"] is None else f"{t['p']:.3g}"
        q = f"{t['q']:.3g}" if "q" in t else "n/a"
        d = ("n/a" if t.get("diff") is None else
             f"{_num(t['diff'], sign=True)} [{_num(t['ci95'][0])}, {_num(t['ci95'][1])}]")
        lines.append(f"| {k} | {t['better'] or 'tie'} | {d} | {p} | {'yes' if t['significant'] else 'no'} | {q} |")
    return "\n".join(lines) + "\n"  # the smallest attainable p: once, in the headline


def fixed_arms(arms: dict[str, dict]) -> set[str]:
    """The arms whose learner learns nothing (by its declaration), from their overrides."""
    out = set()
    for a, overrides in arms.items():
        name = (overrides or {}).get("learner.name")
        if name in agents.SPECS and not agents.learns(name):
            out.add(a)
    return out


def curve_episodes(record: dict, arms: list[str]) -> dict[str, int | None]:
    """Per arm, the greedy episodes per seed of its learning curve (loop.eval_episodes: the run
    config's, or the arm's override); None where the record does not say (a merged report)."""
    base = ((record.get("run_config") or {}).get("loop") or {}).get("eval_episodes")
    return {a: ((record.get("arms") or {}).get(a) or {}).get("loop.eval_episodes", base) for a in arms}


def write_report(out: str, header: str, record: dict, results: dict[str, list[dict]], pairs) -> dict:
    """The report of one setting in `out`: the statistics of `results` (arm -> per-seed dicts,
    each with its "curve"), as markdown after `header`, as JSON after `record`, and as figures."""
    from commq_mjx.experiment import figures  # matplotlib: seconds of import, for the figures alone

    stats = statistics(results, pairs)
    os.makedirs(out, exist_ok=True)
    fixed = fixed_arms(record.get("arms", {}))
    figures.comparison_bars(stats, list(results), os.path.join(out, "comparison.png"))
    figures.comparison_curves(results, os.path.join(out, "learning_curves.png"), fixed=fixed, table=stats["table"],
                              curve_episodes=curve_episodes(record, list(results)),
                              table_episodes=record.get("episodes"))
    drawn = ["comparison.png", "learning_curves.png"]
    clock = os.path.join(out, "success_wallclock.png")
    if figures.success_against_wallclock(results, clock, fixed=fixed):
        drawn.append("success_wallclock.png")
    elif os.path.exists(clock):
        os.remove(clock)  # an earlier report's, of other curves
    write_text_atomic(os.path.join(out, "comparison.md"), header + markdown(stats, list(results), drawn, record))
    # compact: a merged report's per-seed curves run to megabytes, and comparison.md is the one to read
    write_text_atomic(os.path.join(out, "comparison.json"),
                      json.dumps({**record, **stats}, separators=(",", ":"), default=str) + "\n")
    return stats


def _summary_cell(found: dict, tag: str, aware: str, base: str, m: str) -> str:
    t = found[tag]["tests"][f"{aware} vs {base}: {m}"]
    ma, mb = (found[tag]["table"][m][a]["mean"] for a in (aware, base))
    means = "n/a" if ma is None or mb is None else f"{ma:.3g} vs {mb:.3g}"
    return f"{means}; Δ {_diff_cell(t, aware)}" if t.get("diff") is not None else means


def _claim_row(r: dict) -> str:
    pair = f"{r['aware']} vs {r['base']}"
    if r["verdict"] == "not run":
        return f"| {r['claim']} | {r['setting']} | {pair} | — | — | — | — | {VERDICTS['not run']} |"
    lo, hi = r["ci95"] or (None, None)
    d = f"{_num(r['diff'], sign=True)} [{_num(lo)}, {_num(hi)}]"
    return (f"| {r['claim']} | {r['setting']} | {pair} | {_num(r['aware_mean'])} vs {_num(r['base_mean'])} | {d} | "
            f"{_num(r.get('p'), '.2g')} | {_num(r.get('q'), '.2g')} | {VERDICTS[r['verdict']]} |")


def write_summary(out: str, pairs, found: dict[str, dict], expected: dict | None = None,
                  missing_note: str = "") -> str:
    """summary.md (and summary.json) in `out` across settings (tag -> its statistics in `found`):
    per setting and metric the best arm; the paper's claims per setting and learner pair
    (`statistics.claims`; `expected`: setting -> the pairs it should hold, so that a pair not run
    is a row that says so); then per pair one row per setting, one column per metric the table
    shows in "sweep"."""
    columns = M.shown_in("sweep")
    lines = ["# Summary across settings", "", better_defined(), ""]
    if missing_note:
        lines += [missing_note, ""]
    lines += ["## Best arm per setting", "", "Best mean by the metric's direction (every arm tied at it named).", "",
              "| setting | " + " | ".join(f"{m.name} ({'↑' if m.higher_is_better else '↓'})" for m in columns) + " |",
              "|---|" + "---|" * len(columns)]
    for tag, st in found.items():
        cells = []
        for m in columns:
            b = st.get("best", {}).get(m.name)
            cells.append("n/a" if b is None else
                         (f"{b['best'][0]} {_num(b['mean'])}" if len(b["best"]) == 1 else
                          f"{len(b['best'])} arms tied at {_num(b['mean'])}"))
        lines.append(f"| {tag} | " + " | ".join(cells) + " |")
    rows = claims(found, CLAIMS, claim_pairs(), expected)
    if rows:
        lines += ["", "## The paper's claims", "",
                  "Each claim on its metric (" + ", ".join(f"{c}: {m}" for c, m in CLAIMS) + "), the community-aware "
                  "arm against its baseline: the learner's system against its fair baseline system (the same "
                  "control layer) and, where run, the learner alone against its baseline alone (no control "
                  "layer). Δ = aware − baseline [95 % bootstrap interval]; p: permutation test; q: "
                  "Benjamini-Hochberg over every tested row of this table (the claims are one family of "
                  "hypotheses). reproduced: the community-aware arm better at q < 0.05; not reproduced: the "
                  "baseline better at q < 0.05; tied: neither.", "",
                  "| claim | setting | pair | means | Δ [95 % interval] | p | q | verdict |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [_claim_row(r) for r in rows]
    lines += ["", "## Pairs", "",
              "Cell: the two means; Δ (first − second) [95 % bootstrap interval], permutation p, q "
              "(Benjamini-Hochberg over the pair's metrics); **bold** where q < 0.05, saying whether the first "
              "arm is better or worse.", ""]
    for aware, base in pairs:
        tags = [t for t in found if f"{aware} vs {base}" in found[t]["p_floor"]]  # settings that tested the pair
        if not tags:
            continue
        lines += [f"### {aware} vs {base}", "", "| setting | " + " | ".join(m.name for m in columns) + " |",
                  "|---|" + "---|" * len(columns)]
        for tag in tags:
            lines.append(f"| {tag} | " + " | ".join(_summary_cell(found, tag, aware, base, m.name)
                                                    for m in columns) + " |")
        lines.append("")
    floors = {}
    for t in found:  # one entry per setting where its pairs share the floor (the usual case)
        fl = found[t]["p_floor"]
        floors.update({f"every pair at {t}": next(iter(fl.values()))} if len(set(fl.values())) == 1 else
                      {f"{k} at {t}": v for k, v in fl.items()})
    if floors:
        lines += [p_floor_line(floors), ""]
    text = "\n".join(lines) + "\n"
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "summary.md"), text)
    write_text_atomic(os.path.join(out, "summary.json"), json.dumps(
        {"best": {t: st.get("best", {}) for t, st in found.items()}, "claims": rows}, indent=1, default=str))
    return text


# The metrics a generalisation table keeps per seed (success in its cells, the others in its JSON).
GENERALISED = ("success_rate", "robot_arrival_rate", "formation_error", "collision_events", "conflict_rate",
               "path_efficiency")


def write_generalisation(out: str, found: dict[str, dict]) -> str:
    """generalisation.md and .json in `out`: per (setting, arm) a row, per variation a column
    (the arm's own evaluation first): greedy success over seeds [95 % bootstrap interval] and
    the formation error; a variation the learner cannot take says why."""
    lines = ["# Generalisation", "",
             "Policies evaluated without retraining on worlds they were not trained on (`eval.compare "
             "--generalise`; `experiment.arms.GENERALISE`). Cell: greedy success, mean over seeds [95 % bootstrap "
             "interval] · formation error (m); \"trained\": the arm's own setting and scenario.", ""]
    for tag, rec in found.items():
        variations = list(rec["variations"])
        lines += [f"## Trained at {tag}", "",
                  ", ".join(f"{v}: {json.dumps(o) if o else 'as trained'}" for v, o in rec["variations"].items())
                  + f"; {rec.get('episodes')} episodes per seed.", "",
                  "| arm | " + " | ".join(variations) + " |", "|---|" + "---|" * len(variations)]
        for arm, row in rec["arms"].items():
            cells = []
            for v in variations:
                c = row["variations"].get(v)
                if c is None:
                    cells.append("not run")
                elif "error" in c:
                    cells.append(f"n/a: {c['error']}")
                else:
                    s = summarize([r.get("success_rate") for r in c["per_seed"]])
                    f = summarize([r.get("formation_error") for r in c["per_seed"]])
                    cells.append("n/a" if s["mean"] is None else
                                 f"{s['mean']:.3g} [{s['ci95'][0]:.3g}, {s['ci95'][1]:.3g}] · {_num(f['mean'], '.2f')}")
            note = " (trained here)" if row.get("trained_here") else ""
            lines.append(f"| {arm}{note} | " + " | ".join(cells) + " |")
        lines.append("")
    text = "\n".join(lines) + "\n"
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "generalisation.md"), text)
    for tag, rec in found.items():  # one JSON per setting: the merge reads it back
        where = report_dir(out, tag, found)
        os.makedirs(where, exist_ok=True)
        write_text_atomic(os.path.join(where, "generalisation.json"), json.dumps(rec, indent=1, default=str))
    return text


def report_dir(out: str, tag: str, tags) -> str:
    """Where the report of setting `tag` goes: `out` itself, or out/TAG when there are several."""
    return os.path.join(out, tag) if len(tags) > 1 else out


def wrote(out: str, tags) -> str:
    """The line saying where the reports are."""
    paths = [os.path.join(report_dir(out, t, tags), "comparison.md") for t in tags]
    if len(tags) > 1:
        paths.append(os.path.join(out, "summary.md"))
    return "wrote " + ", ".join(paths)
