"""The tables and figures of the gold-judged LM experiment (docs/results/lm.md).

:func:`write_sentiment_report` turns results rows (one per finished run of
:mod:`r3m.lm.experiment`) into ``table.md`` (every group of method, noise, rate and lambda:
mean ± standard error over its seeds; the gap-recovered comparisons), a copy of the
rows as ``results.jsonl``, and three figures: winning score against the flip rate, the
lambda sensitivity at 30% flips, and winning score against KL to the reference.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from r3m.lm.experiment import DEFAULT_BETA, DEFAULT_LR, LAM
from r3m.plots import (
    Point,
    ScatterGroup,
    plot_lam_sensitivity,
    plot_score_vs_flips,
    plot_score_vs_kl,
)
from r3m.runs import atomic_write_text, write_jsonl
from r3m.stats import bootstrap, summarize

__all__ = ["figure_lam", "gap_recovered", "write_sentiment_report"]


def figure_lam(rows: list[dict[str, Any]]) -> float:
    """The R^3M-DPO lambda the flip-rate figure draws: the one with the most random-flip
    rows (ties: :data:`~r3m.lm.experiment.LAM`, then the smallest)."""
    counts: dict[float, int] = {}
    for row in rows:
        if row["method"] == "r3m" and row.get("noise", "random") == "random" and row["lam"]:
            counts[row["lam"]] = counts.get(row["lam"], 0) + 1
    if not counts:
        return LAM
    top = max(counts.values())
    best = sorted(lam for lam, n in counts.items() if n == top)
    return LAM if LAM in best else best[0]


def _mean_se(values: list[float]) -> tuple[float, float]:
    summary = summarize(values)
    return summary.mean, summary.se


Key = tuple[str, str, float, float | None]  # method, noise, flip rate, lam (R^3M only)


def _settings(row: dict[str, Any]) -> list[str]:
    """The run's lr and beta where they differ from the shared ones (empty: shared)."""
    settings = [f"lr {row['lr']:g}"] if row.get("lr", DEFAULT_LR) != DEFAULT_LR else []
    if row.get("beta", DEFAULT_BETA) != DEFAULT_BETA:
        settings.append(f"beta {row['beta']:g}")
    if row.get("lam_share") is not None:
        settings.append(f"lam_share {row['lam_share']:g}")
    if row.get("clean") is not None:
        settings.append(f"audit, {row['clean']}")
    return settings


def _key(row: dict[str, Any]) -> Key:
    noise = row.get("noise", "random")
    label = "random" if noise == "random" else f"stochastic tau={row['tau']:g}"
    settings = _settings(row)
    method = row["method"] + (f" ({', '.join(settings)})" if settings else "")
    return method, label, row["flip"], row["lam"] if row["method"] == "r3m" else None


def _score(group: list[dict[str, Any]], field: str = "winning_score") -> tuple[float, float]:
    return _mean_se([r[field] for r in group])


METHOD_COLORS = ("dpo clean", "dpo", "r3m", "ipo", "rdpo", "cdpo", "slic", "filter")  # C0-C7

# The share of the gap recovered, (robust - corrupted) / (clean - corrupted), at 30% flips,
# seeds paired: the clean-label and corrupted DPO baselines, then the robust method.
_BETA01 = (
    ("dpo (lr 0.01, beta 0.1)", "random", 0.0, None),
    ("dpo (beta 0.1)", "random", 0.3, None),
)
GOAL_COMPARISONS: dict[str, tuple[Key, Key, Key]] = {
    "shared lr 5e-3": (
        ("dpo", "random", 0.0, None),
        ("dpo", "random", 0.3, None),
        ("r3m", "random", 0.3, 0.1),
    ),
    "each method's seed-0 lr": (
        ("dpo (lr 0.01)", "random", 0.0, None),
        ("dpo (lr 0.0025)", "random", 0.3, None),
        ("r3m", "random", 0.3, 0.1),
    ),
    "beta 0.1, each method's seed-0 lr": (*_BETA01, ("r3m (beta 0.1)", "random", 0.3, 0.1)),
    "beta 0.1, R^3M-DPO at its default lam_share 0.2": (
        *_BETA01,
        ("r3m (beta 0.1, lam_share 0.2)", "random", 0.3, None),
    ),
    "beta 0.1, audit, drop the estimated share, then DPO": (
        *_BETA01,
        ("dpo (beta 0.1, audit, drop)", "random", 0.3, None),
    ),
    "beta 0.1, audit, flip back the estimated share, then DPO": (
        *_BETA01,
        ("dpo (beta 0.1, audit, flip)", "random", 0.3, None),
    ),
    "beta 0.1, audit, drop, then R^3M-DPO at its default (both)": (
        *_BETA01,
        ("r3m (beta 0.1, lam_share 0.2, audit, drop)", "random", 0.3, None),
    ),
}


