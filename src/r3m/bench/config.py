"""What ``r3m bench`` measures: :class:`BenchConfig` and the ``--quick`` preset, in a module of
their own so that the command line builds its parser without importing torch."""

from __future__ import annotations

from dataclasses import dataclass

from r3m.bench.pools import PoolConfig
from r3m.config import (
    MAX_INT,
    MAX_SEEDS,
    CarriesParsed,
    carry,
    check_positive_floats,
    check_positive_ints,
    check_seed,
)
from r3m.errors import InputError
from r3m.noise import NoiseModel, default_segment_length, parse_noise, stage_names

__all__ = ["METHODS", "NOISES", "TEXT_NOISES", "BenchConfig", "quick_config"]

NOISES = (
    "stochastic:tau=1", "stochastic:tau=2", "stochastic:tau=3",
    "myopic:gamma=0.3", "myopic:gamma=0.5", "myopic:gamma=0.7",
    "irrational:p=1/3", "irrational:p=1/2", "irrational:p=2/3",
    "flip:eps=0.1", "flip:eps=0.2", "flip:eps=0.3", "flip:eps=0.4",
    "mistake:eps=0.1", "mistake:eps=0.3",
)  # fmt: skip
"""The paper's nine noise settings, random flips and B-Pref's mistake teacher."""

METHODS = ("ce", "cdpo", "drdpo", "hinge", "holder", "ipo", "r3m", "rdpo", "ropo", "smallloss")
"""The methods of the full benchmark: CE and every robust loss of the paper comparison."""

TEXT_NOISES = {"flip", "mistake", "flip_exact"}
"""Noise models that only flip labels: the ones a text pool (no true reward) admits."""


@dataclass(frozen=True)
class BenchConfig(CarriesParsed):
    """What ``r3m bench`` measures."""

    pools: tuple[str, ...] = ("HalfCheetah-v5", "Hopper-v5")
    """Pools: MuJoCo ids, 'linear' (synthetic), or text:PATH (the fixed pairs of a
    preference file with encoder features; only label-flipping noise applies)."""
    noises: tuple[str, ...] = NOISES
    """Noise specs as r3m.noise parses them."""
    methods: tuple[str, ...] = METHODS
    """Losses of r3m.losses; ce is the reference every difference is taken against."""
    seeds: int = 10
    """Seeds per (pool, noise): seed, seed + 1, ..."""
    seed: int = 0
    """The first seed."""
    train_pairs: int = 1000
    """Training pairs of single-step segments."""
    train_pairs_long: int = 250
    """Training pairs when segments are 16 steps (myopic noise, as the paper)."""
    val_pairs: int = 500
    """Validation pairs (noisy labels, and the true order for the oracle rule)."""
    test_pairs: int = 1000
    """Test pairs (true order)."""
    weight_decays: tuple[float, ...] = (0.0, 3e-3, 3e-2)
    """Adam L2 weight decays every method's grid spans."""
    epochs: tuple[int, ...] = (10, 30)
    """Epoch counts every method's grid spans (one training, evaluated at each)."""
    batch_size: int = 64
    """Pairs per Adam step."""
    lr: float = 5e-3
    """Adam learning rate."""
    pool_budgets: tuple[int, ...] = (10_000, 50_000, 150_000)
    """PPO timesteps of the pool's policy snapshots (besides a random policy)."""
    pool_steps: int = 5000
    """Steps each pool policy rolls out."""
    pool_seed: int = 0
    """Seed of pool generation."""
    text_encoder: str = "minilm"
    """The audit's encoder of text pools (minilm, smollm2@20, ...)."""
    workers: int = 2
    """Processes running cells (1 torch thread each)."""

    def __post_init__(self) -> None:
        for name in ("pools", "noises", "methods", "weight_decays", "epochs"):
            value = tuple(getattr(self, name))
            if not value:
                raise InputError(f"{name} must not be empty")
            if len(set(value)) != len(value):
                raise InputError(f"{name} has duplicates: {list(value)}")
            object.__setattr__(self, name, value)
        from r3m.losses import loss_info  # lazy: torch

        for method in self.methods:
            loss_info(method)
        if "ce" not in self.methods:
            raise InputError("methods must include ce, the reference of every difference")
        carry(self, "_noise_models", {spec: parse_noise(spec) for spec in self.noises})
        counts = ("seeds", "train_pairs", "train_pairs_long", "val_pairs", "test_pairs")
        check_positive_ints(self, (*counts, "batch_size", "pool_steps", "workers"))
        if self.seeds > MAX_SEEDS:
            raise InputError(f"seeds must be at most {MAX_SEEDS}, got {self.seeds}")
        check_positive_floats(self, ("lr",))
        check_seed(self, ("seed", "pool_seed"))
        for wd in self.weight_decays:
            if isinstance(wd, bool) or not isinstance(wd, int | float) or not 0 <= wd < 1:
                raise InputError(f"weight_decays must lie in [0, 1), got {wd!r}")
        if any(
            isinstance(e, bool) or not isinstance(e, int) or not 1 <= e <= MAX_INT
            for e in self.epochs
        ):
            raise InputError(f"epochs must be positive integers, got {list(self.epochs)}")
        object.__setattr__(self, "epochs", tuple(sorted(self.epochs)))
        for env in self.pools:
            self.pool_config(env)
            if env.startswith("text:"):
                for spec, model in self.__dict__["_noise_models"].items():
                    if set(stage_names(model)) - TEXT_NOISES:
                        raise InputError(
                            f"noise {spec!r} needs a true reward; the text pool {env} has only "
                            f"its file's order: use {', '.join(sorted(TEXT_NOISES))}"
                        )

    def pool_config(self, env: str) -> PoolConfig:
        """The pool of ``env`` (``text:PATH`` is the text pool of the file PATH)."""
        if env.startswith("text:"):
            return PoolConfig(env="text", data=env[len("text:") :], encoder=self.text_encoder,
                              seed=self.pool_seed)  # fmt: skip
        return PoolConfig(env=env, budgets=self.pool_budgets, steps=self.pool_steps,
                          seed=self.pool_seed)  # fmt: skip

    def noise_model(self, noise: str) -> NoiseModel:
        """The teacher of ``noise`` (one of ``noises``), parsed once when the config was made."""
        model: NoiseModel = self.__dict__["_noise_models"][noise]
        return model

    def segment_length(self, noise: str) -> int:
        """Steps per segment under ``noise``: :func:`r3m.noise.default_segment_length`."""
        return default_segment_length(self.noise_model(noise))

    def cells(self) -> list[tuple[str, str, int]]:
        """Every ``(pool, noise, seed)``, in run order."""
        seeds = range(self.seed, self.seed + self.seeds)
        return [(p, n, s) for p in self.pools for n in self.noises for s in seeds]


def quick_config() -> BenchConfig:
    """``r3m bench --quick``: a linear true reward with the clearest 12.5% of the pairs
    flipped (irrational p = 1/2 flips 8 of every 64), CE and R^3M, 5 seeds: seconds, and a
    known answer (R^3M ahead; with 30% of the clearest pairs flipped CE and R^3M alike learn
    the inverted reward, so the test uses this setting)."""
    return BenchConfig(
        pools=("linear",),
        noises=("irrational:p=1/2",),
        methods=("ce", "r3m"),
        seeds=5,
        train_pairs=400,
        val_pairs=200,
        test_pairs=400,
        weight_decays=(0.0,),
        epochs=(20,),
        pool_steps=4000,
        workers=1,
    )
