"""The DPO default's choosing rule (docs/results/lm-default.md) against hand-computed answers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from r3m.lm.default_choice import CANDIDATES, choose, design_shares, write_design


def _row(method: str, seed: int, score: float, **kw: Any) -> dict[str, Any]:
    base = {"method": method, "flip": 0.3, "noise": "random", "beta": 0.1, "lr": 0.005,
            "lam": None, "lam_share": None, "seed": seed, "clean": None}  # fmt: skip
    return {**base, **kw, "winning_score": score}


def _rows(means: dict[str, float]) -> list[dict[str, Any]]:
    # seed s scores mean + (s - 1) * 0.01: the mean over seeds 0-2 is the given mean
    rows = []
    for seed in (0, 1, 2):
        wobble = (seed - 1) * 0.01
        rows.append(_row("dpo", seed, 1.0 + wobble))
        rows.append(_row("dpo", seed, 1.5 + wobble, flip=0.0, lr=0.01))
        for c in CANDIDATES:
            rows.append(_row("r3m", seed, means[c.label] + wobble, lam=c.lam,
                             lam_share=c.lam_share))  # fmt: skip
    rows.append(_row("dpo", 5, 9.0))  # a held-out seed: never part of the design
    rows.append(_row("r3m", 0, 9.0, lam_share=0.2, beta=0.5))  # another cell
    return rows


LABELS = [c.label for c in CANDIDATES]  # share 0.2, lam 0.1, lam 0.2, share 0.5, share 0.8


def test_shares_of_the_gap_are_the_plans_formula() -> None:
    means = dict(zip(LABELS, (1.1, 1.35, 1.2, 1.3, 1.25), strict=True))
    shares = design_shares(_rows(means))
    assert shares is not None
    got = {s["candidate"]: s["share_of_gap"] for s in shares if "share_of_gap" in s}
    # (mean - 1.0) / (1.5 - 1.0)
    assert got == pytest.approx(dict(zip(LABELS, (0.2, 0.7, 0.4, 0.6, 0.5), strict=True)))
    # lam 0.1 leads share 0.5 by 0.1 > 0.05: the raw lam is chosen
    assert choose(shares)["candidate"] == "raw lam 0.1"


@pytest.mark.parametrize(
    ("means", "chosen"),
    [
        # share 0.5 within 0.05 of lam 0.1: the share form wins
        ((1.1, 1.35, 1.2, 1.33, 1.2), "share 0.5, rescaled"),
        # shares 0.5 and 0.8 both within 0.05 of the best: the one nearer 0.2
        ((1.1, 1.2, 1.2, 1.32, 1.34), "share 0.5, rescaled"),
        # today's default level with the best: kept
        ((1.34, 1.35, 1.2, 1.2, 1.2), "share 0.2, rescaled (today's default)"),
    ],
)
def test_the_tie_rule(means: tuple[float, ...], chosen: str) -> None:
    shares = design_shares(_rows(dict(zip(LABELS, means, strict=True))))
    assert shares is not None and choose(shares)["candidate"] == chosen


def test_nothing_is_written_until_every_design_row_is_in(tmp_path: Path) -> None:
    rows = _rows(dict(zip(LABELS, (1.1, 1.35, 1.2, 1.3, 1.25), strict=True)))
    missing = [r for r in rows if not (r["method"] == "r3m" and r["lam"] == 0.1 and r["seed"] == 2)]
    assert design_shares(missing) is None
    assert write_design(missing, tmp_path) == []
    written = write_design(rows, tmp_path)
    assert [p.name for p in written] == ["design.md", "design.json"]
    assert (
        "**Chosen:** raw lam 0.1 (share of the gap +0.70)." in (tmp_path / "design.md").read_text()
    )
