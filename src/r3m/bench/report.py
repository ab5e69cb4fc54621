"""Tables and the heatmap of ``r3m bench``: tuning rules, paired differences to CE.

For each ``(pool, noise, seed, method)`` a *rule* picks one fit of the method's grid
(parameter x weight decay x epochs): ``oracle`` the best validation accuracy against the
true order (an upper bound, as the paper tunes), ``noisy`` the best against the noisy
validation labels (what a user can do); ties go to the first fit in grid order. CE is
picked by the same rule. The picked fits' test metric is compared with CE's seed by seed
(:func:`r3m.stats.paired`: mean difference, Student-t 95% interval, seeds ahead).
"""

from __future__ import annotations

import gzip
import json
import math
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from r3m.config import check_row
from r3m.errors import InputError
from r3m.plots import plot_bench_heatmap
from r3m.runs import atomic_write_text
from r3m.stats import Paired, paired, summarize

__all__ = ["RULES", "Comparison", "compare", "read_rows", "select", "write_bench_report"]

RULES = {"oracle": "val_true", "noisy": "val_noisy"}
"""Tuning rule -> the validation metric it maximizes."""


BENCH_ROW: dict[str, tuple[str, ...]] = {
    "pool": ("str",), "noise": ("str",), "seed": ("int",), "method": ("str",),
    "param": ("number", "str", "null"), "weight_decay": ("number",), "epochs": ("int",),
}  # fmt: skip
"""The fields of a bench row that the report groups and selects by, with their JSON kinds
(:func:`r3m.config.check_row`; every other field is a number, string, bool or null)."""


