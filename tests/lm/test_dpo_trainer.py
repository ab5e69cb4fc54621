"""R3MDPOTrainer: TRL's DPOTrainer with the R^3M-DPO (or cDPO) loss from r3m.losses."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from r3m.errors import InputError
from r3m.losses import bt_loss, cdpo_loss, make_loss, r3m_dpo_loss, r3m_loss
from r3m.runs import MANIFEST

pytest.importorskip("trl")


def test_r3m_dpo_loss_is_r3m_of_the_beta_margin() -> None:
    chosen = torch.tensor([0.5, -2.0, 3.0], dtype=torch.float64)
    rejected = torch.tensor([0.0, 1.0, -1.0], dtype=torch.float64)
    loss, delta = r3m_dpo_loss(chosen, rejected, beta=0.1, lam=0.3)
    expected, expected_delta = r3m_loss(0.1 * (chosen - rejected), 0.3)
    torch.testing.assert_close(loss, expected)
    torch.testing.assert_close(delta, expected_delta)
    margin = torch.linspace(-1e4, 1e4, 9, dtype=torch.float64)
    for eps in (0.0, 0.1, 0.49):
        value = cdpo_loss(margin, eps)
        assert torch.isfinite(value).all()
        torch.testing.assert_close(value, (1 - eps) * bt_loss(margin) + eps * bt_loss(-margin))
    assert math.isclose(float(cdpo_loss(torch.zeros(1, dtype=torch.float64), 0.2)), math.log(2))
    with pytest.raises(ValueError, match="eps must lie in"):
        make_loss("cdpo", eps=0.5)


def _dataset(n: int, flips: int) -> object:
    from datasets import Dataset

    rng = np.random.default_rng(0)
    good, bad = ["good", "kind", "helpful", "safe"], ["bad", "rude", "harmful", "unsafe"]
    rows = []
    for i in range(n):
        chosen, rejected = " ".join(rng.choice(good, 2)), " ".join(rng.choice(bad, 2))
        if i < flips:
            chosen, rejected = rejected, chosen
        rows.append(
            {
                "id": 500 + i,
                "prompt": "the answer is",
                "chosen": " " + chosen,
                "rejected": " " + rejected,
            }
        )
    return Dataset.from_list(rows)


def _train(policy: Path, out: Path, **config: object) -> object:
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from r3m.lm.dpo import R3MDPOConfig, R3MDPOTrainer

    args = R3MDPOConfig(
        output_dir=str(out),
        per_device_train_batch_size=8,
        num_train_epochs=6,
        learning_rate=1e-2,
        beta=0.5,
        logging_steps=1,
        report_to=[],
        save_strategy="no",
        use_cpu=True,
        bf16=False,
        seed=0,
        **config,
    )
    trainer = R3MDPOTrainer(
        model=AutoModelForCausalLM.from_pretrained(policy),
        args=args,
        train_dataset=_dataset(40, 5),
        processing_class=AutoTokenizer.from_pretrained(policy),
    )
    trainer.train()
    return trainer


def test_r3m_dpo_trainer_trains_logs_and_writes_delta(tiny_policy: Path, tmp_path: Path) -> None:
    trainer = _train(tiny_policy, tmp_path, loss="r3m", lam=0.4)
    logs = trainer.state.log_history  # type: ignore[attr-defined]
    sparsity = [row["r3m/sparsity"] for row in logs if "r3m/sparsity" in row]
    assert sparsity and all(0 <= s <= 1 for s in sparsity)
    rows = [json.loads(x) for x in Path(trainer.write_deltas()).read_text().splitlines()]  # type: ignore[attr-defined]
    assert sorted(r["id"] for r in rows) == list(range(500, 540))
    threshold = math.log(1 / 0.4 - 1)
    for row in rows:
        assert row["delta"] == pytest.approx(max(threshold - row["margin"], 0.0), abs=1e-4)
    by_id = {r["id"]: r for r in rows}
    clean_accuracy = np.mean([by_id[500 + i]["margin"] > 0 for i in range(5, 40)])
    assert clean_accuracy > 0.9
    flagged_flips = np.mean([by_id[500 + i]["delta"] > 0 for i in range(5)])
    flagged_clean = np.mean([by_id[500 + i]["delta"] > 0 for i in range(5, 40)])
    assert flagged_flips > flagged_clean


def test_cdpo_and_config_validation(tiny_policy: Path, tmp_path: Path) -> None:
    from r3m.lm.dpo import R3MDPOConfig

    trainer = _train(tiny_policy, tmp_path, loss="cdpo", loss_param=0.1)
    rows = [json.loads(x) for x in Path(trainer.write_deltas()).read_text().splitlines()]  # type: ignore[attr-defined]
    assert len(rows) == 40 and all(r["delta"] == 0 for r in rows)
    with pytest.raises(ValueError, match="lam must lie in the open interval"):
        R3MDPOConfig(output_dir=str(tmp_path), lam=0.0, use_cpu=True, report_to=[])
    with pytest.raises(ValueError, match=r"eps must lie in \[0, 0.5\), got 0.7 \(loss cdpo\)"):
        R3MDPOConfig(
            output_dir=str(tmp_path), loss="cdpo", loss_param=0.7, use_cpu=True, report_to=[]
        )


@pytest.mark.parametrize("which", ["dpo", "reward"])
def test_trl_configs_validate_their_loss_once_and_carry_it(
    which: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The configured loss is built and checked in ``__post_init__``; asking again (the
    trainer does) gives the carried one, checked nowhere. A field set afterwards, as TRL
    scripts do, is checked once more; a bad one is refused then. Pickled (training_args.bin),
    a config leaves its closure out and builds its own when loaded."""
    import pickle

    import r3m.losses
    from r3m.lm.dpo import R3MDPOConfig
    from r3m.lm.reward import R3MRewardConfig

    cls = R3MDPOConfig if which == "dpo" else R3MRewardConfig
    config = cls(output_dir=str(tmp_path), loss="cdpo", loss_param=0.1, use_cpu=True,
                 report_to=[])  # fmt: skip
    loss = config.pair_loss()
    built = []
    real = r3m.losses.make_loss

    def counted(*args: object, **kwargs: object) -> object:
        built.append(args)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(r3m.losses, "make_loss", counted)
    assert config.pair_loss() is loss and config.pair_loss() is loss and not built
    config.loss_param = 0.2
    assert config.pair_loss() is not loss and len(built) == 1
    config.loss_param = 0.7
    with pytest.raises(ValueError, match=r"eps must lie in \[0, 0.5\), got 0.7"):
        config.pair_loss()
    config.loss_param = 0.2
    loaded = pickle.loads(pickle.dumps(config))
    assert "_r3m_loss" not in loaded.__dict__ and loaded.to_dict() == config.to_dict()
    assert loaded.pair_loss().name == "cdpo"


