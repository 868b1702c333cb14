"""Reports of several calls as one (`eval.compare --merge`): per setting the arms of every
comparison.json found, an arm run at several budgets one column per budget (ARM@STEPS), an arm
held twice kept once (and said so); the statistics anew, summary.md across settings, and
generalisation.md from the generalisation.json reports.
"""

from __future__ import annotations

import json
import os
import sys

from commq_mjx.experiment.arms import PAIRS
from commq_mjx.experiment.report import fixed_arms, report_dir, write_generalisation, write_report, write_summary
from commq_mjx.experiment.statistics import curve_statistics
from commq_mjx.runs import CURVE_FILE, read_metrics


def budget_name(arm: str, steps) -> str:
    """An arm's name in a merged report where the same arm was run at several budgets."""
    return f"{arm}@{steps}"


def base_arm(name: str) -> str:
    """The arm of a report's column name (`budget_name`'s inverse)."""
    return name.split("@", 1)[0]


def _provenance(path: str) -> dict:
    """provenance.json beside a report: its device and commit, given when it was brought into the
    project (for a report that recorded neither, or recorded the commit of a stale checkout)."""
    side = os.path.join(os.path.dirname(path), "provenance.json")
    if not os.path.isfile(side):
        return {}
    with open(side) as f:
        return json.load(f)


def _read_reports(folders: tuple[str, ...]) -> tuple[dict[str, dict], dict[str, dict]]:
    """(per setting tag the runs, curves and arms of every comparison.json under `folders`; per
    setting the generalisation.json rows). An arm run at several budgets is one column per
    budget, named ARM@STEPS (`budget_name`), never one replacing the other. An arm held by several
    reports at one budget is kept once: the copy with more seeds, else the later one (in the
    order of `folders`, then of the paths within one); a warning line says which, and the setting
    records it."""
    settings: dict[str, dict] = {}
    general: dict[str, dict] = {}
    entries: dict[str, dict[tuple[str, int], dict]] = {}  # tag -> (arm, steps) -> what one report holds of it
    episodes_of: dict[str, list] = {}  # tag -> the episodes per seed its generalisation reports name
    read: set[str] = set()  # a report named twice (a folder in --merge and --done, or nested) is one report
    for folder in folders:
        found = sorted(os.path.join(r, n) for r, _, files in os.walk(folder) for n in files
                       if n in ("comparison.json", "generalisation.json"))
        if not found:
            raise ValueError(f"merge={folder!r} is invalid: allowed folders holding comparison.json or "
                             f"generalisation.json reports")
        for path in found:
            if os.path.realpath(path) in read:
                continue
            read.add(os.path.realpath(path))
            with open(path) as f:
                rec = json.load(f)
            tag = rec["setting"]
            if path.endswith("generalisation.json"):
                g = general.setdefault(tag, {"setting": tag, "variations": {}, "arms": {}, "sources": [],
                                             "eval_seed": rec.get("eval_seed")})
                counts = episodes_of.setdefault(tag, [])
                if rec.get("episodes") not in counts:
                    counts.append(rec.get("episodes"))
                # reports of one setting that disagree say so
                g["episodes"] = counts[0] if len(counts) == 1 else " or ".join(map(str, counts))
                g["variations"].update(rec.get("variations", {}))
                g["arms"].update(rec.get("arms", {}))
                g["sources"].append(path)
                continue
            s = settings.setdefault(tag, {"budget": rec["budget"], "sources": [], "duplicates": [], "max_steps": -1,
                                          "episodes": rec.get("episodes")})
            steps = rec.get("run_config", {}).get("loop", {}).get("steps", 0)
            if steps > s["max_steps"]:  # the budget line of the longest-trained arm (a fixed policy runs one chunk)
                s["budget"], s["max_steps"] = rec["budget"], steps
            prov = _provenance(path)
            mine = entries.setdefault(tag, {})
            for arm, runs in rec["runs"].items():
                n = (rec.get("steps") or {}).get(arm, steps)
                new = {"runs": runs, "path": path, "arm": rec["arms"][arm],
                       "curves": _with_clock(rec["curves"][arm], [r.get("seed") for r in runs], path,
                                             len(rec["runs"]) == 1),
                       # provenance.json, written when a report was brought in, corrects what it recorded
                       "device": prov.get("device") or (rec.get("devices") or {}).get(arm, rec.get("device")),
                       "commit": prov.get("commit") or (rec.get("commits") or {}).get(arm),
                       "worlds": (rec.get("worlds") or {}).get(
                           arm, rec.get("run_config", {}).get("loop", {}).get("num_worlds")),
                       "stop": (rec.get("stops") or {}).get(arm, {})}
                old = mine.get((arm, n))
                if old is not None:
                    keep = len(runs) >= len(old["runs"])
                    why = "more seeds" if len(runs) != len(old["runs"]) else "the later one given"
                    kept, dropped = (new, old) if keep else (old, new)
                    s["duplicates"].append({"arm": arm, "kept": kept["path"], "dropped": dropped["path"], "why": why})
                    print(f"warning: {tag} {arm} at {n} steps is in more than one report: kept {kept['path']} "
                          f"({len(kept['runs'])} seeds) over {dropped['path']} ({len(dropped['runs'])} seeds): {why}",
                          file=sys.stderr)
                    if not keep:
                        continue
                mine[(arm, n)] = new
            s["sources"].append(path)
    for tag, mine in entries.items():
        s = settings[tag]
        budgets: dict[str, set] = {}
        for arm, n in mine:
            budgets.setdefault(arm, set()).add(n)
        s["names"] = {}
        for key in ("runs", "curves", "arms", "steps", "worlds", "devices", "commits", "stops", "from"):
            s[key] = {}
        for (arm, n), e in sorted(mine.items(), key=lambda kv: (list(budgets).index(kv[0][0]), kv[0][1])):
            name = budget_name(arm, n) if len(budgets[arm]) > 1 else arm
            s["names"][(arm, n)] = name
            s["runs"][name], s["curves"][name], s["arms"][name] = e["runs"], e["curves"], e["arm"]
            s["steps"][name], s["devices"][name], s["commits"][name] = n, e["device"], e["commit"]
            s["worlds"][name] = e["worlds"]
            s["stops"][name], s["from"][name] = e["stop"], e["path"]
    return settings, general


