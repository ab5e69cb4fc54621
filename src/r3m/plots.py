"""Figures. They read results (run folders, results.json) or plot closed forms; never train.

Every figure is written atomically (to a temporary file, then renamed).
"""

from __future__ import annotations

import io
import math
import os
import statistics
from pathlib import Path
from typing import Any

from r3m.runs import atomic_write_bytes

__all__ = ["plot_bandit_rates", "plot_loss_shape"]


def _figure() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | os.PathLike[str]) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format=Path(path).suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight")
    _figure().close(fig)
    return atomic_write_bytes(path, buffer.getvalue())


def plot_loss_shape(
    path: str | os.PathLike[str], lams: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9)
) -> Path:
    """The R^3M loss and its pair weight ``min(sigmoid(-margin), lam)`` against the margin,
    beside the Bradley-Terry loss, for several ``lam`` (docs/losses.md)."""
    import torch

    from r3m.losses import bt_loss, r3m_loss, r3m_threshold

    plt = _figure()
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
    return _save(fig, path)


def plot_bandit_rates(summary: dict[str, Any], path: str | os.PathLike[str], dim: int) -> Path:
    """Log-log error ``||R_hat - R*||^2_Sigma0`` against n: one panel per outlier level,
    CE, R^3M (one lambda and best of grid) and clean-data MLE, with the Theorem's rate
    ``(d + 4 s) / n`` scaled by the median of ``clean_error * n / d`` (the constants are
    unknown)."""
    plt = _figure()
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
    return _save(fig, path)
