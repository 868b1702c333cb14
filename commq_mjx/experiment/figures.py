"""Figures (matplotlib, Agg): of one evaluation, the paper's Figures 5-8 for a single run; of a
comparison, its bars with intervals and its learning curves."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation, patches  # noqa: E402

from commq_mjx import metrics as M  # noqa: E402
from commq_mjx.layout import scenario_layout  # noqa: E402

COLOURS = plt.get_cmap("tab10").colors


def _arena(ax, cfg, layout=True):
    L = cfg.arena
    ax.set_xlim(0, L)
    ax.set_ylim(0, L)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.add_patch(patches.Rectangle((0, 0), L, L, fill=False, lw=1.5, color="k"))
    for o in cfg.obstacle_set:
        ax.add_patch(patches.Polygon(o.outline(), closed=True, color="0.35"))
    if layout:
        lay = scenario_layout(cfg)
        for k, (c, h) in enumerate(zip(lay.deploy_centers, lay.deploy_half)):
            ax.add_patch(patches.Rectangle(c - h, *(2 * h), color=COLOURS[k % 10], alpha=0.15))


def initial_layout(env, first, final, path):
    cfg = env.scenario
    labels = final["task_labels"][0]
    pos, head = first["pos"][0], first["heading"][0]
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    _arena(ax, cfg)
    for k in range(cfg.num_communities):
        m = labels == k
        ax.quiver(pos[m, 0], pos[m, 1], np.cos(head[m]), np.sin(head[m]), color=COLOURS[k % 10],
                  scale=30, width=0.006, label=f"community {k}")
        ax.scatter(final["goal"][0][m, 0], final["goal"][0][m, 1], marker="x", s=12, color=COLOURS[k % 10])
    ax.set_title("Initial layout: deployment regions, headings, goals (x)")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def trajectories(env, first, traj, final, path):
    cfg = env.scenario
    labels = final["task_labels"][0]
    xy = np.concatenate([first["pos"][None, 0], traj["pos"][:, 0]], 0)  # (T+1, N, 2)
    arrived = np.asarray(final["arrived"][0], bool)
    fig, ax = plt.subplots(figsize=(5.2, 5.2))
    _arena(ax, cfg)
    for i in range(cfg.num_robots):
        c = COLOURS[labels[i] % 10]
        ax.plot(xy[:, i, 0], xy[:, i, 1], color=c, lw=0.8, label=f"community {labels[i]}"
                if i == int(np.argmax(labels == labels[i])) else None)
        ax.scatter(*xy[-1, i], color=c, s=10, marker="o" if arrived[i] else "x")
    ax.scatter(final["goal"][0][:, 0], final["goal"][0][:, 1], s=14, facecolors="none", edgecolors="k", lw=0.5,
               label="goals")
    ax.scatter([], [], color="k", s=10, marker="o", label="arrived")
    ax.scatter([], [], color="k", s=10, marker="x", label="not arrived")
    ax.legend(loc="upper right", fontsize=6)
    ax.set_title(f"Trajectories of episode 0 ({arrived.mean():.0%} arrived)")
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def _community_legend(ax, num_communities, goals=True, **kw):
    """A legend entry per community (its colour) and, with `goals`, one for the goal marker."""
    handles = [ax.scatter([], [], color=COLOURS[k % 10], s=14, label=f"community {k}") for k in range(num_communities)]
    if goals:
        handles.append(ax.scatter([], [], color="k", marker="x", s=14, lw=0.8, label="goals"))
    ax.legend(handles=handles, **{"loc": "upper right", "fontsize": 6, "framealpha": 0.8, **kw})


def episode_animation(env, first, traj, final, path, every: int = 6, pixels: int = 480):
    """Episode 0 as a GIF of `pixels` x `pixels`: robots coloured by community, their goals (x),
    a legend by community."""
    cfg = env.scenario
    labels = final["task_labels"][0]
    xy = np.concatenate([first["pos"][None, 0], traj["pos"][:, 0]], 0)[::every]
    dpi = 80
    fig, ax = plt.subplots(figsize=(pixels / dpi, pixels / dpi))
    _arena(ax, cfg, layout=False)
    colours = [COLOURS[k % 10] for k in labels]
    ax.scatter(final["goal"][0][:, 0], final["goal"][0][:, 1], marker="x", s=18, lw=0.8, c=colours)
    dots = ax.scatter(xy[0, :, 0], xy[0, :, 1], c=colours, s=16)
    _community_legend(ax, cfg.num_communities)
    title = ax.set_title("t = 0.0 s")
    fig.tight_layout()

    def frame(t):
        dots.set_offsets(xy[t])
        title.set_text(f"t = {t * every * cfg.decision_dt:.1f} s")
        return dots, title

    anim = animation.FuncAnimation(fig, frame, frames=len(xy), blit=False)
    anim.save(path, writer=animation.PillowWriter(fps=15), dpi=dpi)
    plt.close(fig)


def learning_curve(result, path):
    """A run's learning curve: the greedy evaluations on held-out layouts (curve.jsonl, per seed)
    on the left, the training return (with exploration, metrics.jsonl) on the right."""
    greedy = result.get("greedy_curves", {})
    train = result.get("learning_curves", {})
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.4))
    for seed, lc in greedy.items():
        x = np.asarray(lc["env_steps"])
        y = np.asarray([np.nan if v is None else v for v in lc.get("eval/success_rate", [None] * len(x))], float)
        ok = ~np.isnan(y)
        axs[0].plot(x[ok], y[ok], marker=".", lw=1, label=f"seed {seed}")
    if not greedy:
        axs[0].text(0.5, 0.5, "no greedy evaluations\n(trained with loop.eval_every 0)", ha="center",
                    va="center", transform=axs[0].transAxes, fontsize=8)
    axs[0].set_ylim(-0.03, 1.03)
    axs[0].set_xlabel("training env steps")
    axs[0].set_ylabel("greedy success (held-out layouts)")
    axs[0].set_title("Greedy evaluations during training", fontsize=9)
    for seed, lc in train.items():
        x = np.asarray(lc["env_steps"])
        y = np.asarray([np.nan if v is None else v for v in lc["episode_return"]], float)
        ok = ~np.isnan(y)
        axs[1].plot(x[ok], y[ok], marker=".", lw=1, label=f"seed {seed}")
    axs[1].set_xlabel("training env steps")
    axs[1].set_ylabel("episode return\n(training, with exploration)")
    axs[1].set_title("Training return", fontsize=9)
    for ax, curves in zip(axs, (greedy, train)):
        if curves and len(curves) <= 10:
            ax.legend(fontsize=6)
    note = result.get("curves_note")  # evaluated on another world: the curves are still training's
    fig.suptitle(f"Learning curve ({result['agent']})" + (f"\n{note}" if note else ""),
                 fontsize=9 if note else None)
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def path_efficiency_figure(env, final, result, path):
    eff = M.path_efficiency(final["start_pos"], final["goal"], final["path_length"], final["arrived"],
                          env.scenario.goal_radius).ravel()
    eff = eff[~np.isnan(eff)]
    fig, axs = plt.subplots(1, 2, figsize=(7, 3))
    axs[0].hist(eff, bins=20, range=(0, 1), color=COLOURS[0])
    axs[0].set_xlabel("path efficiency (straight / driven)")
    axs[0].set_ylabel("arrived robots")
    a = np.asarray(final["arrival_step"], float).ravel()
    a = a[a >= 0] * env.scenario.decision_dt
    axs[1].hist(a, bins=20, color=COLOURS[1])
    axs[1].set_xlabel("arrival time (s)")
    fig.suptitle(f"Path efficiency: success {result['success_rate']:.2f}, "
                 f"mean efficiency {result['path_efficiency'] or float('nan'):.2f}")
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def cooperation_figure(env, traj, path):
    fig = _cooperation(env, traj)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def _cooperation(env, traj):
    run = traj["running"].astype(float)
    t = np.arange(run.shape[0]) * env.scenario.decision_dt
    den = np.maximum(run.sum(1), 1)
    fe = (traj["metrics"]["env/formation_error"] * run).sum(1) / den
    cf = (traj["metrics"]["env/conflicts"] * run).sum(1) / den
    co = (traj["metrics"]["env/collisions"] * run).sum(1) / den
    # constrained: tight_layout left the right panel's y label inside the left panel
    fig, axs = plt.subplots(1, 2, figsize=(7, 3), layout="constrained")
    axs[0].plot(t, fe)
    axs[0].set_xlabel("time (s)")
    axs[0].set_ylabel("formation error (m)")
    axs[1].plot(t, cf, label="conflict pairs")
    axs[1].plot(t, co, label="collision pairs")
    axs[1].set_xlabel("time (s)")
    axs[1].set_ylabel("robot pairs\n(mean over episodes)")
    axs[1].legend(fontsize=7)
    fig.suptitle("Cooperation and safety (mean over episodes)")
    return fig


def draw_all(env, first, traj, final, result, out_dir):
    j = lambda name: os.path.join(out_dir, name)
    initial_layout(env, first, final, j("layout.png"))
    trajectories(env, first, traj, final, j("trajectories.png"))
    episode_animation(env, first, traj, final, j("episode.gif"))
    learning_curve(result, j("learning_curve.png"))
    path_efficiency_figure(env, final, result, j("path_efficiency.png"))
    cooperation_figure(env, traj, j("cooperation.png"))


# ----------------------------------------------------------------------------- a comparison

def comparison_bars(stats: dict, arms: list, path: str) -> None:
    """Each arm's mean of the metrics the table shows in "bars", with its 95 % bootstrap interval
    (`statistics.statistics`)."""
    shown = M.shown_in("bars")
    fig, axs = plt.subplots(1, len(shown), figsize=(2.7 * len(shown), 3.3), squeeze=False)
    for ax, metric in zip(axs[0], shown):
        m = metric.name
        cells = [(i, stats["table"][m][a]) for i, a in enumerate(arms) if stats["table"][m][a]["mean"] is not None]
        x = np.asarray([i for i, _ in cells])
        mv = np.asarray([c["mean"] for _, c in cells])
        # an interval of identical seeds (a fixed policy) can sit a rounding error off its mean
        err = np.maximum(np.asarray([[c["mean"] - c["ci95"][0], c["ci95"][1] - c["mean"]] for _, c in cells]).T, 0.0)
        ax.bar(x, mv, yerr=err if len(mv) else None, capsize=3, color=[COLOURS[i % 10] for i in x])
        ax.set_xticks(np.arange(len(arms)), arms, rotation=40, fontsize=6, ha="right")
        arrow = "" if metric.higher_is_better is None else " (higher is better)" if metric.higher_is_better else \
            " (lower is better)"
        ax.set_title(metric.label + arrow, fontsize=8)
        ax.set_ylabel("mean over seeds" + (f", {metric.unit}" if metric.unit else ""), fontsize=7)
        if len(mv) and np.allclose(mv, 0.0) and np.allclose(err, 0.0):  # all zero: no band of +-0.04 around it
            ax.set_ylim(0.0, 1.0)
            ax.text(0.5, 0.5, "0 for every arm", transform=ax.transAxes, ha="center", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def _values(c: dict, key: str, n: int) -> list:
    # a curve written before this metric was declared has none of it
    return [np.nan if v is None else v for v in (c.get(key) or [None] * n)[:n]]


def curve_sources(curve_episodes: dict | None = None, table_episodes: int | None = None) -> tuple[str, str]:
    """(title, caption) of learning_curves.png naming where its values come from: the curves
    from training's greedy evaluations (loop.eval_episodes per seed, layouts of
    loop.eval_layout_seed), the report's table from the held-out evaluation after training
    (--episodes per seed, layouts of --eval-seed). Fewer, other episodes: their values differ."""
    counts = {a: n for a, n in (curve_episodes or {}).items()}
    if not counts or None in counts.values():
        during = "episodes per seed not recorded"
    elif len(set(counts.values())) == 1:
        during = f"{next(iter(counts.values()))} episodes per seed"
    else:
        during = "episodes per seed: " + ", ".join(f"{n} ({a})" for a, n in counts.items())
    after = "episodes per seed not recorded" if table_episodes is None else f"{table_episodes} episodes per seed"
    title = "Greedy learning curves: training's evaluations, not the table's held-out episodes"
    caption = (f"Curves and dashed fixed-policy lines: greedy evaluations during training (loop.eval_episodes: "
               f"{during}, layouts of loop.eval_layout_seed).\nDiamonds and 'table' in the legend: the report's "
               f"table, the held-out evaluation after training (--episodes: {after}, layouts of --eval-seed).")
    return title, caption


def curves_figure(results: dict[str, list[dict]], fixed=(), table: dict | None = None,
                  curve_episodes: dict | None = None, table_episodes: int | None = None):
    """The figure of `comparison_curves`."""
    panels = [(m.name, f"greedy {m.titled}") for m in M.shown_in("curve_panels")]
    fig, axs = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.9), squeeze=False)
    axs = axs[0]
    held_out = lambda metric, arm: ((table or {}).get(metric, {}).get(arm) or {}).get("mean")
    for i, (arm, runs) in enumerate(results.items()):
        curves = [r["curve"] for r in runs if r.get("curve") and r["curve"].get("env_steps")]
        if not curves:
            continue
        n = min(len(c["env_steps"]) for c in curves)
        x = np.asarray(curves[0]["env_steps"][:n], float)
        color = COLOURS[i % 10]
        for ax, (metric, title) in zip(axs, panels):
            y = np.asarray([_values(c, f"eval/{metric}", n) for c in curves], float)
            after = held_out(metric, arm)
            table_text = "" if after is None else f"; table {after:.3g}"
            if arm in fixed:
                level = float(np.nanmean(y)) if np.isfinite(y).any() else np.nan
                ax.axhline(level, color=color, ls="--", lw=1.2,
                           label=f"{arm} (fixed policy: {level:.3g} during training{table_text})")
            else:
                mean = np.nanmean(y, axis=0)
                lo, hi = _band(y)
                ax.plot(x, mean, color=color, label=f"{arm} ({len(curves)} seeds{table_text})")
                ax.fill_between(x, lo, hi, color=color, alpha=0.18, lw=0)
            if after is not None:  # the table's value where the curve ends (a line's: the right edge)
                where = {"transform": ax.get_yaxis_transform()} if arm in fixed else {}
                ax.scatter([0.98 if arm in fixed else x[-1]], [after], marker="D", s=22, facecolors="none",
                           edgecolors=color, zorder=3, **where)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("training env steps")
            ax.set_ylabel(title, fontsize=8)
    axs[0].legend(fontsize=6)
    title, caption = curve_sources(curve_episodes, table_episodes)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.text(0.01, 0.01, caption, fontsize=6.5, ha="left", va="bottom")
    return fig


def comparison_curves(results: dict[str, list[dict]], path: str, fixed=(), table: dict | None = None,
                      curve_episodes: dict | None = None, table_episodes: int | None = None) -> None:
    """Greedy learning curves of the metrics the table shows in "curve_panels": mean over seeds
    with a 95 % bootstrap band. They are training's evaluations (`curve_sources`), so they and
    the report's table (`table`: statistics' table, its held-out means drawn as diamonds at the
    curves' ends) disagree by their episodes; the figure says so. An arm in `fixed` (its learner
    learns nothing) is a horizontal reference line across the whole plot at its level on the
    curves' episodes, its table value in its legend."""
    fig = curves_figure(results, fixed, table, curve_episodes, table_episodes)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def success_against_wallclock(results: dict[str, list[dict]], path: str, fixed=()) -> bool:
    """Greedy success (mean over seeds) against the wall-clock seconds of its evaluation since
    the arm's own training began (`time/wall_s`: its train() call, compilation and evaluations
    included), one line per learning arm: cost beside quality. Not since the process launched
    (`time/since_launch_s`): a comparison trains its arms one after another in one process, so
    that clock would charge each arm the ones before it. A curve without `time/wall_s` falls back
    to it, marked in the legend. An arm in `fixed` is a horizontal reference line. False (nothing
    written) when no curve has times."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    drawn = 0
    for i, (arm, runs) in enumerate(results.items()):
        curves = [r["curve"] for r in runs if r.get("curve") and r["curve"].get("env_steps")]
        if not curves:
            continue
        n = min(len(c["env_steps"]) for c in curves)
        y = np.asarray([_values(c, "eval/success_rate", n) for c in curves], float)
        color = COLOURS[i % 10]
        if arm in fixed:
            ax.axhline(float(np.nanmean(y)), color=color, ls="--", lw=1.2, label=f"{arm} (fixed policy)")
            continue
        key = "time/wall_s" if all(c.get("time/wall_s") for c in curves) else "time/since_launch_s"
        if not all(c.get(key) for c in curves):
            continue  # a curve written before the wall clock was kept
        t = np.nanmean(np.asarray([_values(c, key, n) for c in curves], float), axis=0)  # one program: one clock
        label = arm if key == "time/wall_s" else f"{arm} (since its process launched)"
        ax.plot(t, np.nanmean(y, axis=0), marker=".", ms=3, color=color, label=label)
        drawn += 1
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xlabel("wall-clock seconds since each arm's own training began (compilation and evaluations included)",
                  fontsize=8)
    ax.set_ylabel("greedy success (mean over seeds)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("Success against wall-clock time", fontsize=9)
    ax.legend(fontsize=6, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return True


def _band(y: np.ndarray, resamples: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """95 % percentile-bootstrap band of the mean over seeds (rows), per column."""
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(y), (resamples, len(y)))
    means = np.nanmean(y[idx], axis=1)
    return np.nanpercentile(means, 2.5, axis=0), np.nanpercentile(means, 97.5, axis=0)