def gap_recovered(groups: dict[Key, list[dict[str, Any]]], keys: tuple[Key, Key, Key]) -> str:
    """One markdown paragraph: per-seed winning scores of clean-label DPO, corrupted-label DPO
    and the robust method on the seeds all three have, the paired difference robust - DPO
    (mean ± SE), the share of the gap recovered with its delta-method standard error, and a
    bootstrap over seeds (20,000 resamples, generator seed 0) of that share."""
    by_seed = [{r["seed"]: r["winning_score"] for r in groups.get(k, [])} for k in keys]
    seeds = sorted(set(by_seed[0]) & set(by_seed[1]) & set(by_seed[2]))
    if len(seeds) < 2:
        return "fewer than two seeds with all three runs"
    clean, corrupted, robust = (np.array([b[s] for s in seeds]) for b in by_seed)
    gain, gap = robust - corrupted, clean - corrupted
    share = gain.mean() / gap.mean()
    jacobian = np.array([1.0 / gap.mean(), -gain.mean() / gap.mean() ** 2])
    share_se = float(np.sqrt(jacobian @ (np.cov(np.stack([gain, gap])) / len(seeds)) @ jacobian))
    shares = bootstrap(
        np.stack([gain, gap], axis=1), lambda x: float(x[:, 0].mean() / x[:, 1].mean())
    )
    low68, high68, low90, high90 = np.percentile(shares, [16, 84, 5, 95])
    gain_mean, gain_se = _mean_se(list(gain))

    def listed(values: np.ndarray) -> str:
        return " / ".join(f"{v:.3f}" for v in values)

    return (
        f"seeds {', '.join(map(str, seeds))}: clean {listed(clean)}, corrupted "
        f"{listed(corrupted)}, robust {listed(robust)}; robust - corrupted {gain_mean:+.3f} ± "
        f"{gain_se:.3f} (ahead on {int((gain > 0).sum())} of {len(seeds)}); share of the gap "
        f"recovered {share:.2f} ± {share_se:.2f} (delta method), bootstrap over seeds 68%: "
        f"{low68:.2f}-{high68:.2f}, 90%: {low90:.2f}-{high90:.2f}, P(share >= 0.5) "
        f"{float((shares >= 0.5).mean()):.2f}"
    )


