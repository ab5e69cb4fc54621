"""Wall time of the RLHF pipeline vs PPO on the true reward at equal timesteps.

Both are :class:`r3m.control.loop.ControlRun` on HalfCheetah-v5 with 4 environments in a
DummyVecEnv and the same PPO settings; the oracle run skips labelling and reward training,
the RLHF run (R^3M, stochastic tau = 1) does all of it: batched r_hat scoring on every step,
segments, labels, reward fits after every stage. Evaluation is the same in both (one
episode at t = 0 only), so the ratio isolates what preference learning costs. The two runs
alternate inside each repeat and the ratio rlhf/oracle is taken per repeat; min/median/max
are reported with steps/s, and plain SB3 ``PPO.learn`` on the raw env is timed once for
context.

Run: ``python benchmarks/control_overhead.py [--timesteps 30720] [--repeats 3] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch

from r3m.control.config import ControlConfig
from r3m.control.loop import ControlRun


def _timed_run(config: ControlConfig) -> float:
    with tempfile.TemporaryDirectory() as folder:
        run = ControlRun(config, Path(folder) / "run")
        start = time.perf_counter()
        run.run()
        return time.perf_counter() - start


def _plain_ppo(timesteps: int, threads: int) -> float:
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(threads)
    venv = DummyVecEnv([lambda: gym.make("HalfCheetah-v5") for _ in range(4)])
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=512,
        batch_size=64,
        seed=0,
        device="cpu",
        policy_kwargs={"activation_fn": torch.nn.Tanh, "net_arch": [64, 64]},
    )
    start = time.perf_counter()
    model.learn(timesteps)
    return time.perf_counter() - start


def main() -> None:
    """Measure and print (and optionally save) the ratio and throughputs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=30720, help="per run (3 stages)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args()
    common = {
        "env_id": "HalfCheetah-v5",
        "timesteps": args.timesteps,
        "eval_every": 10 * args.timesteps,
        "eval_episodes": 1,
        "eval_envs": 1,
        "torch_threads": args.threads,
        "progress": False,
        "tensorboard": False,
    }
    rlhf = ControlConfig(**common, loss="r3m", lam=0.7, noise="stochastic:tau=1.0")  # type: ignore[arg-type]
    oracle = ControlConfig(**common, oracle=True)  # type: ignore[arg-type]
    ratios, rlhf_times, oracle_times = [], [], []
    for _ in range(args.repeats):
        oracle_times.append(_timed_run(oracle))
        rlhf_times.append(_timed_run(rlhf))
        ratios.append(rlhf_times[-1] / oracle_times[-1])
    plain = _plain_ppo(args.timesteps, args.threads)
    result = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} thread(s)",
        "timesteps": args.timesteps,
        "repeats": args.repeats,
        "ratio_min": min(ratios),
        "ratio_median": statistics.median(ratios),
        "ratio_max": max(ratios),
        "rlhf_steps_per_s": args.timesteps / statistics.median(rlhf_times),
        "oracle_steps_per_s": args.timesteps / statistics.median(oracle_times),
        "plain_sb3_ppo_steps_per_s": args.timesteps / plain,
    }
    print(
        f"rlhf/oracle wall time over {args.repeats} repeats of {args.timesteps} steps: "
        f"min {result['ratio_min']:.3f}  median {result['ratio_median']:.3f}  "
        f"max {result['ratio_max']:.3f}   (goal: median <= 1.15)"
    )
    print(
        f"steps/s: rlhf {result['rlhf_steps_per_s']:.0f}, oracle "
        f"{result['oracle_steps_per_s']:.0f}, "
        f"plain SB3 PPO {result['plain_sb3_ppo_steps_per_s']:.0f}"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
