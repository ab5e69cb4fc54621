"""Copy the finished runs of a control sweep into a folder to commit: per run its config,
metrics, tables, summary, timing and manifest (no checkpoints, no TensorBoard), plus the
sweep's spec, manifest and invocation log. A later run continues the sweep from the copy:

    python scripts/sweep_snapshot.py runs/sweeps/lam-e2e docs/results/lam-e2e/sweep
    cp -r docs/results/lam-e2e/sweep runs/sweeps/lam-e2e   # on a machine without the runs
    r3m sweep lam-e2e --out runs/sweeps/lam-e2e            # skips every run with a summary

``r3m report`` reads the copy as it reads the sweep.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

LIGHT = (".r3m-manifest.json", "config.json", "metrics.jsonl", "evals.csv", "stages.csv",
         "summary.json", "timing.json")  # fmt: skip


def snapshot(sweep: Path, dest: Path) -> int:
    """Copy what is light of every finished run; returns how many runs were copied."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in (".r3m-manifest.json", "spec.yaml", "invocations.jsonl"):
        if (sweep / name).exists():
            shutil.copy2(sweep / name, dest / name)
    copied = 0
    for run in sorted((sweep / "runs").iterdir()):
        if not (run / "summary.json").exists():
            continue
        target = dest / "runs" / run.name
        target.mkdir(parents=True, exist_ok=True)
        for name in LIGHT:
            if (run / name).exists():
                shutil.copy2(run / name, target / name)
        copied += 1
    return copied


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="the sweep's --out folder")
    parser.add_argument("dest", type=Path, help="where the copy goes")
    args = parser.parse_args(argv)
    print(f"copied {snapshot(args.sweep, args.dest)} finished runs to {args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
