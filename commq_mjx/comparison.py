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

# scipy.stats is imported where a statistic needs it: 3-4.5 s of import on the 2-core CPU, which
# `compare --help` and its bad-input errors would otherwise wait for.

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
    res = stats.permutation_test((a, b), lambda x, y: np.mean(x) - np.mean(y), n_resamples=PERMUTATIONS,
                                 alternative="two-sided", random_state=np.random.default_rng(0))
    return float(res.pvalue)


def p_floor(n_a: int, n_b: int) -> float:
    """The smallest two-sided p an exact permutation test of the means can give: 2 / C(n_a + n_b, n_a)."""
    return min(1.0, 2.0 / comb(n_a + n_b, n_a))


def _pair_tests(results: dict[str, list[dict]], table: dict, aware: str, base: str) -> dict:
    """Every metric of one pair: p, the arm with the better mean, significance, BH q."""
    from scipy import stats

    pair = {}
    for metric in M.shown_in("comparison"):
        m = metric.name
        p = permutation_p([r.get(m) for r in results[aware]], [r.get(m) for r in results[base]])
        ma, mb = table[m][aware]["mean"], table[m][base]["mean"]
        better = None
        if ma is not None and mb is not None and ma != mb:
            better = aware if (ma > mb) == metric.higher_is_better else base
        pair[f"{aware} vs {base}: {m}"] = {"p": p, "better": better, "significant": p is not None and p < 0.05}
    tested = [k for k, t in pair.items() if t["p"] is not None]
    if tested:  # Benjamini-Hochberg over this pair's metrics: many metrics, few seeds
        for k, qk in zip(tested, stats.false_discovery_control([pair[k]["p"] for k in tested])):
            pair[k]["q"] = float(qk)
    return pair


def statistics(results: dict[str, list[dict]], pairs) -> dict:
    """{"table": metric -> arm -> summarize, "tests": "A vs B: metric" -> test, "p_floor": pair -> p}
    of per-seed results (arm -> one dict of metrics per seed); pairs with an arm missing are skipped."""
    arms = list(results)
    table = {m: {a: summarize([r.get(m) for r in results[a]], i) for i, a in enumerate(arms)}
             for m in M.names("comparison")}
    tests, floors = {}, {}
    for aware, base in pairs:
        if aware in results and base in results:
            tests.update(_pair_tests(results, table, aware, base))
            floors[f"{aware} vs {base}"] = p_floor(len(results[aware]), len(results[base]))
    return {"table": table, "tests": tests, "p_floor": floors}


def convergence_of(run_dir: str, seeds: list[int], learns: bool = True) -> list[dict]:
    """Per seed: the table's learning-curve statistics (`metrics.Convergence`: steps to 90 % of
    the greedy-success and r_ind plateaus, each curve's AUC, plateau and the spread of its last
    20 %; for a policy that learns nothing not those it learns, it converges at 0) and the curve."""
    rows = read_metrics(os.path.join(run_dir, CURVE_FILE))
    stats = [m for m in M.METRICS if m.of_curve]
    out = []
    for seed in seeds:
        mine = sorted((r for r in rows if r["seed"] == seed), key=lambda r: r["train/env_steps"])
        steps = [r["train/env_steps"] for r in mine]
        curves: dict[str, dict] = {}  # curve metric -> its convergence()
        res = {}
        for m in stats:
            of = m.reduce.of
            if of not in curves:
                curves[of] = M.convergence([r.get(f"eval/{of}") for r in mine], steps)  # None: not logged
            res[m.name] = None if m.reduce.learned and not learns else curves[of][m.reduce.statistic]
        res["curve"] = {"env_steps": steps, **{k: [r[k] for r in mine] for k in mine[0] if k.startswith("eval/")}} \
            if mine else {}
        out.append(res)
    return out
