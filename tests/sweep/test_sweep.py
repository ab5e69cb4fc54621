"""Sweeps: grid expansion and keys, local and Ray engines, failures, kill-and-restart
equality, the selection rule and the report."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from r3m.cli import main
from r3m.control.report import ControlRunData
from r3m.sweep.grid import SweepRun, SweepSpecError, expand, load_spec, run_key
from r3m.sweep.report import select
from r3m.sweep.runner import run_sweep

BASE = {
    "env_id": "Pendulum-v1",
    "timesteps": 1024,
    "rollouts_per_stage": 1,
    "eval_every": 512,
    "eval_episodes": 2,
    "eval_envs": 2,
    "initial_pairs": 50,
    "pairs_per_stage": 50,
    "tensorboard": False,
    "ppo": {"n_envs": 2, "n_steps": 256},
}
TINY = {
    "name": "tiny",
    "retries": 1,
    "base": BASE,
    "grids": [
        {"loss": "ce", "reward_lr": [0.005, 0.001], "seed": [0, 1]},
        {"loss": "r3m", "lam": [0.5, 0.7], "seed": [0, 1]},
        {"oracle": True, "seed": [0, 1]},
    ],
}


def _metrics(folder: Path) -> dict[str, str]:
    return {p.parent.name: p.read_text() for p in sorted(folder.glob("runs/*/metrics.jsonl"))}


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


@pytest.fixture(scope="module")
def finished(spec_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "tiny"
    args = ["sweep", str(spec_file), "--out", str(out), "--workers", "2", "--no-progress"]
    assert main(args) == 0
    return out


def test_expansion_counts_dedupes_and_keys() -> None:
    spec = expand(TINY)
    assert len(spec.runs) == 10
    ce = expand({"grids": [{"loss": "ce", "lam": [0.3, 0.5, 0.7]}]})
    assert len(ce.runs) == 1, "CE ignores lam, so it must not multiply over it"
    oracle = expand(
        {"grids": [{"oracle": True, "lam": [0.3, 0.7], "noise": ["flip:0.1", "rational"]}]}
    )
    assert len(oracle.runs) == 1
    again = expand(TINY)
    assert [r.key for r in spec.runs] == [r.key for r in again.runs]
    assert len({r.key for r in spec.runs}) == 10
    assert run_key(spec.runs[0].config) == spec.runs[0].key


def test_presets_expand_to_the_papers_grid() -> None:
    robotics = load_spec("presets/paper-robotics.yaml")
    # HalfCheetah and Ant: 9 noise settings x (9 CE + 81 R^3M) x 10 seeds; Hopper: lr fixed
    assert len(robotics.runs) == 2 * 9 * 90 * 10 + 9 * 30 * 10 + 30
    chosen = load_spec("paper-chosen")
    assert len(chosen.runs) == 3 * 9 * 2 * 10 + 30
    assert len(load_spec("reduced").runs) == 10


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"grids": [{"learning_rate": [1]}]}, "grids[0]: unknown field(s) learning_rate; valid:"),
        ({"grids": [{"lam": [0.5, 1.5]}]}, "grids[0]: lam must lie in the open interval"),
        ({"grids": [{"seed": []}]}, "grids[0]: field 'seed' has no values"),
        ({"grid": []}, "needs 'grids'"),
        ({"grids": [{"noise": "nope:1"}]}, "unknown noise model 'nope'"),
    ],
)
def test_bad_specs_name_the_place(spec: dict[str, object], message: str) -> None:
    with pytest.raises(SweepSpecError, match=None) as info:
        expand(spec, "f.yaml")
    assert str(info.value).startswith("f.yaml") and message in str(info.value)


def test_cli_bad_sweep_file_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("grids:\n  - {nope: 1}\n")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("r3m: error:") and "unknown field(s) nope" in err
    assert not (tmp_path / "out").exists()
    assert main(["sweep", str(tmp_path / "missing.yaml")]) == 2


def test_local_sweep_finishes_and_rerun_skips(finished: Path, spec_file: Path) -> None:
    status = json.loads((finished / "sweep.json").read_text())
    assert len(status["runs"]) == 10
    assert all(r["status"] == "finished" for r in status["runs"])
    before = _metrics(finished)
    start = time.time()
    rows = run_sweep(load_spec(spec_file), finished, workers=2, progress=False)
    assert all(r["attempts"] == 0 for r in rows if "attempts" in r)
    assert time.time() - start < 5
    assert _metrics(finished) == before


def test_failing_run_is_retried_reported_and_does_not_stop_the_sweep(tmp_path: Path) -> None:
    with pytest.raises(SweepSpecError, match="unknown environment 'NoSuchEnv-v0'"):
        expand({"base": BASE, "grids": [{"env_id": ["NoSuchEnv-v0", "Pendulum-v1"]}]})
    good = expand({"retries": 2, "base": BASE, "grids": [{"env_id": ["Pendulum-v1"]}]})
    # a run that only fails when it runs (the loader refuses unknown ids, so build it here)
    broken = dataclasses.replace(good.runs[0].config, env_id="NoSuchEnv-v0")
    spec = dataclasses.replace(good, runs=(SweepRun(run_key(broken), broken), *good.runs))
    rows = {r["config"]["env_id"]: r for r in run_sweep(spec, tmp_path, workers=2, progress=False)}
    assert rows["NoSuchEnv-v0"]["status"] == "failed"
    assert rows["NoSuchEnv-v0"]["attempts"] == 3
    assert "unknown environment" in rows["NoSuchEnv-v0"]["error"]
    assert rows["Pendulum-v1"]["status"] == "finished"


def test_killed_sweep_restarted_ends_equal(finished: Path, spec_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "r3m.cli", "sweep", str(spec_file), "--out", str(out),
               "--workers", "1", "--no-progress"]  # fmt: skip
    process = subprocess.Popen(command, start_new_session=True, stderr=subprocess.DEVNULL)
    deadline = time.time() + 180
    while time.time() < deadline and process.poll() is None:
        done = list(out.glob("runs/*/summary.json"))
        started = list(out.glob("runs/*/checkpoints/latest.json"))
        if done and len(started) > len(done):
            break
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert len(list(out.glob("runs/*/summary.json"))) < 10, "sweep finished before the kill"
    assert main(["sweep", str(spec_file), "--out", str(out), "--workers", "2",
                 "--no-progress"]) == 0  # fmt: skip
    assert _metrics(out) == _metrics(finished)


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


@pytest.mark.parametrize(
    ("signum", "group", "code"),
    [(signal.SIGINT, True, 130), (signal.SIGTERM, False, 143)],
    ids=["ctrl-c to the group", "kill PID"],
)
def test_a_stopped_sweep_stops_at_once_and_continues(
    finished: Path, spec_file: Path, tmp_path: Path, signum: int, group: bool, code: int
) -> None:
    """Ctrl-C reaches the whole process group; ``kill PID`` (SIGTERM) only the main process.
    Either way the sweep cancels the queued runs, terminates its workers, says in one line
    how far it got, and exits 128 + the signal; nothing is left running, and the same
    command finishes the grid with the uninterrupted sweep's results."""
    out = tmp_path / "interrupted"
    command = [sys.executable, "-m", "r3m.cli", "sweep", str(spec_file), "--out", str(out),
               "--workers", "2", "--no-progress"]  # fmt: skip
    process = subprocess.Popen(
        command,
        start_new_session=True,
        stderr=subprocess.PIPE,
        text=True,
        # a test runner started in the background by a non-interactive shell passes SIGINT
        # on ignored; a terminal's sweep has it at its default, as here
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 180
    while time.time() < deadline and process.poll() is None:
        if list(out.glob("runs/*/checkpoints/latest.json")):
            break
        time.sleep(0.05)
    if group:
        os.killpg(process.pid, signum)
    else:
        os.kill(process.pid, signum)
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == code, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tiny: stopped, "), stderr
    assert f"/10 runs finished -> {out}; the same command continues" in lines[0]
    finished_before = len(list(out.glob("runs/*/summary.json")))
    assert finished_before < 10, "sweep finished before the interrupt"
    before = _snapshot(out)
    time.sleep(2)
    assert _snapshot(out) == before, "a worker kept writing after the sweep stopped"
    assert main(["sweep", str(spec_file), "--out", str(out), "--workers", "2",
                 "--no-progress"]) == 0  # fmt: skip
    assert _metrics(out) == _metrics(finished)


def test_ray_engine_same_results(finished: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    spec = expand({**TINY, "grids": [{"loss": "r3m", "lam": 0.5, "seed": [0, 1]}]})
    rows = run_sweep(spec, tmp_path, workers=2, use_ray=True, progress=False)
    assert all(r["status"] == "finished" for r in rows)
    reference = _metrics(finished)
    for key, text in _metrics(tmp_path).items():
        assert text == reference[key]


def _run(method: str, seed: int, returns: list[float], **config: object) -> ControlRunData:
    full = {"env_id": "E", "oracle": method == "oracle", "loss": method, "noise": "n",
            "seed": seed, "lam": 0.5, "reward_lr": 0.01, "reward_epochs": 5,
            "reward_batch_size": 64, **config}  # fmt: skip
    return ControlRunData(Path("."), full, np.arange(len(returns)), np.asarray(returns, float), [])


def test_selection_rule_hand_computed() -> None:
    runs = [
        _run("oracle", 0, [100, 100]),
        _run("oracle", 1, [300, 300]),  # oracle average over evals and seeds: 200
        # lr 0.01: seed averages 50 and 150 -> score 100; lr 0.001: 120 and 100 -> 110 (wins)
        _run("ce", 0, [0, 100], reward_lr=0.01),
        _run("ce", 1, [100, 200], reward_lr=0.01),
        _run("ce", 0, [120, 120], reward_lr=0.001),
        _run("ce", 1, [80, 120], reward_lr=0.001),
        # R^3M: lam 0.7 (score 180) beats lam 0.3 (score 150)
        _run("r3m", 0, [150, 150], lam=0.3),
        _run("r3m", 0, [160, 200], lam=0.7),
    ]
    selections, oracles = select(runs)
    chosen = {s.method: s for s in selections}
    assert len(oracles) == 2
    assert chosen["ce"].hyperparameters["reward_lr"] == 0.001 and chosen["ce"].score == 110
    assert chosen["ce"].candidates == 2 and [r.seed for r in chosen["ce"].runs] == [0, 1]
    assert "lam" not in chosen["ce"].hyperparameters
    assert chosen["r3m"].hyperparameters["lam"] == 0.7 and chosen["r3m"].score == 180


def test_paired_section_hand_computed() -> None:
    from r3m.control.report import summarize_groups
    from r3m.sweep.report import _paired, _paired_cells

    runs = [
        _run("oracle", 0, [0, 200]),
        _run("oracle", 1, [0, 200]),  # oracle: mean 100, gain over t=0 100
        _run("ce", 0, [0, 100]), _run("ce", 1, [0, 60]), _run("ce", 2, [0, 80]),
        _run("r3m", 0, [0, 140]), _run("r3m", 1, [0, 80]),  # seed 2 missing: not paired
    ]  # fmt: skip
    groups = {(g.env_id, g.noise, g.method): g for g in summarize_groups(runs)}
    text = _paired(_paired_cells(groups))
    # normalized: R^3M 0.70, 0.40 vs CE 0.50, 0.30 -> differences 0.20, 0.10: mean 0.15,
    # 95% interval 0.15 +- t(0.975, 1) * 0.05 = 0.15 +- 0.635
    assert "| E | n | 2 | +0.150 [-0.485, +0.785] | 2/2 | +0.150 [-0.485, +0.785] | 2/2 |" in text
    assert _paired(_paired_cells({k: v for k, v in groups.items() if k[2] != "ce"})) == ""


def test_per_seed_and_paired_csv_hand_computed() -> None:
    from r3m.control.report import summarize_groups
    from r3m.sweep.report import SEED_COLUMNS, _paired_cells, _paired_csv, _seeds_csv

    def run(method: str, seed: int, returns: list[float]) -> ControlRunData:
        data = _run(method, seed, returns, noise="stochastic:tau=2")
        return dataclasses.replace(data, path=Path(f"{method}{seed}"))

    runs = [
        run("oracle", 0, [0, 200]), run("oracle", 1, [0, 200]),  # oracle mean 100
        run("ce", 0, [0, 100]), run("ce", 1, [0, 60]),
        run("r3m", 0, [0, 140]), run("r3m", 1, [0, 80]),
    ]  # fmt: skip
    groups = {(g.env_id, g.noise, g.method): g for g in summarize_groups(runs)}
    rows = _seeds_csv(groups, runs).splitlines()
    assert rows[0] == SEED_COLUMNS and len(rows) == 7
    # the oracle has no noise; R^3M seed 1: mean 40, final 80, 40/100, 80/200, gain 40/100
    assert rows[1] == "E,,,oracle,0,oracle0,100,200,1,1,1,,"
    assert rows[3] == "E,stochastic,2,ce,0,ce0,50,100,0.5,0.5,0.5,,"
    assert rows[6] == "E,stochastic,2,r3m,1,r3m1,40,80,0.4,0.4,0.4,,"
    # R^3M - CE: 0.70 - 0.50 and 0.40 - 0.30 -> mean 0.15, 0.15 +- 12.706 * 0.05
    paired_rows = _paired_csv(_paired_cells(groups)).splitlines()
    assert paired_rows[0] == "task,noise,rate,measure,mean,low,high,ahead,seeds"
    assert paired_rows[1] == "E,stochastic,2,normalized,0.15,-0.48531,0.78531,2,2"
    assert paired_rows[2].startswith("E,stochastic,2,normalized_offset,0.15,")


def test_constant_reward_stages_hand_computed() -> None:
    from r3m.sweep.report import _constant_rewards, _constant_share

    def stages(*correlations: float | None) -> list[dict[str, object]]:
        return [{"stage": i, "test_correlation": c} for i, c in enumerate(correlations)]

    nan = float("nan")
    assert _constant_share(stages(0.5, None, nan, 0.2)) == 0.5
    assert _constant_share(stages(0.5, 0.1)) == 0.0 and _constant_share([]) == 0.0
    runs = [
        dataclasses.replace(_run("ce", 0, [0, 1]), stages=stages(0.5, None, None, None)),
        dataclasses.replace(_run("ce", 1, [0, 1]), stages=stages(0.5, None, 0.3, 0.3)),
        dataclasses.replace(_run("ce", 2, [0, 1]), stages=stages(0.5, 0.4, 0.3, 0.3)),
        dataclasses.replace(_run("r3m", 0, [0, 1]), stages=stages(0.5, 0.4, 0.3, 0.3)),
        dataclasses.replace(_run("oracle", 0, [0, 1]), stages=stages(None, None)),
    ]
    text = _constant_rewards(runs)
    # CE: seeds 0 and 1 have 3 and 1 of 4 stages constant -> median 50%, [25%, 75%]
    assert "E n CE: 2 of 3 runs, 50% [25%, 75%] of their stages." in text
    assert "R^3M" not in text and "oracle" not in text
    assert _constant_rewards(runs[2:]) == ""


def test_report_writes_the_table(finished: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(finished)]) == 0
    table = (finished / "report" / "table.md").read_text()
    assert "| Pendulum-v1 | CE |" in table and "| Pendulum-v1 | R^3M |" in table
    csv = (finished / "report" / "table.csv").read_text().splitlines()
    assert csv[0].startswith("task,noise,rate,method,seeds,normalized_mean")
    assert len(csv) == 3
    seeds = (finished / "report" / "seeds.csv").read_text().splitlines()
    # the runs of the selected settings: two seeds each of the oracle, CE and R^3M
    methods = sorted(row.split(",")[3] for row in seeds[1:])
    assert methods == ["ce", "ce", "oracle", "oracle", "r3m", "r3m"]
    assert (finished / "report" / "paired.csv").read_text().count("\n") == 3
    assert list((finished / "report" / "figures").glob("*.png"))
    assert (finished / "report" / "figures" / "paired.png").read_bytes()[:4] == b"\x89PNG"
    assert "Compute of the finished runs" in table and "| Pendulum-v1 | 10 | " in table
    assert "Missing from the sums" not in table


def test_dry_run_counts_and_estimates(
    spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sweep", str(spec_file), "--dry-run", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "tiny: 10 runs (0 finished" in out and "CPU-hours" in out
    assert "Pendulum-v1:" in out and "PPO steps/s" in out
    assert not list(tmp_path.iterdir())


def test_dry_run_sums_the_recorded_time(
    spec_file: Path, finished: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sweep", str(spec_file), "--dry-run", "--out", str(finished)]) == 0
    out = capsys.readouterr().out
    assert "tiny: 10 runs (10 finished" in out
    assert "10 of the finished runs recorded" in out and "(their timing.json)" in out


def test_dry_run_counts_unfinished_runs_at_their_twins_median(
    spec_file: Path, finished: Path, tmp_path: Path
) -> None:
    """A run whose twins (task, method, budget) finished with a full timing.json costs their
    median CPU time; the speed model (a PPO measurement) is not needed then."""
    import shutil
    import statistics

    from r3m.runs import read_timing
    from r3m.sweep.runner import estimate_cost

    copy = tmp_path / "sweep"
    shutil.copytree(finished, copy)
    spec = load_spec(str(spec_file))
    ce = [r for r in spec.runs if r.config.loss == "ce" and not r.config.oracle]
    oracle = [r for r in spec.runs if r.config.oracle]
    for run in (ce[0], oracle[0]):
        (copy / "runs" / run.key / "summary.json").unlink()

    def cpu(runs: list[SweepRun]) -> list[float]:
        timings = [read_timing(copy / "runs" / r.key) for r in runs]
        return [t.cpu_seconds for t in timings if t is not None]

    cost = estimate_cost(spec, copy)
    assert cost["finished"] == 8 and cost["runs_from_twins"] == 2
    assert cost["runs_from_speeds"] == 0 and cost["speeds"] == {}
    expected = statistics.median(cpu(ce[1:])) + statistics.median(cpu(oracle[1:]))
    assert cost["twin_cpu_hours"] == pytest.approx(expected / 3600, rel=1e-12)
    assert cost["cpu_hours"] == cost["twin_cpu_hours"]
    assert cost["timed_runs"] == 8


def test_each_invocation_is_logged_and_the_report_sums_its_wall_time(
    spec_file: Path, finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    from r3m.sweep.runner import INVOCATIONS, read_invocations

    copy = tmp_path / "sweep"
    shutil.copytree(finished, copy)
    # the fixture's own invocation first (other tests may have rerun it since)
    rows = [json.loads(line) for line in (copy / INVOCATIONS).read_text().splitlines()]
    assert [r["kind"] for r in rows[:12]] == ["start"] + ["run"] * 10 + ["end"]
    assert rows[0]["workers"] == 2 and rows[0]["finished"] == 0 and rows[0]["runs"] == 10
    assert all(r["status"] == "finished" for r in rows[1:11]) and rows[11]["finished"] == 10
    before = len(rows)
    assert main(["sweep", str(spec_file), "--out", str(copy), "--no-progress"]) == 0
    again = [json.loads(line) for line in (copy / INVOCATIONS).read_text().splitlines()]
    assert [r["kind"] for r in again[before:]] == ["start", "end"]
    assert again[before]["finished"] == 10
    first, *_, last = read_invocations(copy)
    assert (first.finished, first.ended, last.finished, last.ended) == (10, True, 0, True)
    capsys.readouterr()
    assert main(["report", str(copy)]) == 0
    assert "invocations of r3m sweep" in (copy / "report" / "table.md").read_text()


def test_invocation_log_hand_computed(tmp_path: Path) -> None:
    from r3m.sweep.report import _wall_time
    from r3m.sweep.runner import INVOCATIONS, read_invocations

    (tmp_path / INVOCATIONS).write_text(
        '{"kind": "start", "time": "2026-12-17T06:00:00+00:00", "workers": 2}\n'
        '{"kind": "run", "time": "2026-12-17T06:30:00+00:00", "status": "finished"}\n'
        '{"kind": "run", "time": "2026-12-17T07:00:00+00:00", "status": "failed"}\n'
        '{"kind": "end", "time": "2026-12-17T07:30:00+00:00", "finished": 9}\n'
        '{"kind": "start", "time": "2026-12-17T08:00:00+00:00", "workers": 2}\n'
        '{"kind": "run", "time": "2026-12-17T09:00:00+00:00", "status": "finished"}\n'
        '{"kind": "run", "time": "2026-12-17T09:'  # killed mid-write, then a new invocation
        '\n{"kind": "start", "time": "2026-12-18T00:00:00+00:00", "workers": 1}\n'
    )
    one, two, three = read_invocations(tmp_path)
    assert (one.hours, one.finished, one.ended) == (1.5, 1, True)
    assert (two.hours, two.finished, two.ended) == (1.0, 1, False)
    assert (three.hours, three.finished) == (0.0, 0)
    assert _wall_time([one, two, three], finished=5) == (
        "\nWall time of the sweep (invocations.jsonl): 2.5 h in 3 invocations of r3m sweep "
        "(1/2 workers), each from its start to its last row; 2 of the 5 finished runs finished "
        "in them, the other 3 before the log began or outside it; 2 without an end row "
        "(killed or still running), counted to its last row.\n"
    )
    assert read_invocations(tmp_path / "nowhere") == [] and _wall_time([], 3) == ""


def test_a_sweep_folder_being_run_is_refused(
    spec_file: Path, finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    from r3m.runs import lock_folder

    copy = tmp_path / "sweep"
    shutil.copytree(finished, copy)
    before = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    held = lock_folder(copy, "sweep")
    capsys.readouterr()
    assert main(["sweep", str(spec_file), "--out", str(copy), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "writing this sweep" in err[0]
    after = {p: p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    assert after == {**before, copy / ".r3m-lock": after[copy / ".r3m-lock"]}
    held.close()


def test_run_sweep_refuses_a_foreign_folder(spec_file: Path, tmp_path: Path) -> None:
    """The Python API claims its folder as the CLI does: someone else's folder is refused,
    and with ``overwrite`` a name it would replace still is; nothing is written."""
    from r3m.errors import InputError

    spec = load_spec(spec_file)
    mine = tmp_path / "mine"
    (mine / "runs").mkdir(parents=True)
    (mine / "notes.txt").write_text("a user's file")
    with pytest.raises(InputError, match="r3m did not write"):
        run_sweep(spec, mine, workers=1, progress=False)
    with pytest.raises(InputError, match="would replace runs"):
        run_sweep(spec, mine, workers=1, progress=False, overwrite=True)
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt", "runs"]


def test_a_run_key_hashes_every_field_but_the_display_ones() -> None:
    from r3m.config import DISPLAY_ONLY
    from r3m.lm.baselines import DPOSettings
    from r3m.lm.training import LMRunConfig
    from r3m.runs import to_jsonable

    # every field counts, at its default too: a field added to a config changes the keys, and
    # test_committed_sweeps_key_their_runs_as_the_code_does asks for the one-time migration
    config = LMRunConfig(model="m", data="d", method="dpo", inject_flips=0.25,
                         settings=DPOSettings(lr=1e-3))  # fmt: skip
    data = to_jsonable(config)
    for part in (data, data["settings"]):
        for name in DISPLAY_ONLY:
            part.pop(name, None)
    expected = hashlib.sha256(json.dumps(data, sort_keys=True).encode("utf-8")).hexdigest()
    assert run_key(config) == expected[:12]
    assert run_key(dataclasses.replace(config, inject_flips=0.3)) != run_key(config)
    watched = dataclasses.replace(config, settings=dataclasses.replace(config.settings, wandb=True))
    assert "wandb" in DISPLAY_ONLY and run_key(watched) == run_key(config)


def test_lm_pipeline_sweep(tiny_policy: Path, tmp_path: Path) -> None:
    pytest.importorskip("trl")
    data = tmp_path / "d.jsonl"
    data.write_text(
        "".join(
            json.dumps({"id": i, "prompt": "the answer is", "chosen": " good", "rejected": " bad"})
            + "\n"
            for i in range(8)
        )
    )
    spec = expand(
        {
            "pipeline": "lm",
            "base": {
                "model": str(tiny_policy),
                "data": str(data),
                "lr": 1e-3,
                "inject_flips": 0.25,
            },
            "grids": [{"method": "r3m", "lam": [0.3, 0.7]}, {"method": "dpo", "lam": [0.3, 0.7]}],
        }
    )
    assert len(spec.runs) == 3  # dpo ignores lam
    rows = run_sweep(spec, tmp_path / "sweep", workers=1, progress=False)
    assert all(r["status"] == "finished" for r in rows), rows
    for run in spec.runs:
        folder = tmp_path / "sweep" / "runs" / run.key
        assert (folder / "summary.json").exists() and (folder / "flipped.jsonl").exists()
    with pytest.raises(SweepSpecError, match="unknown field"):
        expand({"pipeline": "lm", "grids": [{"env_id": "x"}]})


def test_compute_section_sums_the_timing_records() -> None:
    from r3m.runs import Timing
    from r3m.sweep.report import _compute

    def timed(
        seed: int, minutes: float | None, env: str = "E", counted: bool = True
    ) -> ControlRunData:
        run = _run("ce", seed, [0, 1], env_id=env)
        timing = None if minutes is None else Timing(60 * minutes, 90 * minutes, 1, counted)
        return dataclasses.replace(run, timing=timing)

    runs = [
        timed(0, 30), timed(1, 10), timed(2, 20, counted=False),
        timed(3, None),  # finished before timing was recorded
        dataclasses.replace(timed(4, 500), finished=False),  # still running: left out
        timed(0, 6, env="F"),
    ]  # fmt: skip
    text = _compute(runs)
    # E: 60 CPU-minutes = 1.0 h over 3 runs, median 20 [10, 30]; wall 1.5 x -> 1.5 h
    assert "| E | 3 | 1.0 | 20.0 [10.0, 30.0] | 1.5 |" in text
    assert "| F | 1 | 0.1 | 6.0 [6.0, 6.0] | 0.1 |" in text
    assert "1 finished runs without a timing.json" in text
    assert "the time before the resume of 1 runs" in text
    # full records: E ce 30 and 10 min (median 20), F ce 6 -> 46 min; seeds 2-3 at 20 each
    assert (
        "Estimated CPU time of all 5 finished runs: about 1.4 CPU-hours, of which 0.8 recorded "
        "in full by 3 runs and about 0.7 for the 2 runs without a full record" in text
    )
    assert "not estimated" not in text
    orphan = dataclasses.replace(timed(5, None), config={**timed(5, None).config, "loss": "r3m"})
    assert "not estimated, no full record of their task, method and budget: E r3m (1 run)." in (
        _compute([*runs, orphan])
    )
    # a run at another budget is not its task and method's twin: named, not estimated
    longer = dataclasses.replace(
        timed(6, None), config={**timed(6, None).config, "timesteps": 10**6}
    )
    assert "E ce at 1,000,000 timesteps (1 run)." in _compute([*runs, longer])
    assert _compute([timed(0, None)]) == ""


def test_paired_figure_draws_cells_of_any_size(tmp_path: Path) -> None:
    from r3m.plots import plot_paired_cells
    from r3m.stats import paired

    cells = [
        ("none", paired([], [])),
        ("one pair", paired([1.0], [0.5])),
        ("ahead", paired([1.0, 1.2, 1.1], [0.5, 0.6, 0.55])),
        ("level", paired([1.0, 0.2, 0.6], [0.6, 0.6, 0.6])),
    ]
    path = plot_paired_cells(cells, tmp_path / "paired.png", "difference")
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_snapshot_copies_what_is_light_of_finished_runs(
    finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import importlib.util

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("snap", root / "scripts/sweep_snapshot.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.snapshot(finished, tmp_path / "copy") == 10
    run = sorted((tmp_path / "copy" / "runs").iterdir())[0]
    names = {p.name for p in run.iterdir()}
    assert {"config.json", "metrics.jsonl", "summary.json", "timing.json"} <= names
    assert "checkpoints" not in names and "tb" not in names
    copied = tmp_path / "copy" / "invocations.jsonl"
    assert copied.read_bytes() == (finished / "invocations.jsonl").read_bytes()
    # the copy is a sweep folder again: the dry run counts every run as finished
    copy = str(tmp_path / "copy")
    assert main(["sweep", str(finished / "spec.yaml"), "--dry-run", "--out", copy]) == 0
    assert "10 runs (10 finished" in capsys.readouterr().out


COMMITTED_SWEEPS = Path(__file__).resolve().parents[2] / "docs" / "results"


@pytest.mark.parametrize("folder", ["lam-e2e/sweep", "lm-default/sweep"])
def test_committed_sweeps_key_their_runs_as_the_code_does(folder: str) -> None:
    # Every committed run folder is a run of its spec under today's run_key: a change to the
    # keys (a config field added, a hashing rule) must migrate the committed folders once.
    sweep = COMMITTED_SWEEPS / folder
    keys = {run.key for run in load_spec(sweep / "spec.yaml").runs}
    present = {path.name for path in (sweep / "runs").iterdir()}
    assert present and present <= keys, sorted(present - keys)
    logged = {
        row["key"]
        for row in map(json.loads, (sweep / "invocations.jsonl").read_text("utf-8").splitlines())
        if "key" in row
    }
    assert logged <= keys, sorted(logged - keys)


def test_dry_run_of_an_lm_sweep_claims_no_cpu_hours(capsys: pytest.CaptureFixture[str]) -> None:
    """LM runs have no speed model: the dry run counts the unfinished ones as not estimated
    and prints no CPU-hours for them (it printed "about 0.0 CPU-hours for the rest")."""
    sweep = COMMITTED_SWEEPS / "lm-default" / "sweep"
    spec = load_spec(sweep / "spec.yaml")
    finished = sum((sweep / "runs" / r.key / "summary.json").exists() for r in spec.runs)
    assert main(["sweep", str(sweep / "spec.yaml"), "--dry-run", "--out", str(sweep)]) == 0
    head, *rest = capsys.readouterr().out.splitlines()
    assert head == f"lm-default: {len(spec.runs)} runs ({finished} finished in {sweep}):"
    left = len(spec.runs) - finished
    assert not left or rest[0] == f"  {left} LM or bench runs left: no speed model, not estimated"
