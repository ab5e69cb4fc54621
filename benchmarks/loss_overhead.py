"""Overhead of the R^3M loss over the Bradley-Terry loss, through the paper's reward model.

Times forward + backward of ``mean(loss(margin))`` where the margin comes from the
2x64 MLP reward on both segments of each pair, for ``r3m_loss`` and ``bt_loss``, on the same
inputs. The two are timed alternately inside each repeat (so drift of the machine hits both
alike) and the ratio r3m/bt is taken per repeat; min/median/max of the ratio are reported.

Run: ``python benchmarks/loss_overhead.py [--repeats 30] [--threads 1] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch

from r3m.losses import bt_loss, r3m_loss
from r3m.reward import RewardMLP, pair_margins

CASES: tuple[dict[str, Any], ...] = (
    {"name": "batch 64, segment 16", "batch": 64, "segment": 16, "adam": False},
    {"name": "batch 4096, segment 1", "batch": 4096, "segment": 1, "adam": False},
    # context, not the goal: the whole training step the reward trainer takes
    {"name": "batch 64, segment 16, + Adam step", "batch": 64, "segment": 16, "adam": True},
    # the harness's own noise: BT timed against itself (its ratio should be 1)
    {
        "name": "A/A: BT vs BT, batch 64, segment 16",
        "batch": 64,
        "segment": 16,
        "adam": False,
        "aa": True,
    },
)
FEATURES = 23  # HalfCheetah: 17 observation + 6 action dimensions


def _step_time(
    model: RewardMLP,
    first: torch.Tensor,
    second: torch.Tensor,
    loss: Callable[[torch.Tensor], torch.Tensor],
    inner: int,
    optimizer: torch.optim.Optimizer | None = None,
) -> float:
    start = time.perf_counter()
    for _ in range(inner):
        model.zero_grad(set_to_none=True)
        margin = pair_margins(model, first, second)
        loss(margin).mean().backward()  # type: ignore[no-untyped-call]
        if optimizer is not None:
            optimizer.step()
    return (time.perf_counter() - start) / inner


def run(repeats: int, inner: int) -> list[dict[str, object]]:
    """Measure every case; returns one result row per case."""
    results = []
    for case in CASES:
        gen = torch.Generator().manual_seed(0)
        shape = (int(case["batch"]), int(case["segment"]), FEATURES)
        first = torch.randn(shape, generator=gen)
        second = torch.randn(shape, generator=gen)
        torch.manual_seed(0)
        model = RewardMLP(FEATURES)
        adam = torch.optim.Adam(model.parameters(), lr=1e-3) if case["adam"] else None
        losses = {"bt": bt_loss, "r3m": lambda m: r3m_loss(m, 0.5)[0]}
        if case.get("aa"):
            losses["r3m"] = lambda m: bt_loss(m)  # a second closure, same work
        for fn in losses.values():  # warm-up
            _step_time(model, first, second, fn, inner, adam)
        ratios: list[float] = []
        times: dict[str, list[float]] = {"bt": [], "r3m": []}
        for k in range(repeats):
            order = ("bt", "r3m") if k % 2 == 0 else ("r3m", "bt")
            measured = {
                name: _step_time(model, first, second, losses[name], inner, adam) for name in order
            }
            for name, value in measured.items():
                times[name].append(value)
            ratios.append(measured["r3m"] / measured["bt"])
        results.append(
            {
                "case": case["name"],
                "ratio_min": min(ratios),
                "ratio_median": statistics.median(ratios),
                "ratio_max": max(ratios),
                "bt_ms_median": 1e3 * statistics.median(times["bt"]),
                "r3m_ms_median": 1e3 * statistics.median(times["r3m"]),
            }
        )
    return results


def main() -> None:
    """Parse arguments, run, print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30, help="timed repeats per case")
    parser.add_argument("--inner", type=int, default=50, help="steps per timed repeat")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = run(args.repeats, args.inner)
    print(
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{args.threads} thread(s), {args.repeats} repeats x {args.inner} steps"
    )
    print("| case | BT ms/step | R^3M ms/step | ratio min | median | max |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row['case']} | {row['bt_ms_median']:.3f} | {row['r3m_ms_median']:.3f} | "
            f"{row['ratio_min']:.3f} | {row['ratio_median']:.3f} | {row['ratio_max']:.3f} |"
        )
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=2)


if __name__ == "__main__":
    main()
