"""The DPO default's choice, by the rule docs/results/lm-default.md fixed before any run.

Design cells: 30% random flips, beta 0.1, seeds 0-2. For each candidate form of R^3M-DPO's
lambda the share of the gap recovered is ``(mean(candidate) - mean(DPO)) / (mean(clean) -
mean(DPO))`` of the winning scores over the three seeds, DPO at lr 5e-3 and clean-label DPO
at lr 1e-2. The largest share is chosen; among the candidates within :data:`TIE` of it, a
share form is preferred over a raw ``lam``, and then the one nearer today's default share.
:func:`write_design` writes the table and the choice (``design.md``, ``design.json``) once
every design row is in; ``r3m report`` on the sweep calls it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from r3m.losses import LAM_SHARE_DEFAULT
from r3m.runs import atomic_write_json, atomic_write_text
from r3m.stats import paired, stratified_bootstrap

__all__ = [
    "CANDIDATES",
    "DESIGN_SEEDS",
    "HELDOUT_CELLS",
    "HELDOUT_SEEDS",
    "TIE",
    "Candidate",
    "choose",
    "design_shares",
    "heldout_summary",
    "write_design",
    "write_summary",
]

DESIGN_SEEDS = (0, 1, 2)
"""The design cells' seeds."""

TIE = 0.05
"""Shares of the gap within this of the best count as level."""

FLIP, BETA, LR, CLEAN_LR = 0.3, 0.1, 5e-3, 1e-2
"""The design cells: flip rate, DPO's beta, the learning rate of DPO and R^3M-DPO, and
clean-label DPO's tuned learning rate."""


@dataclass(frozen=True)
class Candidate:
    """A form of R^3M-DPO's lambda on the design cells."""

    label: str
    """How the page names it."""
    lam: float | None
    """The raw lam (None: a share form)."""
    lam_share: float | None
    """The share (None: a raw lam)."""

    def is_run(self, row: dict[str, Any]) -> bool:
        """Whether a results row is a run of this form (R^3M-DPO at the shared lr), in any
        cell."""
        return (
            row.get("method") == "r3m" and row.get("lr") == LR
            and row.get("lam") == self.lam and row.get("lam_share") == self.lam_share
        )  # fmt: skip

    def matches(self, row: dict[str, Any]) -> bool:
        """Whether a results row is this candidate's run on a design cell."""
        return self.is_run(row) and _design_cell(row)


CANDIDATES = (
    Candidate("share 0.2, rescaled (today's default)", None, 0.2),
    Candidate("raw lam 0.1", 0.1, None),
    Candidate("raw lam 0.2", 0.2, None),
    Candidate("share 0.5, rescaled", None, 0.5),
    Candidate("share 0.8, rescaled", None, 0.8),
)
"""The plan's candidates, in the plan's order."""


def _in_cell(row: dict[str, Any], noise: str, flip: float | None, tau: float | None,
             beta: float) -> bool:  # fmt: skip
    """Whether a row ran under this noise (random flips at ``flip``, or the stochastic
    teacher at ``tau``) and beta, on the file's labels (no audit cleaning first)."""
    if row.get("noise", "random") != noise or row.get("beta") != beta or row.get("clean"):
        return False
    return row.get("flip") == flip if noise == "random" else row.get("tau") == tau


def _design_cell(row: dict[str, Any]) -> bool:
    return _in_cell(row, "random", FLIP, None, BETA) and row.get("seed") in DESIGN_SEEDS


def _clean_dpo(row: dict[str, Any], beta: float) -> bool:
    """Whether a row is clean-label DPO (no flips, its tuned lr) at ``beta``."""
    return (
        row.get("method") == "dpo" and row.get("lr") == CLEAN_LR
        and _in_cell(row, "random", 0.0, None, beta)
    )  # fmt: skip


def _scores(rows: list[dict[str, Any]], keep: Any) -> dict[int, float]:
    return {int(r["seed"]): float(r["winning_score"]) for r in rows if keep(r)}


