"""Run the committed control experiments of docs/results/control.md (resumable).

Two grids, each a list of ``r3m control`` commands:

- ``peer``: the issue's comparison with the imitation library: HalfCheetah-v5, 200k
  timesteps, 2,000 labels from a temperature-1 stochastic teacher, CE vs R^3M vs oracle,
  seeds 0-2, evaluation as the paper (20 episodes every 10k timesteps);
- ``auto``: the ``peer`` R^3M runs with ``--lam auto`` instead of lam 0.7;
- ``front``: the ``peer`` R^3M runs with the same 2,000 labels front-loaded (500 initial + 75
  per stage instead of 200 + 90);
- ``bullet``: a reduced replication of the paper's table on HalfCheetahBulletEnv-v0, the
  three noise models at their middle rates (tau = 2.0, gamma = 0.5, p = 1/2), CE vs R^3M
  with ``--preset paper``, plus the oracle, seeds 0-2, 200k timesteps (the paper: 2M) and
  10 evaluation episodes (the paper: 20).

Runs live in ``runs/results/<grid>/<name>`` (checkpoints included, so a rerun of this script
resumes interrupted runs and skips finished ones); their light files (config, metrics,
summary, CSVs) are copied to ``docs/results/control/<grid>/<name>`` and the figures and
table are drawn there with ``r3m plot``.

Run: ``python scripts/control_results.py {peer,auto,front,bullet} [--workers 2] [--seeds 0 1 2]``
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUNS = ROOT / "runs" / "results"
DOCS = ROOT / "docs" / "results" / "control"
LIGHT = ("config.json", "metrics.jsonl", "summary.json")
"""What a committed run folder keeps (evals.csv and stages.csv repeat metrics.jsonl)."""


def grid(name: str, seeds: list[int]) -> dict[str, list[str]]:
    """Run name -> ``r3m control`` arguments (without ``--out``)."""
    runs: dict[str, list[str]] = {}
    if name == "peer":
        common = ["--env-id", "HalfCheetah-v5", "--timesteps", "200000", "--no-progress"]
        labels = ["--initial-pairs", "200", "--pairs-per-stage", "90"]  # 2,000 labels
        for seed in seeds:
            s = ["--seed", str(seed)]
            runs[f"oracle-s{seed}"] = ["oracle", *common, *s]
            for loss in ("ce", "r3m"):
                runs[f"{loss}-s{seed}"] = [
                    "train", *common, *s, *labels, "--noise", "stochastic:tau=1.0",
                    "--loss", loss, "--lam", "0.7",
                ]  # fmt: skip
    elif name == "auto":  # the peer setting with --lam auto instead of lam 0.7
        common = ["--env-id", "HalfCheetah-v5", "--timesteps", "200000", "--no-progress"]
        labels = ["--initial-pairs", "200", "--pairs-per-stage", "90"]
        for seed in seeds:
            runs[f"r3m-auto-s{seed}"] = [
                "train", *common, "--seed", str(seed), *labels,
                "--noise", "stochastic:tau=1.0", "--loss", "r3m", "--lam", "auto",
            ]  # fmt: skip
    elif name == "front":  # the peer R^3M runs with the same 2,000 labels front-loaded
        common = ["--env-id", "HalfCheetah-v5", "--timesteps", "200000", "--no-progress"]
        labels = ["--initial-pairs", "500", "--pairs-per-stage", "75"]  # 500 + 20 x 75
        for seed in seeds:
            runs[f"r3m-front-s{seed}"] = [
                "train", *common, "--seed", str(seed), *labels,
                "--noise", "stochastic:tau=1.0", "--loss", "r3m", "--lam", "0.7",
            ]  # fmt: skip
    elif name == "bullet":
        common = [
            "--env-id", "HalfCheetahBulletEnv-v0", "--timesteps", "200000",
            "--eval-episodes", "10", "--no-progress",
        ]  # fmt: skip
        noises = {"stochastic": "stochastic:tau=2.0", "myopic": "myopic:gamma=0.5",
                  "irrational": "irrational:p=1/2"}  # fmt: skip
        for seed in seeds:
            s = ["--seed", str(seed)]
            runs[f"oracle-s{seed}"] = ["oracle", *common, *s]
            for noise_name, spec in noises.items():
                for loss in ("ce", "r3m"):
                    runs[f"{noise_name}-{loss}-s{seed}"] = [
                        "train", *common, *s, "--noise", spec, "--loss", loss,
                        "--preset", "paper",
                    ]  # fmt: skip
    else:
        raise SystemExit(f"unknown grid {name!r}; valid: peer, auto, front, bullet")
    return runs


def run_one(folder: Path, args: list[str]) -> int:
    """Run (or resume, or skip when finished) one run; returns the exit code."""
    if (folder / "summary.json").exists():
        return 0
    resume = ["--resume"] if (folder / "checkpoints" / "latest.json").exists() else []
    command = [sys.executable, "-m", "r3m.cli", "control", *args, "--out", str(folder), *resume]
    log = folder.parent / f"{folder.name}.log"
    folder.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a", encoding="utf-8") as handle:
        code = subprocess.call(command, stdout=handle, stderr=subprocess.STDOUT)
    print(f"{folder.name}: exit {code}", flush=True)
    return code


def publish(name: str) -> None:
    """Copy light files of finished and running runs to docs/ and draw the figures."""
    target = DOCS / name
    for folder in sorted((RUNS / name).iterdir()):
        if folder.is_dir() and (folder / "metrics.jsonl").exists():
            (target / folder.name).mkdir(parents=True, exist_ok=True)
            for file in LIGHT:
                if (folder / file).exists():
                    shutil.copy2(folder / file, target / folder.name / file)
    subprocess.call(
        [sys.executable, "-m", "r3m.cli", "plot", str(target), "--out", str(target / "figures")]
    )


def main() -> None:
    """Run a grid with a pool of workers, then publish it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("grid", choices=["peer", "auto", "front", "bullet"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--publish-only", action="store_true")
    args = parser.parse_args()
    if not args.publish_only:
        runs = grid(args.grid, args.seeds)
        with ThreadPoolExecutor(max_workers=args.workers) as pool:
            codes = list(
                pool.map(lambda item: run_one(RUNS / args.grid / item[0], item[1]), runs.items())
            )
        print(f"{sum(c == 0 for c in codes)}/{len(codes)} runs finished")
    publish(args.grid)


if __name__ == "__main__":
    main()
