"""R^3M inside plain Stable-Baselines3 code: fit a reward on noisy preferences between
random-policy steps of Pendulum-v1 (25% of the labels flipped), then train SB3's PPO on it
through ``LearnedRewardWrapper`` and log the true return with ``TrueRewardLogger``.

    python examples/sb3_learned_reward.py --timesteps 20000
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO

from r3m.control import LearnedReward, LearnedRewardWrapper, TrueRewardLogger
from r3m.control.wrapper import step_features
from r3m.data import PairStore
from r3m.noise import parse_noise
from r3m.reward import RewardMLP, RewardTrainer, RewardTrainerConfig


def main() -> None:
    """Collect, label, fit, then PPO on the learned reward."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--pairs", type=int, default=500)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    steps, rewards = [], []
    for _ in range(2 * args.pairs):
        action = env.action_space.sample()
        steps.append(step_features(obs[None], action[None])[0])
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
        if terminated or truncated:
            obs, _ = env.reset()
    features, true = np.stack(steps), np.asarray(rewards)
    first, second = features[: args.pairs], features[args.pairs :]
    teacher = parse_noise("flip:eps=0.25")
    labels, corrupted = teacher(true[: args.pairs, None], true[args.pairs :, None], rng)
    store = PairStore((1, features.shape[1]))
    store.add(first[:, None], second[:, None], labels, corrupted)
    model = RewardMLP(features.shape[1])
    trainer = RewardTrainer(model, RewardTrainerConfig(loss="r3m", lam=0.3, epochs=20))
    report = trainer.train(store, rng)
    print(f"reward fit on {len(store)} pairs: {report.sparsity:.0%} flagged as corrupted")
    reward = LearnedReward(model)
    reward.fit_scale(features)
    wrapped = LearnedRewardWrapper(gym.make("Pendulum-v1"), reward)
    ppo = PPO("MlpPolicy", wrapped, n_steps=256, batch_size=64, seed=0, verbose=0)
    ppo.learn(args.timesteps, callback=TrueRewardLogger())
    print(f"trained PPO for {ppo.num_timesteps} timesteps on the learned reward")


if __name__ == "__main__":
    main()
