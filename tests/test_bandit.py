"""Tabular theory: projection, solvers against each other, the Theorem's lambda, the rates."""

from __future__ import annotations

import json

import numpy as np
import pytest

from r3m.bandit import (
    BanditConfig,
    BanditData,
    fit_joint,
    fit_profiled,
    make_instance,
    project,
    run_experiment,
    sample_pairs,
    sigma0_error,
    summarize,
)
from r3m.bandit.experiment import detection
from r3m.bandit.instance import outlier_count
from r3m.runs import to_jsonable


def _data(n: int, s: int, seed: int = 0, mode: str = "random") -> tuple[object, BanditData]:
    rng = np.random.default_rng(seed)
    instance = make_instance(4, 3, 8.0, 16.0, rng)
    return instance, sample_pairs(instance, n, s, 6.0, mode, rng)  # type: ignore[arg-type]


def test_instance_satisfies_assumptions() -> None:
    instance, data = _data(500, 50, mode="adversarial")
    assert abs(instance.reward.sum()) < 1e-12  # type: ignore[attr-defined]
    assert np.sum(instance.reward**2) == pytest.approx(8.0)  # type: ignore[attr-defined]
    assert data.outliers.sum() == 50
    assert np.all(np.abs(data.delta_star) <= 6.0)
    assert np.all(data.delta_star[~data.outliers] == 0)
    # adversarial outliers sit on the largest true gaps
    gap = np.abs(instance.reward[data.first] - instance.reward[data.second])  # type: ignore[attr-defined]
    assert gap[data.outliers].min() >= gap[~data.outliers].max()
    # clean and corrupted labels differ only on outliers
    assert np.all(data.labels[~data.outliers] == data.clean_labels[~data.outliers])


def test_projection_is_exact() -> None:
    rng = np.random.default_rng(3)
    bound = 2.0
    for _ in range(20):
        point = rng.normal(size=6) * 3
        projected = project(point, bound)
        assert abs(projected.sum()) < 1e-12
        assert np.sum(projected**2) <= bound + 1e-12
        # optimality: no feasible point is closer (checked against random feasible points)
        for _ in range(50):
            other = project(rng.normal(size=6) * 3, bound)
            assert np.linalg.norm(point - projected) <= np.linalg.norm(point - other) + 1e-12


@pytest.mark.parametrize("lam", [0.3, 0.7])
def test_joint_solver_agrees_with_closed_form_profile(lam: float) -> None:
    _, data = _data(400, 20, seed=1)
    profiled = fit_profiled(data, 12, 16.0, lam)
    joint = fit_joint(data, 12, 16.0, lam / len(data))
    assert profiled.converged and joint.converged
    np.testing.assert_allclose(joint.reward, profiled.reward, atol=1e-6)
    np.testing.assert_allclose(joint.delta, profiled.delta, atol=1e-5)


def test_theorem_lambda_one_over_n_gives_zero_delta_and_the_mle() -> None:
    _, data = _data(600, 40, seed=2)
    theorem = fit_joint(data, 12, 16.0, 1.0 / len(data))
    ce = fit_profiled(data, 12, 16.0, None)
    assert theorem.converged
    assert np.max(np.abs(theorem.delta)) == 0.0
    np.testing.assert_allclose(theorem.reward, ce.reward, atol=1e-7)
    # just below the Theorem's value, delta is no longer identically zero
    below = fit_joint(data, 12, 16.0, 0.5 / len(data))
    assert np.count_nonzero(below.delta) > 0


def test_mle_error_falls_like_one_over_n_on_clean_data() -> None:
    errors = []
    for n in (500, 8000):
        values = []
        for seed in range(4):
            instance, data = _data(n, 0, seed=seed)
            fit = fit_profiled(data, 12, 16.0, None)
            values.append(sigma0_error(fit.reward, instance.reward, data))  # type: ignore[attr-defined]
        errors.append(np.mean(values))
    ratio = errors[0] / errors[1]
    assert 6 < ratio < 40  # 16x more data: about 16x less error


def test_r3m_beats_ce_with_many_random_outliers() -> None:
    wins = 0
    for seed in range(4):
        instance, data = _data(4000, 400, seed=seed)
        ce = fit_profiled(data, 12, 16.0, None)
        robust = fit_profiled(data, 12, 16.0, 0.5)
        truth = instance.reward  # type: ignore[attr-defined]
        wins += sigma0_error(robust.reward, truth, data) < sigma0_error(ce.reward, truth, data)
        _, recall = detection(robust.delta, data.outliers)
        assert recall > 0.8
    assert wins == 4


def test_outlier_levels() -> None:
    assert [outlier_count(1000, lv) for lv in ("0", "n^1/3", "n^1/2", "n^2/3", "n/10")] == [
        0,
        10,
        32,
        100,
        100,
    ]
    with pytest.raises(ValueError, match="unknown outlier level"):
        outlier_count(10, "n^3")


def test_experiment_is_deterministic_and_summarized() -> None:
    config = BanditConfig(sizes=(100, 200), seeds=2, lams=(0.3, 0.8), theorem_max_n=100)
    rows = run_experiment(config, progress=False)
    again = run_experiment(config, progress=False)
    assert json.dumps(to_jsonable(rows)) == json.dumps(to_jsonable(again))  # NaN-safe
    summary = summarize(rows)
    assert summary["r3m_lam"] in (0.3, 0.8)
    assert len(summary["cells"]) == 2 * 5
    cell = summary["cells"][0]
    assert cell["n"] == 100 and "theorem" in cell and cell["theorem_max_delta"] == 0.0


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="lam must lie"):
        BanditConfig(lams=(0.5, 1.0))
    with pytest.raises(ValueError, match="reward_norm2 <= bound"):
        BanditConfig(reward_norm2=50, bound=40)
    with pytest.raises(ValueError, match="unknown outlier level"):
        BanditConfig(levels=("n^3",))