def _table(groups: dict[Key, list[dict[str, Any]]]) -> str:
    """``table.md``: one line per group (mean ± SE over its seeds), then the gap comparisons."""
    lines = [
        "| method | noise | flipped | lam | seeds | gold win rate | winning score | gold mean | "
        "KL | flipped among delta>0 / delta=0 | sparsity |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    order = sorted(groups, key=lambda k: (k[1], k[2], k[0], -1.0 if k[3] is None else k[3]))
    for key in order:
        group = groups[key]
        method, noise, flip, lam = key
        cells = []
        for field in ("win_rate", "winning_score", "gold_mean", "kl"):
            mean, se = _score(group, field)
            cells.append(f"{mean:.3f}" + (f" ± {se:.3f}" if se == se else ""))
        ident = sparsity = ""
        if method.startswith("r3m") and "flipped_share_delta_pos" in group[0]:  # not cDPO
            pos, zero = (
                _score(group, "flipped_share_delta_pos"),
                _score(group, "flipped_share_delta_zero"),
            )
            ident = " / ".join("-" if v != v else f"{v:.2f}" for v in (pos[0], zero[0]))
            sparsity = f"{_score(group, 'sparsity')[0]:.2f}"
        lam_cell = "" if lam is None else f"{lam:g}"
        lines.append(
            f"| {method} | {noise} | {flip:.2f} | {lam_cell} | {len(group)} | "
            + " | ".join(cells) + f" | {ident} | {sparsity} |"
        )  # fmt: skip
    lines.append(
        "\nThe goal at 30% flips (each robust method against DPO and clean-label DPO, seeds "
        "paired; the first three: R^3M-DPO at lam 0.1):\n"
    )
    lines += [f"- {label}: {gap_recovered(groups, keys)}" for label, keys in
              GOAL_COMPARISONS.items()]  # fmt: skip
    return "\n".join(lines) + "\n"


def _point(x: float, group: list[dict[str, Any]]) -> Point:
    return (x, *_score(group))


def _flip_series(
    groups: dict[Key, list[dict[str, Any]]], figure_lam: float
) -> list[tuple[str, list[Point], bool]]:
    """The flip-rate figure's series: each method at the shared lr and beta (every row of a
    group shares its method, lr and beta, so the first row speaks for the group), random
    flips, R^3M-DPO at ``figure_lam``; DPO and R^3M-DPO with error bars."""
    series = []
    for method in sorted({k[0] for k, g in groups.items() if not _settings(g[0])}):
        points = sorted(
            _point(k[2], g)
            for k, g in groups.items()
            if k[0] == method and k[1] == "random" and k[3] in (None, figure_lam)
        )
        label = {"r3m": f"R^3M-DPO (lam {figure_lam:g})", "dpo": "DPO"}.get(method, method)
        series.append((label, points, method in ("r3m", "dpo")))
    return series


def _kl_groups(groups: dict[Key, list[dict[str, Any]]]) -> list[ScatterGroup]:
    """Every group with random flips at 0 or 30% and no audit: its runs' KL and winning
    score, a marker for its beta and the colour of its method."""
    drawn = []
    for (_, noise, flip, _), group in sorted(groups.items()):
        if noise == "random" and flip in (0.0, 0.3) and not group[0].get("clean"):
            base = group[0]["method"] + (" clean" if flip == 0.0 else "")
            marker = {0.1: "o", 2.0: "s"}.get(group[0].get("beta", DEFAULT_BETA), "x")
            color = f"C{METHOD_COLORS.index(base)}" if base in METHOD_COLORS else "grey"
            drawn.append(([r["kl"] for r in group], [r["winning_score"] for r in group],
                          marker, color))  # fmt: skip
    return drawn


def write_sentiment_report(
    rows: list[dict[str, Any]], dest: Path, figure_lam: float = LAM
) -> list[Path]:
    """``table.md``, ``results.jsonl`` (``rows``, in order) and three figures (winning score
    vs flip rate, with R^3M-DPO at ``figure_lam``; lambda sensitivity at 30% flips; winning
    score vs KL at 0 and 30% flips) in ``dest``; returns the written paths."""

    dest.mkdir(parents=True, exist_ok=True)
    write_jsonl(dest / "results.jsonl", rows)
    groups: dict[Key, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(_key(row), []).append(row)
    atomic_write_text(dest / "table.md", _table(groups))
    written = [dest / "table.md", dest / "results.jsonl"]
    title = f"lr {DEFAULT_LR:g}, beta {DEFAULT_BETA:g}"
    written.append(plot_score_vs_flips(
        _flip_series(groups, figure_lam), dest / "winning_score_vs_flips.png", title
    ))  # fmt: skip
    betas = (("o", "0.1"), ("x", "0.5"), ("s", "2"))
    written.append(plot_score_vs_kl(_kl_groups(groups), METHOD_COLORS, betas,
                                    dest / "score_vs_kl.png"))  # fmt: skip
    lam_points = sorted(
        _point(k[3], g)
        for k, g in groups.items()
        if k[0] == "r3m" and k[1] == "random" and k[2] == 0.3 and k[3] is not None
    )
    if lam_points:
        baselines = [
            (f"DPO, {flip:.0%} flips", _score(dpo)[0], color)
            for flip, color in ((0.0, "green"), (0.3, "red"))
            if (dpo := groups.get(("dpo", "random", flip, None)))
        ]
        written.append(plot_lam_sensitivity(
            lam_points, baselines, dest / "lambda_sensitivity.png"
        ))  # fmt: skip
    return written
