"""The CLI in-process, config <-> argparse, run folders and atomic writes."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from r3m.bandit.config import BanditConfig
from r3m.cli import main
from r3m.config import add_config_arguments, config_from_args, field_docs
from r3m.runs import RunDir, atomic_write_text, read_metrics


def test_help_is_instant_and_lists_commands() -> None:
    start = time.perf_counter()
    result = subprocess.run(
        [sys.executable, "-m", "r3m", "--help"], capture_output=True, text=True, check=True
    )
    assert time.perf_counter() - start < 5
    assert "bandit" in result.stdout and "data" in result.stdout
    assert result.stdout.startswith("usage: r3m ")
    # neither --help nor --version nor data check nor a torch-free command's --help imports torch
    probe = (
        "import sys\n"
        "from r3m.cli import main\n"
        "for argv in (['--help'], ['--version'], ['data', 'check', '--help'],\n"
        "             ['control', 'train', '--help'], ['bandit', '--help'],\n"
        "             ['bench', '--help'], ['audit', '--help'], ['sweep', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print('torch' in sys.modules)\n"
    )
    found = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert found.returncode == 0, found.stderr
    assert found.stdout.strip().splitlines()[-1] == "False"


def test_the_listed_commands_are_those_the_modules_add() -> None:
    """``r3m --help`` lists each command from its module's COMMANDS without building its
    parser: the listing must equal the full parser's, name for name and help for help."""
    from r3m.cli import build_parser

    full, listed = build_parser(), build_parser(commands=())
    assert listed.format_help() == full.format_help()
    one = build_parser(commands=("report",))
    assert one.format_help() == full.format_help()
    args = one.parse_args(["report", "somewhere"])
    assert args.sweep_dir == Path("somewhere") and callable(args.handler)


def test_bandit_cli_writes_run_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = main(
        [
            "bandit",
            "--sizes",
            "100",
            "200",
            "--seeds",
            "1",
            "--lams",
            "0.5",
            "0.9",
            "--theorem-max-n",
            "100",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "| n | s | clean MLE | CE |" in printed
    config = json.loads((out / "config.json").read_text())
    assert config["_type"] == "BanditConfig" and config["sizes"] == [100, 200]
    results = json.loads((out / "results.json").read_text())
    assert len(results["summary"]["cells"]) == 10
    assert (out / "results.csv").read_text().startswith("n,s_level,s,")
    assert (out / "rates.png").stat().st_size > 1000
    assert len(read_metrics(out / "metrics.jsonl")) == len(results["rows"])
    assert not list(out.glob(".*tmp"))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["bandit", "--lams", "0.5", "1.5"], "lam must lie in the open interval (0, 1)"),
        (["bandit", "--levels", "n^3"], "unknown outlier level 'n^3'"),
        (["data", "check", "/nonexistent/file.jsonl"], "cannot read"),
    ],
)
def test_bad_input_exits_2_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main([*argv, *(["--out", str(tmp_path / "x")] if argv[0] == "bandit" else [])]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and err.startswith("r3m: error:")
    assert not (tmp_path / "x").exists()  # nothing written before validation


def test_data_check_reports_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"prompt": "a", "chosen": "b", "rejected": "c"}\n{"prompt": "a"}\n')
    assert main(["data", "check", str(bad)]) == 2
    assert f"{bad}:2: missing field 'chosen'" in capsys.readouterr().err
    good = tmp_path / "good.jsonl"
    good.write_text('{"prompt": "a", "chosen": "b", "rejected": "c"}\n')
    assert main(["data", "check", str(good)]) == 0
    assert "1 preference pairs" in capsys.readouterr().out


def test_argparse_errors_exit_2() -> None:
    with pytest.raises(SystemExit) as info:
        main(["bandit", "--seeds", "many"])
    assert info.value.code == 2


def test_config_cli_round_trip_uses_field_docstrings() -> None:
    docs = field_docs(BanditConfig)
    assert docs["magnitude"].startswith("C, the size")
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, BanditConfig)
    assert "C, the size" in parser.format_help()
    args = parser.parse_args(
        ["--sizes", "10", "20", "--outlier-mode", "adversarial", "--no-theorem"]
    )
    config = config_from_args(BanditConfig, args)
    assert config.sizes == (10, 20) and config.outlier_mode == "adversarial"
    assert config.theorem is False
    assert config_from_args(BanditConfig, parser.parse_args([])) == BanditConfig()


