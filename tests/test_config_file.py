"""``--config FILE`` on the commands that start a run: a YAML mapping or a run's own
config.json gives the defaults, flags on the command line override them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tests.control.test_loop import TINY_ARGS

from r3m.cli import _command_in, build_parser, main
from r3m.config import apply_config_file


def _parsed(argv: list[str]) -> object:
    parser = build_parser(commands=(_command_in(argv),))
    return apply_config_file(parser, argv, parser.parse_args(argv))


def test_a_control_run_replays_from_its_config_json(tmp_path: Path) -> None:
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["control", "train", *TINY_ARGS, "--lam", "0.3", "--out", str(first)]) == 0
    saved = first / "config.json"
    assert main(["control", "train", "--config", str(saved), "--out", str(second)]) == 0
    assert (second / "config.json").read_bytes() == saved.read_bytes()
    assert (second / "metrics.jsonl").read_bytes() == (first / "metrics.jsonl").read_bytes()


def test_flags_on_the_command_line_override_the_file(tmp_path: Path) -> None:
    spec = tmp_path / "run.yaml"
    spec.write_text("lam: 0.3\nseed: 4\nppo:\n  n_steps: 128\n  hidden: [8, 8]\n")
    args = _parsed(["control", "train", "--config", str(spec), "--lam", "0.2", "--out", "x"])
    assert (args.lam, args.seed, args.ppo_n_steps, args.ppo_hidden) == (0.2, 4, 128, [8, 8])
    # a flag given at its default value still wins over the file
    args = _parsed(["control", "train", "--config", str(spec), "--seed", "0", "--out", "x"])
    assert (args.lam, args.seed) == (0.3, 0)
    # without --config nothing changes
    assert _parsed(["control", "train", "--out", "x"]).lam is None


def test_an_lm_dpo_run_json_maps_to_its_flags(tmp_path: Path) -> None:
    from r3m.lm.baselines import DPOSettings
    from r3m.lm.training import LMRunConfig
    from r3m.runs import config_to_dict

    config = LMRunConfig(model="m", data="d", method="ipo", inject_flips=0.25,
                         settings=DPOSettings(lr=1e-3, beta=0.5))  # fmt: skip
    saved = tmp_path / "run.json"
    saved.write_text(json.dumps(config_to_dict(config)))
    # --model and --data are required flags, given here by the file
    args = _parsed(["lm", "dpo", "--config", str(saved), "--out", "x", "--beta", "0.1"])
    assert (args.model, args.data, args.method, args.inject_flips) == (
        Path("m"), Path("d"), "ipo", 0.25)  # fmt: skip
    assert (args.lr, args.beta) == (1e-3, 0.1)


def test_a_bandit_run_replays_from_its_config_json(tmp_path: Path) -> None:
    first, second = tmp_path / "first", tmp_path / "second"
    quick = ["bandit", "--quick", "--seeds", "2", "--no-progress"]
    assert main([*quick, "--out", str(first)]) == 0
    saved = first / "config.json"
    assert main(["bandit", "--config", str(saved), "--no-progress", "--out", str(second)]) == 0
    assert (second / "config.json").read_bytes() == saved.read_bytes()
    assert (second / "results.json").read_bytes() == (first / "results.json").read_bytes()


@pytest.mark.hostile
@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "cannot read it"),
        ("- 1\n- 2\n", "must hold a mapping of config fields"),
        ("lam: [unclosed\n", "not YAML or JSON"),
        ("lam: 0.3\nlam: 0.4\n", "duplicate key 'lam'"),
        ("bogus: 1\n", "unknown field 'bogus'; valid: env_id"),
        ("ppo:\n  bogus: 1\n", "unknown field 'ppo.bogus'"),
        ("oracle: true\n", "oracle is True; this command runs oracle False"),
        ("lam: 1.5\n", "lam must lie in the open interval (0, 1)"),
        ("timesteps: many\n", "timesteps 'many' is not an integer"),
        ("lam: x\n", "lam 'x' is not a valid value"),
        ("timesteps: 0\n", "timesteps must be a positive integer"),
        ("\xff\n", "cannot read it"),
        ("lam: 0.3\n" + "#" * (1 << 20), "a config file holds at most 1048576"),
    ],
)
def test_a_bad_config_file_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str | None, message: str
) -> None:
    spec = tmp_path / "run.yaml"
    if text is not None:
        spec.write_bytes(text.encode("latin-1"))
    out = tmp_path / "out"
    assert main(["control", "train", "--config", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("r3m: error:"), err
    assert message in err[0], err[0]
    assert not out.exists()


@pytest.mark.hostile
@pytest.mark.parametrize("kind", ["fifo", "folder", "dev-zero"])
def test_a_config_that_is_not_a_regular_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    import os

    spec = tmp_path / "spec"
    if kind == "fifo":
        os.mkfifo(spec)  # reading it would wait for a writer forever
    elif kind == "folder":
        spec.mkdir()
    else:
        spec = Path("/dev/zero")  # reading it would never end
    out = tmp_path / "out"
    assert main(["control", "train", "--config", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("r3m: error: --config"), err
    assert not out.exists()
