"""Tables and files of the rate experiment: results.json, results.csv, rates.png."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from r3m.bandit.config import BanditConfig
from r3m.config import check_row
from r3m.errors import InputError
from r3m.plots import plot_bandit_rates
from r3m.runs import atomic_write_json, atomic_write_text, config_to_dict

__all__ = ["format_table", "read_results", "summary_rows", "write_results"]


def _fmt(pair: tuple[float, float] | None, digits: int = 3) -> str:
    if pair is None or not math.isfinite(pair[0]):
        return "-"
    mean, se = pair
    return f"{mean:.{digits}f} ± {se:.{digits}f}"


SUMMARY_KEYS = (
    "clean",
    "ce",
    "r3m",
    "r3m_best_of_grid",
    "precision",
    "recall",
    "sparsity",
    "precision_best",
    "recall_best",
)


def summary_rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Flat rows (one per n and outlier level) for the CSV and the printed table."""
    rows = []
    for cell in summary["cells"]:
        row = {"n": cell["n"], "s_level": cell["level"], "s": cell["s"]}
        for key in SUMMARY_KEYS:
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
        "||R_hat - R*||^2_Sigma0, mean ± s.e. over seeds. R^3M uses one lambda for the whole "
        "grid (lowest mean log-error); best-of-grid picks per row (optimistic). Precision and "
        "recall of delta > 0 as an outlier detector are at the best-of-grid lambda.",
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
            f"{_fmt(cell['precision_best'], 2)} | {_fmt(cell['recall_best'], 2)} | {theorem} |"
        )
    return "\n".join(lines)


BANDIT_ROW: dict[str, tuple[str, ...]] = {
    "seed": ("int",), "n": ("int",), "level": ("str",), "s": ("int",), "method": ("str",),
    "lam": ("number", "null"), "error": ("number", "null"),
}  # fmt: skip
"""The fields of a bandit row that the summary groups and averages by, with their JSON kinds
(:func:`r3m.config.check_row`; every other field is a number, string, bool or null)."""


def read_results(folder: Path) -> tuple[BanditConfig, list[dict[str, Any]]]:
    """The config and rows of a finished run's ``results.json``.

    Raises:
        ValueError: if the file is missing or not a bandit results file.
    """
    path = folder / "results.json"
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
        fields = {k: v for k, v in stored["config"].items() if k != "_type"}
        values: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()
        }
        config = BanditConfig(**values)
        rows: list[dict[str, Any]] = stored["rows"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError) as err:
        raise InputError(f"{path}: not a readable bandit results file ({err})") from None
    if not isinstance(rows, list):
        raise InputError(f"{path}: 'rows' must be a list of results rows")
    for index, row in enumerate(rows):
        check_row(row, f"{path}: rows[{index}]", BANDIT_ROW)
    # strict JSON stored NaN as null; the summary expects floats
    for row in rows:
        for key in ("precision", "recall"):
            if row.get(key) is None:
                row[key] = float("nan")
    return config, rows


def write_results(
    folder: Path, config: BanditConfig, rows: list[dict[str, Any]], summary: dict[str, Any]
) -> list[Path]:
    """Write results.json (config, every row, summary), table.md, results.csv and
    rates.png."""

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
        atomic_write_text(folder / "table.md", format_table(summary) + "\n"),
        atomic_write_text(folder / "results.csv", buffer.getvalue()),
        plot_bandit_rates(summary, folder / "rates.png", config.n_states * config.n_actions),
    ]
