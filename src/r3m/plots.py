"""Figures. They read results (run folders, results.json) or plot closed forms; never train.

Every figure is written atomically (to a temporary file, then renamed).
"""

from __future__ import annotations

import io
import math
import os
import statistics
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from r3m.runs import atomic_write_bytes, create_file_bytes
from r3m.stats import Paired, summarize

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from r3m.bench.report import Comparison
    from r3m.control.report import ControlRunData

__all__ = [
    "ema",
    "plot_audit_margins",
    "plot_bandit_rates",
    "plot_bench_heatmap",
    "plot_control",
    "plot_demo",
    "plot_lam_sensitivity",
    "plot_loss_shape",
    "plot_margin_trajectories",
    "plot_score_vs_flips",
    "plot_score_vs_kl",
    "pyplot",
    "save_figure",
]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib  # lazy: matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib

    return plt


def save_figure(
    fig: Figure, path: str | os.PathLike[str], tight: bool = True, new_file: bool = False
) -> Path:
    """Render ``fig`` in the format of ``path``'s suffix (cropped to its content unless not
    ``tight``), write it atomically, close it; with ``new_file``, only where nothing exists
    at ``path`` when it is written (:func:`r3m.runs.create_file_bytes`)."""
    buffer = io.BytesIO()
    crop: dict[str, Any] = {"bbox_inches": "tight"} if tight else {}
    fig.savefig(buffer, format=Path(path).suffix.lstrip(".") or "png", dpi=120, **crop)
    pyplot().close(fig)
    write = create_file_bytes if new_file else atomic_write_bytes
    return write(path, buffer.getvalue())


def plot_loss_shape(
    path: str | os.PathLike[str], lams: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9)
) -> Path:
    """The R^3M loss and its pair weight ``min(sigmoid(-margin), lam)`` against the margin,
    beside the Bradley-Terry loss, for several ``lam`` (docs/losses.md)."""
    import torch  # lazy: torch

    from r3m.losses import bt_loss, r3m_loss, r3m_threshold  # lazy: torch

    plt = pyplot()
    margin = torch.linspace(-6, 6, 601, dtype=torch.float64, requires_grad=True)
    fig, (ax_loss, ax_weight) = plt.subplots(1, 2, figsize=(11, 4))
    bt = bt_loss(margin)
    (grad,) = torch.autograd.grad(bt.sum(), margin)
    x = margin.detach().numpy()
    ax_loss.plot(x, bt.detach().numpy(), "k", lw=2, label="CE (Bradley-Terry)")
    ax_weight.plot(x, -grad.numpy(), "k", lw=2, label="CE: sigmoid(-margin)")
    for lam in lams:
        loss, _ = r3m_loss(margin, lam)
        (grad,) = torch.autograd.grad(loss.sum(), margin)
        c = r3m_threshold(lam)
        ax_loss.plot(x, loss.detach().numpy(), label=f"R^3M lam={lam} (c={c:+.2f})")
        ax_weight.plot(x, -grad.numpy(), label=f"lam={lam}")
    ax_loss.set(
        xlabel="margin r(z_w) - r(z_l)",
        ylabel="per-pair loss",
        ylim=(0, 6.5),
        title="R^3M loss: BT above c = log(1/lam - 1), slope -lam below",
    )
    ax_weight.set(
        xlabel="margin r(z_w) - r(z_l)",
        ylabel="pair weight = -dloss/dmargin",
        title="weight sigmoid(-margin) capped at lam",
    )
    for ax in (ax_loss, ax_weight):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save_figure(fig, path, new_file=True)  # a path the user names: never replaced


