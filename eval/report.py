"""The written reports of a comparison: per setting comparison.{md,json,png} and
learning_curves.png, and summary.md across settings (statistics: `commq_mjx.comparison`)."""

from __future__ import annotations

import json
import os

from commq_mjx import metrics as M
from commq_mjx.checkpoint import write_text_atomic
from commq_mjx.comparison import statistics

REPORT_NAMES = ("comparison.md", "comparison.json", "comparison.png", "learning_curves.png", "summary.md")


def _fmt(s: dict) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.3g} (IQM {s['iqm']:.3g}; [{s['ci95'][0]:.3g}, {s['ci95'][1]:.3g}])"


def markdown(stats: dict, arms: list[str]) -> str:
    """The tables of one setting: every metric per arm, then every pair's tests."""
    table, tests = stats["table"], stats["tests"]
    lines = ["| metric | " + " | ".join(arms) + " |", "|---|" + "---|" * len(arms)]
    for m in table:
        lines.append(f"| {m} | " + " | ".join(_fmt(table[m][a]) for a in arms) + " |")
    lines += ["", "Mean over seeds (interquartile mean; 95 % bootstrap interval of the mean).", "",
              "| comparison | better mean | p (permutation) | significant at 0.05 | q (BH over the pair's metrics) |",
              "|---|---|---|---|---|"]
    for k, t in tests.items():
        p = "n/a" if t["p"] is None else f"{t['p']:.3g}"
        q = f"{t['q']:.3g}" if "q" in t else "n/a"
        lines.append(f"| {k} | {t['better'] or 'tie'} | {p} | {'yes' if t['significant'] else 'no'} | {q} |")
    for name, floor in stats["p_floor"].items():
        lines += ["", f"Smallest two-sided permutation p of {name} at these seed counts: {floor:.3g}"
                  + (" (no difference can reach 0.05)." if floor >= 0.05 else ".")]
    return "\n".join(lines) + "\n"


def write_report(out: str, header: str, record: dict, results: dict[str, list[dict]], pairs) -> dict:
    """The report of one setting in `out`: the statistics of `results` (arm -> per-seed dicts,
    each with its "curve"), as markdown after `header`, as JSON after `record`, and as figures."""
    from eval import figures  # matplotlib: 3-4 s of import, for the figures alone

    stats = statistics(results, pairs)
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "comparison.md"), header + markdown(stats, list(results)))
    write_text_atomic(os.path.join(out, "comparison.json"), json.dumps({**record, **stats}, indent=1, default=str))
    figures.comparison_bars(stats, list(results), os.path.join(out, "comparison.png"))
    figures.comparison_curves(results, os.path.join(out, "learning_curves.png"))
    return stats


def _summary_cell(found: dict, tag: str, aware: str, base: str, m: str) -> str:
    t = found[tag]["tests"][f"{aware} vs {base}: {m}"]
    ma, mb = (found[tag]["table"][m][a]["mean"] for a in (aware, base))
    cell = "n/a" if ma is None or mb is None else f"{ma:.3g} vs {mb:.3g}"
    cell += "" if t["p"] is None else f" (p {t['p']:.2g})"
    if t["significant"]:
        cell = f"**{cell} {'better' if t['better'] == aware else 'worse'}**"
    return cell


def write_summary(out: str, pairs, found: dict[str, dict]) -> str:
    """summary.md in `out`: per pair, one row per setting (tag -> its statistics in `found`), one
    column per metric the table shows in "sweep"."""
    columns = M.names("sweep")
    lines = ["# Summary across settings\n",
             "Cell: community-aware mean vs baseline mean (permutation p); **bold** where p < 0.05, saying "
             "whether the community-aware arm is better or worse.\n"]
    for aware, base in pairs:
        tags = [t for t in found if f"{aware} vs {base}" in found[t]["p_floor"]]  # settings that tested the pair
        if not tags:
            continue
        lines += [f"## {aware} vs {base}\n", "| setting | " + " | ".join(columns) + " |",
                  "|---|" + "---|" * len(columns)]
        for tag in tags:
            lines.append(f"| {tag} | " + " | ".join(_summary_cell(found, tag, aware, base, m)
                                                    for m in columns) + " |")
        floor = max(found[t]["p_floor"][f"{aware} vs {base}"] for t in tags)
        lines += ["", f"Smallest p the seed counts allow: {floor:.3g}"
                  + (" (no difference can reach 0.05)." if floor >= 0.05 else "."), ""]
    text = "\n".join(lines) + "\n"
    os.makedirs(out, exist_ok=True)
    write_text_atomic(os.path.join(out, "summary.md"), text)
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
