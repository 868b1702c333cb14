"""Statistics of a comparison of arms over seeds (docs/METRICS.md): per metric and arm the mean,
interquartile mean and a 95 % bootstrap interval of the mean; per pair (community-aware arm, its
reference) a permutation test of the means (exact when the seed counts allow, Monte-Carlo
otherwise) with Benjamini-Hochberg q over the pair's metrics; convergence of each seed's greedy
learning curve. The metrics, their directions and the convergence statistics are the metric
table's (`metrics.METRICS`). Host-side numpy/scipy only; `eval.compare` runs the arms and writes
the reports.
"""

from __future__ import annotations

import os
from math import comb
from typing import Optional

import numpy as np

from commq_mjx import metrics as M
from commq_mjx.runs import CURVE_FILE, read_metrics

# scipy.stats is imported where a statistic needs it: seconds of import (docs/BENCHMARKS.md
# "Deferred imports") that `compare --help` and its bad-input errors would otherwise wait for.

# The compared metrics (the table's, `metrics.METRICS`, shown in "comparison"); the functions below
# read the table at each call.
METRICS = M.names("comparison")
PERMUTATIONS = 20000  # Monte-Carlo resamples when the exact test would need more relabellings


def _finite(values: list) -> np.ndarray:
    return np.asarray([v for v in values if v is not None and np.isfinite(v)], float)


def summarize(values: list, key: int = 0) -> dict:
    """Mean, IQM and a 95 % percentile-bootstrap interval of the mean over seeds."""
    from scipy import stats

    x = _finite(values)
    if len(x) == 0:
        return {"n": 0, "mean": None, "iqm": None, "ci95": [None, None]}
    if len(x) == 1 or np.ptp(x) == 0:
        return {"n": len(x), "mean": float(x.mean()), "iqm": float(x.mean()), "ci95": [float(x[0])] * 2}
    ci = stats.bootstrap((x,), np.mean, n_resamples=4000, confidence_level=0.95, method="percentile",
                         random_state=np.random.default_rng(key)).confidence_interval
    return {"n": len(x), "mean": float(x.mean()), "iqm": float(stats.trim_mean(x, 0.25)),
            "ci95": [float(ci.low), float(ci.high)]}


def permutation_p(a: list, b: list) -> Optional[float]:
    """Two-sided permutation test of the difference of means: exact when C(n_a + n_b, n_a) <=
    PERMUTATIONS, Monte-Carlo (fixed seed) otherwise."""
    from scipy import stats

    a, b = _finite(a), _finite(b)
    if len(a) < 2 or len(b) < 2:
        return None
    # vectorized: every resample's statistic in one array operation (the same resamples and the
    # same p as one call per resample, faster: docs/BENCHMARKS.md, "Speed notes behind the code")
    res = stats.permutation_test((a, b), lambda x, y, axis=-1: np.mean(x, axis=axis) - np.mean(y, axis=axis),
                                 n_resamples=PERMUTATIONS, vectorized=True, alternative="two-sided",
                                 random_state=np.random.default_rng(0))
    return float(res.pvalue)


def p_floor(n_a: int, n_b: int) -> float:
    """The smallest two-sided p `permutation_p` can give: 2 / C(n_a + n_b, n_a) when the test is
    exact, 2 / (PERMUTATIONS + 1) when it is Monte-Carlo (scipy counts the observed statistic
    among the resamples)."""
    n = comb(n_a + n_b, n_a)
    return min(1.0, 2.0 / n if n <= PERMUTATIONS else 2.0 / (PERMUTATIONS + 1))


def difference(a: list, b: list, key: int = 0) -> dict:
    """mean(a) - mean(b) with a 95 % percentile-bootstrap interval, each arm's seeds resampled
    on their own (the arms are independent samples)."""
    from scipy import stats

    a, b = _finite(a), _finite(b)
    if len(a) == 0 or len(b) == 0:
        return {"diff": None, "ci95": [None, None]}
    d = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2 or (np.ptp(a) == 0 and np.ptp(b) == 0):
        return {"diff": d, "ci95": [d, d]}
    ci = stats.bootstrap((a, b), lambda x, y, axis=-1: np.mean(x, axis=axis) - np.mean(y, axis=axis),
                         n_resamples=4000, confidence_level=0.95, method="percentile", vectorized=True,
                         random_state=np.random.default_rng(key)).confidence_interval
    return {"diff": d, "ci95": [float(ci.low), float(ci.high)]}


