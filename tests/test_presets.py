"""The paper's reward-learning table: the shipped YAML matches the LaTeX, lookups work."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from r3m.presets import paper_reward_config, paper_reward_rows, task_family

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT.parent / "shared" / "paper" / "r3m-paper.tex"


def _parser():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("paper_tables", ROOT / "scripts/paper_tables.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(not PAPER.exists(), reason="shared paper source not present")
def test_yaml_is_the_paper_table() -> None:
    parser = _parser()
    rows = parser.parse_reward_table(PAPER.read_text(encoding="utf-8"))
    assert parser.to_yaml(rows) == (ROOT / "src/r3m/presets/paper_reward.yaml").read_text()


def test_table_shape_and_spot_rows() -> None:
    rows = paper_reward_rows()
    assert len(rows) == 3 * 3 * 3 * 2
    # rows read off the paper by eye
    config = paper_reward_config("HalfCheetahBulletEnv-v0", "stochastic", 2.0, "r3m")
    assert (config.epochs, config.batch_size, config.lr, config.lam) == (5, 64, 1e-2, 0.4)
    config = paper_reward_config("Hopper-v5", "irrational", 2 / 3, "r3m")
    assert (config.epochs, config.batch_size, config.lr, config.lam) == (1, 64, 1e-2, 0.2)
    config = paper_reward_config("Ant-v5", "myopic", 0.5, "ce")
    assert (config.loss, config.epochs, config.batch_size, config.lr) == ("ce", 5, 32, 1e-2)


def test_unknown_row_is_a_clear_error() -> None:
    assert task_family("HalfCheetahBulletEnv-v0") == task_family("HalfCheetah-v5")
    with pytest.raises(ValueError, match=r"no paper preset for Walker2d/stochastic:1.0"):
        paper_reward_config("Walker2d-v5", "stochastic", 1.0, "r3m")
