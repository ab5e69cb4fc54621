"""A control run from Python, logged to Weights & Biases: CE against R^3M at its default
(``lam`` unset: the scale-free ``lam_share`` 0.2) on Pendulum-v1 with a stochastic teacher.

W&B is opt in (``wandb=True`` here, ``--wandb`` on the command line) and needs the wandb
package (``pip install 'r3m-rlhf[wandb]'``). Without a W&B login, run it offline; ``wandb sync``
uploads the runs later:

    WANDB_MODE=offline python examples/wandb_control.py --timesteps 20000
"""

from __future__ import annotations

import argparse
from pathlib import Path

from r3m.control.config import ControlConfig
from r3m.control.loop import train_control


def main() -> None:
    """Train CE and R^3M on the same seed; each run's W&B files land in its folder."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--out", type=Path, default=Path("runs/wandb-example"))
    args = parser.parse_args()
    for loss in ("ce", "r3m"):
        config = ControlConfig(
            env_id="Pendulum-v1",
            timesteps=args.timesteps,
            loss=loss,
            noise="stochastic:tau=1.0",
            rollouts_per_stage=1,
            eval_every=max(args.timesteps // 4, 1),
            eval_episodes=2,
            eval_envs=2,
            initial_pairs=50,
            pairs_per_stage=50,
            tensorboard=False,
            wandb=True,
        )
        summary = train_control(config, args.out / loss, resume=True)
        print(f"{loss}: final true return {summary['final_return']:.1f}, W&B files in "
              f"{args.out / loss / 'wandb'}")  # fmt: skip


if __name__ == "__main__":
    main()
