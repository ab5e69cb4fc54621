"""Offline check of the control loop's reward-refit schedule (docs/control.md).

Collects 30,000 HalfCheetah-v5 steps from a PPO policy (stochastic actions), then replays the
loop's labelling and refitting on them: 200 initial pairs plus 20 stages of 90, labelled by a
temperature-1 stochastic teacher, all pairs refit after each stage with the given epochs,
learning rate and weight decay. Prints the held-out correlation of r_hat with the true
reward after stages 0, 4, 8, 12, 16 and 20, for two seeds.

Run: ``python scripts/reward_schedule.py --run runs/results/peer/oracle-s0`` (any control run
folder of HalfCheetah-v5; its newest checkpoint's policy is used).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch

from r3m.control.loop import load_policy
from r3m.control.segments import Segments, label_pairs
from r3m.control.wrapper import step_features
from r3m.data import PairStore
from r3m.noise import parse_noise
from r3m.reward import RewardMLP, RewardTrainer, RewardTrainerConfig

SETTINGS = [(5, 5e-3, 0.0), (5, 5e-3, 3e-3), (5, 5e-3, 1e-2), (5, 5e-3, 3e-2)]


def main() -> None:
    """Print one line per (loss, epochs, lr, weight decay)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a control run folder (HalfCheetah-v5)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_policy(args.run)
    env = gym.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=0)
    steps, rewards = [], []
    for _ in range(30_000):
        action, _ = model.predict(obs, deterministic=False)
        steps.append(step_features(obs[None], action[None])[0])
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(reward)
        if terminated or truncated:
            obs, _ = env.reset()
    features, true = np.asarray(steps, np.float32), np.asarray(rewards)
    train = Segments(features[:20_000, None, :], true[:20_000, None])
    test = torch.from_numpy(features[20_000:])
    noise = parse_noise("stochastic:tau=1.0")

    def run(loss: str, epochs: int, lr: float, decay: float, seed: int) -> list[float]:
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        store = PairStore((1, features.shape[1]))
        net = RewardMLP(features.shape[1])
        config = RewardTrainerConfig(
            loss=loss,  # type: ignore[arg-type]
            lam=0.7,
            epochs=epochs,
            lr=lr,
            weight_decay=decay,
        )
        trainer = RewardTrainer(net, config)
        corr = []
        for stage in range(21):
            label_pairs(train, 200 if stage == 0 else 90, noise, store, rng)
            net.fit_input_scale(torch.from_numpy(np.concatenate([store.first, store.second])))
            trainer.train(store, rng)
            with torch.no_grad():
                corr.append(float(np.corrcoef(net(test).numpy(), true[20_000:])[0, 1]))
        return [round(c, 2) for c in corr[::4]]

    for loss in ("ce", "r3m"):
        for epochs, lr, decay in SETTINGS:
            result = [run(loss, epochs, lr, decay, seed) for seed in (0, 1)]
            print(f"{loss} epochs={epochs} lr={lr} weight_decay={decay}: {result}", flush=True)


if __name__ == "__main__":
    main()
