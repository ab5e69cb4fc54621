"""Configs of the control pipeline: PPO (the paper's table) and the RLHF loop around it.

Both are frozen dataclasses with a docstring per field (the CLI is built from them) and
validation in ``__post_init__``; a run saves the resolved :class:`ControlConfig` as JSON.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from r3m.config import (
    CarriesParsed,
    carry,
    check_booleans,
    check_finite,
    check_positive_floats,
    check_positive_ints,
    check_seed,
)
from r3m.errors import InputError
from r3m.noise import NoiseModel, default_segment_length, first_model, parse_noise
from r3m.tracking import check_wandb_installed

if TYPE_CHECKING:
    from r3m.losses import PairLoss
    from r3m.reward import RewardTrainerConfig

__all__ = [
    "ControlConfig",
    "PPOConfig",
    "control_config_from_dict",
    "noise_name_and_rate",
    "resolve_preset",
]


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings; defaults are the paper's table "Chosen hyperparameters for PPO"."""

    n_envs: int = 4
    """Environments stepped together in one DummyVecEnv."""
    n_steps: int = 512
    """Steps per environment per rollout (n_envs * n_steps = 2048 per rollout, as the paper)."""
    learning_rate: float = 3e-4
    """Adam learning rate, constant."""
    n_epochs: int = 10
    """PPO epochs per rollout."""
    batch_size: int = 64
    """PPO minibatch size."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """Policy clip range (no value-function clipping)."""
    ent_coef: float = 0.0
    """Entropy bonus (none)."""
    vf_coef: float = 0.5
    """Value-function loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden widths of the separate policy and value networks (Tanh, orthogonal init)."""
    normalize_advantage: bool = True
    """Normalize advantages per minibatch."""

    def __post_init__(self) -> None:
        check_positive_ints(self, ("n_envs", "n_steps", "n_epochs", "batch_size"))
        check_positive_floats(self, ("learning_rate", "clip_range", "max_grad_norm"))
        check_finite(self, ("gamma", "gae_lambda"))
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise InputError(f"{name} must lie in (0, 1], got {value!r}")
        check_finite(self, ("ent_coef", "vf_coef"), low=0.0)
        check_finite(self, ("log_std_init",))
        check_booleans(self, ("normalize_advantage",))
        if (
            not isinstance(self.hidden, tuple)
            or not self.hidden
            or any(not isinstance(h, int) or isinstance(h, bool) or h < 1 for h in self.hidden)
        ):
            raise InputError(f"hidden must be positive integer widths, got {self.hidden!r}")
        if self.rollout_steps < 2:
            raise InputError(
                f"n_envs * n_steps must be >= 2 (one rollout), got {self.n_envs} * {self.n_steps}"
            )
        if self.normalize_advantage and self.batch_size < 2:
            raise InputError(
                f"batch_size must be >= 2 when advantages are normalized, got {self.batch_size}"
            )
        if self.batch_size > self.rollout_steps:
            raise InputError(
                f"batch_size {self.batch_size} is larger than a rollout "
                f"(n_envs * n_steps = {self.rollout_steps})"
            )

    @property
    def rollout_steps(self) -> int:
        """Timesteps per rollout, all environments together."""
        return self.n_envs * self.n_steps


@dataclass(frozen=True)
class ControlConfig(CarriesParsed):
    """One preference-based RL run (or, with ``oracle=True``, PPO on the true reward)."""

    env_id: str = "HalfCheetah-v5"
    """Gymnasium id with a Box action space (PyBullet ids such as HalfCheetahBulletEnv-v0 too)."""
    timesteps: int = 2_000_000
    """PPO timesteps (the paper's budget is 2M)."""
    seed: int = 0
    """Seeds everything: PPO, environments, segments, pairs, labels, reward training."""
    oracle: bool = False
    """PPO on the true reward with the same protocol (no reward learning): the baseline."""
    noise: str = "stochastic:tau=1.0"
    """Label-noise spec, e.g. stochastic:tau=2.0, myopic:gamma=0.5, irrational:p=1/2."""
    loss: str = "r3m"
    """Reward loss, a name of r3m.losses' registry: r3m (robust), ce (Bradley-Terry
    cross-entropy) or any other robust loss (docs/losses.md lists each with its parameter)."""
    lam: float | Literal["auto"] | None = None
    """R^3M's raw l1 weight in (0, 1) (the paper's parameter; ignored by other losses), or
    auto: before each refit, set from the corruption rate fitted to the new pairs' margins
    under the previous r_hat (r3m.lam). Unset: R^3M at lam_share."""
    lam_share: float | None = None
    """R^3M's scale-free form: the share of each reward batch whose weight is capped
    (threshold at that quantile of the batch's margins, CE's gradient mass; docs/lam.md).
    Unset with lam unset: 0.2. Give lam or lam_share, not both."""
    loss_param: float | None = None
    """The parameter of a loss other than R^3M (see RewardTrainerConfig.loss_param)."""
    reward_epochs: int = 5
    """Reward-training epochs over all pairs after each stage."""
    reward_batch_size: int = 64
    """Pairs per reward Adam step."""
    reward_lr: float = 5e-3
    """Reward Adam learning rate."""
    reward_weight_decay: float = 3e-2
    """Reward Adam L2 weight decay: D0 is refit after every stage, so early pairs are seen
    many times; without decay r_hat memorizes their noisy labels (docs/control.md)."""
    preset: Literal["none", "paper"] = "none"
    """paper: take reward_epochs, reward_batch_size, reward_lr and the raw lam from the
    paper's table for this task, noise model and rate (overriding those options and
    lam_share)."""
    segment_length: int | None = None
    """Steps per segment; None: 16 for myopic noise, else 1 (as the paper)."""
    initial_pairs: int = 200
    """Pairs labelled from one rollout of the untrained policy, before PPO starts (those
    steps are not counted in timesteps)."""
    pairs_per_stage: int = 100
    """New labelled pairs after each stage."""
    rollouts_per_stage: int = 5
    """PPO rollouts per stage (5 x 2048 = 10,240 timesteps by default)."""
    test_fraction: float = 0.2
    """Share of each stage's segments held out to measure the reward (never labelled)."""
    normalize_reward: bool = True
    """Standardize r_hat by its mean and std on the latest stage's steps before PPO sees it."""
    eval_every: int = 10_000
    """Evaluate the policy every this many timesteps (and at 0)."""
    eval_episodes: int = 20
    """Test episodes per evaluation, true reward, deterministic actions."""
    eval_envs: int = 5
    """Environments stepped together during evaluation."""
    torch_threads: int = 1
    """torch CPU threads (1 is fastest for these small MLPs on few cores)."""
    tensorboard: bool = True
    """Also write TensorBoard scalars to tb/ (needs the tensorboard package)."""
    progress: bool = True
    """Show a progress bar."""
    wandb: bool = False
    """Also log the metric rows to Weights & Biases (needs the wandb package, r3m-rlhf[wandb]);
    its files go to the run folder's wandb/."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO settings."""

    def __post_init__(self) -> None:
        if not isinstance(self.env_id, str) or not self.env_id:
            raise InputError(f"env_id must be a gymnasium id, got {self.env_id!r}")
        check_positive_ints(
            self,
            (
                "timesteps",
                "reward_epochs",
                "reward_batch_size",
                "pairs_per_stage",
                "rollouts_per_stage",
                "eval_every",
                "eval_episodes",
                "eval_envs",
                "torch_threads",
            ),
        )
        check_positive_ints(self, ("initial_pairs",))
        check_seed(self)
        check_booleans(self, ("oracle", "normalize_reward", "tensorboard", "progress", "wandb"))
        if self.wandb:
            check_wandb_installed()
        if not isinstance(self.noise, str):
            raise InputError(f"noise must be a noise spec string, got {self.noise!r}")
        if not isinstance(self.ppo, PPOConfig):
            raise InputError(f"ppo must be a PPOConfig, got {self.ppo!r}")
        if self.segment_length is not None:
            check_positive_ints(self, ("segment_length",))
            if not self.oracle and self.segment_length > self.ppo.n_steps:
                raise InputError(
                    f"segment_length {self.segment_length} is longer than a rollout per "
                    f"environment (ppo n_steps {self.ppo.n_steps}); no pair could be cut"
                )
        if self.lam == "auto":
            from r3m.losses import check_lam_choice, loss_info  # lazy: torch

            check_lam_choice(self.lam, self.lam_share)
            if self.loss != "r3m":  # the loop refits R^3M itself at the lambda it estimates
                raise InputError(
                    f"lam auto is R^3M's (loss r3m); loss {self.loss!r} takes "
                    f"{loss_info(self.loss).param or 'no parameter'}, not lam auto"
                )
        check_positive_floats(self, ("reward_lr",))
        check_finite(self, ("reward_weight_decay", "test_fraction"), low=0.0)
        if not 0.0 < self.test_fraction < 1.0:
            raise InputError(f"test_fraction must lie in (0, 1), got {self.test_fraction!r}")
        if self.preset not in ("none", "paper"):
            raise InputError(f"preset must be 'none' or 'paper', got {self.preset!r}")
        # raises NoiseSpecError (an InputError) naming the bad part
        carry(self, "_noise_model", parse_noise(self.noise))
        from r3m.reward import RewardTrainerConfig  # lazy: torch

        # the loss fields are validated here, once, by the reward trainer's own config
        carry(self, "_reward_config", RewardTrainerConfig(
            loss=self.loss,
            lam=0.5 if self.lam == "auto" else self.lam,  # the first fit's under auto
            lam_share=self.lam_share,
            loss_param=self.loss_param,
            epochs=self.reward_epochs,
            batch_size=self.reward_batch_size,
            lr=self.reward_lr,
            weight_decay=self.reward_weight_decay,
        ))  # fmt: skip

    @property
    def noise_model(self) -> NoiseModel:
        """The teacher ``noise`` names, parsed once when the config was made."""
        model: NoiseModel = self.__dict__["_noise_model"]
        return model

    @property
    def pair_loss(self) -> PairLoss:
        """The loss ``loss``, ``lam``, ``lam_share`` and ``loss_param`` name, built once when
        the config was made (under ``lam`` auto: R^3M at 0.5, the first fit's)."""
        return self.reward_config().pair_loss

    @property
    def segment_steps(self) -> int:
        """The segment length in use: as given, else the noise's default (16 steps for
        myopic noise, 1 otherwise: :func:`r3m.noise.default_segment_length`)."""
        if self.segment_length is not None:
            return self.segment_length
        return default_segment_length(self.noise_model)

    @property
    def stage_timesteps(self) -> int:
        """Timesteps per stage."""
        return self.rollouts_per_stage * self.ppo.rollout_steps

    def reward_config(self) -> RewardTrainerConfig:
        """The reward trainer's config (segment returns undiscounted, as the teachers see),
        built once when this config was made."""
        config: RewardTrainerConfig = self.__dict__["_reward_config"]
        return config


def control_config_from_dict(values: Mapping[str, Any]) -> ControlConfig:
    """A :class:`ControlConfig` from its JSON form (a run's config.json, a sweep grid's
    values): ``ppo`` a mapping of :class:`PPOConfig` fields, lists as tuples, ``_type``
    ignored.

    Raises:
        InputError: for a bad value; TypeError: for an unknown field.
    """
    fields = {k: v for k, v in values.items() if k != "_type"}
    ppo = fields.pop("ppo", None) or {}
    if not isinstance(ppo, Mapping):
        raise InputError(f"ppo must be a mapping of PPOConfig fields, got {ppo!r}")
    ppo = dict(ppo)
    if "hidden" in ppo:
        ppo["hidden"] = tuple(ppo["hidden"])
    return ControlConfig(**fields, ppo=PPOConfig(**ppo))


def noise_name_and_rate(spec: str | NoiseModel) -> tuple[str, float]:
    """``"stochastic:tau=2.0"`` gives ``("stochastic", 2.0)``: the first model of a spec (or
    of a parsed model) and its first parameter (the paper's noise rate)."""
    model = first_model(parse_noise(spec) if isinstance(spec, str) else spec)
    name = str(getattr(model, "name", ""))
    values = [getattr(model, f.name) for f in dataclasses.fields(model)]  # type: ignore[arg-type]
    return name, float(values[0]) if values else float("nan")


def resolve_preset(config: ControlConfig) -> ControlConfig:
    """Apply ``preset="paper"``: the paper's reward-learning row for this task, noise model
    and rate replaces reward_epochs, reward_batch_size, reward_lr and lam.

    Raises:
        ValueError: when the table has no such row (the message lists what it has).
    """
    if config.preset != "paper" or config.oracle:
        return config
    from r3m.presets import paper_reward_config  # lazy: torch

    name, rate = noise_name_and_rate(config.noise_model)
    row = paper_reward_config(config.env_id, name, rate, config.loss)
    return dataclasses.replace(
        config,
        reward_epochs=row.epochs,
        reward_batch_size=row.batch_size,
        reward_lr=row.lr,
        lam=row.lam,
        lam_share=None if row.lam is not None else config.lam_share,
    )
