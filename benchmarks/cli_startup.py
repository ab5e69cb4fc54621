"""Start-up time of the command line: ``r3m --help`` against ``r3m control train --help``.

``r3m --help`` lists the commands without building their parsers, so it imports no torch;
``r3m control train --help`` builds its parser from the config dataclasses, which import
the losses and so torch. Both run as fresh interpreters (``python -m r3m``), alternating
inside each repeat; the ratio help/control is taken per repeat (goal: median <= 0.25, the
listing costs at most a quarter of a command that imports torch), with the bare
interpreter's start-up (``python -c pass``) timed alongside for context.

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
"""The largest median ratio ``r3m --help`` / ``r3m control train --help`` that meets it."""

COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "r3m --help": [sys.executable, "-m", "r3m", "--help"],
    "r3m control train --help": [sys.executable, "-m", "r3m", "control", "train", "--help"],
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
    ratios = [
        h / c for h, c in zip(times["r3m --help"], times["r3m control train --help"], strict=True)
    ]
    print(f"{platform.processor() or platform.machine()}, {args.repeats} repeats")
    print("| command | median s | min s | max s |")
    print("|---|---|---|---|")
    for name, values in times.items():
        print(
            f"| `{name}` | {statistics.median(values):.3f} | {min(values):.3f} "
            f"| {max(values):.3f} |"
        )
    median = statistics.median(ratios)
    print(
        f"\nratio r3m --help / r3m control train --help: min {min(ratios):.3f}, "
        f"median {median:.3f}, max {max(ratios):.3f} (goal: median <= {GOAL}: "
        f"{'met' if median <= GOAL else 'missed'})"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as out:
            json.dump({"times": times, "ratios": ratios, "goal": GOAL}, out, indent=1)


if __name__ == "__main__":
    main()
