"""Tables and files of the rate experiment: results.json, results.csv, rates.png."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from r3m.bandit.experiment import BanditConfig
from r3m.runs import atomic_write_json, atomic_write_text, config_to_dict

__all__ = ["format_table", "summary_rows", "write_results"]


def _fmt(pair: tuple[float, float] | None, digits: int = 3) -> str:
    if pair is None or not math.isfinite(pair[0]):
        return "-"
    mean, se = pair
    return f"{mean:.{digits}f} ± {se:.{digits}f}"


def summary_rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Flat rows (one per n and outlier level) for the CSV and the printed table."""
    rows = []
    for cell in summary["cells"]:
        row = {"n": cell["n"], "s_level": cell["level"], "s": cell["s"]}
        for key in ("clean", "ce", "r3m", "r3m_best_of_grid", "precision", "recall", "sparsity"):
            row[f"{key}_mean"], row[f"{key}_se"] = cell[key]
        row["best_lam"] = cell["best_lam"]
        if "theorem" in cell:
            row["theorem_mean"], row["theorem_se"] = cell["theorem"]
            row["theorem_max_delta"] = cell["theorem_max_delta"]
            row["theorem_diff_from_ce"] = cell["theorem_diff_from_ce"]
        rows.append(row)
    return rows


def format_table(summary: dict[str, Any]) -> str:
    """A Markdown table of the summary: errors (mean ± s.e. over seeds) and detection."""
    lam = summary["r3m_lam"]
    head = (
        f"| n | s | clean MLE | CE | R^3M lam={lam} | R^3M best-of-grid (lam) | "
        "precision | recall | lam=1/n (Theorem) |"
    )
    lines = [
        "||R_hat - R*||^2_Sigma0, mean ± s.e. over seeds; precision/recall of delta > 0 "
        f"as outlier detector at lam={lam}.",
        "",
        head,
        "|" + "|".join(["---"] * 9) + "|",
    ]
    for cell in summary["cells"]:
        theorem = "-"
        if "theorem" in cell:
            theorem = f"{_fmt(cell['theorem'])} (max delta {cell['theorem_max_delta']:.0e})"
        lines.append(
            f"| {cell['n']} | {cell['s']} ({cell['level']}) | {_fmt(cell['clean'])} | "
            f"{_fmt(cell['ce'])} | {_fmt(cell['r3m'])} | "
            f"{_fmt(cell['r3m_best_of_grid'])} ({cell['best_lam']}) | "
            f"{_fmt(cell['precision'], 2)} | {_fmt(cell['recall'], 2)} | {theorem} |"
        )
    return "\n".join(lines)


def write_results(
    folder: Path, config: BanditConfig, rows: list[dict[str, Any]], summary: dict[str, Any]
) -> list[Path]:
    """Write results.json (config, every row, summary), results.csv and rates.png."""
    from r3m.plots import plot_bandit_rates

    flat = summary_rows(summary)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(dict.fromkeys(k for r in flat for k in r)))
    writer.writeheader()
    writer.writerows(flat)
    return [
        atomic_write_json(
            folder / "results.json",
            {"config": config_to_dict(config), "summary": summary, "rows": rows},
        ),
        atomic_write_text(folder / "results.csv", buffer.getvalue()),
        plot_bandit_rates(summary, folder / "rates.png", config.n_states * config.n_actions),
    ]
