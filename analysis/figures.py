"""Figures of the study: training convergence (paper Fig. 3), reward histograms (Fig. 4), controls.

Pure with respect to IO: every function takes DataFrames (the loader's tidy tables) and returns
numbers, tables or a matplotlib Figure; `analysis.cli` renders and saves them. Figures are built
on `matplotlib.figure.Figure` (no pyplot state) inside `style()`, a fixed rcParams context, so a
rerun on the same data gives the same bytes.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from analysis import stats  # noqa: E402
from analysis.paper import CONTROL_ORDER, PAPER_CONVERGENCE, PROJECTIONS, ZONES  # noqa: E402
from analysis.stats import stable_seed  # noqa: E402
from study.config import AGENT_KINDS, EVAL_ENVIRONMENTS, Environment  # noqa: E402

SMOOTHING_WINDOW = 100
"""episodes in the moving average of the training curves (the paper's 100)"""
CONVERGENCE_TOLERANCE = 0.05
"""a curve has converged from the first episode after which it stays within 5% of its final level"""


KIND_COLORS = {"nominal": "#555555", "robust-l1": "#1f77b4", "robust-l2": "#d95f02"}
ENV_COLORS = {"nominal": "#333333", "mas-l1": "#c0392b", "mas-l2": "#c0392b", "random-l1": "#7f8c8d",
              "random-l2": "#7f8c8d", "random-full-l1": "#8e44ad", "random-full-l2": "#8e44ad"}

RC = {
    "font.family": "DejaVu Sans",
    "font.size": 9.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "figure.dpi": 100.0,
    "savefig.dpi": 150.0,
    "savefig.bbox": "standard",
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.4,
    "pdf.fonttype": 42,
    "svg.hashsalt": "mas-robust-rl",
    "svg.fonttype": "none",
    "path.simplify": True,
}
"""rcParams of every figure (over matplotlib's defaults), fixed so output bytes do not depend on a user's matplotlibrc"""


@contextmanager
def style():
    """matplotlib's defaults plus RC, restored on exit."""
    with matplotlib.rc_context():
        matplotlib.rcdefaults()
        matplotlib.rcParams.update(RC)
        yield


def _kinds(frame: pd.DataFrame) -> list[str]:
    present = set(frame["kind"])
    return [kind for kind in AGENT_KINDS if kind in present]


def _env_label(environment: str) -> str:
    return "nominal env" if environment == "nominal" else f"{environment} env"


# --------------------------------------------------------------------------- convergence (Fig. 3)


@dataclass(frozen=True)
class Curve:
    """The smoothed seed-mean training curve of one agent kind."""

    kind: str
    episodes: np.ndarray  # (p,) episode that ends each window
    mean: np.ndarray  # (p,) seed mean of the smoothed curves (= smoothed seed mean)
    low: np.ndarray  # (p,) 95% bootstrap band of the seed mean
    high: np.ndarray
    per_seed: np.ndarray  # (k, p) smoothed curve of each seed
    seeds: tuple[int, ...]
    window: int
    n_episodes: int
    convergence_episode: int
    seed_convergence_episodes: tuple[int, ...]
    """each seed's own convergence episode (its smoothed curve against its own final level)"""


def convergence_curves(train: pd.DataFrame, *, window: int = SMOOTHING_WINDOW, n_resamples: int = 2000,
                       tolerance: float = CONVERGENCE_TOLERANCE) -> dict[str, Curve]:
    """Per agent kind: scaled training reward, smoothed per seed with a window-episode moving average.

    The window is min(window, n_episodes); seeds are cut to their common episode count. The seed
    mean equals the moving average of the seed-mean reward (the paper's order), the band is the
    95% bootstrap CI of the seed mean (stats.bootstrap_curve_band over seeds, seeded by kind).
    """
    curves = {}
    for kind in _kinds(train):
        rows = train[train["kind"] == kind]
        seeds = tuple(sorted(rows["seed"].unique().tolist()))
        series = [rows[rows["seed"] == seed].sort_values("episode")["return_scaled"].to_numpy() for seed in seeds]
        n = min(len(s) for s in series)
        raw = np.stack([s[:n] for s in series])  # (k, n)
        w = min(window, n)
        smoothed = stats.moving_average(raw, w)  # (k, n - w + 1)
        episodes = np.arange(w, n + 1)
        mean = smoothed.mean(axis=0)
        low, high = stats.bootstrap_curve_band(smoothed, n_resamples=n_resamples,
                                               seed=stable_seed("convergence", kind))
        converged = int(stats.convergence_episode(mean, episodes, tolerance=tolerance))
        per_seed = tuple(int(stats.convergence_episode(curve, episodes, tolerance=tolerance)) for curve in smoothed)
        curves[kind] = Curve(kind, episodes, mean, low, high, smoothed, seeds, w, n, converged, per_seed)
    return curves


def convergence_table(curves: dict[str, Curve]) -> pd.DataFrame:
    """One row per kind: convergence episode, final level (with its band), and the paper's value."""
    rows = []
    for kind, curve in curves.items():
        rows.append({
            "kind": kind,
            "n_seeds": len(curve.seeds),
            "n_episodes": curve.n_episodes,
            "window": curve.window,
            "convergence_episode": curve.convergence_episode,
            "final_level": float(curve.mean[-1]),
            "final_level_ci_low": float(curve.low[-1]),
            "final_level_ci_high": float(curve.high[-1]),
            "paper_convergence_episode": PAPER_CONVERGENCE.get(kind, np.nan),
            "seed_convergence_episodes": " ".join(str(e) for e in curve.seed_convergence_episodes),
        })
    return pd.DataFrame(rows)


def plot_convergence(curves: dict[str, Curve], title: str = "") -> Figure:
    """Seed-mean smoothed training reward per kind, its 95% band, and each convergence episode.

    title: what the curves are (default 'Training reward'); the smoothing and the band are said after it."""
    with style():
        fig = Figure(figsize=(7.0, 4.0))
        ax = fig.add_subplot()
        for kind, curve in curves.items():
            color = KIND_COLORS.get(kind, "black")
            marker = "o" if len(curve.episodes) < 2 else None
            label = (f"{kind} ({len(curve.seeds)} seed{'s' if len(curve.seeds) > 1 else ''}), "
                     f"converged at {curve.convergence_episode}")
            ax.fill_between(curve.episodes, curve.low, curve.high, color=color, alpha=0.18, linewidth=0)
            ax.plot(curve.episodes, curve.mean, color=color, marker=marker, label=label,
                    linestyle="--" if kind == "nominal" else "-")
            level = curve.mean[curve.episodes == curve.convergence_episode][0]
            ax.axvline(curve.convergence_episode, color=color, linewidth=0.8, linestyle=":")
            ax.plot([curve.convergence_episode], [level], marker="D", color=color, markersize=5,
                    markeredgecolor="white", linestyle="none")
        n_max = max(curve.n_episodes for curve in curves.values())
        for kind, episode in PAPER_CONVERGENCE.items():
            if kind in curves and episode <= n_max:
                ax.plot([episode], [0], transform=ax.get_xaxis_transform(), marker="^", markersize=7,
                        color=KIND_COLORS[kind], clip_on=False, linestyle="none",
                        label=f"paper: {kind} converges ~{episode}")
        window = max(curve.window for curve in curves.values())
        ax.set_xlabel(f"training episode (end of the {window}-episode moving-average window)")
        ax.set_ylabel("training reward / 100")
        ax.set_title(f"{title or 'Training reward'}: seed mean, {window}-episode moving average\n"
                     "band: 95% bootstrap CI of the seed mean; diamond: convergence (the curve stays within 5% of "
                     "its final level)", fontsize=8)
        ax.legend(loc="lower right", frameon=True)
    return fig


# --------------------------------------------------------------------------- histograms (Fig. 4)


def histogram_bins(values, *, max_bins: int = 80) -> np.ndarray:
    """Bin edges on multiples of a round width (0.1 if it fits), spanning the data and [0, 3]."""
    values = np.asarray(values, dtype=np.float64)
    lo, hi = min(float(values.min()), 0.0), max(float(values.max()), 3.0)
    for width in (0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0):
        first, last = np.floor(lo / width + 1e-9), np.ceil(hi / width - 1e-9)
        if last - first <= max_bins:
            break
    if last == first:
        last = first + 1
    return np.arange(first, last + 1) * width


def histogram_cells(projection: str) -> list[tuple[str, str]]:
    """(environment, agent) of the 2 x 2 grid: rows nominal and MAS env, columns nominal and robust agent."""
    return [(env, agent) for env in ("nominal", Environment("mas", projection).name)
            for agent in ("nominal", f"robust-{projection}")]


def histogram_values(eval_df: pd.DataFrame) -> np.ndarray:
    """All scaled rewards shown in either histogram grid (for shared bins across both projections)."""
    keys = {cell for p in PROJECTIONS for cell in histogram_cells(p)}
    mask = np.zeros(len(eval_df), dtype=bool)
    for environment, agent in keys:
        mask |= ((eval_df["environment"] == environment) & (eval_df["kind"] == agent)).to_numpy()
    return eval_df.loc[mask, "return_scaled"].to_numpy()


def plot_histograms(eval_df: pd.DataFrame, projection: str, *, bins=None, paper: dict | None = None) -> Figure:
    """Fig. 4 for one projection: 2 x 2 histograms of per-episode scaled reward, shared bins and axes.

    paper: optional {(agent, environment): (mean, std)} shown beside ours in each panel.
    """
    if projection not in PROJECTIONS:
        raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
    if bins is None:
        bins = histogram_bins(histogram_values(eval_df))
    bins = np.asarray(bins, dtype=np.float64)
    with style():
        fig = Figure(figsize=(7.0, 5.2))
        axes = fig.subplots(2, 2, sharex=True, sharey=True)
        counts_max = 1
        for (environment, agent), ax in zip(histogram_cells(projection), axes.ravel()):
            values = eval_df.loc[(eval_df["kind"] == agent) & (eval_df["environment"] == environment),
                                 "return_scaled"].to_numpy()
            for lo, hi, _, color in ZONES:
                left, right = max(lo, bins[0]), min(hi, bins[-1])
                if right > left:
                    ax.axvspan(left, right, color=color, alpha=0.10, linewidth=0)
            counts, _, _ = ax.hist(values, bins=bins, color=KIND_COLORS.get(agent, "black"), alpha=0.85,
                                   edgecolor="white", linewidth=0.3)
            counts_max = max(counts_max, int(counts.max()) if len(counts) else 1)
            n_seeds = eval_df.loc[(eval_df["kind"] == agent) & (eval_df["environment"] == environment), "seed"].nunique()
            summary = stats.describe(values)
            ax.axvline(summary.mean, color="black", linewidth=1.0, linestyle="--")
            std = "n/a" if np.isnan(summary.std) else f"{summary.std:.2f}"
            text = f"mean {summary.mean:.2f}, std {std}\n{summary.n} episodes, {n_seeds} seed{'s' if n_seeds > 1 else ''}"
            if paper and (agent, environment) in paper:
                text += "\npaper: {:.2f} \u00b1 {:.2f}".format(*paper[(agent, environment)])
            ax.text(0.02, 0.97, text, transform=ax.transAxes, va="top", ha="left", fontsize=7.5,
                    bbox={"boxstyle": "round,pad=0.3", "facecolor": "white", "alpha": 0.85, "linewidth": 0.4})
            ax.set_title(f"{agent} agent, {_env_label(environment)}")
        ax.set_xlim(bins[0], bins[-1])
        ax.set_ylim(0, counts_max * 1.5)
        for ax in axes[1]:
            ax.set_xlabel("evaluation reward / 100 (per episode)")
        for ax in axes[:, 0]:
            ax.set_ylabel("episodes")
        handles = [Patch(color=color, alpha=0.25, label=label) for _, _, label, color in ZONES]
        fig.legend(handles=handles, loc="lower center", ncol=3, frameon=False, fontsize=7.5,
                   bbox_to_anchor=(0.5, 0.0))
        axes[0, 0].yaxis.set_major_locator(MaxNLocator(integer=True))
        fig.suptitle(f"$\\ell_{projection[1:]}$ projection: per-episode evaluation reward / 100 "
                     "(dashed line: mean)", fontsize=9)
        fig.subplots_adjust(left=0.09, right=0.98, top=0.91, bottom=0.15, hspace=0.25, wspace=0.08)
    return fig


# --------------------------------------------------------------------------- controls (beyond the paper)


def plot_controls(controls: pd.DataFrame, eval_df: pd.DataFrame) -> Figure:
    """Per agent, mean scaled reward with its 95% CI in each of the 5 environments; dots: seed means.

    controls: rows with columns agent, environment, mean, ci_low, ci_high (the 'controls'
    section of analysis.table.summary_table), so the figure shows the table's numbers.
    """
    agents = [agent for agent in AGENT_KINDS if agent in set(controls["agent"])]
    environments = [env for env in CONTROL_ORDER if env in set(controls["environment"])]
    environments += [env for env in EVAL_ENVIRONMENTS if env in set(controls["environment"]) and env not in environments]
    seed_means = eval_df.groupby(["kind", "environment", "seed"], sort=True)["return_scaled"].mean()
    with style():
        fig = Figure(figsize=(8.0, 3.6))
        axes = np.atleast_1d(fig.subplots(1, len(agents), sharey=True))
        for ax, agent in zip(axes, agents):
            for x, environment in enumerate(environments):
                row = controls[(controls["agent"] == agent) & (controls["environment"] == environment)]
                if row.empty:
                    continue
                row = row.iloc[0]
                color = ENV_COLORS.get(environment, "black")
                ax.errorbar([x], [row["mean"]], yerr=[[row["mean"] - row["ci_low"]], [row["ci_high"] - row["mean"]]],
                            fmt="o", color=color, capsize=3, markersize=5, linewidth=1.2)
                if (agent, environment) in seed_means.index:
                    dots = seed_means.loc[(agent, environment)].to_numpy()
                    offsets = np.linspace(-0.18, 0.18, len(dots)) if len(dots) > 1 else np.zeros(1)
                    ax.plot(x + 0.28 + offsets * 0.5, dots, linestyle="none", marker=".", color=color, alpha=0.55,
                            markersize=4)
            for lo, hi, _, zone_color in ZONES:
                if np.isfinite(lo):
                    ax.axhline(lo, color=zone_color, linewidth=0.6, linestyle=":")
            ax.set_xticks(range(len(environments)))
            ax.set_xticklabels(environments, rotation=30, ha="right")
            ax.set_xlim(-0.6, len(environments) - 0.4)
            ax.set_title(f"{agent} agent")
        axes[0].set_ylabel("evaluation reward / 100")
        fig.suptitle("Controls: MAS attack (red) vs random perturbation of the same budget (grey)\n"
                     "mean and 95% bootstrap CI over episodes; small dots: seed means", fontsize=8.5)
        fig.subplots_adjust(left=0.08, right=0.99, top=0.84, bottom=0.2, wspace=0.08)
    return fig
