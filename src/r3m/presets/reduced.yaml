# A reduced sweep that finishes on a 2-core machine in minutes (docs/results/sweep.md):
# HalfCheetah-v5, stochastic teacher tau = 1, 40,960 timesteps per run (the paper: 2M),
# 5 evaluation episodes (the paper: 20), 2 seeds (the paper: 10), a small grid.
# Run: r3m sweep reduced --out runs/sweeps/reduced && r3m report runs/sweeps/reduced
name: reduced
retries: 1
base:
  env_id: HalfCheetah-v5
  timesteps: 40960
  eval_episodes: 5
  noise: stochastic:tau=1.0
grids:
  - {loss: ce, reward_lr: [0.005, 0.001], seed: [0, 1]}
  - {loss: r3m, lam: [0.5, 0.7], reward_lr: 0.005, seed: [0, 1]}
  - {oracle: true, seed: [0, 1]}
