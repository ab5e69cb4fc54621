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


def _heldout_rows(offsets: dict[str, float], chosen: tuple[float | None, float | None]) -> list:
    """Every held-out run: per seed s, clean 1.5, DPO 1.0, and each method DPO + offset, all
    plus (s - 7) * 0.01 (the same wobble, so paired differences are exact)."""
    from r3m.lm.default_choice import HELDOUT_CELLS, HELDOUT_SEEDS

    lam, share = chosen
    rows = []
    for seed in HELDOUT_SEEDS:
        w = (seed - 7) * 0.01
        for beta in (0.1, 0.5):
            rows.append(_row("dpo", seed, 1.5 + w, flip=0.0, lr=0.01, beta=beta))
        for _, noise, flip, tau, beta in HELDOUT_CELLS:
            cell = {"noise": noise, "flip": flip if noise == "random" else 0.0, "tau": tau,
                    "beta": beta}  # fmt: skip
            rows.append(_row("dpo", seed, 1.0 + w, **cell))
            rows.append(_row("ipo", seed, 1.0 + offsets["ipo"] + w, **cell))
            rows.append(_row("rdpo", seed, 1.0 + offsets["rdpo"] + w, **cell))
            rows.append(_row("r3m", seed, 1.0 + offsets["default"] + w, lam=lam,
                             lam_share=share, **cell))  # fmt: skip
    return rows


def test_the_heldout_summary_is_the_plans_measure(tmp_path: Path) -> None:
    from r3m.lm.default_choice import heldout_summary, write_summary

    design = _rows(dict(zip(LABELS, (1.1, 1.2, 1.2, 1.33, 1.2), strict=True)))  # share 0.5
    offsets = {"default": 0.3, "ipo": 0.35, "rdpo": 0.2}
    rows = design + _heldout_rows(offsets, (None, 0.5))
    assert heldout_summary(design) is None and write_summary(design, tmp_path) == []
    summary = heldout_summary(rows)
    assert summary is not None and summary["chosen"] == "share 0.5, rescaled"
    # every cell: (1.3 - 1.0) / (1.5 - 1.0) = 0.6; the wobble is shared, so every resample too
    assert summary["heldout_gap_recovered"] == pytest.approx(0.6)
    assert summary["ci"] == pytest.approx([0.6, 0.6])
    assert (summary["cells"], summary["below_dpo"]) == (5, 0)
    cell = summary["per_cell"][0]
    assert cell["minus_dpo"]["mean"] == pytest.approx(0.3)
    assert cell["minus_ipo"]["mean"] == pytest.approx(-0.05)  # behind IPO on every seed
    assert summary["level_with_ipo_and_rdpo"] is False
    # a default below DPO everywhere is counted in every cell
    worse = heldout_summary(design + _heldout_rows({**offsets, "default": -0.1}, (None, 0.5)))
    assert worse is not None and worse["below_dpo"] == 5
    assert [p.name for p in write_summary(rows, tmp_path)] == ["summary.json"]


def test_the_heldout_interval_resamples_seeds_within_cells() -> None:
    import numpy as np

    from r3m.stats import stratified_bootstrap

    a = np.array([[1.0], [3.0]])
    b = np.array([[10.0], [10.0], [10.0]])
    est = stratified_bootstrap([a, b], lambda ts: float(ts[0].mean() + ts[1].mean()), 2000)
    assert set(np.round(est, 6)) == {11.0, 12.0, 13.0}  # b never varies, a's two seeds do


def test_the_committed_design_regenerates_from_the_committed_rows(tmp_path: Path) -> None:
    """docs/results/lm-default/design.md and design.json are what ``r3m report`` makes of
    the committed sweep folder now, byte for byte: held-out rows added since change nothing
    in them (and no summary.json appears before every held-out row is in)."""
    from r3m.cli import main

    results = Path(__file__).resolve().parents[2] / "docs" / "results" / "lm-default"
    assert main(["report", str(results / "sweep"), "--out", str(tmp_path / "report")]) == 0
    for name in ("design.md", "design.json"):
        assert (tmp_path / "report" / name).read_bytes() == (results / name).read_bytes(), name
    heldout_complete = (results / "summary.json").exists()
    assert (tmp_path / "report" / "summary.json").exists() == heldout_complete
    if heldout_complete:  # the machine-readable answer, also from the committed command
        summary = (tmp_path / "report" / "summary.json").read_bytes()
        assert summary == (results / "summary.json").read_bytes()