def better_of(metric: M.Metric, ma, mb, a: str, b: str) -> Optional[str]:
    """The arm whose mean is better by the metric's direction; None on a tie or a missing mean."""
    if ma is None or mb is None or ma == mb:
        return None
    return a if (ma > mb) == metric.higher_is_better else b


def _pair_tests(results: dict[str, list[dict]], table: dict, aware: str, base: str) -> dict:
    """Every metric of one pair: the difference of means (aware - base) with its interval, p,
    the arm with the better mean, significance, BH q."""
    from scipy import stats

    pair = {}
    for i, metric in enumerate(M.shown_in("comparison")):
        m = metric.name
        xa, xb = [r.get(m) for r in results[aware]], [r.get(m) for r in results[base]]
        p = permutation_p(xa, xb)
        better = better_of(metric, table[m][aware]["mean"], table[m][base]["mean"], aware, base)
        pair[f"{aware} vs {base}: {m}"] = {"p": p, "better": better, "significant": p is not None and p < 0.05,
                                           **difference(xa, xb, i)}
    tested = [k for k, t in pair.items() if t["p"] is not None]
    if tested:  # Benjamini-Hochberg over this pair's metrics: many metrics, few seeds
        for k, qk in zip(tested, stats.false_discovery_control([pair[k]["p"] for k in tested])):
            pair[k]["q"] = float(qk)
    return pair


def best_arms(table: dict) -> dict:
    """Per compared metric: the arm(s) with the best mean by the metric's direction (every arm
    tied at it), and the best other arm after them; arms without a mean are left out."""
    out = {}
    for metric in M.shown_in("comparison"):
        means = {a: s["mean"] for a, s in table.get(metric.name, {}).items() if s["mean"] is not None}
        if not means:
            continue
        ranked = sorted(means, key=lambda a: -means[a] if metric.higher_is_better else means[a])
        top = means[ranked[0]]
        best = [a for a in ranked if np.isclose(means[a], top, rtol=1e-9, atol=1e-12)]
        rest = [a for a in ranked if a not in best]
        out[metric.name] = {"best": best, "mean": top, "runner_up": rest[0] if rest else None,
                            "runner_up_mean": means[rest[0]] if rest else None}
    return out


def statistics(results: dict[str, list[dict]], pairs) -> dict:
    """{"table": metric -> arm -> summarize, "tests": "A vs B: metric" -> test, "p_floor": pair -> p,
    "best": metric -> best arms} of per-seed results (arm -> one dict of metrics per seed); pairs
    with an arm missing are skipped."""
    arms = list(results)
    table = {m: {a: summarize([r.get(m) for r in results[a]], i) for i, a in enumerate(arms)}
             for m in M.names("comparison")}
    tests, floors = {}, {}
    for aware, base in pairs:
        if aware in results and base in results:
            tests.update(_pair_tests(results, table, aware, base))
            floors[f"{aware} vs {base}"] = p_floor(len(results[aware]), len(results[base]))
    return {"table": table, "tests": tests, "p_floor": floors, "best": best_arms(table)}


def _longest_budget(st: dict, aware: str, base: str) -> tuple[str, str]:
    """The tested pair of these two arms in a setting's statistics: the pair itself, or, in a
    merged report that ran them at several budgets (columns ARM@STEPS), the pair at the longest
    budget both ran at."""
    if f"{aware} vs {base}" in st.get("p_floor", {}):
        return aware, base
    found = []
    for key in st.get("p_floor", {}):
        a, b = key.split(" vs ")
        if a.split("@")[0] == aware and b.split("@")[0] == base and ("@" in a or "@" in b):
            found.append((int((a if "@" in a else b).split("@")[1]), a, b))  # either side may carry the budget
    return max(found)[1:] if found else (aware, base)


