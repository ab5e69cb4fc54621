"""The stacked trainer is the same computation as a loop of RewardTrainer fits (float64)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from r3m.bench.batched import LossGroup, StackedRewardMLP, stacked_margins, train_stacked
from r3m.data import PairStore
from r3m.losses import make_loss
from r3m.reward import RewardMLP, RewardTrainer, RewardTrainerConfig, pair_margins


def _data(n: int, m: int, d: int, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
    rng = np.random.default_rng(3)
    first = rng.standard_normal((n, m, d))
    second = rng.standard_normal((n, m, d))
    w = rng.standard_normal(d)
    labels = ((first @ w).sum(1) > (second @ w).sum(1)).astype(float)
    flip = rng.random(n) < 0.2
    labels[flip] = 1 - labels[flip]
    as_t = lambda a: torch.tensor(a, dtype=dtype)  # noqa: E731
    return as_t(first), as_t(second), as_t(labels)


@pytest.mark.parametrize("m", [1, 4])
def test_stack_equals_a_loop_of_reward_trainers(m: int) -> None:
    torch.set_default_dtype(torch.float64)
    try:
        first, second, labels = _data(70, m, 5, torch.float64)
        specs = [("ce", {}, 0.0), ("r3m", {"lam": 0.3}, 0.0), ("r3m", {"lam": 0.3}, 3e-2),
                 ("holder", {"power": 1.0}, 1e-3), ("smallloss", {"drop": 0.2}, 0.0),
                 ("drdpo", {"beta_prime": 0.5}, 0.0), ("ropo", {"alpha": 4.0}, 3e-2)]  # fmt: skip
        models = []
        for i in range(len(specs)):
            torch.manual_seed(i)
            model = RewardMLP(5)
            model.fit_input_scale(torch.cat([first, second]))
            models.append(model)
        stack = StackedRewardMLP(models)
        groups = [LossGroup(make_loss(name, **p), i, i + 1) for i, (name, p, _) in enumerate(specs)]
        wd = torch.tensor([s[2] for s in specs])
        train_stacked(stack, groups, wd, first, second, labels, epochs=3, batch_size=16,
                      lr=5e-3, rng=np.random.default_rng(0))  # fmt: skip
        batched = stacked_margins(stack, first, second)
        store = PairStore((m, 5))
        store.add(first.numpy(), second.numpy(), labels.numpy(), np.zeros(len(labels), bool))
        store.first, store.second = first.numpy(), second.numpy()  # float64, as the stack
        for i, (name, params, decay) in enumerate(specs):
            config = RewardTrainerConfig(
                loss=name, loss_param=next(iter(params.values()), None) if name != "r3m" else None,
                lam=params.get("lam", 0.5), epochs=3, batch_size=16, lr=5e-3, weight_decay=decay,
            )  # fmt: skip
            RewardTrainer(models[i], config).train(store, np.random.default_rng(0))
            with torch.no_grad():
                looped = pair_margins(models[i], first, second)
            torch.testing.assert_close(batched[i].detach(), looped, atol=1e-10, rtol=1e-10)
    finally:
        torch.set_default_dtype(torch.float32)
