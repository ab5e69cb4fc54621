"""Every loss of the registry: hand-computed values, brute-force forms, float64 gradcheck,
margins of +-1e4, and the registry's contract (one entry each, errors name the valid values)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from r3m.errors import InputError
from r3m.losses import (
    PairLoss,
    available_losses,
    bt_loss,
    configured_loss,
    drdpo_objective,
    hinge_loss,
    holder_clean_share,
    holder_objective,
    ipo_loss,
    loss_info,
    make_loss,
    rdpo_loss,
    repo_objective,
    repo_posterior,
    repo_reliability,
    ropo_loss,
    small_loss_objective,
    sympo_loss,
    sympo_ramp_loss,
)

ALL = available_losses()
MARGINS = [-3.0, -0.4, 0.0, 0.9, 2.5]


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def _bt(x: float) -> float:
    return -math.log(_sigmoid(x))


def test_registry_holds_every_loss_of_the_benchmark() -> None:
    assert set(ALL) == {"ce", "r3m", "cdpo", "rdpo", "ipo", "hinge", "ropo", "drdpo", "holder",
                        "smallloss", "r3mm", "r3mz", "r3mq", "sympo", "sympo_ramp",
                        "repo"}  # fmt: skip
    for name in ALL:
        info = loss_info(name)
        assert info.summary
        loss = make_loss(name)
        assert isinstance(loss, PairLoss) and loss.name == name
        if info.param is not None:
            assert info.default is not None and info.grid
            for value in info.grid:
                make_loss(name, **{info.param: value})


@pytest.mark.parametrize("m", MARGINS)
def test_per_pair_losses_match_hand_computed_values(m: float) -> None:
    t = torch.tensor([m], dtype=torch.float64)
    eps = 0.2
    assert float(rdpo_loss(t, eps)) == pytest.approx(
        ((1 - eps) * _bt(m) - eps * _bt(-m)) / (1 - 2 * eps), rel=1e-12
    )
    assert float(ipo_loss(t, 0.5)) == pytest.approx((m - 0.5) ** 2, rel=1e-12)
    assert float(hinge_loss(t, 1.0)) == pytest.approx(max(0.0, 1.0 - m), abs=1e-15)
    alpha = 3.0
    weight = 4 * alpha / (1 + alpha) ** 2
    expected = weight * _bt(m) + weight * alpha * _sigmoid(-m)
    assert float(ropo_loss(t, alpha)) == pytest.approx(expected, rel=1e-12)
    assert float(make_loss("cdpo", eps=0.1)(t)[0]) == pytest.approx(
        0.9 * _bt(m) + 0.1 * _bt(-m), rel=1e-12
    )


def test_ipo_at_half_is_trls_ipo_times_beta_squared() -> None:
    h = torch.tensor([-2.0, 0.3, 4.0], dtype=torch.float64)  # log-ratio differences
    beta = 0.1
    trl = (h - 1 / (2 * beta)) ** 2
    torch.testing.assert_close(ipo_loss(beta * h, 0.5), beta**2 * trl)


def test_batch_objectives_match_brute_force() -> None:
    m = np.array(MARGINS)
    t = torch.tensor(m, dtype=torch.float64)
    bt = np.array([_bt(x) for x in m])
    beta = 0.7
    assert float(drdpo_objective(t, beta)) == pytest.approx(
        -beta * math.log(np.mean(np.exp(-bt / beta))), rel=1e-12
    )
    gamma = 0.8
    p = np.array([_sigmoid(x) for x in m])
    expected = -math.log(np.mean(p**gamma)) / gamma + math.log(
        np.mean(p ** (1 + gamma) + (1 - p) ** (1 + gamma))
    ) / (1 + gamma)
    assert float(holder_objective(t, gamma)) == pytest.approx(expected, rel=1e-12)
    share = np.mean(p**gamma) / np.mean(p ** (1 + gamma) + (1 - p) ** (1 + gamma))
    assert float(holder_clean_share(t, gamma)) == pytest.approx(min(share, 1.0), rel=1e-12)
    # drop 0.4 of 5 pairs: the two largest losses (margins -3 and -0.4) leave
    assert float(small_loss_objective(t, 0.4)) == pytest.approx(np.sort(bt)[:3].mean(), rel=1e-12)


def test_batch_objectives_reduce_the_last_dimension_only() -> None:
    t = torch.tensor([MARGINS, [x * 2 for x in MARGINS]], dtype=torch.float64)
    for name in ("drdpo", "holder", "smallloss"):
        loss = make_loss(name)
        both = loss.objective(t)
        assert both.shape == (2,)
        for row in range(2):
            assert float(both[row]) == pytest.approx(float(loss.objective(t[row])), rel=1e-12)


def test_limits_recover_bradley_terry() -> None:
    t = torch.tensor(MARGINS, dtype=torch.float64)
    mean_bt = float(bt_loss(t).mean())
    assert float(drdpo_objective(t, 1e6)) == pytest.approx(mean_bt, rel=1e-5)
    assert float(rdpo_loss(t, 0.0).mean()) == pytest.approx(mean_bt, rel=1e-12)
    # Hölder as gamma -> 0: the gamma-cross-entropy tends to the log-likelihood
    assert float(holder_objective(t, 1e-6)) == pytest.approx(mean_bt, rel=1e-4)


@pytest.mark.parametrize("name", ["r3mm", "r3mz", "r3mq"])
def test_relative_r3m_weights_are_capped_bt_weights_with_ce_mass(name: str) -> None:
    margin = torch.tensor([-2.0, -0.5, 0.3, 1.1, 2.4, 3.0], dtype=torch.float64, requires_grad=True)
    loss = make_loss(name)
    (grad,) = torch.autograd.grad(loss.objective(margin), margin)
    from r3m.losses import fixed_threshold, quantile_threshold, spread_threshold

    rule = {"r3mm": fixed_threshold, "r3mz": spread_threshold, "r3mq": quantile_threshold}[name]
    c = float(rule(margin, float(loss.param)))  # type: ignore[arg-type]
    ce = 1 / (1 + np.exp(margin.detach().numpy()))
    capped = np.minimum(ce, _sigmoid(-c))
    np.testing.assert_allclose(-grad.numpy(), capped * ce.sum() / capped.sum() / 6, rtol=1e-12)
    if name != "r3mm":  # the same flags at any scale: the threshold moves with the margins
        scaled = make_loss(name).flagged(margin.detach() * 10)
        assert torch.equal(scaled, loss.flagged(margin.detach()))


def test_holder_is_redescending_and_r3m_is_not() -> None:
    # the gradient on a pair the model contradicts strongly vanishes for Hölder, stays lam for R^3M
    margin = torch.tensor([3.0, 2.0, 1.5, -30.0], dtype=torch.float64, requires_grad=True)
    (g_holder,) = torch.autograd.grad(holder_objective(margin, 1.0), margin)
    (g_r3m,) = torch.autograd.grad(make_loss("r3m", lam=0.3).objective(margin), margin)
    assert abs(float(g_holder[-1])) < 1e-10
    assert float(g_r3m[-1]) == pytest.approx(-0.3 / 4, rel=1e-9)


@pytest.mark.parametrize("name", ALL)
def test_gradcheck_float64(name: str) -> None:
    # margins away from the kinks of hinge (1), r3m (its threshold) and small-loss ties
    margin = torch.tensor([-2.3, -0.7, 0.35, 1.6, 3.1], dtype=torch.float64, requires_grad=True)
    loss = make_loss(name)
    if name in ("r3mm", "r3mz", "r3mq"):
        # their threshold and gradient-mass scale are detached statistics of the batch (the
        # alternating scheme, as R^3M's delta): the gradient holds them fixed, so gradcheck
        # the per-pair loss at a fixed threshold; the objective's gradient is checked
        # against its closed form in the weights test below
        fixed = make_loss("r3mm", lam=0.4)
        assert torch.autograd.gradcheck(lambda m: fixed(m)[0], (margin,))
        return
    if name == "repo":
        # likewise RE-PO's posterior weights (the E-step) are held fixed in the M-step:
        # gradcheck at fixed weights; the closed form is checked in the RE-PO test below
        weight = repo_posterior(margin.detach(), repo_reliability(margin, 0.9))
        assert torch.autograd.gradcheck(lambda m: (weight * bt_loss(m)).mean(), (margin,))
        return
    assert torch.autograd.gradcheck(lambda m: loss.objective(m), (margin,))


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_extreme_margins_stay_finite(name: str, dtype: torch.dtype) -> None:
    margin = torch.tensor([-1e4, -50.0, 0.0, 50.0, 1e4], dtype=dtype, requires_grad=True)
    loss = make_loss(name)
    objective = loss.objective(margin)
    (grad,) = torch.autograd.grad(objective, margin)
    values, score = loss(margin.detach())
    for tensor in (objective, grad, values, score, loss.flagged(margin.detach()).to(dtype)):
        assert torch.isfinite(tensor).all(), name


def test_flagging_methods_mark_the_contradicted_pairs() -> None:
    margin = torch.tensor([4.0, 3.0, 2.0, 2.5, 3.5, -6.0, 1.0, 5.0, 2.2, 3.3], dtype=torch.float64)
    flags = {name: make_loss(name).flagged(margin) for name in ALL}
    for name in ALL:
        assert make_loss(name).flags == bool(flags[name].any()), name
    for name in ("r3m", "holder", "smallloss"):
        assert bool(flags[name][5]), name  # the one contradicted pair
    assert int(flags["smallloss"].sum()) == 2  # drop 0.2 of 10


@pytest.mark.parametrize(
    ("name", "params", "message"),
    [
        ("huber", {}, r"unknown loss 'huber'; valid: cdpo, ce, drdpo, hinge, holder, ipo"),
        ("cdpo", {"eps": 0.5}, r"eps must lie in \[0, 0.5\), got 0.5 \(loss cdpo\)"),
        ("rdpo", {"eps": -0.1}, r"eps must lie in \[0, 0.5\), got -0.1 \(loss rdpo\)"),
        ("smallloss", {"drop": 0.0}, r"drop must lie in \(0, 0.5\], got 0.0 \(loss smallloss\)"),
        (
            "holder",
            {"power": float("nan")},
            r"power must lie in \(0, inf\), got nan \(loss holder\)",
        ),
        ("ropo", {"alpha": True}, r"alpha must lie in .* \(loss ropo\)"),
        ("ce", {"lam": 0.5}, r"takes no parameter"),
        ("hinge", {"eps": 0.1}, r"takes target"),
    ],
)
def test_bad_parameters_name_the_value_and_the_range(
    name: str, params: dict[str, object], message: str
) -> None:
    with pytest.raises(InputError, match=message):
        make_loss(name, **params)


def test_configured_loss_maps_config_fields() -> None:
    assert configured_loss("r3m", 0.3, None).param == 0.3
    assert configured_loss("holder", 0.5, 2.0).param == 2.0
    assert configured_loss("smallloss", 0.5, None).param == loss_info("smallloss").default
    with pytest.raises(InputError, match="takes lam, not loss_param"):
        configured_loss("r3m", 0.3, 0.2)
    with pytest.raises(InputError, match="takes no parameter"):
        configured_loss("ce", 0.3, 0.2)


def test_unset_lam_gives_the_scale_free_default() -> None:
    from r3m.losses import LAM_SHARE_DEFAULT

    default = configured_loss("r3m", None, None)
    assert (default.name, default.param) == ("r3mq", LAM_SHARE_DEFAULT)
    share = configured_loss("r3m", None, None, 0.3)
    assert (share.name, share.param) == ("r3mq", 0.3)
    margin = torch.linspace(-3.0, 5.0, 20, dtype=torch.float64)
    expected = make_loss("r3mq", lam_share=0.3)
    assert torch.equal(share.objective(margin), expected.objective(margin))
    # the same threshold at any reward scale: the flagged pairs do not move when m -> 10 m
    assert torch.equal(share(margin)[1] > 0, share(10 * margin)[1] > 0)
    assert int((share(margin)[1] > 0).sum()) == 6  # the 0.3 quantile: 5.7 of 19 steps up
    raw = configured_loss("r3m", 0.7, None)
    assert (raw.name, raw.param) == ("r3m", 0.7)
    assert configured_loss("ce", 0.7, None, 0.2).name == "ce"  # other losses ignore both
    assert configured_loss("r3mm", None, None).param == loss_info("r3mm").default
    with pytest.raises(InputError, match=r"give lam or lam_share, not both \(got lam=0.5"):
        configured_loss("r3m", 0.5, None, 0.2)
    with pytest.raises(InputError, match="takes lam, not lam_share"):
        configured_loss("r3mm", None, None, 0.2)
    for bad in (0.0, 1.0, math.nan, -0.1, True):
        with pytest.raises(InputError, match="lam_share must lie in the open interval"):
            configured_loss("r3m", None, None, bad)  # type: ignore[arg-type]


def test_configs_default_to_the_scale_free_form() -> None:
    from r3m.control.config import ControlConfig
    from r3m.lm.baselines import DPOSettings
    from r3m.lm.settings import RewardSettings
    from r3m.reward import RewardTrainerConfig

    assert ControlConfig().reward_config().pair_loss.name == "r3mq"
    assert ControlConfig(lam=0.7).reward_config().pair_loss.name == "r3m"
    assert ControlConfig(lam_share=0.1).reward_config().pair_loss.param == 0.1
    assert RewardTrainerConfig().pair_loss.name == "r3mq"
    with pytest.raises(InputError, match="not both"):
        ControlConfig(lam="auto", lam_share=0.2)
    for config in (RewardTrainerConfig, DPOSettings, RewardSettings):
        with pytest.raises(InputError, match="not both"):
            config(lam=0.5, lam_share=0.2)


def test_audit_flag_share_puts_the_threshold_at_that_quantile() -> None:
    from r3m.audit.config import AuditConfig

    margin = np.linspace(-2.0, 8.0, 101)
    lam = AuditConfig(flag_share=0.1).pick_lam(margin, 0.6)
    assert math.log(1 / lam - 1) == pytest.approx(np.quantile(margin, 0.1))
    assert AuditConfig().pick_lam(margin, 0.6) == 0.6  # unset: auto's estimate
    assert AuditConfig(lam="0.3").pick_lam(margin, 0.6) == 0.3
    assert AuditConfig(flag_share=0.1).lam_rule.startswith("share")
    with pytest.raises(InputError, match="not both"):
        AuditConfig(lam="0.3", flag_share=0.1)


def test_lm_methods_cover_the_registry() -> None:
    from r3m.lm.baselines import METHODS

    assert set(ALL) <= set(METHODS)


# SymPO's reference code (github.com/nissymori/SymPO, alignment/train/loss.py) with label 1,
# the SymPOTrainer's label for every pair: sigmoid_loss and symmetric_ramp_loss, per pair.
def _sympo_reference_sigmoid(logits: torch.Tensor) -> torch.Tensor:
    y = torch.ones_like(logits)
    return torch.where(y == 1, 1 / (1 + torch.exp(logits)), 1 / (1 + torch.exp(-logits)))


def _sympo_reference_ramp(logits: torch.Tensor) -> torch.Tensor:
    y = torch.ones_like(logits)
    return torch.where(
        y == 1,
        torch.clamp(0.5 - 0.5 * logits, min=0, max=1),
        torch.clamp(0.5 + 0.5 * logits, min=0, max=1),
    )


def test_sympo_losses_match_the_reference_code_and_are_symmetric() -> None:
    m = torch.linspace(-30, 30, 241, dtype=torch.float64)
    torch.testing.assert_close(sympo_loss(m), _sympo_reference_sigmoid(m), rtol=1e-12, atol=0)
    torch.testing.assert_close(sympo_ramp_loss(m), _sympo_reference_ramp(m), rtol=0, atol=0)
    for fn in (sympo_loss, sympo_ramp_loss):
        torch.testing.assert_close(fn(m) + fn(-m), torch.ones_like(m), rtol=0, atol=1e-15)
    # the reference's exp overflows to inf in float32 beyond ~88; ours stays exact
    big = torch.tensor([-1e4, 1e4])
    assert torch.equal(sympo_loss(big), torch.tensor([1.0, 0.0]))
    assert make_loss("sympo")(m)[0].equal(sympo_loss(m))


def test_sympo_ramp_has_no_gradient_beyond_unit_margin() -> None:
    m = torch.tensor([-3.0, -1.5, 0.5, 1.5, 3.0], dtype=torch.float64, requires_grad=True)
    sympo_ramp_loss(m).sum().backward()
    assert m.grad is not None
    assert m.grad.tolist() == [0.0, 0.0, -0.5, 0.0, 0.0]


@pytest.mark.parametrize("eta", [0.55, 0.8, 0.99])
def test_repo_posterior_is_bayes_rule(eta: float) -> None:
    for m in MARGINS:
        correct, wrong = eta * _sigmoid(m), (1 - eta) * _sigmoid(-m)
        t = torch.tensor([m], dtype=torch.float64)
        assert float(repo_posterior(t, eta)) == pytest.approx(
            correct / (correct + wrong), rel=1e-12
        )
    assert torch.isfinite(repo_posterior(torch.tensor([-1e4, 1e4]), eta)).all()


def test_repo_reliability_is_an_em_fixed_point_and_recovers_the_rate() -> None:
    rng = np.random.default_rng(0)
    true = torch.tensor(rng.normal(0.0, 4.0, size=20_000))
    # labels drawn from Bradley-Terry on the true margin, then 20% swapped at random
    draw = torch.rand(true.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    given = torch.where(draw < torch.sigmoid(true), 1.0, -1.0)
    swapped = torch.tensor(rng.random(true.shape) < 0.2)
    margin = true * torch.where(swapped, -given, given)  # the calibrated model's margins
    eta = repo_reliability(margin, 0.9)
    assert float(eta) == pytest.approx(float(repo_posterior(margin, eta).mean()), abs=1e-4)
    assert float(1 - eta) == pytest.approx(0.2, abs=0.02)
    loss = make_loss("repo")
    assert float(loss.corruption_estimate(margin)) == pytest.approx(float(1 - eta), rel=1e-12)
    # rows of a batch are estimated separately; a clean batch of agreeing pairs: eta -> 1
    both = torch.stack([margin[:1000], torch.full((1000,), 6.0, dtype=torch.float64)])
    assert repo_reliability(both, 0.9).shape == (2,)
    assert float(repo_reliability(both, 0.9)[1]) > 0.99


def test_repo_gradient_is_bradley_terry_weighed_by_the_detached_posterior() -> None:
    m = torch.tensor(MARGINS, dtype=torch.float64, requires_grad=True)
    repo_objective(m, 0.8).backward()
    with torch.no_grad():
        w = repo_posterior(m, repo_reliability(m, 0.8))
        expected = -w * torch.sigmoid(-m) / len(MARGINS)
    assert m.grad is not None
    torch.testing.assert_close(m.grad, expected, rtol=1e-12, atol=1e-15)
    flagged = make_loss("repo", eta=0.8).flagged(m.detach())
    assert flagged.tolist() == [bool(x < 0.5) for x in w]
