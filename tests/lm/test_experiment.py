"""The gold-judged LM experiment in the package (r3m.lm.experiment): spec names, the shipped
presets against the committed rows, the report against the committed tables, and one tiny
sentiment sweep end to end."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from r3m.cli import main
from r3m.errors import InputError
from r3m.lm.experiment import SentimentRun, plan, sentiment_config
from r3m.sweep.grid import load_spec

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results" / "lm"


def _names(path: Path) -> list[str]:
    return [json.loads(line)["name"] for line in path.read_text().splitlines()]


@pytest.mark.parametrize(
    ("preset", "folder"), [("lm-sentiment", "k4"), ("lm-two-samples", "two-samples")]
)
def test_each_committed_row_is_a_run_of_its_preset(preset: str, folder: str) -> None:
    runs = load_spec(preset).runs
    assert sorted(r.config.run.name for r in runs) == sorted(
        _names(RESULTS / folder / "results.jsonl")
    )


def test_spec_names_round_trip() -> None:
    for name in ("design-c", "lam-share", "audit-clean", "main", "flips", "stochastic"):
        for spec in plan(name):
            run = SentimentRun.from_spec(spec)
            assert SentimentRun.from_spec(spec) == run
    assert (
        SentimentRun.from_spec("dpo:0.3:0:lr=0.0025:beta=0.1").name
        == "dpo-f0.3-s0-lr0.0025-beta0.1"
    )
    assert SentimentRun.from_spec("r3m:st0.25:0:0.1").name == "r3m-fst0.25-s0-lam0.1"
    assert SentimentRun.from_spec("r3m:0.3:1:beta=0.1:share=0.2:clean=drop").name == (
        "r3m-f0.3-s1-beta0.1-share0.2-auditdrop"
    )


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("dpo:0.6:0", "flip must lie in [0, 0.5)"),
        ("r3m:0.3:0:0.1:share=0.2", "lam or lam_share, not both"),
        ("dpo:0.3:0:clean=maybe", "clean must be drop or flip"),
        ("dpo:0.3:0:warp=9", "unknown field 'warp'"),
        ("dpo:x:0", "'x' is not a number"),
        ("dpo:0.3:-1", "seed '-1' is not an integer"),
        ("sgd:0.3:0", "method must be one of"),
        ("dpo:0.3", "need method:flip:seed"),
    ],
)
def test_bad_specs_are_named(spec: str, message: str) -> None:
    with pytest.raises(InputError, match=re.escape(message)):
        SentimentRun.from_spec(spec)


def test_a_bad_sweep_field_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(
        yaml.safe_dump({"pipeline": "sentiment", "grids": [{"spec": ["dpo:0.3:0"], "warp": 1}]})
    )
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "grids[0]" in err[0] and "unknown field(s) warp" in err[0], err
    assert not (tmp_path / "out").exists()
    with pytest.raises(InputError, match="samples must be at least 2"):
        sentiment_config({"spec": "dpo:0.3:0", "samples": 1})


@pytest.mark.parametrize("folder", ["k4", "two-samples"])
def test_the_report_regenerates_the_committed_tables(tmp_path: Path, folder: str) -> None:
    from r3m.lm.experiment_report import figure_lam, write_sentiment_report

    rows = [json.loads(x) for x in (RESULTS / folder / "results.jsonl").read_text().splitlines()]
    written = write_sentiment_report(rows, tmp_path, figure_lam(rows))
    assert {p.name for p in written} == {p.name for p in (RESULTS / folder).iterdir()}
    for path in written:
        assert path.read_bytes() == (RESULTS / folder / path.name).read_bytes(), path.name


def test_a_tiny_sentiment_sweep_end_to_end(tiny_policy: Path, tmp_path: Path) -> None:
    pytest.importorskip("vaderSentiment")
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump({
        "name": "tiny", "pipeline": "sentiment", "retries": 0,
        "base": {"samples": 3, "train_prompts": 12, "eval_prompts": 4, "epochs": 1.0,
                 "model": str(tiny_policy), "lora_top_layers": 0, "threads": 1},
        "grids": [{"spec": ["dpo:0.2:0:lr=0.01", "r3m:0.2:0:lr=0.01"]}],
    }))  # fmt: skip
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    rows = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*/summary.json"))]
    assert sorted(r["name"] for r in rows) == ["dpo-f0.2-s0-lr0.01", "r3m-f0.2-s0-lr0.01"]
    for row in rows:
        assert 0.0 <= row["win_rate"] <= 1.0 and row["prompts"] == 4
    assert (out / "data" / "k3-p12-e4" / "done").exists()
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0  # resumes: done
    assert main(["report", str(out)]) == 0
    table = (out / "report" / "table.md").read_text()
    assert (
        "| dpo (lr 0.01) | random | 0.20 |" in table
        and "| r3m (lr 0.01) | random | 0.20 |" in table
    )


def test_inject_noise_is_a_teacher_spec_and_flips_are_its_shorthand() -> None:
    from r3m.data import TextPair
    from r3m.lm.training import LMRunConfig, with_flips, with_teacher

    pairs = [TextPair(i, f"p{i}", f"c{i}", f"r{i}", i + 1) for i in range(40)]
    assert with_teacher(pairs, "flip_exact:share=0.25", 3) == with_flips(pairs, 0.25, 3)
    rows, flipped = with_teacher(pairs, "flip:eps=0.5", 1)
    assert 0 < len(flipped) < 40
    assert all((r["chosen"][0] == "r") == (r["id"] in flipped) for r in rows)
    assert with_teacher(pairs, None, 0) == (
        [{"id": p.id, "prompt": p.prompt, "chosen": p.chosen, "rejected": p.rejected}
         for p in pairs], [])  # fmt: skip
    base = {"model": "m", "data": "d"}
    assert LMRunConfig(**base, inject_flips=0.2).teacher == "flip_exact:0.2"
    assert LMRunConfig(**base, inject_noise="mistake:eps=0.1").teacher == "mistake:eps=0.1"
    assert LMRunConfig(**base).teacher is None and LMRunConfig(**base).teacher_model is None
    # the teacher is parsed once and carried: the run uses the parsed model, which gives the
    # same swaps as its spec; a pickled config (a sweep's worker) parses its own
    import pickle

    from r3m.noise import RandomFlip

    config = LMRunConfig(**base, inject_noise="flip:eps=0.5")
    assert config.teacher_model == RandomFlip(eps=0.5)
    assert with_teacher(pairs, config.teacher_model, 1) == (rows, flipped)
    assert pickle.loads(pickle.dumps(config)).teacher_model == config.teacher_model
    with pytest.raises(InputError, match="not both"):
        LMRunConfig(**base, inject_flips=0.2, inject_noise="flip:eps=0.1")
    with pytest.raises(InputError, match="needs each pair's true return gap"):
        LMRunConfig(**base, inject_noise="stochastic:tau=1")
    with pytest.raises(InputError, match="unknown"):
        LMRunConfig(**base, inject_noise="warp:x=1")
