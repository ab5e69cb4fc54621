"""Exact-answer tests of the pure losses (closed forms vs brute force, gradcheck, extremes)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar

from r3m.losses import (
    available_losses,
    bt_loss,
    loss_info,
    make_loss,
    r3m_delta,
    r3m_loss,
    r3m_threshold,
    segment_return,
)

LAMS = [1e-6, 0.01, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99, 1 - 1e-6]


def _objective(d: float, margin: float, lam: float) -> float:
    # -log sigmoid(margin + d) + lam |d|, evaluated stably in numpy
    return float(np.logaddexp(0.0, -(margin + d)) + lam * abs(d))


@pytest.mark.parametrize("lam", [0.05, 0.2, 0.4, 0.5, 0.6, 0.8, 0.95])
@pytest.mark.parametrize("margin", [-8.0, -3.0, -1.0, -0.2, 0.0, 0.3, 1.0, 2.5, 6.0])
def test_delta_is_the_brute_force_minimizer(margin: float, lam: float) -> None:
    grid = np.linspace(-5, 25, 30001)
    values = np.logaddexp(0.0, -(margin + grid)) + lam * np.abs(grid)
    start = grid[np.argmin(values)]
    refined = minimize_scalar(
        _objective,
        bounds=(start - 0.01, start + 0.01),
        args=(margin, lam),
        method="bounded",
        options={"xatol": 1e-10},
    )
    closed = float(r3m_delta(torch.tensor(margin, dtype=torch.float64), lam))
    assert closed == pytest.approx(max(refined.x, 0.0), abs=1e-5)
    # the closed form is never worse than the numerical minimizer
    assert _objective(closed, margin, lam) <= refined.fun + 1e-12


def test_delta_formula_and_threshold() -> None:
    margin = torch.tensor([-2.0, 0.0, 0.5, 3.0], dtype=torch.float64)
    lam = 0.3
    c = math.log(1 / lam - 1)
    assert r3m_threshold(lam) == pytest.approx(c, rel=1e-15)
    expected = torch.clamp(c - margin, min=0)
    torch.testing.assert_close(r3m_delta(margin, lam), expected)
    assert r3m_threshold(0.5) == 0.0
    assert r3m_threshold(0.9) < 0 < r3m_threshold(0.1)


@pytest.mark.parametrize("lam", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_lambda_outside_open_interval_is_rejected(lam: float) -> None:
    with pytest.raises(ValueError, match="lam must lie in the open interval"):
        r3m_delta(torch.zeros(3), lam)
    with pytest.raises(ValueError, match=repr(lam)[:3]):
        r3m_loss(torch.zeros(3), lam)


@pytest.mark.parametrize("lam", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_identity_bt_above_threshold_linear_below(lam: float) -> None:
    c = r3m_threshold(lam)
    margin = torch.linspace(-10, 10, 2001, dtype=torch.float64)
    loss, delta = r3m_loss(margin, lam)
    above = margin >= c
    torch.testing.assert_close(loss[above], bt_loss(margin[above]))
    assert torch.all(delta[above] == 0)
    linear = -math.log1p(-lam) + lam * (c - margin[~above])
    torch.testing.assert_close(loss[~above], linear)
    # the profiled loss is never above CE and equals the minimum over delta
    assert torch.all(loss <= bt_loss(margin) + 1e-12)


@pytest.mark.parametrize("lam", [0.1, 0.3, 0.5, 0.7, 0.9])
def test_gradient_is_bt_weight_capped_at_lambda(lam: float) -> None:
    margin = torch.linspace(-8, 8, 801, dtype=torch.float64, requires_grad=True)
    loss, _ = r3m_loss(margin, lam)
    (grad,) = torch.autograd.grad(loss.sum(), margin)
    weight = torch.minimum(torch.sigmoid(-margin.detach()), torch.tensor(lam, dtype=grad.dtype))
    torch.testing.assert_close(-grad, weight)


def test_detached_delta_gradient_matches_total_derivative() -> None:
    # envelope theorem: the gradient with delta held at its minimizer equals the derivative
    # of the profiled loss, checked here by finite differences of the closed form.
    lam = 0.4
    margin = torch.tensor([-3.0, -0.5, 0.2, 1.7], dtype=torch.float64, requires_grad=True)
    loss, _ = r3m_loss(margin, lam)
    (grad,) = torch.autograd.grad(loss.sum(), margin)
    eps = 1e-6
    with torch.no_grad():
        plus, _ = r3m_loss(margin + eps, lam)
        minus, _ = r3m_loss(margin - eps, lam)
    torch.testing.assert_close(grad, (plus - minus) / (2 * eps), atol=1e-8, rtol=1e-6)


@pytest.mark.parametrize("lam", [0.2, 0.5, 0.8])
def test_gradcheck_float64(lam: float) -> None:
    # points away from the kink at margin = c, where the loss is C1 but not C2
    margin = torch.tensor([-4.0, -1.3, 0.7, 2.9, 5.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda m: r3m_loss(m, lam)[0], (margin,))
    # No gradgradcheck: delta is detached (the alternating scheme), so autograd's second
    # derivative in the linear region is sigmoid'(c), not the profiled loss's 0. Only first
    # derivatives are part of the contract.
    assert torch.autograd.gradcheck(bt_loss, (margin,))


@pytest.mark.parametrize("lam", LAMS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_extreme_inputs_stay_finite(lam: float, dtype: torch.dtype) -> None:
    margin = torch.tensor([-1e4, -50.0, 0.0, 50.0, 1e4], dtype=dtype, requires_grad=True)
    loss, delta = r3m_loss(margin, lam)
    (grad,) = torch.autograd.grad(loss.sum(), margin)
    for tensor in (loss, delta, grad, bt_loss(margin)):
        assert torch.isfinite(tensor).all()
    ce = bt_loss(margin.detach())
    assert float(ce[0]) == pytest.approx(1e4)
    assert float(ce[-1]) == 0.0
    # at -1e4 the robust loss grows like lam * 1e4, not 1e4
    assert float(loss[0].detach()) == pytest.approx(
        -math.log1p(-lam) + lam * (r3m_threshold(lam) + 1e4), rel=1e-5
    )


def test_no_reduction_and_shape_kept() -> None:
    margin = torch.randn(3, 4, generator=torch.Generator().manual_seed(0))
    loss, delta = r3m_loss(margin, 0.3)
    assert loss.shape == delta.shape == bt_loss(margin).shape == (3, 4)
    assert not delta.requires_grad


def test_segment_return_matches_loop() -> None:
    rewards = torch.randn(5, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    for gamma in (1.0, 0.9, 0.3):
        expected = torch.stack([sum(gamma**t * rewards[i, t] for t in range(7)) for i in range(5)])
        torch.testing.assert_close(segment_return(rewards, gamma), expected)
    from r3m.reward import RewardTrainerConfig

    # segment_return runs every batch and checks nothing: the config carrying gamma does, once
    with pytest.raises(ValueError, match=r"gamma must lie in \(0, 1\]"):
        RewardTrainerConfig(gamma=0.0)


def test_a_built_loss_validates_nothing_per_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    import r3m.losses

    margin = torch.linspace(-3, 3, 9)
    built = {name: make_loss(name) for name in ("r3m", "r3mq", "cdpo")}
    expected = {name: loss(margin) for name, loss in built.items()}

    def refuse(*args: object) -> None:
        raise AssertionError("validated again while training")

    for name in ("check_lam", "check_lam_share", "_open_unit", "_check_param"):
        monkeypatch.setattr(r3m.losses, name, refuse)
    for name, loss in built.items():
        for got, want in zip(loss(margin), expected[name], strict=True):
            torch.testing.assert_close(got, want)
    with pytest.raises(AssertionError, match="validated again"):  # the check can fail
        r3m.losses.r3m_loss(margin, 0.3)


def test_registry_dispatch_and_clear_error() -> None:
    assert {"ce", "r3m"} <= set(available_losses())
    margin = torch.tensor([-1.0, 2.0])
    loss, delta = make_loss("r3m", lam=0.3)(margin)
    expected_loss, expected_delta = r3m_loss(margin, 0.3)
    torch.testing.assert_close(loss, expected_loss)
    torch.testing.assert_close(delta, expected_delta)
    ce_loss, ce_delta = make_loss("ce")(margin)
    torch.testing.assert_close(ce_loss, bt_loss(margin))
    assert torch.all(ce_delta == 0)
    with pytest.raises(ValueError, match=r"unknown loss 'huber'; valid: .*ce.*r3m"):
        make_loss("huber")
    with pytest.raises(ValueError, match="lam must lie"):
        make_loss("r3m", lam=1.0)


def _registry_table() -> dict[str, str]:
    text = (Path(__file__).resolve().parent.parent / "docs" / "losses.md").read_text("utf-8")
    table = text.split("## Every robust loss in one registry", 1)[1].split("\n\n")
    rows = next(part for part in table if part.startswith("| name |")).splitlines()[2:]
    return {re.findall(r"`(\w+)`", row)[0]: row.split("|")[2].strip() for row in rows}


def test_the_docs_registry_table_is_the_registry() -> None:
    """docs/losses.md is where every help text sends a user for the list of losses: one row
    a loss, each with its parameter, default and bench grid as the registry has them."""
    rows = _registry_table()
    assert set(rows) == set(available_losses()), sorted(set(rows) ^ set(available_losses()))
    for name, cell in rows.items():
        info = loss_info(name)
        if info.param is None:
            assert cell == "none", (name, cell)
            continue
        shown = re.fullmatch(r"`(\w+)` \(([^;]+); ([^)]+)\)", cell)
        assert shown, (name, cell)
        param, default, grid = shown.groups()
        assert param == info.param and float(default) == info.default, (name, cell)
        assert [float(g) for g in grid.split(", ")] == list(info.grid), (name, cell, info.grid)
