"""The preference-based RL loop (Christiano et al. 2017, as the paper follows it).

Read top to bottom, :meth:`ControlRun.run` is the whole method:

0. evaluate the untrained policy; label ``initial_pairs`` from one rollout of it and fit
   r_hat, so PPO never optimizes an untrained reward;
1. each stage: reset the environments (seeds from the run's generator), let PPO collect
   ``rollouts_per_stage`` rollouts with r_hat replacing the reward and update the policy,
   evaluating on the true reward every ``eval_every`` timesteps;
2. cut the stage's trajectories into segments, hold ``test_fraction`` of them out, label
   ``pairs_per_stage`` pairs of the rest from the TRUE rewards through the noise model and
   add them to D0 (stable ids);
3. fit r_hat on all of D0 with CE or R^3M, record each pair's delta, log the stage;
4. checkpoint everything, so ``resume=True`` continues a killed run exactly, and record the
   CPU and wall time taken so far in ``timing.json`` (summed over resumes; kept apart from
   the results, which do not depend on it).

The oracle (``oracle=True``) runs the same loop with the true reward and no steps 0, 2, 3.
Resetting the environments at stage boundaries (a truncation PPO bootstraps through) is what
makes a checkpoint complete: simulator states need not be saved.
"""

from __future__ import annotations

import dataclasses
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from numpy.typing import NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.utils import set_random_seed
from tqdm.auto import tqdm

from r3m.checkpoint import latest_stage, load_checkpoint, save_checkpoint
from r3m.config import DISPLAY_ONLY
from r3m.console import show_progress
from r3m.control.config import ControlConfig, control_config_from_dict, resolve_preset
from r3m.control.envs import check_env_id, check_segment_length, make_vec_env
from r3m.control.evaluation import EvalCallback, evaluate_policy
from r3m.control.report import write_tables
from r3m.control.segments import Segments, cut_segments, label_pairs, sample_pair_indices
from r3m.control.wrapper import LearnedRewardVecEnv, TransitionBuffer
from r3m.data import PairStore
from r3m.errors import InputError
from r3m.lam import auto_lam, lam_for_share
from r3m.losses import make_loss
from r3m.noise import rational_labels
from r3m.reward import RewardMLP, RewardTrainer
from r3m.runs import (
    TIMING,
    RunClock,
    RunDir,
    Timing,
    atomic_write_json,
    claim_locked,
    config_to_dict,
    no_link_below,
    read_json,
    remove_own,
    to_jsonable,
    write_jsonl,
)
from r3m.seeding import eval_env_seed, eval_episode_base, generator
from r3m.stats import pearson
from r3m.tracking import open_wandb

__all__ = [
    "ControlRun",
    "LearnedReward",
    "StagedPPO",
    "build_ppo",
    "load_policy",
    "silent_logger",
    "train_control",
]

CHECKPOINTS = "checkpoints"


class LearnedReward:
    """r_hat as PPO sees it: the reward network, standardized by the mean and std of its
    values on the latest stage's steps (an affine map, so preferences are unchanged)."""

    def __init__(self, model: RewardMLP) -> None:
        """Wrap ``model``; the scale starts at identity."""
        self.model = model
        self.shift = 0.0
        self.scale = 1.0

    @torch.no_grad()
    def raw(self, features: NDArray[np.float32]) -> NDArray[np.float32]:
        """Unnormalized r_hat of ``(batch, d)`` step features (batched, one forward)."""
        self.model.eval()
        out: NDArray[np.float32] = self.model(torch.from_numpy(features)).numpy()
        return out

    def __call__(self, features: NDArray[np.float32]) -> NDArray[np.float32]:
        """Standardized r_hat, shape ``(batch,)``."""
        return (self.raw(features) - self.shift) / self.scale

    def fit_scale(self, features: NDArray[np.float32]) -> None:
        """Set shift and scale to the mean and std of r_hat on ``features``."""
        values = self.raw(features)
        self.shift = float(values.mean())
        self.scale = float(max(values.std(), 1e-8))


