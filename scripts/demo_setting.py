"""How ``make demo``'s paired setting was chosen (r3m.demo): on the benchmark's
Hopper-v5 pool, seeds 0-9 only (the demo reports seeds 10-19), CE, R^3M at its default
(``r3mq`` at ``lam_share`` 0.2) and Dr. DPO at its default, for two noises where the
benchmark shows R^3M ahead of CE (random flips at 30%, the irrational teacher at p = 1/2) at
each weight decay and epoch count of the benchmark's grid; prints each method minus CE with
its 95% interval. The demo takes the setting where R^3M's default gains most.

    python scripts/demo_setting.py
"""

from __future__ import annotations

import torch

from r3m.bench.cells import run_cell
from r3m.bench.config import BenchConfig
from r3m.bench.pools import load_pool
from r3m.stats import paired


def main() -> None:
    """Print one line per (noise, weight decay, epochs)."""
    torch.set_num_threads(1)
    config = BenchConfig(pools=("Hopper-v5",), weight_decays=(0.0, 3e-3, 3e-2), epochs=(10, 30))
    pool = load_pool(config.pool_config("Hopper-v5"), progress=True)
    fits = [(method, param, wd) for method, param in (("ce", None), ("r3mq", 0.2), ("drdpo", 1.0))
            for wd in config.weight_decays]  # fmt: skip
    for noise in ("flip:eps=0.3", "irrational:p=1/2"):
        rows = [row for seed in range(10) for row in run_cell(config, pool, noise, seed, fits=fits)]
        accuracy: dict[tuple[str, float, int], list[float]] = {}
        for r in rows:
            accuracy.setdefault((r["method"], r["weight_decay"], r["epochs"]), []).append(
                r["test_acc"]
            )
        for wd in config.weight_decays:
            for epochs in config.epochs:
                ce = accuracy["ce", wd, epochs]
                r3m = paired(accuracy["r3mq", wd, epochs], ce)
                drdpo = paired(accuracy["drdpo", wd, epochs], ce)
                print(f"{noise} weight decay {wd:g}, {epochs} epochs: R^3M - CE "
                      f"{r3m.markdown()} ({r3m.ahead}/{r3m.n} ahead), Dr. DPO - CE "
                      f"{drdpo.markdown()}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
