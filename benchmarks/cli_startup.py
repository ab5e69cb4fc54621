"""Start-up time of the command line: ``r3m --help`` and ``r3m control train --help``
against an interpreter that imports torch.

``r3m --help`` lists the commands without building their parsers, and ``r3m control train
--help`` builds its parser from the config dataclasses, whose validation imports the losses
(and so torch) only when a config is made; neither imports torch. The reference is
``python -c "import torch"``, the cost they avoid. All run as fresh interpreters, alternating
inside each repeat; each command's ratio to the reference is taken per repeat (goal: median
<= 0.25 for both), with the bare interpreter's start-up (``python -c pass``) for context.

Run: ``python benchmarks/cli_startup.py [--repeats 15] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time

GOAL = 0.25
"""The largest median ratio of a command to ``python -c "import torch"`` that meets it."""

REFERENCE = 'python -c "import torch"'
MEASURED = ("r3m --help", "r3m control train --help")

COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "r3m --help": [sys.executable, "-m", "r3m", "--help"],
    "r3m control train --help": [sys.executable, "-m", "r3m", "control", "train", "--help"],
    REFERENCE: [sys.executable, "-c", "import torch"],
}


def _seconds(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--json", default=None, help="also write the numbers to this file")
    args = parser.parse_args()
    for command in COMMANDS.values():  # warm the file cache once
        _seconds(command)
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for _ in range(args.repeats):
        for name, command in COMMANDS.items():
            times[name].append(_seconds(command))
    ratios = {
        name: [c / t for c, t in zip(times[name], times[REFERENCE], strict=True)]
        for name in MEASURED
    }
    print(f"{platform.processor() or platform.machine()}, {args.repeats} repeats")
    print("| command | median s | min s | max s |")
    print("|---|---|---|---|")
    for name, values in times.items():
        print(
            f"| `{name}` | {statistics.median(values):.3f} | {min(values):.3f} "
            f"| {max(values):.3f} |"
        )
    print()
    for name, values in ratios.items():
        median = statistics.median(values)
        print(
            f"ratio {name} / {REFERENCE}: min {min(values):.3f}, median {median:.3f}, "
            f"max {max(values):.3f} (goal: median <= {GOAL}: "
            f"{'met' if median <= GOAL else 'missed'})"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump({"times": times, "ratios": ratios, "goal": GOAL}, out, indent=1)


if __name__ == "__main__":
    main()
