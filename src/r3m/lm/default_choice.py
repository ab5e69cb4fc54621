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

__all__ = ["CANDIDATES", "DESIGN_SEEDS", "TIE", "Candidate", "choose", "design_shares",
           "write_design"]  # fmt: skip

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

    def matches(self, row: dict[str, Any]) -> bool:
        """Whether a results row is this candidate's run on a design cell."""
        return (
            row.get("method") == "r3m" and row.get("lam") == self.lam
            and row.get("lam_share") == self.lam_share and _design_cell(row)
            and row.get("lr") == LR
        )  # fmt: skip


CANDIDATES = (
    Candidate("share 0.2, rescaled (today's default)", None, 0.2),
    Candidate("raw lam 0.1", 0.1, None),
    Candidate("raw lam 0.2", 0.2, None),
    Candidate("share 0.5, rescaled", None, 0.5),
    Candidate("share 0.8, rescaled", None, 0.8),
)
"""The plan's candidates, in the plan's order."""


def _design_cell(row: dict[str, Any]) -> bool:
    return (
        row.get("noise", "random") == "random" and row.get("flip") == FLIP
        and row.get("beta") == BETA and row.get("seed") in DESIGN_SEEDS
        and row.get("clean") is None
    )  # fmt: skip


def _scores(rows: list[dict[str, Any]], keep: Any) -> dict[int, float]:
    return {int(r["seed"]): float(r["winning_score"]) for r in rows if keep(r)}


def design_shares(rows: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
    """Per candidate: its mean winning score over the design seeds and its share of the gap;
    None until every candidate and both comparators have all design seeds."""
    dpo = _scores(rows, lambda r: r.get("method") == "dpo" and _design_cell(r)
                  and r.get("lr") == LR)  # fmt: skip
    clean = _scores(rows, lambda r: r.get("method") == "dpo" and r.get("flip") == 0.0
                    and r.get("beta") == BETA and r.get("lr") == CLEAN_LR
                    and r.get("seed") in DESIGN_SEEDS and r.get("clean") is None)  # fmt: skip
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
