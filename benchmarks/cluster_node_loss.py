"""What one lost node costs a sweep on Ray: the same tiny control sweep on a local two-node
cluster (``ray.cluster_utils.Cluster``: a head and a worker node of one CPU each), once
uninterrupted and once with the worker node removed after the first checkpoint (a new node
of one CPU added 2 s later). Prints each sweep's wall time, the runs that were resumed on
another node (a ``timing.json`` counting 2 processes) and whether every run's metrics equal
the uninterrupted sweep's.

    python benchmarks/cluster_node_loss.py [--runs 4] [--timesteps 4096]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from ray.cluster_utils import Cluster

from r3m.runs import read_timing
from r3m.sweep.grid import expand
from r3m.sweep.runner import run_sweep

BASE = {
    "env_id": "Pendulum-v1", "rollouts_per_stage": 1, "eval_every": 1024, "eval_episodes": 2,
    "eval_envs": 2, "initial_pairs": 50, "pairs_per_stage": 50, "tensorboard": False,
    "ppo": {"n_envs": 2, "n_steps": 256},
}  # fmt: skip


def _sweep(spec: Any, out: Path, lose_a_node: bool) -> float:
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    worker = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    start = time.monotonic()
    thread = threading.Thread(
        target=run_sweep,
        args=(spec, out),
        kwargs={"use_ray": True, "ray_address": cluster.address, "progress": False},
    )
    thread.start()
    if lose_a_node:
        while not list(out.glob("runs/*/checkpoints/stage-*")):
            time.sleep(0.1)
        cluster.remove_node(worker)
        time.sleep(2)
        cluster.add_node(num_cpus=1)
    thread.join()
    seconds = time.monotonic() - start
    cluster.shutdown()
    return seconds


def main() -> None:
    """Run both sweeps and print the comparison."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--timesteps", type=int, default=4096)
    args = parser.parse_args()
    spec = expand({"name": "node-loss", "retries": 1,
                   "base": {**BASE, "timesteps": args.timesteps},
                   "grids": [{"loss": "r3m", "lam": 0.5, "seed": list(range(args.runs))}]},
                  )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        whole, lost = Path(tmp) / "whole", Path(tmp) / "lost"
        t_whole = _sweep(spec, whole, lose_a_node=False)
        t_lost = _sweep(spec, lost, lose_a_node=True)
        metrics = [p.relative_to(whole) for p in sorted(whole.glob("runs/*/metrics.jsonl"))]
        same = all((whole / m).read_text() == (lost / m).read_text() for m in metrics)
        resumed = [
            run.name for run in sorted((lost / "runs").iterdir())
            if (timing := read_timing(run)) is not None and timing.processes > 1
        ]  # fmt: skip
    print(f"{args.runs} runs x {args.timesteps} timesteps, 2 nodes of 1 CPU")
    print(f"uninterrupted: {t_whole:.1f} s; worker node lost after the first checkpoint: "
          f"{t_lost:.1f} s ({t_lost - t_whole:+.1f} s)")  # fmt: skip
    print(f"runs resumed on another node: {len(resumed)} of {args.runs}; metrics equal to the "
          f"uninterrupted sweep's: {same}")  # fmt: skip


if __name__ == "__main__":
    main()
