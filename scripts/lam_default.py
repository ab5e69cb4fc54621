"""Acceptance of a lambda default on bench rows: is one fixed value as good as a grid?

For each ``(pool, noise)`` of a ``r3m bench`` results file, three fits per seed are picked,
each with its weight decay and epochs chosen by the oracle rule (best validation accuracy
against the true order), as the bench picks every method's: CE; R^3M with lambda also picked
from its grid (**best grid lambda**); and the candidate default, a method of the registry at
one fixed parameter. Reported per cell, seed by seed (Student-t 95% intervals): default
minus best-grid R^3M and default minus CE. The acceptance rule applied: the default
is within the interval of the best grid lambda's result (the difference's interval reaches
0 or lies above it) in at least 80% of the cells, and significantly below CE in none.

Run: ``python scripts/lam_default.py RESULTS --method r3mq --param 0.9 [--markdown OUT]``
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from r3m.bench.report import read_rows
from r3m.stats import paired


def _best(rows: list[dict[str, Any]]) -> dict[tuple[str, str, int], dict[str, Any]]:
    best: dict[tuple[str, str, int], dict[str, Any]] = {}
    for row in rows:
        key = (row["pool"], row["noise"], int(row["seed"]))
        if key not in best or row["val_true"] > best[key]["val_true"]:
            best[key] = row
    return best


def evaluate(rows: list[dict[str, Any]], method: str, param: float) -> list[dict[str, Any]]:
    """One dict per ``(pool, noise)``: the two paired comparisons and the verdicts."""
    ce = _best([r for r in rows if r["method"] == "ce"])
    grid = _best([r for r in rows if r["method"] == "r3m"])
    default = _best([r for r in rows if r["method"] == method and r["param"] == param])
    cells = list(dict.fromkeys((p, n) for p, n, _ in ce))
    out = []
    for pool, noise in cells:
        seeds = sorted(s for p, n, s in ce if (p, n) == (pool, noise))
        values = [default[(pool, noise, s)]["test_acc"] for s in seeds]
        vs_grid = paired(values, [grid[(pool, noise, s)]["test_acc"] for s in seeds])
        vs_ce = paired(values, [ce[(pool, noise, s)]["test_acc"] for s in seeds])
        out.append({
            "pool": pool, "noise": noise, "seeds": len(seeds),
            "vs_grid": vs_grid, "vs_ce": vs_ce,
            "within_grid": vs_grid.difference.high >= 0,
            "below_ce": vs_ce.excludes_zero and vs_ce.difference.mean < 0,
        })  # fmt: skip
    return out


def markdown(cells: list[dict[str, Any]], method: str, param: float) -> str:
    """The per-cell table and the two counts."""
    lines = [
        f"Default: `{method}` at {param} (weight decay and epochs oracle-tuned, as CE's and "
        "the grid's).",
        "",
        "| pool | noise | default minus best-grid R^3M | default minus CE | within grid "
        "| below CE |",
        "|---|---|---|---|---|---|",
    ]
    for c in cells:
        lines.append(
            f"| {c['pool']} | {c['noise']} | {c['vs_grid'].markdown()} | {c['vs_ce'].markdown()} "
            f"| {'yes' if c['within_grid'] else 'no'} | {'yes' if c['below_ce'] else 'no'} |"
        )
    within = sum(c["within_grid"] for c in cells)
    below = sum(c["below_ce"] for c in cells)
    lines += [
        "",
        f"Within the best grid lambda's interval: {within} of {len(cells)} cells "
        f"({within / len(cells):.0%}; goal >= 80%). Significantly below CE: {below} "
        "(goal: none).",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    """Print (and optionally write) the acceptance table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--method", required=True)
    parser.add_argument("--param", type=float, required=True)
    parser.add_argument("--markdown", type=Path, default=None)
    args = parser.parse_args()
    text = markdown(evaluate(read_rows(args.results), args.method, args.param), args.method,
                    args.param)  # fmt: skip
    print(text)
    if args.markdown is not None:
        from r3m.runs import atomic_write_text, claim_output

        claim_output(args.markdown.parent, "lam-default", overwrite=True)
        atomic_write_text(args.markdown, text)


if __name__ == "__main__":
    main()