def plot_bandit_rates(summary: dict[str, Any], path: str | os.PathLike[str], dim: int) -> Path:
    """Log-log error ``||R_hat - R*||^2_Sigma0`` against n: one panel per outlier level,
    CE, R^3M (one lambda and best of grid) and clean-data MLE, with the Theorem's rate
    ``(d + 4 s) / n`` scaled by the median of ``clean_error * n / d`` (the constants are
    unknown)."""
    plt = pyplot()
    cells = summary["cells"]
    levels = list(dict.fromkeys(c["level"] for c in cells))
    fig, axes = plt.subplots(
        1, len(levels), figsize=(3.6 * len(levels), 3.6), sharey=True, squeeze=False
    )
    lam = summary["r3m_lam"]
    for ax, level in zip(axes[0], levels, strict=True):
        here = sorted((c for c in cells if c["level"] == level), key=lambda c: c["n"])
        ns = [c["n"] for c in here]
        for key, label, style in (
            ("clean", "clean-data MLE", "k--"),
            ("ce", "CE", "C3-o"),
            ("r3m", f"R^3M lam={lam}", "C0-s"),
            ("r3m_best_of_grid", "R^3M best-of-grid", "C2-^"),
        ):
            means = [c[key][0] for c in here]
            errs = [c[key][1] for c in here]
            ax.errorbar(ns, means, yerr=errs, fmt=style, ms=4, capsize=2, label=label)
        anchor = statistics.median(c["clean"][0] * c["n"] / dim for c in here)
        rate = [anchor * (dim + 4 * c["s"]) / c["n"] for c in here]
        if all(math.isfinite(v) and v > 0 for v in rate):
            ax.plot(ns, rate, ":", color="gray", label="rate (d + 4s)/n")
        ax.set(xscale="log", yscale="log", xlabel="n", title=f"s = {level}")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("||R_hat - R*||^2_Sigma0")
    axes[0][-1].legend(fontsize=7)
    return save_figure(fig, path)


def ema(values: list[float], alpha: float = 0.2) -> list[float]:
    """Exponential moving average ``y_t = alpha * x_t + (1 - alpha) * y_{t-1}``, ``y_0 = x_0``
    (the paper smooths its learning curves with alpha = 0.2)."""
    out: list[float] = []
    for value in values:
        out.append(value if not out else alpha * value + (1 - alpha) * out[-1])
    return out


_COLORS = {"oracle": "black", "ce": "tab:blue", "r3m": "tab:red"}
_LABELS = {"oracle": "oracle (true reward)", "ce": "CE", "r3m": "R$^3$M"}


def plot_control(runs: list[ControlRunData], out_dir: str | os.PathLike[str]) -> list[Path]:
    """One figure per (env, noise): learning curves (mean over seeds, EMA alpha = 0.2),
    percentile plot (per-seed average returns, sorted) and outlier-ratio bars (share of
    corrupted labels among pairs with delta > 0 and delta = 0), CE vs R^3M vs oracle.

    Args:
        runs: :class:`r3m.control.report.ControlRunData` of the runs to draw; the oracle runs
            of an env appear on every noise's figure of that env.
        out_dir: folder for ``<env>__<noise>.png``.
    """

    plt = pyplot()
    written: list[Path] = []
    settings = sorted({(r.env_id, r.noise) for r in runs if r.method != "oracle"})
    if not settings:
        settings = sorted({(r.env_id, "") for r in runs})
    for env_id, noise in settings:
        chosen = [
            r for r in runs if r.env_id == env_id and (r.noise == noise or r.method == "oracle")
        ]
        fig, (curves, percentile, bars) = plt.subplots(1, 3, figsize=(15, 4))
        methods = [m for m in ("oracle", "ce", "r3m") if any(r.method == m for r in chosen)]
        for method in methods:
            group = [r for r in chosen if r.method == method]
            length = min(len(r.returns) for r in group)
            mean = np.mean([r.returns[:length] for r in group], axis=0)
            color, label = _COLORS[method], f"{_LABELS[method]} ({len(group)} seeds)"
            curves.plot(group[0].timesteps[:length], ema(mean.tolist()), color=color, label=label)
            per_seed = sorted(float(r.returns.mean()) for r in group)
            share = np.linspace(0, 100, len(per_seed)) if len(per_seed) > 1 else [50.0]
            percentile.plot(share, per_seed, "o-", color=color, label=label)
        curves.set(xlabel="timesteps", ylabel="true return (EMA 0.2)", title="learning curves")
        percentile.set(
            xlabel="percentile of seeds", ylabel="average true return", title="percentile plot"
        )
        robust = [r for r in chosen if r.method == "r3m" and r.stages]
        if robust:
            pos = [r.stages[-1].get("corrupted_among_delta_pos") for r in robust]
            zero = [r.stages[-1].get("corrupted_among_delta_zero") for r in robust]
            pos_mean, zero_mean = summarize(pos).mean, summarize(zero).mean
            bars.bar(["delta > 0", "delta = 0"], [pos_mean, zero_mean], color=["tab:red", "grey"])
        bars.set(ylabel="share of corrupted labels", title="R$^3$M outlier ratio (last stage)")
        curves.legend(fontsize=8)
        fig.suptitle(f"{env_id} {noise}".strip(), y=1.03)
        safe = f"{env_id}__{noise or 'oracle'}".replace(":", "_").replace("/", "-").replace("=", "")
        written.append(save_figure(fig, Path(out_dir) / f"{safe}.png"))
    return written