def read_rows(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The rows of a bench ``results.jsonl`` or ``results.jsonl.gz``.

    Raises:
        InputError: a missing file, or a line that is not a bench row (named by file:line).
    """

    target = Path(path)
    if not target.is_file():
        raise InputError(f"{target}: no such results file")
    rows = []
    try:
        opener: Any = gzip.open if target.suffix == ".gz" else open
        with opener(target, "rt", encoding="utf-8") as handle:
            for number, line in enumerate(handle, start=1):
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    raise InputError(f"{target}:{number}: not a JSON row") from None
                if not isinstance(row, dict) or not {"pool", "noise", "seed", "method"} <= set(row):
                    raise InputError(
                        f"{target}:{number}: not a bench row (pool, noise, seed, method)"
                    )
                rows.append(check_row(row, f"{target}:{number}", BENCH_ROW, ("number", "null")))
    except (OSError, EOFError, UnicodeDecodeError) as err:
        raise InputError(f"{target}: cannot read ({err})") from None
    if not rows:
        raise InputError(f"{target}: holds no rows")
    return [
        {k: (math.nan if v is None and k != "param" else v) for k, v in row.items()} for row in rows
    ]


def select(
    rows: list[dict[str, Any]], rule: str
) -> dict[tuple[str, str, int, str], dict[str, Any]]:
    """The fit each rule picks for every ``(pool, noise, seed, method)``."""
    metric = RULES[rule]
    best: dict[tuple[str, str, int, str], dict[str, Any]] = {}
    for row in rows:
        key = (row["pool"], row["noise"], int(row["seed"]), row["method"])
        value = row[metric]
        if key not in best or (np.isfinite(value) and value > best[key][metric]):
            best[key] = row
    return best


@dataclass(frozen=True)
class Comparison:
    """One method against CE in one ``(pool, noise)``, under one rule."""

    pool: str
    noise: str
    method: str
    rule: str
    metric: str
    ce: float
    """CE's mean of the metric over seeds."""
    value: float
    """The method's mean."""
    difference: Paired
    """Method minus CE, seed by seed."""


def compare(rows: list[dict[str, Any]], rule: str, metric: str = "test_acc") -> list[Comparison]:
    """Every method against CE, per ``(pool, noise)``, in the order of ``rows``."""
    picked = select(rows, rule)
    seeds: dict[tuple[str, str], list[int]] = defaultdict(list)
    methods: list[str] = []
    for pool, noise, seed, method in picked:
        if seed not in seeds[(pool, noise)]:
            seeds[(pool, noise)].append(seed)
        if method not in methods:
            methods.append(method)
    out = []
    for (pool, noise), cell_seeds in seeds.items():
        ce = [picked[(pool, noise, s, "ce")][metric] for s in cell_seeds]
        for method in methods:
            if method == "ce":
                continue
            values = [
                picked.get((pool, noise, s, method), {}).get(metric, math.nan) for s in cell_seeds
            ]
            out.append(
                Comparison(
                    pool,
                    noise,
                    method,
                    rule,
                    metric,
                    summarize(ce).mean,
                    summarize(values).mean,
                    paired(values, ce),
                )
            )
    return out


def _table(comparisons: list[Comparison]) -> list[str]:
    methods = list(dict.fromkeys(c.method for c in comparisons))
    lines = [
        "| pool | noise | CE | " + " | ".join(methods) + " |",
        "|---|---|---|" + "---|" * len(methods),
    ]
    by_cell: dict[tuple[str, str], dict[str, Comparison]] = defaultdict(dict)
    for c in comparisons:
        by_cell[(c.pool, c.noise)][c.method] = c
    for (pool, noise), cells in by_cell.items():
        ce = next(iter(cells.values())).ce
        lines.append(
            f"| {pool} | {noise} | {ce:.3f} | "
            + " | ".join(cells[m].difference.markdown() if m in cells else "" for m in methods)
            + " |"
        )
    return lines


def _tally(comparisons: list[Comparison]) -> list[str]:
    """Per method: cells ahead / level / behind CE (interval excludes 0 or not), mean
    difference over cells, and mean rank among all methods (CE included, 1 = best)."""
    methods = list(dict.fromkeys(c.method for c in comparisons))
    ranks: dict[str, list[float]] = defaultdict(list)
    by_cell: dict[tuple[str, str], list[Comparison]] = defaultdict(list)
    for c in comparisons:
        by_cell[(c.pool, c.noise)].append(c)
    from scipy.stats import rankdata  # lazy: scipy

    for cells in by_cell.values():
        names = ["ce", *[c.method for c in cells]]
        values = [cells[0].ce, *[c.value for c in cells]]
        for name, rank in zip(names, rankdata([-v for v in values]), strict=True):
            ranks[name].append(float(rank))
    lines = [
        "| method | ahead of CE | level | behind | mean difference | mean rank |",
        "|---|---|---|---|---|---|",
        f"| ce | | | | | {np.mean(ranks['ce']):.2f} |",
    ]
    for method in methods:
        mine = [c for c in comparisons if c.method == method]
        ahead = sum(c.difference.excludes_zero and c.difference.difference.mean > 0 for c in mine)
        behind = sum(c.difference.excludes_zero and c.difference.difference.mean < 0 for c in mine)
        mean = np.mean([c.difference.difference.mean for c in mine])
        lines.append(
            f"| {method} | {ahead} | {len(mine) - ahead - behind} | {behind} | {mean:+.4f} | "
            f"{np.mean(ranks[method]):.2f} |"
        )
    return lines


def _detection(rows: list[dict[str, Any]]) -> list[str]:
    """Per pool, noise and flagging method (oracle-tuned fits): mean over seeds of the
    AUROC of its score and the precision / recall / size of its flagged set; "-" where no
    seed flagged a pair."""
    picked = select(rows, "oracle")
    names = ("auroc", "precision", "recall", "flagged")
    values: dict[tuple[str, str, str], dict[str, list[float]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for (pool, noise, _, method), row in picked.items():
        if "auroc" in row:
            for name in names:
                values[(pool, noise, method)][name].append(row.get(name, math.nan))
    if not values:
        return []
    lines = [
        "| pool | noise | method | AUROC | precision | recall | flagged share |",
        "|---|---|---|---|---|---|---|",
    ]
    for (pool, noise, method), metrics in values.items():
        means = [summarize(metrics[n]).mean for n in names]
        cells = ["-" if math.isnan(v) else f"{v:.3f}" for v in means]
        lines.append(f"| {pool} | {noise} | {method} | " + " | ".join(cells) + " |")
    return lines


def _constant_fits(rows: list[dict[str, Any]], rule: str) -> list[str]:
    """Per cell and method, the seeds whose picked fit is a constant reward (every test
    segment gets the same return: its Pearson correlation undefined), where there are any:
    such a fit's accuracy measures no learned order."""
    picked = select(rows, rule)
    constant: dict[tuple[str, str, str], list[int]] = defaultdict(list)
    seeds: dict[tuple[str, str, str], int] = defaultdict(int)
    for (pool, noise, seed, method), row in picked.items():
        seeds[(pool, noise, method)] += 1
        value = row.get("pearson", 0.0)  # None in rows read back: NaN is written as null
        if value is None or not np.isfinite(value):
            constant[(pool, noise, method)].append(seed)
    return [
        f"- {pool} {noise} {method}: {len(found)} of {seeds[(pool, noise, method)]} seeds "
        f"({', '.join(map(str, sorted(found)))})"
        for (pool, noise, method), found in constant.items()
    ]


def console_lines(rows: list[dict[str, Any]], rule: str = "oracle") -> list[str]:
    """One line per ``(pool, noise, method)``: the method's difference to CE."""
    return [
        f"{c.pool:<16} {c.noise:<20} {c.method:<10} CE {c.ce:.3f}  diff {c.difference.markdown()}"
        f"  ahead {c.difference.ahead}/{c.difference.n}"
        for c in compare(rows, rule)
    ]


def _grids(rows: list[dict[str, Any]]) -> list[str]:
    """The grid every rule picked from: each method's parameter values, the weight decays
    and the epoch counts, as the rows hold them."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    decays = sorted({r["weight_decay"] for r in rows})
    epochs = sorted({r["epochs"] for r in rows})
    seeds = sorted({int(r["seed"]) for r in rows})
    lines = [
        f"Grids (every method, CE included, also spans weight decay {decays} and epochs "
        f"{epochs}; seeds {seeds[0]}-{seeds[-1]}, {len(seeds)} a cell):",
        "",
        "| method | parameter values |",
        "|---|---|",
    ]
    for method in methods:
        values = sorted(
            {r["param"] for r in rows if r["method"] == method and r["param"] is not None}
        )
        lines.append(f"| {method} | {', '.join(f'{v:g}' for v in values) or '-'} |")
    return lines


def write_bench_report(
    rows: list[dict[str, Any]], out: str | os.PathLike[str], command: str = ""
) -> list[Path]:
    """``table.md`` and ``heatmap.png`` (and ``heatmap-noisy.png``) into ``out``."""

    folder = Path(out)
    lines = ["# r3m bench", ""]
    if command:
        lines += ["Made by:", "", "```", command, "```", ""]
    lines += [
        "Held-out accuracy against the true order (test pairs): each method minus CE, seed by "
        "seed, mean [95% interval]; **bold** where the interval excludes 0.",
        "",
        *_grids(rows),
        "",
    ]
    for rule in RULES:
        comparisons = compare(rows, rule)
        lines += [f"## Tuned by the {rule} rule ({RULES[rule]})", "", *_table(comparisons), ""]
        lines += [f"### Summary ({rule})", "", *_tally(comparisons), ""]
        for metric in ("spearman",):
            lines += [f"### Spearman of r_hat with the true return, minus CE ({rule})", ""]
            lines += [*_table(compare(rows, rule, metric)), ""]
        constant = _constant_fits(rows, rule)
        if constant:
            lines += [
                f"### Picked fits that are a constant reward ({rule})",
                "",
                "Every test segment gets the same learned return, so the fit's accuracy "
                "measures no learned order (seeds named):",
                "",
                *constant,
                "",
            ]
    detection = _detection(rows)
    if detection:
        lines += [
            "## Detection of corrupted training labels (oracle-tuned fits)",
            "",
            *detection,
            "",
        ]
    paths = [atomic_write_text(folder / "table.md", "\n".join(lines) + "\n")]
    for rule in RULES:
        name = "heatmap.png" if rule == "oracle" else f"heatmap-{rule}.png"
        paths.append(plot_bench_heatmap(compare(rows, rule), folder / name, rule))
    return paths
