"""Which runs of a control sweep share one machine's arithmetic: every run of a seed starts
from the same policy, so its evaluation at t = 0 is the same number to the last digit on one
machine and differs in the last digits across machines (docs/control.md).

    python scripts/first_evaluations.py docs/results/lam-e2e/sweep

Prints, per task and seed, the distinct t = 0 mean returns among its finished runs, then how
many CE / R^3M pairs (same task, noise and seed) have the identical t = 0 evaluation.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

from r3m.control.report import load_runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", type=Path, help="a sweep folder (or a folder of run folders)")
    args = parser.parse_args()
    folder = args.sweep / "runs" if (args.sweep / "runs").is_dir() else args.sweep
    first: dict[tuple[str, int], dict[tuple[str, str], float]] = defaultdict(dict)
    for run in load_runs([folder]):
        if run.finished and run.timesteps.size and run.timesteps[0] == 0:
            first[(run.env_id, int(run.config["seed"]))][(run.noise, run.method)] = float(
                run.returns[0]
            )
    pairs = same = 0
    for (env_id, seed), values in sorted(first.items()):
        distinct = sorted(set(values.values()))
        print(f"{env_id} seed {seed}: {len(distinct)} distinct t = 0 evaluation(s) {distinct}")
        for (noise, method), value in values.items():
            if method == "r3m" and (noise, "ce") in values:
                pairs += 1
                same += values[(noise, "ce")] == value
    print(f"CE / R^3M pairs with the identical t = 0 evaluation: {same} of {pairs}")


if __name__ == "__main__":
    main()