def plot_demo(
    rows: list[dict[str, Any]],
    runs: list[ControlRunData],
    path: str | os.PathLike[str],
    labels: dict[str, str],
) -> Path:
    """``make demo``'s figure: held-out accuracy seed by seed (a line joins one seed's
    methods; the mean and its 95% interval beside), the flagged set's precision and recall
    with 95% intervals, and the one-seed PPO learning curves (EMA 0.2) on R^3M's reward and
    on the true reward."""

    plt = pyplot()
    fig, (acc, flags, curves) = plt.subplots(1, 3, figsize=(15, 4.2))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    seeds = sorted({r["seed"] for r in rows})
    value = {(r["method"], r["seed"]): r for r in rows}
    x = np.arange(len(methods))
    for seed in seeds:
        acc.plot(x, [value[m, seed]["test_acc"] for m in methods], "-", color="grey", alpha=0.4)
    for i, method in enumerate(methods):
        s = summarize([value[method, seed]["test_acc"] for seed in seeds])
        color = "tab:red" if method.startswith("r3m") else "tab:blue" if i == 0 else "tab:green"
        acc.errorbar(i + 0.15, s.mean, yerr=[[s.mean - s.low], [s.high - s.mean]], fmt="o",
                     color=color, capsize=4)  # fmt: skip
    acc.set_xticks(x, [labels.get(m, m) for m in methods])
    acc.set(ylabel="held-out accuracy (true order)",
            title=f"paired, {len(seeds)} seeds: mean, 95% interval")  # fmt: skip
    flagger = next((m for m in methods if "precision" in value[m, seeds[0]]), None)
    if flagger is not None:
        parts = [summarize([value[flagger, seed][k] for seed in seeds])
                 for k in ("precision", "recall")]  # fmt: skip
        flags.bar([0, 1], [p.mean for p in parts], color=["tab:red", "salmon"],
                  yerr=[[p.mean - p.low for p in parts], [p.high - p.mean for p in parts]],
                  capsize=6)  # fmt: skip
        corrupted = summarize([value[flagger, seed]["corrupted"] for seed in seeds]).mean
        flags.axhline(corrupted, color="grey", linestyle="--", label="corrupted share")
        flags.set_xticks([0, 1], ["precision", "recall"])
        flags.set(ylim=(0, 1), title=f"{labels.get(flagger, flagger)}: delta > 0 vs corrupted")
        flags.legend(fontsize=8)
    for run in runs:
        color, label = _COLORS.get(run.method, "grey"), _LABELS.get(run.method, run.method)
        curves.plot(run.timesteps, ema(list(map(float, run.returns))), color=color, label=label)
    curves.set(xlabel="timesteps", ylabel="true return (EMA 0.2)",
               title="PPO end to end: one seed, a demonstration")  # fmt: skip
    curves.legend(fontsize=8)
    return save_figure(fig, path)


