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
    fig.savefig(path, dpi=90)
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
    fig.savefig(path, dpi=90)
    plt.close(fig)


def episode_animation(env, first, traj, final, path, every: int = 6):
    cfg = env.scenario
    labels = final["task_labels"][0]
    xy = np.concatenate([first["pos"][None, 0], traj["pos"][:, 0]], 0)[::every]
    fig, ax = plt.subplots(figsize=(4, 4))
    _arena(ax, cfg, layout=False)
    dots = ax.scatter(xy[0, :, 0], xy[0, :, 1], c=[COLOURS[k % 10] for k in labels], s=10)
    title = ax.set_title("t = 0.0 s")

    def frame(t):
        dots.set_offsets(xy[t])
        title.set_text(f"t = {t * every * cfg.decision_dt:.1f} s")
        return dots, title

    anim = animation.FuncAnimation(fig, frame, frames=len(xy), blit=False)
    anim.save(path, writer=animation.PillowWriter(fps=15), dpi=60)
    plt.close(fig)


def learning_curve(result, path):
    curves = result.get("learning_curves", {})
    fig, ax = plt.subplots(figsize=(5, 3.2))
    for seed, lc in curves.items():
        x = np.asarray(lc["env_steps"])
        y = np.asarray([np.nan if v is None else v for v in lc["episode_return"]], float)
        ok = ~np.isnan(y)
        ax.plot(x[ok], y[ok], marker=".", lw=1, label=f"seed {seed}")
    if curves:
        ax.legend(fontsize=7)
    ax.set_xlabel("training env steps")
    ax.set_ylabel("episode return (training, with exploration)")
    ax.set_title(f"Learning curve ({result['agent']})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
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
    fig.savefig(path, dpi=90)
    plt.close(fig)


def cooperation_figure(env, traj, path):
    run = traj["running"].astype(float)
    t = np.arange(run.shape[0]) * env.scenario.decision_dt
    den = np.maximum(run.sum(1), 1)
    fe = (traj["metrics"]["env/formation_error"] * run).sum(1) / den
    cf = (traj["metrics"]["env/conflicts"] * run).sum(1) / den
    co = (traj["metrics"]["env/collisions"] * run).sum(1) / den
    fig, axs = plt.subplots(1, 2, figsize=(7, 3))
    axs[0].plot(t, fe)
    axs[0].set_xlabel("time (s)")
    axs[0].set_ylabel("formation error (m)")
    axs[1].plot(t, cf, label="conflict pairs")
    axs[1].plot(t, co, label="collision pairs")
    axs[1].set_xlabel("time (s)")
    axs[1].legend(fontsize=7)
    fig.suptitle("Cooperation and safety (mean over episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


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
    (`comparison.statistics`)."""
    bars = M.names("bars")
    fig, axs = plt.subplots(1, len(bars), figsize=(2.7 * len(bars), 3.1), squeeze=False)
    for ax, m in zip(axs[0], bars):
        cells = [(i, stats["table"][m][a]) for i, a in enumerate(arms) if stats["table"][m][a]["mean"] is not None]
        x = np.asarray([i for i, _ in cells])
        mv = np.asarray([c["mean"] for _, c in cells])
        # an interval of identical seeds (a fixed policy) can sit a rounding error off its mean
        err = np.maximum(np.asarray([[c["mean"] - c["ci95"][0], c["ci95"][1] - c["mean"]] for _, c in cells]).T, 0.0)
        ax.bar(x, mv, yerr=err if len(mv) else None, capsize=3, color=[COLOURS[i % 10] for i in x])
        ax.set_xticks(np.arange(len(arms)), arms, rotation=40, fontsize=6, ha="right")
        ax.set_title(m, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def comparison_curves(results: dict[str, list[dict]], path: str) -> None:
    """Greedy learning curves on the held-out layouts of the metrics the table shows in
    "curve_panels": mean over seeds with a 95 % bootstrap band."""
    panels = [(f"eval/{m.name}", f"greedy {m.label}") for m in M.shown_in("curve_panels")]
    fig, axs = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.3), squeeze=False)
    axs = axs[0]
    span = max((max(r["curve"]["env_steps"]) for rs in results.values() for r in rs
                if r.get("curve") and r["curve"].get("env_steps")), default=0)
    for i, (arm, runs) in enumerate(results.items()):
        curves = [r["curve"] for r in runs if r.get("curve")]
        if not curves:
            continue
        n = min(len(c["env_steps"]) for c in curves)
        x = np.asarray(curves[0]["env_steps"][:n], float)
        color = COLOURS[i % 10]
        fixed = x[-1] < 0.1 * span  # a policy that learns nothing ran one chunk: a level, not a curve
        for ax, (key, title) in zip(axs, panels):
            # a curve written before this metric was declared has none of it
            y = np.asarray([[np.nan if v is None else v for v in c.get(key, [None] * n)[:n]] for c in curves], float)
            mean = np.nanmean(y, axis=0)
            if fixed:
                ax.axhline(float(np.nanmean(mean)), color=color, ls="--", lw=1, label=f"{arm} (fixed policy)")
                ax.set_title(title, fontsize=9)
                continue
            lo, hi = _band(y)
            ax.plot(x, mean, color=color, label=f"{arm} ({len(curves)} seeds)")
            ax.fill_between(x, lo, hi, color=color, alpha=0.18, lw=0)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("training env steps")
    axs[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _band(y: np.ndarray, resamples: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """95 % percentile-bootstrap band of the mean over seeds (rows), per column."""
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(y), (resamples, len(y)))
    means = np.nanmean(y[idx], axis=1)
    return np.nanpercentile(means, 2.5, axis=0), np.nanpercentile(means, 97.5, axis=0)