class StagedPPO(PPO):
    """SB3's PPO whose rollouts can restart from observations the caller gives: the loop
    resets the environments (seeded by the run's generator) at each stage boundary."""

    def restart_rollouts(self, obs: Any) -> None:
        """Collect the next rollout from ``obs`` (the environments just reset), every
        environment at the start of an episode."""
        self._last_obs = obs
        self._last_episode_starts = np.ones(self.n_envs, dtype=bool)


def silent_logger() -> Logger:
    """An SB3 logger with no outputs, for ``model.set_logger``. Without one, every
    ``learn()`` call at ``verbose=0`` creates an empty ``SB3-<date>`` folder in the system's
    temporary directory (SB3's ``configure``), one per stage of every run here."""
    return Logger(folder=None, output_formats=[])


def build_ppo(config: ControlConfig, env: Any) -> StagedPPO:
    """SB3's PPO with the run's settings (the paper's table by default) on ``env``; its
    logger writes nowhere (r3m logs the run itself: metrics.jsonl, TensorBoard, W&B)."""
    ppo = config.ppo
    policy_kwargs = {
        "net_arch": {"pi": list(ppo.hidden), "vf": list(ppo.hidden)},
        "activation_fn": torch.nn.Tanh,
        "ortho_init": True,
        "log_std_init": ppo.log_std_init,
    }
    model = StagedPPO(
        "MlpPolicy",
        env,
        learning_rate=ppo.learning_rate,
        n_steps=ppo.n_steps,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        gamma=ppo.gamma,
        gae_lambda=ppo.gae_lambda,
        clip_range=ppo.clip_range,
        ent_coef=ppo.ent_coef,
        vf_coef=ppo.vf_coef,
        max_grad_norm=ppo.max_grad_norm,
        normalize_advantage=ppo.normalize_advantage,
        policy_kwargs=policy_kwargs,
        seed=config.seed,
        device="cpu",
        verbose=0,
    )
    model.set_logger(silent_logger())
    return model


CONTROL_WRITES = (
    "config.json",
    "metrics.jsonl",
    CHECKPOINTS,
    "evals.csv",
    "stages.csv",
    "summary.json",
    TIMING,
    "tb",
)
"""What a control run writes into its folder (checked against foreign entries up front)."""