def plot_paired_cells(
    cells: list[tuple[str, Paired]], path: str | os.PathLike[str], xlabel: str
) -> Path:
    """One row per ``(label, Paired)`` cell, top to bottom: the mean paired difference with
    its 95% interval (a dot alone for a single pair), a line at 0, and the pairs where the
    first method is ahead (``k/n``) at the right; red where the interval excludes 0 above
    it, blue below it."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 0.45 * len(cells) + 1.2))
    for row, (_, result) in enumerate(cells):
        d = result.difference
        if result.n == 0:
            continue
        colour = "grey"
        if result.n > 1:
            if result.excludes_zero:
                colour = "tab:red" if d.mean > 0 else "tab:blue"
            ax.plot([d.low, d.high], [row, row], color=colour, lw=2)
        ax.plot([d.mean], [row], "o", color=colour)
        ax.annotate(f"{result.ahead}/{result.n}", (1.01, row), xycoords=("axes fraction", "data"),
                    va="center", fontsize=8)  # fmt: skip
    ax.axvline(0.0, color="black", lw=0.8)
    ax.set_yticks(range(len(cells)), [label for label, _ in cells], fontsize=8)
    ax.set_ylim(len(cells) - 0.5, -0.5)
    ax.set_xlabel(xlabel)
    return save_figure(fig, path)


def plot_bench_heatmap(
    comparisons: list[Comparison], path: str | os.PathLike[str], rule: str
) -> Path:
    """``r3m bench``'s heatmap: methods x (pool, noise), colour the mean paired difference
    of test accuracy to CE; a dot marks cells whose 95% interval excludes 0."""
    plt = pyplot()
    methods = list(dict.fromkeys(c.method for c in comparisons))
    cells = list(dict.fromkeys((c.pool, c.noise) for c in comparisons))
    values = [[math.nan] * len(cells) for _ in methods]
    marks = []
    for c in comparisons:
        i, j = methods.index(c.method), cells.index((c.pool, c.noise))
        values[i][j] = c.difference.difference.mean
        if c.difference.excludes_zero:
            marks.append((j, i))
    finite = [abs(v) for row in values for v in row if math.isfinite(v)]
    scale = max(finite, default=0.01) or 0.01
    fig, ax = plt.subplots(figsize=(1.0 + 0.45 * len(cells), 1.2 + 0.35 * len(methods)))
    image = ax.imshow(values, cmap="RdBu", vmin=-scale, vmax=scale, aspect="auto")
    for x, y in marks:
        ax.plot(x, y, "k.", markersize=4)
    ax.set_xticks(range(len(cells)))
    ax.set_xticklabels([f"{p.split('-')[0]} {n}" for p, n in cells], rotation=75, fontsize=7)
    ax.set_yticks(range(len(methods)))
    ax.set_yticklabels(methods, fontsize=8)
    ax.set_title(f"test accuracy minus CE ({rule} tuning); dot: 95% interval excludes 0",
                 fontsize=8)  # fmt: skip
    fig.colorbar(image, ax=ax, fraction=0.03)
    return save_figure(fig, path)


def plot_margin_trajectories(rows: list[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Margins of clean and corrupted training pairs over epochs (median and 5-95% band,
    mean over seeds), one panel per (noise, setting), with R^3M's thresholds for lambda 0.1,
    0.5 and 0.9 (``log(1/lam - 1)``: 2.2, 0, -2.2)."""
    from r3m.losses import r3m_threshold  # lazy: torch

    plt = pyplot()
    noises = list(dict.fromkeys(r["noise"] for r in rows))
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    fig, axes = plt.subplots(len(noises), len(settings), squeeze=False, sharey=True,
                             figsize=(3.2 * len(settings), 2.4 * len(noises)))  # fmt: skip
    for i, noise in enumerate(noises):
        for j, setting in enumerate(settings):
            ax = axes[i][j]
            mine = [r for r in rows if r["noise"] == noise and r["setting"] == setting]
            epochs = sorted({r["epoch"] for r in mine})
            for part, colour in (("clean", "tab:blue"), ("corrupted", "tab:red")):

                def mean(key: str, e: int, part: str = part, mine: list[Any] = mine) -> float:
                    name = f"{part}_{key}"
                    values = [r[name] for r in mine if r["epoch"] == e and name in r]
                    return statistics.fmean(values) if values else math.nan

                ax.plot(epochs, [mean("q50", e) for e in epochs], color=colour, label=part)
                ax.fill_between(
                    epochs,
                    [mean("q05", e) for e in epochs],
                    [mean("q95", e) for e in epochs],
                    color=colour,
                    alpha=0.15,
                )
            for lam, style in ((0.1, ":"), (0.5, "-"), (0.9, "--")):
                ax.axhline(r3m_threshold(lam), color="k", lw=0.7, ls=style)
            ax.set_title(f"{noise}\n{setting}", fontsize=7)
            ax.tick_params(labelsize=7)
            if i == len(noises) - 1:
                ax.set_xlabel("epoch", fontsize=7)
    axes[0][0].legend(fontsize=6)
    axes[0][0].set_ylabel("oriented margin", fontsize=7)
    return save_figure(fig, path)


