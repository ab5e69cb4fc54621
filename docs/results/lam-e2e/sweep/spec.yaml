# End-to-end check of lambda's default (docs/results/lam-e2e.md): PPO on the learned reward,
# CE against R^3M at its default (lam unset: lam_share 0.2) and the oracle, on HalfCheetah-v5
# and Hopper-v5, 500k timesteps (the smallest budget the plan allows; the oracle's curve at
# it is measured by the oracle rows, which come first in every block), evaluation every 10k
# timesteps over 20 episodes (the paper's protocol), 10 seeds with common random numbers.
# Noise settings per task, from the bench (docs/results/bench.md, oracle tuning): the three
# largest R^3M gains over CE and one with none (stochastic tau=1).
# Runs come in blocks of two seeds so a stopped sweep leaves complete paired seeds.
# Run: r3m sweep lam-e2e --out runs/sweeps/lam-e2e --workers 2 (resumable: run it again).
name: lam-e2e
retries: 1
base:
  timesteps: 500000
grids:
  - {oracle: true, env_id: [HalfCheetah-v5, Hopper-v5], seed: [0, 1]}
  - {env_id: HalfCheetah-v5, noise: [myopic:gamma=0.3, myopic:gamma=0.5, stochastic:tau=2, stochastic:tau=1], loss: [ce, r3m], seed: [0, 1]}
  - {env_id: Hopper-v5, noise: [irrational:p=2/3, irrational:p=1/2, irrational:p=1/3, stochastic:tau=1], loss: [ce, r3m], seed: [0, 1]}
  - {oracle: true, env_id: [HalfCheetah-v5, Hopper-v5], seed: [2, 3]}
  - {env_id: HalfCheetah-v5, noise: [myopic:gamma=0.3, myopic:gamma=0.5, stochastic:tau=2, stochastic:tau=1], loss: [ce, r3m], seed: [2, 3]}
  - {env_id: Hopper-v5, noise: [irrational:p=2/3, irrational:p=1/2, irrational:p=1/3, stochastic:tau=1], loss: [ce, r3m], seed: [2, 3]}
  - {oracle: true, env_id: [HalfCheetah-v5, Hopper-v5], seed: [4, 5]}
  - {env_id: HalfCheetah-v5, noise: [myopic:gamma=0.3, myopic:gamma=0.5, stochastic:tau=2, stochastic:tau=1], loss: [ce, r3m], seed: [4, 5]}
  - {env_id: Hopper-v5, noise: [irrational:p=2/3, irrational:p=1/2, irrational:p=1/3, stochastic:tau=1], loss: [ce, r3m], seed: [4, 5]}
  - {oracle: true, env_id: [HalfCheetah-v5, Hopper-v5], seed: [6, 7]}
  - {env_id: HalfCheetah-v5, noise: [myopic:gamma=0.3, myopic:gamma=0.5, stochastic:tau=2, stochastic:tau=1], loss: [ce, r3m], seed: [6, 7]}
  - {env_id: Hopper-v5, noise: [irrational:p=2/3, irrational:p=1/2, irrational:p=1/3, stochastic:tau=1], loss: [ce, r3m], seed: [6, 7]}
  - {oracle: true, env_id: [HalfCheetah-v5, Hopper-v5], seed: [8, 9]}
  - {env_id: HalfCheetah-v5, noise: [myopic:gamma=0.3, myopic:gamma=0.5, stochastic:tau=2, stochastic:tau=1], loss: [ce, r3m], seed: [8, 9]}
  - {env_id: Hopper-v5, noise: [irrational:p=2/3, irrational:p=1/2, irrational:p=1/3, stochastic:tau=1], loss: [ce, r3m], seed: [8, 9]}