class ControlRun:
    """One run folder: config.json, metrics.jsonl, checkpoints/, evals.csv, stages.csv,
    summary.json, timing.json, tb/."""

    def __init__(
        self,
        config: ControlConfig,
        out: str | Path,
        resume: bool = False,
        overwrite: bool = False,
        status: Callable[[str], None] | None = None,
    ) -> None:
        """Set up (or, with ``resume``, restore) a run of ``config`` in folder ``out``.

        Raises:
            InputError: for a bad environment, a segment longer than an episode, a folder
                that already holds a run (without ``resume``) or someone else's files
                (without ``overwrite``), a resume whose config differs from the saved one, or
                a folder another process is writing.
        """
        self.clock = RunClock()
        config = resolve_preset(config)
        check_env_id(config.env_id)
        check_segment_length(config.env_id, config.segment_steps)
        self.config = config
        # the lock is held until run() ends: no second process writes the folder meanwhile
        folder, self.lock = claim_locked(
            out, "control", "control run", overwrite=overwrite, writes=CONTROL_WRITES
        )
        self.run_dir = RunDir(folder)
        try:
            self._set_up(resume, status)
        except BaseException:
            self.lock.close()
            raise

    def _set_up(self, resume: bool, status: Callable[[str], None] | None) -> None:
        """The rest of ``__init__``, once the folder is claimed and locked."""
        config = self.config
        no_link_below(self.run_dir.path, self.run_dir.path / CHECKPOINTS)  # before any write
        checkpointed = latest_stage(self.run_dir.path / CHECKPOINTS) is not None
        if not resume and (checkpointed or self.run_dir.metrics_path.exists()):
            raise InputError(
                f"{self.run_dir.path} already holds a run; pass --resume to continue it "
                "or choose another --out"
            )
        torch.set_num_threads(config.torch_threads)
        set_random_seed(config.seed)  # torch, numpy and random: r_hat's init, PPO's sampling
        self.rng = generator(config.seed)
        self.noise = config.noise_model
        ppo = config.ppo
        self.buffer = TransitionBuffer(ppo.n_envs)
        self.venv = make_vec_env(config.env_id, ppo.n_envs, config.seed)
        self.eval_venv = make_vec_env(config.env_id, config.eval_envs, eval_env_seed(config.seed))
        self.eval_seed_base = eval_episode_base(config.seed)
        obs_shape = self.venv.observation_space.shape or ()
        act_shape = self.venv.action_space.shape or ()
        feature_dim = int(np.prod(obs_shape) + np.prod(act_shape))
        self.reward = LearnedReward(RewardMLP(feature_dim))
        self.trainer = RewardTrainer(self.reward.model, config.reward_config())
        self.store = PairStore((config.segment_steps, feature_dim))
        self.wrapped = LearnedRewardVecEnv(
            self.venv, None if config.oracle else self.reward, self.buffer
        )
        self.stage = 0
        self.lam: float | None = None  # the lam of the last refit under --lam auto
        self.auto_margins: list[NDArray[np.float64]] = []  # held-out margins, last stages
        self.callback = EvalCallback(self._evaluate, config.eval_every, self._log_eval)
        if resume and checkpointed:
            self._restore()
        else:
            remove_own(self.run_dir.metrics_path)  # r3m's rows of a run killed before its
            # first checkpoint (a foreign metrics.jsonl was refused by the claim)
            self.model = self._new_ppo()
            self.run_dir.save_config(config)
        self.bar: Any = None
        self.noted_constant = False
        """Whether this process has said that the learned reward became constant."""
        self.last_return: float | None = None
        """Mean true return of the latest evaluation (the bar and status lines show it)."""
        self.status = status
        """Called with a one-line progress report after every stage (for runs without a bar:
        ``r3m control demo``'s parallel workers)."""
        self.writer: Any = self._tensorboard()
        self.wandb = (
            open_wandb(self.run_dir.path, dataclasses.asdict(config)) if config.wandb else None
        )

    @property
    def label(self) -> str:
        """The run as progress output names it: method, environment, seed."""
        cfg = self.config
        return ("oracle" if cfg.oracle else cfg.loss) + f" {cfg.env_id} s{cfg.seed}"

    # -- building blocks ------------------------------------------------------------------
    def _new_ppo(self) -> StagedPPO:
        return build_ppo(self.config, self.wrapped)

    def _tensorboard(self) -> Any:
        if not self.config.tensorboard:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            print("r3m: tensorboard is not installed; writing JSONL/CSV only", file=sys.stderr)
            return None
        return SummaryWriter(str(self.run_dir.path / "tb"))

    def _log(self, row: dict[str, Any]) -> None:
        self.run_dir.log(row)
        if self.writer is not None:
            step = int(row["timesteps"])
            for key, value in row.items():
                if key not in ("kind", "timesteps") and isinstance(value, (int, float)):
                    self.writer.add_scalar(f"{row['kind']}/{key}", value, step)
        if self.wandb is not None:
            self.wandb.log(row)

    def _evaluate(self) -> NDArray[np.float64]:
        return evaluate_policy(
            self.model, self.eval_venv, self.config.eval_episodes, self.eval_seed_base
        )

    def _log_eval(self, timesteps: int, returns: NDArray[np.float64]) -> None:
        self._log(
            {
                "kind": "eval",
                "timesteps": timesteps,
                "return_mean": float(returns.mean()),
                "return_std": float(returns.std()),
                "returns": returns.round(4).tolist(),
            }
        )
        self.last_return = float(returns.mean())
        if self.bar is not None:
            self.bar.set_postfix(true_return=f"{returns.mean():.0f}")

    def _reset_envs(self) -> Any:
        """Reseed and reset the environments; PPO's next rollout starts there. Returns the
        observations."""
        self.venv.seed(int(self.rng.integers(2**31 - 1)))
        obs = self.wrapped.reset()
        self.model.restart_rollouts(obs)
        return obs

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Train to ``config.timesteps``; returns the summary (also summary.json). The
        folder's lock is released when it ends, however it ends."""
        try:
            return self._train()
        finally:
            self.lock.close()

    def _train(self) -> dict[str, Any]:
        cfg = self.config
        self.bar = tqdm(
            total=cfg.timesteps,
            initial=min(self.model.num_timesteps, cfg.timesteps),
            desc=self.label,
            unit="step",
            disable=not show_progress(cfg.progress),
        )
        self.callback.on_steps = lambda n: self.bar.update(n)
        started, start_steps = time.monotonic(), self.model.num_timesteps
        # a resumed run starts from its last evaluation; later ones update it in _log_eval
        evals = [r for r in self.run_dir.metrics() if r.get("kind") == "eval"]
        self.last_return = evals[-1]["return_mean"] if evals else None
        if self.stage == 0 and self.model.num_timesteps == 0 and not self._checkpointed():
            self._log_eval(0, self._evaluate())
            if not cfg.oracle:
                self._initial_stage()
            self._checkpoint()
        while self.model.num_timesteps < cfg.timesteps:
            self.stage += 1
            self._reset_envs()
            steps = min(cfg.stage_timesteps, cfg.timesteps - self.model.num_timesteps)
            self.model.learn(steps, callback=self.callback, reset_num_timesteps=False)
            runs = self.buffer.drain()
            row: dict[str, Any] = {
                "kind": "stage",
                "stage": self.stage,
                "timesteps": self.model.num_timesteps,
            }
            if not cfg.oracle:
                row.update(self._reward_stage(runs, cfg.pairs_per_stage))
            self._log(row)
            self._checkpoint()
            self._report_status(started, start_steps)
        self.bar.close()
        if self.writer is not None:
            self.writer.close()
        if self.wandb is not None:
            self.wandb.close()
        return self._finish()

    def _report_status(self, started: float, start_steps: int) -> None:
        if self.status is None or not show_progress(True):
            return
        cfg = self.config
        done = min(self.model.num_timesteps, cfg.timesteps)  # the last rollout may overshoot
        rate = (done - start_steps) / max(time.monotonic() - started, 1e-9)
        eta = max(cfg.timesteps - done, 0) / rate if rate > 0 else float("nan")
        last = "" if self.last_return is None else f", true return {self.last_return:.0f}"
        self.status(f"{self.label}: {done}/{cfg.timesteps} steps{last}, ETA {eta / 60:.1f} min")

    def _initial_stage(self) -> None:
        """Label pairs from one rollout of the untrained policy and fit r_hat on them."""
        obs = self._reset_envs()
        for _ in range(self.config.ppo.n_steps):
            actions, _ = self.model.predict(obs, deterministic=False)
            obs = self.wrapped.step(actions)[0]
        row: dict[str, Any] = {"kind": "stage", "stage": 0, "timesteps": 0}
        row.update(self._reward_stage(self.buffer.drain(), self.config.initial_pairs))
        self._log(row)

    def _reward_stage(
        self, runs: list[tuple[NDArray[np.float32], NDArray[np.float64]]], n_pairs: int
    ) -> dict[str, Any]:
        """Steps (ii) and (iii): segments, labels into D0, reward fit, measurements."""
        segments = cut_segments(runs, self.config.segment_steps, self.rng)
        order = self.rng.permutation(len(segments))
        n_test = max(2, round(self.config.test_fraction * len(segments)))
        test, train = segments.take(order[:n_test]), segments.take(order[n_test:])
        new_ids = label_pairs(train, n_pairs, self.noise, self.store, self.rng)
        auto: dict[str, float] = {}
        if self.config.loss == "r3m" and self.config.lam == "auto":
            auto = self._auto_lam(new_ids)
        self.reward.model.fit_input_scale(
            torch.from_numpy(np.concatenate([self.store.first, self.store.second]))
        )
        report = self.trainer.train(self.store, self.rng)
        self.reward.fit_scale(np.concatenate([steps for steps, _ in runs]))
        new = self.store.positions(new_ids)
        row: dict[str, Any] = {
            "pairs": len(self.store),
            "new_pairs": int(new_ids.size),
            "new_corrupted": float(self.store.corrupted[new].mean()) if new.size else None,
            "reward_loss": report.epoch_losses[-1] if report.epoch_losses else None,
            "sparsity": report.sparsity,
            "delta_mean": report.delta_mean,
            **self.store.outlier_ratios(),
        }
        row.update(auto)
        row.update(self._test_metrics(test, n_pairs))
        if not np.isfinite(row["test_correlation"]) and not self.noted_constant:
            self.noted_constant = True
            print(
                f"r3m: {self.label}: the learned reward is constant at stage {self.stage} "
                "(every held-out segment gets the same learned return), so PPO trains on no "
                "signal until a later fit changes it. Where the labels carry little signal, "
                "the reward's weight decay settles it at a constant "
                f"(--reward-weight-decay, now {self.config.reward_weight_decay:g}; "
                "docs/control.md)",
                file=sys.stderr,
            )
        return row

    def _auto_lam(self, new_ids: NDArray[np.int64]) -> dict[str, float]:
        """``--lam auto``: the new pairs are held out from the current r_hat, so their margins
        (oriented to their labels, pooled over the last 5 stages) give a corruption-rate
        estimate (:func:`r3m.lam.auto_lam`); the refit's lam puts the R^3M threshold at that
        quantile of the current margins on D0. The first fit (no r_hat yet) is CE."""
        margins = self.trainer.margins(self.store)
        labels = self.store.labels
        oriented = np.where(labels >= 0.5, margins, -margins)
        new = self.store.positions(new_ids)
        hard = (labels[new] == 0) | (labels[new] == 1)
        if self.stage == 0:
            self.trainer.set_loss(make_loss("ce"))
            self.lam = None
            return {"lam": float("nan")}
        self.auto_margins = [*self.auto_margins, oriented[new][hard]][-5:]
        _, eps = auto_lam(np.concatenate(self.auto_margins))
        self.lam = lam_for_share(oriented, eps)
        self.trainer.set_loss(make_loss("r3m", lam=self.lam))
        return {"lam": self.lam, "corruption_estimate": eps}

    def _test_metrics(self, test: Segments, n_pairs: int) -> dict[str, float]:
        """Accuracy of r_hat on clean (rationally labelled) pairs of held-out segments, and
        the correlation of its segment returns with the true ones."""
        learned = self.reward.raw(test.features.reshape(-1, test.features.shape[-1]))
        learned_returns = learned.reshape(len(test), -1).sum(axis=1)
        true_returns = test.true_rewards.sum(axis=1)
        index = sample_pair_indices(len(test), max(n_pairs, 100), self.rng)
        rational = rational_labels(test.true_rewards[index[:, 0]], test.true_rewards[index[:, 1]])
        decided = rational != 0.5
        predicted = learned_returns[index[:, 0]] > learned_returns[index[:, 1]]
        accuracy = float(np.mean(predicted[decided] == (rational[decided] == 1)))
        return {
            "test_accuracy": accuracy if decided.any() else float("nan"),
            "test_correlation": float(pearson(learned_returns, true_returns)[0]),
        }

    # -- checkpoints ---------------------------------------------------------------------
    def _checkpointed(self) -> bool:
        return latest_stage(self.run_dir.path / CHECKPOINTS) is not None

    def _checkpoint(self) -> None:
        """Save everything for an exact resume (tensors and plain data only, hashed), then
        point latest.json at it atomically."""
        policy = self.model.policy
        legacy_numpy = cast(tuple[Any, ...], np.random.get_state())
        timing = dataclasses.asdict(self.clock.now())
        tensors = {
            "policy": policy.state_dict(),
            "policy_optimizer": policy.optimizer.state_dict(),
            "reward": self.trainer.state_dict(),
            "store": {k: torch.from_numpy(np.asarray(v)) for k, v in self._store_arrays().items()},
            "auto_margins": [torch.from_numpy(m) for m in self.auto_margins],
            "rng_torch": torch.get_rng_state(),
            "rng_numpy_keys": torch.from_numpy(legacy_numpy[1].astype(np.int64)),
        }
        state = {
            "stage": self.stage,
            "num_timesteps": int(self.model.num_timesteps),
            "callback": self.callback.state(),
            "reward_scale": [self.reward.shift, self.reward.scale],
            "lam": self.lam,
            "store": {
                "feature_shape": list(self.store.feature_shape),
                "next_id": self.store.next_id,
            },
            "rng": {
                "generator": self.rng.bit_generator.state,
                "numpy": [legacy_numpy[0], *(to_jsonable(v) for v in legacy_numpy[2:])],
                "python": to_jsonable(random.getstate()),
            },
            "metrics_rows": len(self.run_dir.metrics()),
            "timing": timing,
        }
        save_checkpoint(
            self.run_dir.path / CHECKPOINTS, f"stage-{self.stage:06d}", tensors, state, self.stage
        )
        write_tables(self.run_dir.path)
        atomic_write_json(self.run_dir.path / TIMING, timing)

    def _store_arrays(self) -> dict[str, NDArray[Any]]:
        state = self.store.state_dict()
        return {k: state[k] for k in ("ids", "first", "second", "labels", "corrupted", "delta")}

    def _restore(self) -> None:
        saved = read_json(self.run_dir.path / "config.json", "run config")
        if not isinstance(saved, dict):
            raise InputError(f"{self.run_dir.path}/config.json: not a run config")
        saved.pop("_type", None)
        mine = config_to_dict(self.config)
        mine.pop("_type")
        for key in (*DISPLAY_ONLY, "timesteps"):  # a resume may also extend the budget
            saved.pop(key, None)
            mine.pop(key, None)
        if saved != mine:
            diff = sorted(
                k for k in {*mine, *saved} if k not in saved or k not in mine or saved[k] != mine[k]
            )
            raise InputError(
                f"{self.run_dir.path}/config.json differs from this command in {diff}; "
                "resume with the same options"
            )
        checkpoint = load_checkpoint(self.run_dir.path / CHECKPOINTS)
        if checkpoint.fell_back:
            print(
                f"r3m: {self.run_dir.path}: the newest checkpoint is torn; resuming from "
                f"{checkpoint.name}",
                file=sys.stderr,
            )
        try:
            self._load_state(checkpoint.tensors, checkpoint.state)
        except (KeyError, TypeError, IndexError, ValueError, RuntimeError) as err:
            if isinstance(err, InputError):
                raise
            folder = self.run_dir.path / CHECKPOINTS / checkpoint.name
            raise InputError(
                f"{folder}: not a checkpoint of this run ({type(err).__name__}: {err})"
            ) from None
        self.run_dir.save_config(self.config)
        rows = self.run_dir.metrics()[: int(checkpoint.state["metrics_rows"])]
        write_jsonl(self.run_dir.metrics_path, rows)

    def _load_state(self, tensors: dict[str, Any], state: dict[str, Any]) -> None:
        self.model = self._new_ppo()
        self.model.policy.load_state_dict(tensors["policy"])
        self.model.policy.optimizer.load_state_dict(tensors["policy_optimizer"])
        self.model.num_timesteps = int(state["num_timesteps"])
        self.stage = int(state["stage"])
        self.callback.next_at = int(state["callback"]["next_at"])
        self.trainer.load_state_dict(tensors["reward"])
        self.reward.shift, self.reward.scale = (float(v) for v in state["reward_scale"])
        self.lam = None if state["lam"] is None else float(state["lam"])
        self.auto_margins = [m.numpy() for m in tensors["auto_margins"]]
        if self.lam is not None:
            self.trainer.set_loss(make_loss("r3m", lam=self.lam))
        elif self.config.lam == "auto" and self.config.loss == "r3m":
            self.trainer.set_loss(make_loss("ce"))
        self.store = PairStore.from_state_dict(
            {**state["store"], **{k: v.numpy() for k, v in tensors["store"].items()}}
        )
        rng = state["rng"]
        self.rng.bit_generator.state = rng["generator"]
        numpy_state = rng["numpy"]
        keys = tensors["rng_numpy_keys"].numpy().astype(np.uint32)
        np.random.set_state((numpy_state[0], keys, *numpy_state[1:]))
        python = rng["python"]
        random.setstate((python[0], tuple(python[1]), python[2]))
        torch.set_rng_state(tensors["rng_torch"])
        saved = state.get("timing")  # None: the checkpoint holds no timing record
        self.clock.resume(None if saved is None else Timing.from_dict(saved))

    # -- outputs -------------------------------------------------------------------------
    def _finish(self) -> dict[str, Any]:
        rows = self.run_dir.metrics()
        evals = [r for r in rows if r["kind"] == "eval"]
        stages = [r for r in rows if r["kind"] == "stage"]
        summary: dict[str, Any] = {
            "env_id": self.config.env_id,
            "method": "oracle" if self.config.oracle else self.config.loss,
            "noise": None if self.config.oracle else self.config.noise,
            "seed": self.config.seed,
            "timesteps": self.model.num_timesteps,
            "return_mean_over_evals": float(np.mean([r["return_mean"] for r in evals])),
            "final_return": evals[-1]["return_mean"],
            "pairs": len(self.store),
        }
        if stages and not self.config.oracle:
            last = stages[-1]
            for key in (
                "sparsity",
                "corrupted_among_delta_pos",
                "corrupted_among_delta_zero",
                "test_accuracy",
                "test_correlation",
            ):
                summary[key] = last.get(key)
            summary["label_corruption"] = float(self.store.corrupted.mean())
        atomic_write_json(self.run_dir.path / "summary.json", summary)
        write_tables(self.run_dir.path)
        return summary