def _methods() -> list[str]:
    from r3m.lm.baselines import METHODS

    return list(METHODS)


@pytest.mark.parametrize("method", _methods())
def test_every_method_runs_from_the_cli(
    method: str, tiny_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from r3m.cli import main

    data = tmp_path / "prefs.jsonl"
    data.write_text(
        "".join(
            json.dumps(
                {
                    "id": 30 + i,
                    "prompt": "the answer is",
                    "chosen": " good kind",
                    "rejected": " bad rude",
                }
            )
            + "\n"
            for i in range(10)
        )
    )
    out = tmp_path / method
    args = [
        "lm",
        "dpo",
        "--method",
        method,
        "--model",
        str(tiny_policy),
        "--data",
        str(data),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--lr",
        "1e-3",
        "--inject-flips",
        "0.2",
        "--filter-threshold=-1e9",
    ]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == method and summary["pairs"] == 10
    flipped = [json.loads(x)["id"] for x in (out / "flipped.jsonl").read_text().splitlines()]
    assert len(flipped) == 2
    from r3m.lm.baselines import REGISTRY

    if REGISTRY[method].writes_deltas:
        assert len((out / "delta.jsonl").read_text().splitlines()) == 10
    if method == "filter":
        assert summary["kept"] == 10
    assert (out / "config.json").exists() or list(out.glob("*.safetensors"))
    assert not (out / "training_args.bin").exists()  # a pickle: removed, as r3m's own file
    recorded = json.loads((out / MANIFEST).read_text())["files"]
    assert {p.name for p in out.iterdir()} - {MANIFEST} <= set(recorded)


@pytest.mark.hostile
def test_a_full_disk_while_the_weights_are_written_is_one_line(
    tiny_policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 28 KiB tmpfs: the run's small files fit, safetensors' write of the weights does
    not; its own error type becomes one line naming the folder, exit 1."""
    import subprocess

    from r3m.cli import main

    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=28k", "tmpfs", str(disk)],
                             capture_output=True, text=True)  # fmt: skip
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {mounted.stderr.strip()}")
    try:
        data = tmp_path / "prefs.jsonl"
        row = {"prompt": "the answer is", "chosen": " good kind", "rejected": " bad rude"}
        data.write_text((json.dumps(row) + "\n") * 8)
        args = ["lm", "dpo", "--model", str(tiny_policy), "--data", str(data), "--out",
                str(disk / "run"), "--epochs", "1"]  # fmt: skip
        capsys.readouterr()
        assert main(args) == 1
        printed = capsys.readouterr().err  # beside the libraries' progress bars
        err = [x for x in printed.splitlines() if x.startswith("r3m")]
        assert err == [f"r3m: error: {disk / 'run'}: No space left on device"], err
        assert "Traceback" not in printed
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_lm_dpo_bad_input_exit_2(tiny_policy: Path, tmp_path: Path) -> None:
    from r3m.cli import main

    base = ["lm", "dpo", "--model", str(tiny_policy), "--out", str(tmp_path / "o")]
    assert main([*base, "--data", str(tmp_path / "missing.jsonl")]) == 2
    data = tmp_path / "d.jsonl"
    data.write_text('{"prompt": "p", "chosen": "c", "rejected": "r"}\n')
    assert main([*base, "--data", str(data), "--inject-flips", "0.5"]) == 2
    assert main([*base, "--data", str(data), "--inject-noise", "irrational:p=1/2"]) == 2
    assert main([*base, "--data", str(data), "--inject-noise", "flip:eps=0.1",
                 "--inject-flips", "0.1"]) == 2  # fmt: skip
    assert not (tmp_path / "o").exists()
    assert main([*base, "--data", str(data), "--lam", "1.5"]) == 2
    from r3m.runs import claim_locked

    _, held = claim_locked(tmp_path / "o", "lm-dpo", "DPO run")  # another run writes it
    with held:
        before = sorted(p.name for p in (tmp_path / "o").iterdir())
        assert main([*base, "--data", str(data)]) == 2
        assert sorted(p.name for p in (tmp_path / "o").iterdir()) == before


def test_lora_adapters(tiny_policy: Path, tmp_path: Path) -> None:
    pytest.importorskip("peft")
    from r3m.lm.baselines import DPOSettings, train_dpo

    rows = [
        {"id": i, "prompt": "the answer is", "chosen": " good", "rejected": " bad"}
        for i in range(8)
    ]
    summary = train_dpo("r3m", tiny_policy, rows, tmp_path, DPOSettings(lr=1e-3, lora=True))
    assert summary["settings"]["lora"] is True
    config = json.loads((tmp_path / "adapter_config.json").read_text())
    assert config["r"] == 64 and config["lora_alpha"] == 16


def test_sft_then_dpo_from_it(tiny_policy: Path, tmp_path: Path) -> None:
    from r3m.cli import main

    data = tmp_path / "prefs.jsonl"
    data.write_text(
        "".join(
            json.dumps(
                {
                    "id": i,
                    "prompt": "the answer is",
                    "chosen": " good kind",
                    "rejected": " bad rude",
                }
            )
            + "\n"
            for i in range(8)
        )
    )
    sft = tmp_path / "sft"
    assert (
        main(
            [
                "lm",
                "sft",
                "--model",
                str(tiny_policy),
                "--data",
                str(data),
                "--out",
                str(sft),
                "--lr",
                "1e-3",
            ]
        )
        == 0
    )
    assert list(sft.glob("*.safetensors")) and (sft / "tokenizer.json").exists()
    out = tmp_path / "dpo"
    assert (
        main(
            [
                "lm",
                "dpo",
                "--model",
                str(sft),
                "--data",
                str(data),
                "--out",
                str(out),
                "--lr",
                "1e-3",
            ]
        )
        == 0
    )
    assert (out / "delta.jsonl").exists()


def test_lora_top_layers_and_precomputed_reference(tiny_policy: Path, tmp_path: Path) -> None:
    pytest.importorskip("peft")
    from r3m.lm.baselines import DPOSettings, train_dpo

    rows = [
        {"id": i, "prompt": "the answer is", "chosen": " good", "rejected": " bad"}
        for i in range(8)
    ]
    settings = DPOSettings(lr=1e-3, lora=True, lora_top_layers=1, precompute_ref=True)
    summary = train_dpo("r3m", tiny_policy, rows, tmp_path, settings)
    config = json.loads((tmp_path / "adapter_config.json").read_text())
    assert config["layers_to_transform"] == [0]  # the tiny model's one layer is its top
    assert summary["steps"] == 1 and summary["world_size"] == 1
    assert len((tmp_path / "delta.jsonl").read_text().splitlines()) == 8
    with pytest.raises(ValueError, match="lora_top_layers"):
        DPOSettings(lora_top_layers=-1)


def test_train_writes_every_pairs_delta_by_the_users_row_through_truncation(
    tiny_policy: Path, tmp_path: Path
) -> None:
    """No extra call: ``train()`` writes ``delta.jsonl``. Without an ``id`` column a pair is
    named by its row in the data set the user passed, although TRL drops the rows whose
    prompt fills ``max_length``; string ids are read back by ``read_delta_file``."""
    from datasets import Dataset
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from r3m.lm.deltas import read_delta_file
    from r3m.lm.dpo import R3MDPOConfig, R3MDPOTrainer

    long_prompt = " ".join(["the answer is"] * 10)  # 30 tokens: fills max_length 16
    rows = [{"prompt": long_prompt if i % 3 == 0 else "the answer is",
             "chosen": "very good", "rejected": "very bad"} for i in range(12)]  # fmt: skip

    def train(data: Dataset, out: Path) -> list[dict[str, object]]:
        args = R3MDPOConfig(output_dir=str(out), per_device_train_batch_size=4, max_steps=1,
                            max_length=16, report_to=[], save_strategy="no",
                            use_cpu=True)  # fmt: skip
        model = AutoModelForCausalLM.from_pretrained(tiny_policy)
        tokenizer = AutoTokenizer.from_pretrained(tiny_policy)
        trainer = R3MDPOTrainer(model=model, args=args, train_dataset=data,
                                processing_class=tokenizer)  # fmt: skip
        trainer.train()
        return read_delta_file(out / "delta.jsonl")

    kept = [i for i in range(12) if i % 3]  # TRL drops rows 0, 3, 6, 9
    written = train(Dataset.from_list(rows), tmp_path / "a")
    assert [r["id"] for r in written] == kept
    named = [{**r, "id": f"pair-{i}"} for i, r in enumerate(rows)]
    written = train(Dataset.from_list(named), tmp_path / "b")
    assert [r["id"] for r in written] == [f"pair-{i}" for i in kept]
    with pytest.raises(InputError, match=r"no pair left to train on.*max_length \(16\)"):
        train(Dataset.from_list([r for i, r in enumerate(rows) if i % 3 == 0]), tmp_path / "c")


@pytest.mark.parametrize("kind", ["parquet", "save_to_disk", "data folder"])
def test_lm_commands_read_hub_format_data(
    kind: str, tiny_policy: Path, tiny_reward_model: Path, tmp_path: Path
) -> None:
    """``r3m lm dpo``, ``lm sft`` and ``lm reward`` take Parquet, a saved data set and a
    folder of data files, with string ids, as they take JSONL."""
    from datasets import Dataset

    from r3m.cli import main

    rows = [{"id": f"p{i}", "prompt": "the answer is", "chosen": " good kind", "rejected":
             " bad rude", "source": "team"} for i in range(8)]  # fmt: skip
    ds = Dataset.from_list(rows)
    if kind == "parquet":
        ds.to_parquet(str(tmp_path / "prefs.parquet"))
        data = tmp_path / "prefs.parquet"
    elif kind == "save_to_disk":
        ds.save_to_disk(str(tmp_path / "saved"))
        data = tmp_path / "saved"
    else:
        (tmp_path / "repo").mkdir()
        ds.to_json(str(tmp_path / "repo" / "train.jsonl"))
        data = tmp_path / "repo"
    common = ["--data", str(data), "--epochs", "1"]
    assert main(["lm", "dpo", "--model", str(tiny_policy), "--out", str(tmp_path / "dpo"),
                 *common]) == 0  # fmt: skip
    deltas = [json.loads(x) for x in (tmp_path / "dpo" / "delta.jsonl").read_text().splitlines()]
    assert sorted(r["id"] for r in deltas) == sorted(r["id"] for r in rows)
    assert main(["lm", "sft", "--model", str(tiny_policy), "--out", str(tmp_path / "sft"),
                 *common]) == 0  # fmt: skip
    assert main(["lm", "reward", "--model", str(tiny_reward_model), "--out",
                 str(tmp_path / "rm"), *common]) == 0  # fmt: skip


@pytest.mark.hostile
def test_lm_agreement_reads_a_fresh_lm_dpo_run(tiny_policy: Path, tmp_path: Path) -> None:
    """The model saved into an ``lm dpo`` run writes its own config.json; the run's config is
    run.json, so ``lm agreement --run`` finds its data."""
    pytest.importorskip("vaderSentiment")
    from r3m.cli import main

    data = tmp_path / "prefs.jsonl"
    row = {"prompt": "the answer is", "chosen": " good kind", "rejected": " bad rude"}
    data.write_text((json.dumps(row) + "\n") * 6)
    run = tmp_path / "run"
    assert main(["lm", "dpo", "--model", str(tiny_policy), "--data", str(data), "--out",
                 str(run), "--epochs", "1"]) == 0  # fmt: skip
    assert json.loads((run / "run.json").read_text())["data"] == str(data)
    assert "vocab_size" in json.loads((run / "config.json").read_text())  # the model's
    assert main(["lm", "agreement", "--run", str(run), "--judge", "vader", "--out",
                 str(tmp_path / "agree")]) == 0  # fmt: skip
    agreement = json.loads((tmp_path / "agree" / "agreement.json").read_text())
    assert agreement["pairs_delta_pos"] + agreement["pairs_delta_zero"] == 6
