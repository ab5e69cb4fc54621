"""Rankings side by side (r3m.audit.compare) and ``--scorer cleanlab``: exact relations that
must hold whatever the data, and the comparison on a known linear reward."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tests.audit.test_audit import _linear_pairs

from r3m.audit.compare import compare_rankings, ranking_metrics
from r3m.audit.config import AuditConfig
from r3m.audit.core import audit_features, detection, oriented_probabilities
from r3m.errors import InputError

pytest.importorskip("cleanlab")


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def test_oriented_probabilities_keep_the_label_probability() -> None:
    margin = np.array([-800.0, -2.0, 0.0, 3.0, 800.0])
    labels, probabilities = oriented_probabilities(margin, seed=0)
    assert set(labels) == {0, 1}  # both classes occur
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0)
    given = probabilities[np.arange(margin.size), labels]
    np.testing.assert_allclose(given, 1 / (1 + np.exp(-np.clip(margin, -700, 700))), atol=1e-15)
    assert np.all(np.isfinite(probabilities))


def test_ranking_metrics_brute_force() -> None:
    truth = np.array([True, False, True, False, False, False, False, False, False, False] * 2)
    score = np.arange(20.0)[::-1]  # pair 0 most suspicious
    row = ranking_metrics(score, truth, flagged=score >= 18)
    assert row["precision@5%"] == 1.0  # k = 1: pair 0
    assert row["precision@10%"] == 0.5  # k = 2: pairs 0, 1
    assert row["precision@20%"] == 0.5  # k = 4: pairs 0-3
    assert row["flagged_share"] == 0.1 and row["flagged_precision"] == 0.5
    assert row["flagged_recall"] == 0.25


def test_comparison_on_a_known_linear_reward() -> None:
    chosen, rejected = _linear_pairs()
    config = AuditConfig(inject_flips=0.1)
    rows = {r["ranking"]: r for r in compare_rankings(chosen, rejected, config, ["ipo"])}
    assert set(rows) == {"r3m", "ce", "cleanlab-self-confidence", "cleanlab-normalized-margin",
                         "cleanlab-find-label-issues", "loss:ipo"}  # fmt: skip
    # the audit's own row is exactly what r3m audit reports
    assert rows["r3m"]["auroc"] == detection(audit_features(chosen, rejected, config))["auroc"]
    # for two classes both cleanlab scores are increasing in the label's probability,
    # sigmoid(CE margin): the same ranking as the CE margin
    for name in ("cleanlab-self-confidence", "cleanlab-normalized-margin"):
        assert rows[name]["auroc"] == pytest.approx(rows["ce"]["auroc"], abs=1e-12)
    for row in rows.values():
        assert row["auroc"] > 0.9 and row["precision@10%"] > 0.7, row
    assert 0 < rows["cleanlab-find-label-issues"]["flagged_share"] < 0.3


def test_comparison_needs_injected_flips() -> None:
    chosen, rejected = _linear_pairs(n=50, d=4)
    with pytest.raises(InputError, match="injected flips"):
        compare_rankings(chosen, rejected, AuditConfig())


def test_cleanlab_scorer_flags_with_confident_learning() -> None:
    chosen, rejected = _linear_pairs()
    base = audit_features(chosen, rejected, AuditConfig(inject_flips=0.1))
    result = audit_features(chosen, rejected, AuditConfig(inject_flips=0.1, scorer="cleanlab"))
    np.testing.assert_array_equal(result.ce_margin, base.ce_margin)  # same CE heads
    np.testing.assert_array_equal(result.margin, result.ce_margin)  # no R^3M refit
    assert result.label_quality.shape == (1000,) and result.fold.shape == (1000,)
    assert np.all(np.diff(result.label_quality[np.argsort(result.rank)]) >= 0)
    scores = detection(result)
    assert scores["auroc"] > 0.9 and scores["flagged_precision"] > 0.5


def test_cleanlab_scorer_without_cleanlab_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib.util

    from tests.audit.test_audit import _records, _write

    from r3m.cli import main

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "cleanlab" else real(name, *a)
    )
    data = _write(tmp_path / "prefs.jsonl.gz", _records(10))
    out = tmp_path / "audit"
    assert main(["audit", str(data), "--out", str(out), "--scorer", "cleanlab"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'r3m-rlhf[audit]'" in err[0], err
    assert not out.exists()


@pytest.mark.hostile
def test_cleanlab_workers_end_without_tracebacks(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """cleanlab ends its worker pool with SIGTERM; a worker forked while ``r3m audit`` runs
    ends quietly (no ``r3m.errors.Terminated`` traceback printed by each worker)."""
    from tests.audit.test_audit import _records, _write

    from r3m.cli import main

    data = _write(tmp_path / "prefs.jsonl.gz", _records(40))
    assert main(["audit", str(data), "--out", str(tmp_path / "a"), "--scorer", "cleanlab"]) == 0
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Terminated" not in err, err