def _run_config(folder: Path) -> ControlConfig:
    """The config of a control run folder, from its config.json."""
    saved = read_json(folder / "config.json", "run config")
    if not isinstance(saved, dict) or saved.get("_type") != "ControlConfig":
        raise InputError(f"{folder}/config.json: not a control run config")
    try:
        return control_config_from_dict({**saved, "progress": False, "tensorboard": False})
    except TypeError as err:
        raise InputError(f"{folder}/config.json: not a control run config ({err})") from None


def load_policy(run: str | Path) -> PPO:
    """The PPO policy of a control run folder's newest checkpoint, for evaluation or
    analysis (built from the run's config.json; the checkpoint holds only tensors).

    Raises:
        InputError: for a folder without a control config or an intact checkpoint.
    """
    folder = Path(run)
    config = _run_config(folder)
    checkpoint = load_checkpoint(folder / CHECKPOINTS)
    venv = make_vec_env(config.env_id, config.ppo.n_envs, config.seed)
    model = build_ppo(config, venv)
    model.policy.load_state_dict(checkpoint.tensors["policy"])
    return model


def load_reward(run: str | Path) -> LearnedReward:
    """The learned reward of a control run folder's newest checkpoint, standardized as PPO
    saw it at that stage: call it on ``(batch, features)`` step features, or give it to
    :class:`r3m.control.LearnedRewardWrapper` to train a new policy on it.

    Raises:
        InputError: for a folder without a control config or an intact checkpoint, or an
            oracle run (PPO on the true reward learns none).
    """
    folder = Path(run)
    if _run_config(folder).oracle:
        raise InputError(f"{folder}: an oracle run (PPO on the true reward) learns no reward")
    checkpoint = load_checkpoint(folder / CHECKPOINTS)
    weights = checkpoint.tensors["reward"]["model"]
    reward = LearnedReward(RewardMLP(int(weights["input_mean"].shape[0])))
    reward.model.load_state_dict(weights)
    reward.shift, reward.scale = (float(v) for v in checkpoint.state["reward_scale"])
    return reward


def train_control(
    config: ControlConfig,
    out: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    status: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) one control run in folder ``out``; returns its summary. ``status``
    gets a one-line progress report (timesteps, last true return, ETA) after each stage."""
    return ControlRun(config, out, resume=resume, overwrite=overwrite, status=status).run()