def test_plot_loss_shape(tmp_path: Path) -> None:
    assert main(["plot", "--loss-shape", str(tmp_path / "loss.png")]) == 0
    assert (tmp_path / "loss.png").stat().st_size > 1000


def test_run_dir_and_atomic_writes(tmp_path: Path) -> None:
    run = RunDir(tmp_path / "r")
    run.save_config(BanditConfig(seeds=1))
    run.log({"step": 1, "value": float("nan")})
    run.log({"step": 2, "value": 0.5})
    with open(run.metrics_path, "a") as handle:
        handle.write('{"step": 3, "val')  # torn line of a killed writer
    assert [r["step"] for r in run.metrics()] == [1, 2]
    assert run.metrics()[0]["value"] is None
    target = tmp_path / "a.txt"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "r"]


def test_internal_errors_are_not_reported_as_bad_input(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Only r3m's InputError means bad input (exit 2, one line); a ValueError, KeyError or
    an unexpected OSError from inside is a bug and propagates with its traceback. Ctrl-C is
    one line and exit 130, SIGTERM one line and exit 143."""
    import errno

    import r3m.cli
    from r3m.errors import InputError

    def boom(error: BaseException) -> None:
        def load(*args: object, **kwargs: object) -> None:
            raise error

        monkeypatch.setattr(r3m.cli, "load_pairs", load)

    for error in (ValueError("internal"), KeyError("data"), OSError(errno.EIO, "I/O error")):
        boom(error)
        with pytest.raises(type(error)):
            main(["data", "check", "x.jsonl"])
    boom(InputError("x.jsonl:3: bad"))
    assert main(["data", "check", "x.jsonl"]) == 2
    assert capsys.readouterr().err == "r3m: error: x.jsonl:3: bad\n"
    boom(OSError(errno.ENOSPC, "No space left on device", "out/a.json"))
    assert main(["data", "check", "x.jsonl"]) == 1
    assert capsys.readouterr().err == "r3m: error: out/a.json: No space left on device\n"
    boom(KeyboardInterrupt())
    assert main(["data", "check", "x.jsonl"]) == 130
    err = capsys.readouterr().err
    assert err.startswith("r3m: interrupted (") and err.count("\n") == 1

    def killed(*args: object, **kwargs: object) -> None:  # kill PID while the command runs
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(10)

    monkeypatch.setattr(r3m.cli, "load_pairs", killed)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["data", "check", "x.jsonl"]) == 143
    err = capsys.readouterr().err
    assert err.startswith("r3m: terminated (") and err.count("\n") == 1
    assert signal.getsignal(signal.SIGTERM) is before, "the command's handler outlived it"


def test_quiet_turns_progress_off_here_and_in_workers(monkeypatch: pytest.MonkeyPatch) -> None:
    from r3m import console

    monkeypatch.delenv(console.QUIET_ENV, raising=False)
    assert console.show_progress(True) and not console.show_progress(False)
    monkeypatch.setattr(console.os, "environ", dict(console.os.environ))  # undone after
    console.set_quiet()
    assert not console.show_progress(True)
    assert console.os.environ[console.QUIET_ENV] == "1"  # inherited by worker processes
    assert console.os.environ["HF_DATASETS_DISABLE_PROGRESS_BARS"] == "1"


def _leaf_commands() -> list[tuple[str, ...]]:
    import argparse

    from r3m.cli import build_parser

    def walk(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> list[tuple[str, ...]]:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            return [path]
        return [
            leaf for a in subs for n, child in a.choices.items() for leaf in walk(child, (*path, n))
        ]

    return walk(build_parser(), ())


@pytest.mark.parametrize("command", _leaf_commands(), ids=" ".join)
def test_every_help_renders_and_ends_with_an_example_that_parses(
    command: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    import shlex

    from r3m.cli import EXAMPLES, build_parser

    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "%%" not in text and "%(" not in text, text
    example = EXAMPLES[" ".join(command)]
    assert f"example: {example}" in " ".join(text.split()), text
    words = shlex.split(example)
    assert words[0] == "r3m" and tuple(words[1 : 1 + len(command)]) == command
    build_parser(commands=(command[0],)).parse_args(words[1:])  # exits 2 if it does not parse
