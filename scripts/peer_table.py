"""The peer-comparison table of docs/results/control.md: CE, R^3M (lam 0.7), R^3M with
``--lam auto`` and R^3M with front-loaded labels, each normalized by the mean of the same oracle
runs (docs/results/control/peer).

Run: ``python scripts/peer_table.py`` (after ``scripts/control_results.py peer|auto|front``).
"""

from __future__ import annotations

from pathlib import Path

from r3m.control.report import load_runs, summarize_groups
from r3m.stats import summarize

ROOT = Path(__file__).resolve().parent.parent / "docs" / "results" / "control"
VARIANTS = {
    "CE": ("peer", "ce"),
    "R^3M, lam 0.7": ("peer", "r3m"),
    "R^3M, lam auto": ("auto", "r3m"),
    "R^3M, lam 0.7, labels front-loaded (500 + 20 x 75)": ("front", "r3m"),
}


def _stat(values: list[float]) -> str:
    summary = summarize(values)
    return f"{summary.mean:.2f} ± {summary.sd:.2f}"


def main() -> None:
    """Print the Markdown rows."""
    oracles = [r for r in load_runs([ROOT / "peer"]) if r.method == "oracle"]
    print(
        "| method | seeds | normalized (paper's definition) | per seed | final policy | from t=0 |"
    )
    print("|---|---|---|---|---|---|")
    for label, (folder, method) in VARIANTS.items():
        runs = [r for r in load_runs([ROOT / folder]) if r.method == method]
        group = next(g for g in summarize_groups(runs + oracles) if g.method == method)
        per_seed = ", ".join(f"{v:.2f}" for v in group.normalized)
        print(
            f"| {label} | {len(group.seeds)} | {_stat(group.normalized)} | {per_seed} | "
            f"{_stat(group.normalized_final)} | {_stat(group.normalized_offset)} |"
        )
    group = next(g for g in summarize_groups(oracles) if g.method == "oracle")
    returns = ", ".join(f"{v:.0f}" for v in group.mean_return)
    print(f"| oracle (average returns {returns}) | {len(group.seeds)} | 1.00 | - | 1.00 | 1.00 |")


if __name__ == "__main__":
    main()
