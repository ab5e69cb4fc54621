"""Constrained maximum-likelihood estimators of the tabular theory, solved to optimality.

The paper's estimator (eq. ``eq:constrained-obj``)::

    min_{R, delta}  (1/n) sum_i -log sigmoid(m_i(R) + delta_i) + lam_total * ||delta||_1
    subject to      sum(R) = 0,  ||R||^2 <= B,

where ``m_i(R) = y~_i (R[a_1i] - R[a_2i])`` is the margin of the observed label
(``y~ = +1`` if ``a_1`` was preferred, else ``-1``). Per pair the penalty is
``n * lam_total``; we call it ``lam`` (the per-pair lambda the experiments tune).

Two solvers, which the tests check against each other:

- :func:`fit_profiled` eliminates ``delta`` with its closed form
  (:func:`r3m.losses.r3m_delta`), leaving the convex, smooth profiled loss
  ``(1/n) sum_i r3m_loss(m_i(R), lam)`` (or ``bt_loss`` for CE), minimized over the
  constraint set by accelerated projected gradient (FISTA with adaptive restart).
- :func:`fit_joint` minimizes over ``(R, delta)`` jointly by accelerated proximal gradient
  (projection for ``R``, soft-thresholding for ``delta``), without the closed form. It
  works for any ``lam_total >= 0``, including the Theorem's ``lam_total = 1/n`` where
  ``lam = 1`` and the closed form does not apply.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from r3m.bandit.instance import BanditData
from r3m.errors import InputError
from r3m.losses import bt_loss, make_loss

__all__ = [
    "Fit",
    "fit_joint",
    "fit_profiled",
    "project",
    "sigma0",
    "sigma0_error",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Fit:
    """A solved estimator.

    Attributes:
        reward: ``(|S||A|,)`` estimated ``R_hat``.
        delta: ``(n,)`` estimated ``delta_hat`` on the observed label's logit (0 for CE).
        iterations: solver iterations used.
        converged: whether the step size criterion fell below the tolerance.
    """

    reward: FloatArray
    delta: FloatArray
    iterations: int
    converged: bool


def project(reward: FloatArray, bound: float) -> FloatArray:
    """Euclidean projection onto ``{R : sum(R) = 0, ||R||^2 <= B}``.

    The set is a ball centred at the origin intersected with a hyperplane through it, so
    projecting onto the hyperplane and then onto the ball (within it) is exact.
    """
    centred = reward - reward.mean()
    norm = float(np.linalg.norm(centred))
    radius = float(np.sqrt(bound))
    projected: FloatArray = centred * (radius / norm) if norm > radius else centred
    return projected


def sigma0(data: BanditData, dim: int) -> FloatArray:
    """``Sigma_0 = (1/n) sum_i x_i x_i^T`` with ``x_i = e_{a_1i} - e_{a_2i}``."""
    x = np.zeros((len(data), dim))
    rows = np.arange(len(data))
    x[rows, data.first] = 1.0
    x[rows, data.second] = -1.0
    return x.T @ x / len(data)


def sigma0_error(estimate: FloatArray, truth: FloatArray, data: BanditData) -> float:
    """``||R_hat - R*||^2_{Sigma_0} = (1/n) sum_i <x_i, R_hat - R*>^2``."""
    diff = estimate - truth
    return float(np.mean((diff[data.first] - diff[data.second]) ** 2))


def _observed_sign(data: BanditData) -> torch.Tensor:
    return torch.from_numpy(2.0 * data.labels - 1.0)


def _margins(reward: torch.Tensor, data: BanditData, sign: torch.Tensor) -> torch.Tensor:
    first = torch.from_numpy(data.first)
    second = torch.from_numpy(data.second)
    return sign * (reward[first] - reward[second])


def _lipschitz(data: BanditData, dim: int) -> float:
    # Both the logistic and the profiled R^3M loss have curvature <= 1/4 in the margin.
    return 0.25 * float(np.linalg.eigvalsh(sigma0(data, dim))[-1])


def fit_profiled(
    data: BanditData,
    dim: int,
    bound: float,
    lam: float | None,
    tol: float = 1e-10,
    max_iter: int = 50_000,
) -> Fit:
    """Solve the constrained MLE with ``delta`` profiled out in closed form.

    Args:
        data: the pairs.
        dim: ``|S||A|``.
        bound: ``B``.
        lam: per-pair l1 weight in (0, 1) for R^3M; ``None`` for CE (``delta = 0``).
        tol: stop when an iteration moves ``R`` by less than ``tol`` (max norm).
        max_iter: iteration cap.

    Returns:
        The fit; ``delta = r3m_delta(m(R_hat), lam)``.
    """
    robust = None if lam is None else make_loss("r3m", lam=lam)  # lam checked once, here
    sign = _observed_sign(data)
    step = 1.0 / _lipschitz(data, dim)

    def objective(reward: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        margin = _margins(reward, data, sign)
        if robust is None:
            return bt_loss(margin).mean(), torch.zeros_like(margin)
        loss, delta = robust(margin)
        return loss.mean(), delta

    current = np.zeros(dim)
    momentum_point = current.copy()
    t = 1.0
    converged = False
    iteration = 0
    while iteration < max_iter:
        iteration += 1
        point = torch.tensor(momentum_point, requires_grad=True)
        value, _ = objective(point)
        (grad,) = torch.autograd.grad(value, point)
        updated = project(momentum_point - step * grad.numpy(), bound)
        # Adaptive restart (O'Donoghue & Candes): drop momentum when it points uphill.
        if np.dot(momentum_point - updated, updated - current) > 0:
            t = 1.0
        t_next = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        momentum_point = updated + ((t - 1) / t_next) * (updated - current)
        moved = float(np.max(np.abs(updated - current)))
        current, t = updated, t_next
        if moved < tol:
            converged = True
            break
    with torch.no_grad():
        _, delta = objective(torch.from_numpy(current))
    return Fit(current, delta.numpy().astype(np.float64), iteration, converged)


def fit_joint(
    data: BanditData,
    dim: int,
    bound: float,
    lam_total: float,
    tol: float = 1e-11,
    max_iter: int = 200_000,
) -> Fit:
    """Solve the paper's objective over ``(R, delta)`` jointly, without the closed form.

    Accelerated proximal gradient on ``(R, eta)`` with ``delta = a * eta`` and
    ``a = sqrt(n * lambda_max(Sigma_0))``, which gives both blocks the same curvature
    bound; the prox is the projection for ``R`` and soft-thresholding at
    ``step * lam_total * a`` for ``eta``.

    Args:
        data: the pairs.
        dim: ``|S||A|``.
        bound: ``B``.
        lam_total: the paper's ``lambda`` next to the ``1/n``-averaged likelihood (the
            Theorem takes ``1/n``); per pair it is ``n * lam_total``.
        tol: stop when an iteration moves ``(R, delta)`` by less than ``tol`` (max norm).
        max_iter: iteration cap.
    """
    if lam_total < 0:
        raise InputError(f"lam_total must be >= 0, got {lam_total}")
    n = len(data)
    sign = _observed_sign(data)
    lmax = 4.0 * _lipschitz(data, dim)
    scale = float(np.sqrt(n * lmax))
    step = 1.0 / (0.25 * 2.0 * lmax)
    threshold = step * lam_total * scale

    def smooth_grad(reward: FloatArray, eta: FloatArray) -> tuple[FloatArray, FloatArray]:
        r = torch.tensor(reward, requires_grad=True)
        e = torch.tensor(eta, requires_grad=True)
        value = bt_loss(_margins(r, data, sign) + scale * e).mean()
        grad_r, grad_e = torch.autograd.grad(value, (r, e))
        return grad_r.numpy(), grad_e.numpy()

    reward, eta = np.zeros(dim), np.zeros(n)
    y_reward, y_eta = reward.copy(), eta.copy()
    t = 1.0
    converged = False
    iteration = 0
    while iteration < max_iter:
        iteration += 1
        g_r, g_e = smooth_grad(y_reward, y_eta)
        new_reward = project(y_reward - step * g_r, bound)
        moved_eta = y_eta - step * g_e
        new_eta = np.sign(moved_eta) * np.maximum(np.abs(moved_eta) - threshold, 0.0)
        uphill = np.dot(y_reward - new_reward, new_reward - reward) + np.dot(
            y_eta - new_eta, new_eta - eta
        )
        if uphill > 0:
            t = 1.0
        t_next = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        coef = (t - 1) / t_next
        y_reward = new_reward + coef * (new_reward - reward)
        y_eta = new_eta + coef * (new_eta - eta)
        moved = max(
            float(np.max(np.abs(new_reward - reward))),
            float(np.max(np.abs(new_eta - eta))) * scale,
        )
        reward, eta, t = new_reward, new_eta, t_next
        if moved < tol:
            converged = True
            break
    return Fit(reward, scale * eta, iteration, converged)
