"""``--lam auto`` against the best lambda of the paper's grid (docs/lam.md).

- ``bandit``: the tabular simulator (r3m bandit's instance and solver). Per cell, lam auto is
  set from the in-sample CE margins (r3m.lam.auto_lam); reported beside CE, the grid's
  best lambda for that cell (an oracle choice that needs the true reward), and the
  grid's single best lambda over all cells.
- ``audit``: features of a synthetic linear reward (n = 1000, d = 16), 10% and 25% injected
  flips; AUROC does not depend on lam (the ranking is by margin), so the flagged set is
  compared: its precision/recall/F1 under lam auto vs each lam of the grid.

Run: ``python scripts/lam_auto_eval.py {bandit,audit} [--seeds 5]``
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch

from r3m.bandit.estimators import fit_profiled, sigma0_error
from r3m.bandit.instance import make_instance, outlier_count, sample_pairs
from r3m.lam import auto_lam

GRID = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def bandit(seeds: int) -> None:
    """Print a Markdown table of sigma_0 errors (mean over seeds)."""
    print(
        "| n | outliers s | CE | R^3M lam auto (mean lam, eps) | best lam of grid per cell | "
        "grid lam 0.5 | true outlier share |"
    )
    print("|---|---|---|---|---|---|---|")
    for n in (1000, 4000):
        for level in ("0", "n^1/2", "n/10"):
            s = outlier_count(n, level)
            results: dict[str, list[float]] = {"ce": [], "auto": [], "best": [], "0.5": []}
            lams, epss = [], []
            for seed in range(seeds):
                rng = np.random.default_rng(seed)
                instance = make_instance(5, 4, 20.0, 40.0, rng)
                data = sample_pairs(instance, n, s, 6.0, "random", rng)
                ce = fit_profiled(data, instance.dim, 40.0, None)
                sign = 2 * data.labels - 1
                margin = sign * (ce.reward[data.first] - ce.reward[data.second])
                lam, eps = auto_lam(margin)
                lams.append(lam)
                epss.append(eps)
                error = {
                    lam_value: sigma0_error(
                        fit_profiled(data, instance.dim, 40.0, lam_value).reward,
                        instance.reward,
                        data,
                    )
                    for lam_value in GRID
                }
                results["ce"].append(sigma0_error(ce.reward, instance.reward, data))
                auto_fit = fit_profiled(data, instance.dim, 40.0, lam)
                results["auto"].append(sigma0_error(auto_fit.reward, instance.reward, data))
                results["best"].append(min(error.values()))
                results["0.5"].append(error[0.5])
            mean = {k: statistics.fmean(v) for k, v in results.items()}
            print(
                f"| {n} | {s} | {mean['ce']:.3f} | {mean['auto']:.3f} "
                f"({statistics.fmean(lams):.2f}, {statistics.fmean(epss):.3f}) | "
                f"{mean['best']:.3f} | {mean['0.5']:.3f} | {s / n:.3f} |",
                flush=True,
            )


def audit(seeds: int) -> None:
    """Print a Markdown table of flagged-set quality under lam auto and the grid."""
    from r3m.audit.config import AuditConfig
    from r3m.audit.core import audit_features, detection

    torch.set_num_threads(1)
    print("| injected | lam | flagged share | precision | recall | F1 |")
    print("|---|---|---|---|---|---|")
    for eps in (0.1, 0.25):
        for lam in ("auto", *(str(v) for v in GRID)):
            rows = []
            for seed in range(seeds):
                rng = np.random.default_rng(seed)
                weights = rng.normal(size=16)
                a = rng.normal(size=(1000, 16)).astype(np.float32)
                b = rng.normal(size=(1000, 16)).astype(np.float32)
                swap = (a @ weights) < (b @ weights)
                chosen = np.where(swap[:, None], b, a)
                rejected = np.where(swap[:, None], a, b)
                config = AuditConfig(
                    inject_flips=eps, lam=lam, seed=seed, head="mlp", weight_decay=0.01, epochs=20
                )  # the MLP head docs/lam.md reports
                result = audit_features(chosen, rejected, config)
                d = detection(result)
                p, r = d["flagged_precision"], d["flagged_recall"]
                f1 = 2 * p * r / (p + r) if p + r > 0 and np.isfinite(p) else 0.0
                rows.append((result.sparsity, p if np.isfinite(p) else 0.0, r, f1, result.lam))
            m = [statistics.fmean(x) for x in zip(*rows, strict=True)]
            label = f"auto ({m[4]:.2f})" if lam == "auto" else lam
            print(
                f"| {eps:.0%} | {label} | {m[0]:.3f} | {m[1]:.3f} | {m[2]:.3f} | {m[3]:.3f} |",
                flush=True,
            )


def main() -> None:
    """Run one part."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", choices=["bandit", "audit"])
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    (bandit if args.part == "bandit" else audit)(args.seeds)


if __name__ == "__main__":
    main()
