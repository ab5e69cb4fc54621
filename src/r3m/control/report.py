"""Read control run folders, group them, and compute the paper's normalized return.

Normalized return (the paper, after B-Pref): the average true return of the RLHF policy
over all evaluation points divided by the same average for the oracle (PPO on the true
reward, same env, protocol and budget). Exactly:

- per RLHF seed ``s``: ``NR_s = mean_t R_s(t) / mean_{s', t} R_oracle,s'(t)``, the
  denominator averaged over all oracle seeds and evaluation points;
- a group reports ``mean_s NR_s`` (equal to the ratio of the two grand averages) and the
  std over seeds;
- the final-policy variant uses only the last evaluation point of each run:
  ``R_s(T) / mean_{s'} R_oracle,s'(T)``;
- the offset variant measures both from the untrained policy's return ``R(0)`` (the first
  evaluation, identical for all methods of a seed): ``(mean_t R_s(t) - R_s(0)) /
  mean_{s'} (mean_t R_oracle,s'(t) - R_oracle,s'(0))``. Where returns start far below zero
  (PyBullet's HalfCheetah at -1,000 and below) and the budget is short, the paper's ratio
  divides by an average near zero and stops meaning anything; this one does not.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from r3m.config import check_row
from r3m.errors import InputError
from r3m.runs import Timing, atomic_write_text, read_json, read_metrics, read_timing
from r3m.stats import summarize

__all__ = [
    "ControlRunData",
    "GroupSummary",
    "format_table",
    "load_runs",
    "summarize_groups",
    "write_tables",
]


@dataclass(frozen=True)
class ControlRunData:
    """What a finished (or running) control run folder holds."""

    path: Path
    """The run folder."""
    config: dict[str, Any]
    """Its config.json."""
    timesteps: NDArray[np.int64]
    """Evaluation timesteps."""
    returns: NDArray[np.float64]
    """Mean true return at each evaluation."""
    stages: list[dict[str, Any]]
    """Stage rows of metrics.jsonl."""
    timing: Timing | None = None
    """Its timing.json (None where the folder has none)."""
    finished: bool = True
    """Whether it has its summary.json."""

    @property
    def method(self) -> str:
        """``oracle``, ``ce`` or ``r3m``."""
        return "oracle" if self.config.get("oracle") else str(self.config["loss"])

    @property
    def env_id(self) -> str:
        """The environment id."""
        return str(self.config["env_id"])

    @property
    def noise(self) -> str:
        """The noise spec ('' for the oracle)."""
        return "" if self.config.get("oracle") else str(self.config["noise"])

    @property
    def seed(self) -> int:
        """The run's seed."""
        return int(self.config["seed"])


_ROW_KINDS: dict[str, dict[str, tuple[str, ...]]] = {
    "eval": {"kind": ("str",), "timesteps": ("int",), "return_mean": ("number",)},
    "stage": {"kind": ("str",)},
}
"""The fields a control run's metrics rows must hold, by the row's kind; a stage row's other
fields are measures (numbers, or null where undefined)."""

_ANY = ("number", "str", "bool", "null", "list")
"""The kinds any other field of a metrics row may take."""


def _checked_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a run's ``metrics.jsonl``, each checked as input (it is read back)."""
    rows = read_metrics(path)
    for number, row in enumerate(rows, 1):
        kind = row.get("kind") if isinstance(row, dict) else None
        schema = _ROW_KINDS.get(kind, {}) if isinstance(kind, str) else {}
        others = ("number", "bool", "null") if kind == "stage" else _ANY
        check_row(row, f"{path}:{number}", schema, others)
    return rows


def load_runs(paths: list[Path]) -> list[ControlRunData]:
    """Load run folders; a folder that holds run folders (a sweep or results folder) is
    searched one and two levels down.

    Raises:
        ValueError: for a path with no run folder (config.json + metrics.jsonl) in it.
    """
    found: list[ControlRunData] = []
    seen: set[Path] = set()  # a run given twice, or reached again through a link, counts once
    for path in paths:
        candidates = [path, *sorted(path.glob("*")), *sorted(path.glob("*/*"))]
        folders = [p for p in candidates if (p / "config.json").is_file()]
        if not folders:
            raise InputError(f"{path}: no run folder (config.json) in it or below it")
        for folder in folders:
            if (real := folder.resolve()) in seen:
                continue
            seen.add(real)
            config = read_json(folder / "config.json", "run config")
            if not isinstance(config, dict):
                raise InputError(f"{folder / 'config.json'}: not a run config (a JSON object)")
            if config.get("_type") != "ControlConfig":
                continue
            rows = _checked_rows(folder / "metrics.jsonl")
            evals = [r for r in rows if r.get("kind") == "eval"]
            if not evals:
                continue
            found.append(
                ControlRunData(
                    path=folder,
                    config=config,
                    timesteps=np.array([r["timesteps"] for r in evals], dtype=np.int64),
                    returns=np.array([r["return_mean"] for r in evals], dtype=np.float64),
                    stages=[r for r in rows if r.get("kind") == "stage"],
                    timing=read_timing(folder),
                    finished=(folder / "summary.json").exists(),
                )
            )
    if not found:
        raise InputError(f"no control runs with evaluations under {', '.join(map(str, paths))}")
    return found