Point = tuple[float, float, float]  # x, mean, standard error (NaN: drawn without a bar)
ScatterGroup = tuple[list[float], list[float], str, str]  # xs, ys, marker, colour


def _errorbar(ax: Axes, points: list[Point], label: str) -> None:
    errors = [0.0 if e != e else e for _, _, e in points]
    ax.errorbar([x for x, _, _ in points], [v for _, v, _ in points], errors,
                marker="o", capsize=3, label=label)  # fmt: skip


def plot_score_vs_flips(
    series: list[tuple[str, list[Point], bool]], path: str | os.PathLike[str], title: str
) -> Path:
    """Gold winning score against the share of flipped labels: one series per
    ``(label, points, with_error_bars)``, in order (crosses where not ``with_error_bars``);
    the legend beside the axes."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for label, points, bars in series:
        if bars:
            _errorbar(ax, points, label)
        else:
            ax.plot([x for x, _, _ in points], [v for _, v, _ in points], "x", label=label)
    ax.axhline(1.0, color="grey", lw=0.8, ls=":")
    ax.set(xlabel="share of flipped labels", ylabel="gold winning score vs reference",
           title=title)  # fmt: skip
    if ax.get_legend_handles_labels()[0]:  # no series, no legend
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    return save_figure(fig, path, tight=False)


def plot_lam_sensitivity(
    points: list[Point],
    baselines: list[tuple[str, float, str]],
    path: str | os.PathLike[str],
) -> Path:
    """R^3M-DPO's gold winning score at 30% flips against lambda, with each
    ``(label, value, colour)`` baseline as a dashed line."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    _errorbar(ax, points, "R^3M-DPO, 30% flips")
    for label, value, color in baselines:
        ax.axhline(value, ls="--", color=color, label=label)
    ax.set(xlabel="lambda", ylabel="gold winning score vs reference")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, tight=False)


def plot_score_vs_kl(
    groups: list[ScatterGroup],
    methods: tuple[str, ...],
    betas: tuple[tuple[str, str], ...],
    path: str | os.PathLike[str],
) -> Path:
    """Gold winning score against KL(policy || reference), log scale: each ``(kls, scores,
    marker, colour)`` group as points; the legend names ``methods`` by the colours C0, C1,
    ... and each ``(marker, beta)``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for kls, scores, marker, color in groups:
        ax.scatter(kls, scores, s=18, marker=marker, color=color)
    handles = [plt.Line2D([], [], ls="", marker="x", color=f"C{i}", label=name)
               for i, name in enumerate(methods)]  # fmt: skip
    handles += [plt.Line2D([], [], ls="", marker=m, color="k", label=f"beta {b}")
                for m, b in betas]  # fmt: skip
    ax.set(xscale="log", xlabel="KL(policy || reference), log scale",
           ylabel="gold winning score vs reference")  # fmt: skip
    ax.axhline(1.0, color="grey", lw=0.8, ls=":")
    ax.legend(handles=handles, fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.tight_layout()
    return save_figure(fig, path, tight=False)


def plot_audit_margins(
    margin: NDArray[np.float64],
    flagged: NDArray[np.bool_],
    threshold: float,
    path: str | os.PathLike[str],
) -> Path:
    """Histogram of an audit's held-out margins, its suspects' (``flagged``) margins over
    it, and R^3M's ``threshold`` (``delta_hist.png`` of ``r3m audit``)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    positive = margin[flagged]
    ax.hist(margin, bins=60, color="grey", alpha=0.7, label="held-out margin")
    if positive.size:
        ax.hist(positive, bins=30, color="tab:red", alpha=0.7, label="margin of suspects")
    ax.axvline(threshold, color="tab:red", ls="--", label="threshold log(1/lam - 1)")
    ax.set(xlabel="r(chosen) - r(rejected)", ylabel="pairs", title=f"{positive.size} suspects")
    ax.legend(fontsize=8)
    return save_figure(fig, path)