def claims(found: dict[str, dict], claims_table, pairs: dict, expected: dict | None = None) -> list[dict]:
    """The paper's claims, one row per (claim, setting, pair): the community-aware arm against its
    baseline on the claim's metric. `found`: setting tag -> its statistics; `claims_table`:
    (claim, metric) pairs; `pairs`: (aware, baseline) -> family; `expected`: setting tag -> the
    pairs it should hold (rows of pairs not run are kept, marked so). q is Benjamini-Hochberg over
    every tested row of this table (the claims are the experiment's family of hypotheses).
    verdict: "reproduced" (the aware arm better, q < 0.05), "not" (the baseline better,
    q < 0.05), "tied" (no difference at q < 0.05), "not run"."""
    from scipy import stats

    table = {m.name: m for m in M.METRICS}
    rows = []
    tags = list(dict.fromkeys(list(expected or {}) + list(found)))
    for claim, m in claims_table:
        for tag in tags:
            st = found.get(tag)
            for (plain_aware, plain_base), family in pairs.items():
                wanted = expected is not None and (plain_aware, plain_base) in expected.get(tag, ())
                aware, base = _longest_budget(st, plain_aware, plain_base) if st else (plain_aware, plain_base)
                test = st["tests"].get(f"{aware} vs {base}: {m}") if st else None
                if test is None and not wanted:
                    continue
                row = {"claim": claim, "metric": m, "setting": tag, "family": family, "aware": aware, "base": base}
                if test is None:
                    rows.append({**row, "verdict": "not run"})
                    continue
                ma, mb = st["table"][m][aware]["mean"], st["table"][m][base]["mean"]
                rows.append({**row, "aware_mean": ma, "base_mean": mb, "diff": test.get("diff"),
                             "ci95": test.get("ci95"), "p": test["p"], "better": test["better"]})
    tested = [r for r in rows if r.get("p") is not None]
    for r, q in zip(tested, stats.false_discovery_control([r["p"] for r in tested]) if tested else ()):
        r["q"] = float(q)
    for r in rows:
        if r.get("verdict") == "not run":
            continue
        q = r.get("q")
        if q is None or q >= 0.05 or r["better"] is None:
            r["verdict"] = "tied"
        else:
            r["verdict"] = "reproduced" if r["better"] == r["aware"] else "not"
        r["higher_is_better"] = table[r["metric"]].higher_is_better
    return rows


def curve_statistics(curve: dict, learns: bool = True) -> dict:
    """The table's learning-curve statistics of one seed's greedy curve (a report's "curve": its
    env_steps and eval/<metric> lists): steps to 90 % of the greedy-success and r_ind plateaus
    (from where the curve stays there), each curve's AUC, plateau and the spread of its last 20 %;
    for a policy that learns nothing not those it learns, it converges at 0."""
    steps = list(curve.get("env_steps") or [])
    curves: dict[str, dict] = {}  # curve metric -> its convergence()
    res = {}
    for m in (m for m in M.METRICS if m.of_curve):
        of = m.reduce.of
        if of not in curves:
            curves[of] = M.convergence(curve.get(f"eval/{of}") or [None] * len(steps), steps)  # None: not logged
        res[m.name] = None if m.reduce.learned and not learns else curves[of][m.reduce.statistic]
    return res


def convergence_of(run_dir: str, seeds: list[int], learns: bool = True) -> list[dict]:
    """Per seed: `curve_statistics` of its greedy curve, and the curve (with the wall clock at each
    of its points, compilation included)."""
    rows = read_metrics(os.path.join(run_dir, CURVE_FILE))
    out = []
    for seed in seeds:
        mine = sorted((r for r in rows if r["seed"] == seed), key=lambda r: r["train/env_steps"])
        curve = {"env_steps": [r["train/env_steps"] for r in mine],
                 **{k: [r.get(k) for r in mine] for k in mine[0] if k.startswith(("eval/", "time/"))}} if mine else {}
        out.append({**curve_statistics(curve, learns), "curve": curve})
    return out