def budget_pairs(pairs, names: dict[tuple[str, int], str], fixed=()) -> tuple[tuple[str, str], ...]:
    """`pairs` of arms over the columns of a merged setting (`names`: (arm, steps) -> column):
    each pair once per budget at which both of its arms ran, never across budgets; an arm in
    `fixed` (a policy that learns nothing, run for one chunk) pairs with every budget of the other."""
    out = []
    for a, b in pairs:
        left = [(n, name) for (arm, n), name in names.items() if arm == a]
        right = [(n, name) for (arm, n), name in names.items() if arm == b]
        for n, x in left:
            for m, y in right:
                if n == m or a in fixed or b in fixed:
                    out.append((x, y))
    return tuple(dict.fromkeys(out))


def _with_clock(curves: list, seeds: list, path: str, alone: bool) -> list:
    """An arm's curves with the wall clock of each point: a report written before the curves kept
    it takes it from the curve.jsonl beside it (the run's, copied out with a report of one arm)."""
    beside = os.path.join(os.path.dirname(path), CURVE_FILE)
    if not alone or not os.path.isfile(beside) or all(c and c.get("time/wall_s") for c in curves):
        return curves
    rows = read_metrics(beside)
    out = []
    for c, seed in zip(curves, seeds):
        if not c or not c.get("env_steps"):
            out.append(c)
            continue
        mine = {r["train/env_steps"]: r for r in rows if r.get("seed") == seed}
        keys = {k for r in mine.values() for k in r if k.startswith("time/")}
        out.append({**c, **{k: [mine.get(x, {}).get(k) for x in c["env_steps"]] for k in keys}})
    return out


def merge_reports(folders: tuple[str, ...], out: str, pairs=PAIRS, expected: dict | None = None,
                  missing_note: str = "") -> dict[str, dict]:
    """One report per setting from the comparison.json files of several runs of eval.compare;
    summary.md across them (with `expected`: setting -> pairs, the claims' rows not run), and
    generalisation.md from the generalisation.json files."""
    settings, general = _read_reports(folders)
    found, every_pair = {}, list(pairs)
    for tag, s in settings.items():
        fixed = fixed_arms(s["arms"])
        # the curve statistics anew from the curves: a report of an earlier version counted them otherwise
        results = {a: [{**r, **(curve_statistics(c, a not in fixed) if c else {}), "curve": c}
                       for r, c in zip(s["runs"][a], s["curves"][a])] for a in s["runs"]}
        tested = budget_pairs(pairs, s["names"], fixed_arms({a: s["arms"][n] for (a, _), n in s["names"].items()}))
        every_pair += [p for p in tested if p not in every_pair]
        devices = {d: [a for a, x in s["devices"].items() if x == d] for d in dict.fromkeys(s["devices"].values())}
        ran = "; ".join(f"{d or 'an unnamed device'} ({', '.join(a)})" for d, a in devices.items())
        dup = "".join(f" {d['arm']} was in several reports: kept {d['kept']} ({d['why']})." for d in s["duplicates"])
        header = (f"# Comparison {tag} (merged)\n\n{s['budget']}. Run on {ran}; merged from "
                  f"{len(s['sources'])} report(s).{dup} Arms: " + "; ".join(f"**{a}** {json.dumps(v)}"
                                                                       for a, v in s["arms"].items()) + "\n\n")
        record = {"setting": tag, "budget": s["budget"], "arms": s["arms"], "steps": s["steps"],
                  "episodes": s["episodes"], "device": next(iter(devices), None), "devices": s["devices"],
                  "commits": s["commits"], "stops": s["stops"], "worlds": s["worlds"], "runs": s["runs"],
                  "curves": s["curves"],
                  "merged_from": s["from"], "merge_sources": s["sources"], "merge_duplicates": s["duplicates"]}
        found[tag] = write_report(report_dir(out, tag, settings), header, record, results, tested)
    if len(found) > 1 or expected:
        write_summary(out, tuple(every_pair), found, expected=expected, missing_note=missing_note)
    if general:
        write_generalisation(out, general)
    return found
