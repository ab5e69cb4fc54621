"""The rate experiment: error of CE, R^3M and clean-data MLE over a grid of n and s.

For every seed, sample size ``n`` and outlier level ``s`` it draws one instance and data
set, fits

- ``clean``: the constrained MLE on the clean labels of the same pairs (the target),
- ``ce``: the constrained MLE on the corrupted labels (``delta = 0``),
- ``r3m@lam``: R^3M for each per-pair ``lam`` of the grid,
- ``theorem``: the paper's objective at the Theorem's ``lam_total = 1/n``, solved jointly
  (:func:`~r3m.bandit.estimators.fit_joint`), which is per-pair ``lam = 1``,

and records ``||R_hat - R*||^2_{Sigma_0}`` and, for R^3M, the precision and recall of
``{i : delta_hat_i > 0}`` against the true outliers.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from r3m import stats
from r3m.bandit.config import LEVELS, BanditConfig
from r3m.bandit.estimators import fit_joint, fit_profiled, sigma0_error
from r3m.bandit.instance import BanditData, make_instance, outlier_count, sample_pairs
from r3m.console import show_progress
from r3m.seeding import generator

__all__ = ["detection", "run_experiment", "summarize"]

SOLVER_ZERO = 1e-9
"""The joint objective is solved numerically: deltas below this are zero."""


def detection(delta: np.ndarray, outliers: np.ndarray) -> tuple[float, float]:
    """Precision and recall of ``delta > 0`` as an outlier detector (NaN when undefined)."""
    split = stats.corruption_split(delta, outliers, threshold=SOLVER_ZERO)
    return split.among_flagged, split.recall


def _one_cell(config: BanditConfig, n: int, level: str, seed: int) -> list[dict[str, Any]]:
    rng = generator(seed, n, LEVELS.index(level))
    instance = make_instance(
        config.n_states, config.n_actions, config.reward_norm2, config.bound, rng
    )
    s = outlier_count(n, level)
    data = sample_pairs(instance, n, s, config.magnitude, config.outlier_mode, rng)
    clean = BanditData(
        data.first,
        data.second,
        data.clean_labels,
        data.clean_labels,
        np.zeros(n, bool),
        np.zeros(n),
    )
    base = {"seed": seed, "n": n, "level": level, "s": s}
    rows: list[dict[str, Any]] = []

    def record(
        method: str, lam: float | None, reward: np.ndarray, delta: np.ndarray, converged: bool
    ) -> None:
        precision, recall = detection(delta, data.outliers)
        rows.append(
            {
                **base,
                "method": method,
                "lam": lam,
                "converged": converged,
                "error": sigma0_error(reward, instance.reward, data),
                "sparsity": float(np.mean(delta > SOLVER_ZERO)),
                "precision": precision,
                "recall": recall,
                "max_delta": float(np.max(np.abs(delta))) if delta.size else 0.0,
            }
        )

    fit = fit_profiled(clean, instance.dim, config.bound, None)
    record("clean", None, fit.reward, fit.delta, fit.converged)
    fit = fit_profiled(data, instance.dim, config.bound, None)
    record("ce", None, fit.reward, fit.delta, fit.converged)
    ce_reward = fit.reward
    for lam in config.lams:
        fit = fit_profiled(data, instance.dim, config.bound, lam)
        record("r3m", lam, fit.reward, fit.delta, fit.converged)
    if config.theorem and n <= config.theorem_max_n:
        fit = fit_joint(data, instance.dim, config.bound, 1.0 / n)
        record("theorem", 1.0, fit.reward, fit.delta, fit.converged)
        rows[-1]["diff_from_ce"] = float(np.max(np.abs(fit.reward - ce_reward)))
    return rows


def run_experiment(
    config: BanditConfig,
    on_rows: Callable[[list[dict[str, Any]]], None] | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run every (seed, n, level) cell; ``on_rows`` receives each cell's rows as they come.

    Returns:
        One row per (seed, n, level, method, lam) with ``error``, ``sparsity``,
        ``precision``, ``recall``, ``max_delta`` and ``converged``.
    """
    cells = [
        (n, level, config.seed + k)
        for k in range(config.seeds)
        for n in config.sizes
        for level in config.levels
    ]
    rows: list[dict[str, Any]] = []
    for n, level, seed in tqdm(cells, desc="bandit", disable=not show_progress(progress)):
        cell = _one_cell(config, n, level, seed)
        rows.extend(cell)
        if on_rows is not None:
            on_rows(cell)
    return rows


def _mean_se(values: list[float]) -> tuple[float, float]:
    summary = stats.summarize(values)
    return summary.mean, summary.se


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate over seeds.

    The R^3M column uses ONE lambda for the whole grid, the one with the lowest mean
    log-error over all cells (``r3m_lam``; log so that every n weighs alike);
    ``r3m_best_of_grid`` picks per cell, which is optimistic.

    Returns:
        ``{"r3m_lam": float, "cells": [ {n, level, s, clean, ce, r3m, r3m_best_of_grid,
        precision, recall, theorem...} ]}`` with ``(mean, se)`` pairs.
    """
    r3m_rows = [r for r in rows if r["method"] == "r3m"]
    lams = sorted({r["lam"] for r in r3m_rows})
    lam_score = {
        lam: statistics.fmean(
            math.log(max(r["error"], 1e-300)) for r in r3m_rows if r["lam"] == lam
        )
        for lam in lams
    }
    chosen = min(lam_score, key=lambda k: lam_score[k]) if lam_score else float("nan")
    keys = sorted({(r["n"], r["level"]) for r in rows}, key=lambda k: (k[0], LEVELS.index(k[1])))
    cells = []
    for n, level in keys:
        here = [r for r in rows if r["n"] == n and r["level"] == level]

        def pick(
            method: str,
            lam: float | None = None,
            field: str = "error",
            rows_here: list[dict[str, Any]] = here,
        ) -> tuple[float, float]:
            return _mean_se(
                [
                    r[field]
                    for r in rows_here
                    if r["method"] == method and (lam is None or r["lam"] == lam)
                ]
            )

        best_lam = min(lams, key=lambda lam: pick("r3m", lam)[0]) if lams else None
        cell = {
            "n": n,
            "level": level,
            "s": here[0]["s"],
            "clean": pick("clean"),
            "ce": pick("ce"),
            "r3m": pick("r3m", chosen),
            "r3m_best_of_grid": pick("r3m", best_lam),
            "best_lam": best_lam,
            "precision": pick("r3m", chosen, "precision"),
            "recall": pick("r3m", chosen, "recall"),
            "sparsity": pick("r3m", chosen, "sparsity"),
            "precision_best": pick("r3m", best_lam, "precision"),
            "recall_best": pick("r3m", best_lam, "recall"),
        }
        theorem = [r for r in here if r["method"] == "theorem"]
        if theorem:
            cell["theorem"] = pick("theorem")
            cell["theorem_max_delta"] = max(r["max_delta"] for r in theorem)
            cell["theorem_diff_from_ce"] = max(r["diff_from_ce"] for r in theorem)
        cells.append(cell)
    return {"r3m_lam": chosen, "lam_mean_log_error": lam_score, "cells": cells}
