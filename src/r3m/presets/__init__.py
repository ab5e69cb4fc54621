"""The paper's hyperparameter tables as package data (``--preset paper``).

``paper_reward.yaml`` is the table "Chosen hyperparameters for reward learning", generated
from the paper's LaTeX by ``scripts/paper_tables.py`` and checked against it by the tests.
"""

from __future__ import annotations

import functools
import re
from fractions import Fraction
from importlib import resources
from typing import Any

import yaml

from r3m.errors import InputError
from r3m.reward import RewardTrainerConfig

__all__ = ["paper_reward_config", "paper_reward_rows", "task_family"]


@functools.cache
def paper_reward_rows() -> tuple[dict[str, Any], ...]:
    """All 54 rows: task, noise, rate (text), method, epochs, batch_size, lr, lam."""
    text = resources.files(__package__).joinpath("paper_reward.yaml").read_text("utf-8")
    return tuple(yaml.safe_load(text)["rows"])


def task_family(env_id: str) -> str:
    """``HalfCheetahBulletEnv-v0`` and ``HalfCheetah-v5`` both give ``HalfCheetah``."""
    return re.sub(r"(BulletEnv)?-v\d+$", "", env_id)


def paper_reward_config(
    env_id: str, noise: str, rate: float, loss: str, **overrides: Any
) -> RewardTrainerConfig:
    """The paper's reward-learning row for a task (PyBullet or MuJoCo id of the same
    family), noise model, noise rate and method, as a trainer config.

    Raises:
        ValueError: naming what has no row and listing what exists.
    """
    family = task_family(env_id)
    for row in paper_reward_rows():
        if (
            task_family(row["task"]) == family
            and row["noise"] == noise
            and abs(float(Fraction(str(row["rate"]))) - rate) < 1e-6
            and row["method"] == loss
        ):
            values: dict[str, Any] = {
                "loss": loss,
                "epochs": row["epochs"],
                "batch_size": row["batch_size"],
                "lr": row["lr"],
            }
            if row["lam"] is not None:
                values["lam"] = row["lam"]
            values.update(overrides)
            return RewardTrainerConfig(**values)
    options = sorted(
        {f"{task_family(r['task'])}/{r['noise']}:{r['rate']}" for r in paper_reward_rows()}
    )
    raise InputError(
        f"no paper preset for {family}/{noise}:{rate} with loss {loss!r}; "
        f"the table has: {', '.join(options)} (losses ce, r3m)"
    )