def design_shares(rows: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
    """Per candidate: its mean winning score over the design seeds and its share of the gap;
    None until every candidate and both comparators have all design seeds."""
    dpo = _scores(rows, lambda r: r.get("method") == "dpo" and _design_cell(r)
                  and r.get("lr") == LR)  # fmt: skip
    clean = _scores(rows, lambda r: _clean_dpo(r, BETA) and r.get("seed") in DESIGN_SEEDS)
    found = [_scores(rows, c.matches) for c in CANDIDATES]
    if any(set(s) != set(DESIGN_SEEDS) for s in (dpo, clean, *found)):
        return None
    low, high = np.mean(list(dpo.values())), np.mean(list(clean.values()))
    return [
        {
            "candidate": c.label, "lam": c.lam, "lam_share": c.lam_share,
            "scores": [s[seed] for seed in DESIGN_SEEDS],
            "mean": float(np.mean(list(s.values()))),
            "share_of_gap": float((np.mean(list(s.values())) - low) / (high - low)),
        }
        for c, s in zip(CANDIDATES, found, strict=True)
    ] + [
        {"candidate": "DPO (comparator)", "scores": [dpo[s] for s in DESIGN_SEEDS],
         "mean": float(low)},
        {"candidate": "clean-label DPO (comparator)", "scores": [clean[s] for s in DESIGN_SEEDS],
         "mean": float(high)},
    ]  # fmt: skip


def choose(shares: list[dict[str, Any]]) -> dict[str, Any]:
    """The plan's rule: the largest share of the gap; within :data:`TIE` of it, a share form
    before a raw lam, then the share nearest today's default (then the larger share)."""
    candidates = [s for s in shares if "share_of_gap" in s]
    best = max(s["share_of_gap"] for s in candidates)
    level = [s for s in candidates if s["share_of_gap"] >= best - TIE]

    def preference(s: dict[str, Any]) -> tuple[bool, float, float]:
        raw = s["lam_share"] is None
        distance = 0.0 if raw else abs(s["lam_share"] - LAM_SHARE_DEFAULT)
        return raw, distance, -s["share_of_gap"]

    return min(level, key=preference)


def write_design(rows: list[dict[str, Any]], dest: Path) -> list[Path]:
    """``design.md`` and ``design.json`` in ``dest`` once every design row is in (else
    nothing); returns the written paths."""
    shares = design_shares(rows)
    if shares is None:
        return []
    chosen = choose(shares)
    lines = [
        "# R^3M-DPO's default: the design cells",
        "",
        f"30% random flips, beta {BETA:g}, seeds {', '.join(map(str, DESIGN_SEEDS))}; winning "
        f"scores; share of the gap = (mean - DPO) / (clean - DPO). Rule "
        f"(docs/results/lm-default.md): the largest share; within {TIE:g} of it a share form "
        "before a raw lam, then the share nearest today's default.",
        "",
        "| candidate | seed scores | mean | share of the gap |",
        "|---|---|---|---|",
    ]
    for s in shares:
        share = f"{s['share_of_gap']:+.2f}" if "share_of_gap" in s else ""
        scores = ", ".join(f"{v:.3f}" for v in s["scores"])
        lines.append(f"| {s['candidate']} | {scores} | {s['mean']:.3f} | {share} |")
    lines += ["", f"**Chosen:** {chosen['candidate']} (share of the gap "
              f"{chosen['share_of_gap']:+.2f})."]  # fmt: skip
    atomic_write_text(dest / "design.md", "\n".join(lines) + "\n")
    atomic_write_json(dest / "design.json", {"candidates": shares, "chosen": chosen})
    return [dest / "design.md", dest / "design.json"]


HELDOUT_SEEDS = (5, 6, 7, 8, 9)
"""The held-out seeds (none used while choosing)."""

HELDOUT_CELLS = (
    ("30% random flips, beta 0.1", "random", 0.3, None, 0.1),
    ("10% random flips, beta 0.1", "random", 0.1, None, 0.1),
    ("40% random flips, beta 0.1", "random", 0.4, None, 0.1),
    ("stochastic teacher tau 0.25, beta 0.1", "stochastic", None, 0.25, 0.1),
    ("30% random flips, beta 0.5", "random", 0.3, None, 0.5),
)
"""The plan's held-out cells: label, noise, flip rate, teacher tau, beta."""

RESAMPLES = 10_000
"""Bootstrap resamples of the held-out interval (generator seed 0)."""

COLUMNS = ("default", "dpo", "clean", "ipo", "rdpo")
"""A held-out cell's runs per seed, in this order."""


def heldout_table(rows: list[dict[str, Any]], chosen: dict[str, Any]) -> list[Any] | None:
    """Per held-out cell, a (seeds x :data:`COLUMNS`) array of winning scores: the chosen
    default, DPO, clean-label DPO (of the cell's beta), IPO, rDPO; None until every cell has
    every run at every held-out seed."""
    held = [r for r in rows if r.get("seed") in HELDOUT_SEEDS]
    default = Candidate(chosen["candidate"], chosen["lam"], chosen["lam_share"])

    def pick(cell: list[dict[str, Any]], column: str) -> dict[int, float]:
        if column == "default":
            return _scores(cell, default.is_run)
        return _scores(cell, lambda r: r.get("method") == column and r.get("lr") == LR)

    tables = []
    for _, noise, flip, tau, beta in HELDOUT_CELLS:
        cell = [r for r in held if _in_cell(r, noise, flip, tau, beta)]
        found = {c: pick(cell, c) for c in COLUMNS if c != "clean"}
        found["clean"] = _scores(held, lambda r, beta=beta: _clean_dpo(r, beta))
        if any(set(found[c]) != set(HELDOUT_SEEDS) for c in COLUMNS):
            return None
        tables.append(np.array([[found[c][s] for c in COLUMNS] for s in HELDOUT_SEEDS]))
    return tables


def _share(table: Any) -> float:
    default, dpo, clean = (table[:, COLUMNS.index(c)].mean() for c in ("default", "dpo", "clean"))
    return float((default - dpo) / (clean - dpo))


def heldout_summary(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The plan's held-out measures, once every design and held-out row is in (else None):
    ``heldout_gap_recovered`` (the mean over cells of each cell's share of the gap), its
    ``ci`` (95% percentile interval, :data:`RESAMPLES` resamples of the seeds within each
    cell, paired), ``cells``, ``below_dpo`` (cells whose paired 95% t interval of default -
    DPO lies below 0), and per cell the paired differences to DPO, IPO and rDPO."""

    shares = design_shares(rows)
    if shares is None:
        return None
    chosen = choose(shares)
    tables = heldout_table(rows, chosen)
    if tables is None:
        return None
    estimates = stratified_bootstrap(
        tables, lambda ts: float(np.mean([_share(t) for t in ts])), RESAMPLES, seed=0
    )
    low, high = np.quantile(estimates[np.isfinite(estimates)], [0.025, 0.975])
    cells = []
    for (label, *_), table in zip(HELDOUT_CELLS, tables, strict=True):
        cell: dict[str, Any] = {"cell": label, "share_of_gap": _share(table)}
        for other in ("dpo", "ipo", "rdpo"):
            d = paired(table[:, 0], table[:, COLUMNS.index(other)]).difference
            cell[f"minus_{other}"] = {"mean": d.mean, "low": d.low, "high": d.high}
        cells.append(cell)
    return {
        "chosen": chosen["candidate"],
        "heldout_gap_recovered": float(np.mean([c["share_of_gap"] for c in cells])),
        "ci": [float(low), float(high)],
        "cells": len(cells),
        "below_dpo": sum(c["minus_dpo"]["high"] < 0 for c in cells),
        "level_with_ipo_and_rdpo": all(
            c[f"minus_{o}"]["high"] >= 0 for c in cells for o in ("ipo", "rdpo")
        ),
        "seeds": list(HELDOUT_SEEDS),
        "resamples": RESAMPLES,
        "per_cell": cells,
    }


def write_summary(rows: list[dict[str, Any]], dest: Path) -> list[Path]:
    """``summary.json`` (:func:`heldout_summary`) in ``dest`` once every row is in."""
    summary = heldout_summary(rows)
    if summary is None:
        return []
    atomic_write_json(dest / "summary.json", summary)
    return [dest / "summary.json"]