@dataclass
class GroupSummary:
    """One (env, noise, method) group of runs, over seeds."""

    env_id: str
    noise: str
    method: str
    seeds: list[int] = field(default_factory=list)
    mean_return: list[float] = field(default_factory=list)
    """Per seed: average return over evaluation points."""
    final_return: list[float] = field(default_factory=list)
    """Per seed: return at the last evaluation."""
    normalized: list[float] = field(default_factory=list)
    """Per seed: NR_s (see module doc); empty without an oracle."""
    normalized_final: list[float] = field(default_factory=list)
    """Per seed: final-policy normalized return."""
    gain: list[float] = field(default_factory=list)
    """Per seed: mean return over evaluations minus the return at t = 0."""
    normalized_offset: list[float] = field(default_factory=list)
    """Per seed: the offset variant (see module doc)."""
    sparsity: list[float] = field(default_factory=list)
    """Per seed: last stage's share of pairs with delta > 0."""
    corrupted_pos: list[float] = field(default_factory=list)
    """Per seed: share of corrupted labels among pairs with delta > 0 (last stage)."""
    corrupted_zero: list[float] = field(default_factory=list)
    """Per seed: share of corrupted labels among pairs with delta = 0 (last stage)."""
    timesteps: int = 0
    """Budget of the runs (last evaluation timestep)."""


def _last(stages: list[dict[str, Any]], key: str) -> float:
    for row in reversed(stages):
        if row.get(key) is not None:
            return float(row[key])
    return float("nan")


def _ratios(values: list[float], oracle: list[float]) -> list[float]:
    """``values / mean(oracle)``; NaN where the oracle mean is 0 (e.g. a single evaluation)."""
    denominator = float(np.mean(oracle))
    return [v / denominator if denominator != 0 else float("nan") for v in values]


def summarize_groups(runs: list[ControlRunData]) -> list[GroupSummary]:
    """Group runs by (env, noise, method) and normalize by the env's oracle runs."""
    groups: dict[tuple[str, str, str], GroupSummary] = {}
    oracle_mean: dict[str, list[float]] = defaultdict(list)
    oracle_final: dict[str, list[float]] = defaultdict(list)
    oracle_gain: dict[str, list[float]] = defaultdict(list)
    for run in sorted(runs, key=lambda r: (r.env_id, r.noise, r.method, r.seed)):
        key = (run.env_id, run.noise, run.method)
        group = groups.setdefault(key, GroupSummary(*key))
        group.seeds.append(run.seed)
        group.mean_return.append(float(run.returns.mean()))
        group.final_return.append(float(run.returns[-1]))
        group.gain.append(float(run.returns.mean() - run.returns[0]))
        group.timesteps = max(group.timesteps, int(run.timesteps[-1]))
        group.sparsity.append(_last(run.stages, "sparsity"))
        group.corrupted_pos.append(_last(run.stages, "corrupted_among_delta_pos"))
        group.corrupted_zero.append(_last(run.stages, "corrupted_among_delta_zero"))
        if run.method == "oracle":
            oracle_mean[run.env_id].append(float(run.returns.mean()))
            oracle_final[run.env_id].append(float(run.returns[-1]))
            oracle_gain[run.env_id].append(float(run.returns.mean() - run.returns[0]))
    for group in groups.values():
        if group.env_id in oracle_mean:
            group.normalized = _ratios(group.mean_return, oracle_mean[group.env_id])
            group.normalized_final = _ratios(group.final_return, oracle_final[group.env_id])
            group.normalized_offset = _ratios(group.gain, oracle_gain[group.env_id])
    order = {"oracle": 0, "ce": 1, "r3m": 2}
    return sorted(groups.values(), key=lambda g: (g.env_id, g.noise, order.get(g.method, 3)))


def _stat(values: list[float], digits: int = 2) -> str:
    summary = summarize(values)
    if summary.n == 0:
        return "-"
    if summary.n == 1:
        return f"{summary.mean:.{digits}f}"
    return f"{summary.mean:.{digits}f} ± {summary.sd:.{digits}f}"


def format_table(groups: list[GroupSummary]) -> str:
    """A Markdown table: normalized return (average over evaluations, and final policy),
    raw returns, sparsity and outlier ratios, mean ± std over seeds."""
    header = (
        "| env | noise | method | seeds | timesteps | normalized return | normalized (final) "
        "| normalized (from t=0) | mean return | sparsity | corrupted: delta>0 "
        "| corrupted: delta=0 |"
    )
    lines = [header, "|" + "---|" * 12]
    for g in groups:
        is_r3m = g.method == "r3m"
        lines.append(
            f"| {g.env_id} | {g.noise or '-'} | {g.method} | {len(g.seeds)} | {g.timesteps} "
            f"| {_stat(g.normalized)} | {_stat(g.normalized_final)} "
            f"| {_stat(g.normalized_offset)} "
            f"| {_stat(g.mean_return, 0)} | {_stat(g.sparsity) if is_r3m else '-'} "
            f"| {_stat(g.corrupted_pos) if is_r3m else '-'} "
            f"| {_stat(g.corrupted_zero) if g.method != 'oracle' else '-'} |"
        )
    return "\n".join(lines)


def write_tables(run: Path) -> None:
    """``evals.csv`` and ``stages.csv`` of a run folder, from its metrics.jsonl (atomically)."""

    rows = read_metrics(run / "metrics.jsonl")
    for kind in ("eval", "stage"):
        selected = [r for r in rows if r.get("kind") == kind]
        if not selected:
            continue
        keys = [k for k in selected[0] if k not in ("kind", "returns")]
        lines = [",".join(keys)]
        lines += [
            ",".join("" if r.get(k) is None else str(r.get(k)) for k in keys) for r in selected
        ]
        atomic_write_text(run / f"{kind}s.csv", "\n".join(lines) + "\n")
