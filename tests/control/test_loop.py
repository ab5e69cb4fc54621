"""The control loop end to end on Pendulum-v1 with a tiny budget: determinism, resume after
kill -9, the oracle, reward quality, the CLI, normalized returns and figures."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from r3m.cli import main
from r3m.control.config import ControlConfig, PPOConfig, noise_name_and_rate, resolve_preset
from r3m.control.loop import ControlRun, train_control
from r3m.control.report import ControlRunData, format_table, load_runs, summarize_groups
from r3m.errors import InputError
from r3m.runs import MANIFEST, digest_bytes, read_metrics, read_timing

TINY = {
    "env_id": "Pendulum-v1",
    "timesteps": 4096,
    "rollouts_per_stage": 2,
    "eval_every": 1024,
    "eval_episodes": 2,
    "eval_envs": 2,
    "initial_pairs": 50,
    "pairs_per_stage": 50,
    "progress": False,
    "tensorboard": False,
}
TINY_PPO = PPOConfig(n_envs=2, n_steps=256)
TINY_ARGS = [
    "--env-id", "Pendulum-v1", "--timesteps", "4096", "--rollouts-per-stage", "2",
    "--eval-every", "1024", "--eval-episodes", "2", "--eval-envs", "2",
    "--initial-pairs", "50", "--pairs-per-stage", "50", "--ppo-n-envs", "2",
    "--ppo-n-steps", "256", "--no-progress", "--no-tensorboard",
]  # fmt: skip


def tiny(**overrides: object) -> ControlConfig:
    return ControlConfig(**{**TINY, "ppo": TINY_PPO, **overrides})  # type: ignore[arg-type]


def test_same_seed_same_metrics(tmp_path: Path) -> None:
    train_control(tiny(), tmp_path / "a")
    train_control(tiny(), tmp_path / "b")
    a = (tmp_path / "a" / "metrics.jsonl").read_text()
    assert a == (tmp_path / "b" / "metrics.jsonl").read_text()
    train_control(tiny(seed=1), tmp_path / "c")
    assert a != (tmp_path / "c" / "metrics.jsonl").read_text()


def test_run_leaves_nothing_in_the_temp_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SB3's learn() at verbose 0 makes an empty SB3-<date> folder in the temp dir unless
    the model has its own logger; a run calls learn() once a stage."""
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    train_control(tiny(), tmp_path / "run")
    assert sorted(p.name for p in temp.iterdir() if p.name.startswith("SB3-")) == []


def test_a_constant_learned_reward_is_said_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every held-out segment given the same learned return (the correlation undefined) at
    every stage: one line on stderr naming the stage and the weight decay, null in the rows."""
    import r3m.control.loop as loop

    monkeypatch.setattr(loop, "pearson", lambda a, b: np.array([np.nan]))
    train_control(tiny(), tmp_path / "run")
    lines = [line for line in capsys.readouterr().err.splitlines() if "constant" in line]
    assert len(lines) == 1
    assert "learned reward is constant at stage 0" in lines[0]
    assert "--reward-weight-decay, now 0.03" in lines[0]
    stages = [r for r in read_metrics(tmp_path / "run" / "metrics.jsonl") if r["kind"] == "stage"]
    assert [r["test_correlation"] for r in stages] == [None] * 5


def test_load_reward_and_policy_give_what_the_run_learned(tmp_path: Path) -> None:
    """A finished run folder's reward and policy, rebuilt from its checkpoint, compute what
    the run's own objects compute; the reward plugs into LearnedRewardWrapper."""
    import gymnasium as gym

    from r3m.control import LearnedRewardWrapper, load_policy, load_reward
    from r3m.errors import InputError

    run = ControlRun(tiny(), tmp_path / "run")
    run.run()
    features = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)  # 3 obs + 1 action
    reward = load_reward(tmp_path / "run")
    np.testing.assert_array_equal(reward(features), run.reward(features))
    assert (reward.shift, reward.scale) == (run.reward.shift, run.reward.scale)
    observations = features[:, :3]
    policy = load_policy(tmp_path / "run")
    np.testing.assert_array_equal(
        policy.predict(observations, deterministic=True)[0],
        run.model.predict(observations, deterministic=True)[0],
    )
    env = LearnedRewardWrapper(gym.make("Pendulum-v1"), reward)
    env.reset(seed=0)
    _, learned, *_, info = env.step(env.action_space.sample())
    assert np.isfinite(learned) and "true_reward" in info
    train_control(tiny(oracle=True, timesteps=1024), tmp_path / "oracle")
    with pytest.raises(InputError, match="oracle run"):
        load_reward(tmp_path / "oracle")
    load_policy(tmp_path / "oracle")
    with pytest.raises(InputError, match=r"config\.json"):
        load_reward(tmp_path)


def test_a_run_folder_has_one_writer_at_a_time(tmp_path: Path) -> None:
    """A second run of the same folder, while one holds it, is refused with the holder
    named and nothing written or removed (not even the first's temporary files, which a
    claim clears once it holds the lock); once the first ends, --resume goes on."""
    from r3m.errors import InputError
    from r3m.runs import TEMP_PREFIX

    first = ControlRun(tiny(), tmp_path / "run")
    (tmp_path / "run" / f"{TEMP_PREFIX}stages.csv").write_text("an atomic write in flight")
    files = sorted(p.name for p in (tmp_path / "run").iterdir())
    with pytest.raises(InputError, match=r"\(pid \d+\) is already writing this control run"):
        ControlRun(tiny(), tmp_path / "run", resume=True)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == files
    first.run()
    with pytest.raises(InputError, match="already holds a run"):
        ControlRun(tiny(), tmp_path / "run")  # refused, and the lock released with it
    ControlRun(tiny(), tmp_path / "run", resume=True).run()


def test_run_folder_contents_and_protocol(tmp_path: Path) -> None:
    summary = train_control(tiny(), tmp_path)
    rows = read_metrics(tmp_path / "metrics.jsonl")
    evals = [r for r in rows if r["kind"] == "eval"]
    stages = [r for r in rows if r["kind"] == "stage"]
    assert [r["timesteps"] for r in evals] == [0, 1024, 2048, 3072, 4096]
    assert all(len(r["returns"]) == 2 for r in evals)
    assert [r["stage"] for r in stages] == [0, 1, 2, 3, 4]
    assert [r["pairs"] for r in stages] == [50, 100, 150, 200, 250]
    for row in stages:
        assert 0 <= row["sparsity"] <= 1
        assert {"corrupted_among_delta_pos", "corrupted_among_delta_zero"} <= set(row)
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["_type"] == "ControlConfig" and config["ppo"]["n_steps"] == 256
    assert (tmp_path / "evals.csv").read_text().startswith("timesteps,return_mean")
    assert (tmp_path / "checkpoints" / "latest.json").exists()
    assert summary["pairs"] == 250 and summary["method"] == "r3m"


def test_learned_reward_tracks_true_reward(tmp_path: Path) -> None:
    """After the loop, r_hat correlates with the true reward on fresh random-policy steps
    far better than the same network did at initialization."""
    import gymnasium as gym

    from r3m.control.wrapper import step_features

    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    steps, true = [], []
    for _ in range(1000):
        action = rng.uniform(-2, 2, size=(1,)).astype(np.float32)
        steps.append(step_features(obs[None], action[None])[0])
        obs, reward, terminated, truncated, _ = env.step(action)
        true.append(reward)
        if terminated or truncated:
            obs, _ = env.reset()
    features = np.stack(steps)
    run = ControlRun(
        tiny(timesteps=2048, noise="rational", initial_pairs=300, pairs_per_stage=300),
        tmp_path,
    )
    before = abs(np.corrcoef(run.reward.raw(features), true)[0, 1])
    run.run()
    after = np.corrcoef(run.reward.raw(features), true)[0, 1]
    assert after > 0.8 and after > before + 0.3, (before, after)
    last = [r for r in read_metrics(tmp_path / "metrics.jsonl") if r["kind"] == "stage"][-1]
    assert last["test_correlation"] > 0.7 and last["test_accuracy"] > 0.8


def test_oracle_trains_on_true_reward(tmp_path: Path) -> None:
    run = ControlRun(tiny(oracle=True), tmp_path)
    assert run.wrapped.reward_fn is None
    obs = run.wrapped.reset()
    _, reward, _, infos = run.wrapped.step(np.zeros((2, 1), dtype=np.float32))
    assert obs.shape == (2, 3)
    np.testing.assert_allclose(reward, [i["true_reward"] for i in infos], rtol=1e-6)
    summary = run.run()
    assert summary["method"] == "oracle" and summary["pairs"] == 0
    stages = [r for r in read_metrics(tmp_path / "metrics.jsonl") if r["kind"] == "stage"]
    assert "sparsity" not in stages[0]


def test_resume_after_kill_9_equals_uninterrupted(tmp_path: Path) -> None:
    """kill -9 a CLI run after its second checkpoint, resume it, compare every metric."""
    assert main(["control", "train", *TINY_ARGS, "--out", str(tmp_path / "whole")]) == 0
    killed = tmp_path / "killed"
    command = [sys.executable, "-m", "r3m.cli", "control", "train", *TINY_ARGS]
    process = subprocess.Popen([*command, "--out", str(killed)], stderr=subprocess.DEVNULL)
    latest = killed / "checkpoints" / "latest.json"
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None:
        if latest.exists() and json.loads(latest.read_text())["stage"] >= 1:
            break
        time.sleep(0.02)
    time.sleep(0.3)  # let it run on past the checkpoint, into the next stage
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert process.returncode == -signal.SIGKILL, "run finished before it could be killed"
    assert main(["control", "train", *TINY_ARGS, "--out", str(killed), "--resume"]) == 0
    whole = (tmp_path / "whole" / "metrics.jsonl").read_text()
    assert whole == (killed / "metrics.jsonl").read_text()
    assert (tmp_path / "whole" / "summary.json").read_text() == (
        killed / "summary.json"
    ).read_text()
    # the time of both processes is summed; the results above do not depend on it
    whole_time, killed_time = read_timing(tmp_path / "whole"), read_timing(killed)
    assert whole_time is not None and killed_time is not None
    assert (whole_time.processes, killed_time.processes) == (1, 2)
    assert killed_time.counted_from_start and killed_time.cpu_seconds > 0


def test_resume_extends_budget_and_refuses_other_options(tmp_path: Path) -> None:
    train_control(tiny(timesteps=2048), tmp_path / "short")
    train_control(tiny(timesteps=4096), tmp_path / "short", resume=True)
    train_control(tiny(timesteps=4096), tmp_path / "long")
    assert (tmp_path / "short" / "metrics.jsonl").read_text() == (
        tmp_path / "long" / "metrics.jsonl"
    ).read_text()
    with pytest.raises(ValueError, match="differs from this command in"):
        ControlRun(tiny(lam=0.3), tmp_path / "short", resume=True)
    with pytest.raises(ValueError, match="already holds a run"):
        ControlRun(tiny(), tmp_path / "short")


def test_a_saved_config_is_compared_field_by_field_on_resume(tmp_path: Path) -> None:
    """A resume compares every field of the saved config.json with the command's, in both
    directions: a field missing from the saved config is a difference (there is no
    migration of older configs in the code), and so is one the command does not know."""
    import json

    train_control(tiny(timesteps=2048, lam=0.7), tmp_path / "run")
    config = tmp_path / "run" / "config.json"
    manifest = tmp_path / "run" / MANIFEST
    saved = json.loads(config.read_text())
    for change, differs in ((lambda d: d.pop("lam_share"), "lam_share"),
                            (lambda d: d.update(gamma=0.9), "gamma")):  # fmt: skip
        edited = dict(saved)
        change(edited)
        config.write_text(json.dumps(edited))
        recorded = json.loads(manifest.read_text())  # as if r3m had written it
        recorded["digests"]["config.json"] = [digest_bytes(config.read_bytes())]
        manifest.write_text(json.dumps(recorded))
        with pytest.raises(InputError, match=rf"differs from this command in \['{differs}'\]"):
            ControlRun(tiny(timesteps=4096, lam=0.7), tmp_path / "run", resume=True)
    config.write_text(json.dumps(saved))
    recorded["digests"]["config.json"] = [digest_bytes(config.read_bytes())]
    manifest.write_text(json.dumps(recorded))
    with pytest.raises(InputError, match=r"differs from this command in \['lam'\]"):
        ControlRun(tiny(timesteps=4096), tmp_path / "run", resume=True)  # lam unset: other run
    ControlRun(tiny(timesteps=4096, lam=0.7), tmp_path / "run", resume=True)  # the same run


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env-id", "CartPole-v1"], "Discrete action space"),
        (["--env-id", "NoSuchEnv-v0"], "unknown environment"),
        (["--noise", "stochastic:beta=1"], "unknown parameter"),
        (["--timesteps", "0"], "timesteps must be a positive integer"),
        (["--lam", "1.0"], "lam must lie in the open interval"),
        (["--preset", "paper", "--noise", "stochastic:tau=5"], "no paper preset"),
    ],
)
def test_cli_bad_input_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    assert main(["control", "train", *TINY_ARGS, *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("r3m: error:") and message in err[0]
    assert not (tmp_path / "metrics.jsonl").exists()


def test_paper_preset_resolves_the_table_row() -> None:
    config = resolve_preset(
        ControlConfig(env_id="HalfCheetahBulletEnv-v0", noise="myopic:gamma=0.5", preset="paper")
    )
    assert (config.reward_epochs, config.reward_batch_size, config.reward_lr, config.lam) == (
        3,
        32,
        0.01,
        0.5,
    )
    assert config.segment_steps == 16
    assert ControlConfig(noise="irrational:p=1/2").segment_steps == 1
    assert noise_name_and_rate("irrational:p=1/3") == pytest.approx(("irrational", 1 / 3))


def _fake_run(method: str, seed: int, returns: list[float], noise: str = "n") -> ControlRunData:
    config = {"env_id": "E", "oracle": method == "oracle", "loss": method, "noise": noise}
    stage = {"sparsity": 0.1, "corrupted_among_delta_pos": 0.8, "corrupted_among_delta_zero": 0.2}
    return ControlRunData(
        path=Path("."),
        config={**config, "seed": seed},
        timesteps=np.arange(len(returns)) * 10,
        returns=np.asarray(returns, float),
        stages=[stage],
    )


def test_normalized_return_hand_computed() -> None:
    runs = [
        _fake_run("oracle", 0, [0.0, 100.0, 200.0]),  # mean 100, final 200
        _fake_run("oracle", 1, [0.0, 200.0, 400.0]),  # mean 200, final 400
        _fake_run("r3m", 0, [0.0, 150.0, 300.0]),  # mean 150 -> 150/150 = 1.0; final 300/300
        _fake_run("r3m", 1, [0.0, 75.0, 150.0]),  # mean 75 -> 0.5; final 150/300 = 0.5
    ]
    groups = {g.method: g for g in summarize_groups(runs)}
    assert groups["r3m"].normalized == pytest.approx([1.0, 0.5])
    assert groups["r3m"].normalized_final == pytest.approx([1.0, 0.5])
    assert groups["oracle"].normalized == pytest.approx([100 / 150, 200 / 150])
    table = format_table(list(groups.values()))
    assert "| E | n | r3m | 2 | 20 | 0.75 ± 0.25 | 0.75 ± 0.25 | 0.75 ± 0.25 |" in table


def test_plot_reads_run_folders(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    train_control(tiny(timesteps=1024, loss="ce"), tmp_path / "runs" / "ce")
    train_control(tiny(timesteps=1024), tmp_path / "runs" / "r3m")
    train_control(tiny(timesteps=1024, oracle=True), tmp_path / "runs" / "oracle")
    assert len(load_runs([tmp_path / "runs"])) == 3
    assert main(["plot", str(tmp_path / "runs"), "--out", str(tmp_path / "fig")]) == 0
    out = capsys.readouterr().out
    assert "| Pendulum-v1 | stochastic:tau=1.0 | r3m | 1 | 1024 |" in out
    assert (tmp_path / "fig" / "table.md").exists()
    assert len(list((tmp_path / "fig").glob("*.png"))) == 1
    assert main(["plot", str(tmp_path / "nothing")]) == 2


def test_demo_prints_the_paired_table_and_the_flags_and_draws_one_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The demo's pipeline on a tiny budget (a synthetic pool, 3 seeds, tiny PPO): not its
    numbers, which the full budget gives (BENCHMARKS.md, README)."""
    from r3m.bench.config import BenchConfig
    from r3m.demo import DEMO, PAIRED, demo_configs, run_demo

    assert DEMO.env_id == "HalfCheetah-v5" and DEMO.timesteps == 200_000
    assert DEMO.lam is None and DEMO.lam_share is None  # R^3M at its default
    assert PAIRED.seeds >= 10 and PAIRED.pools == ("Hopper-v5",)
    assert set(demo_configs()) == {"oracle", "r3m"}
    paired = BenchConfig(pools=("linear",), noises=("flip:eps=0.3",), seeds=3,
                         train_pairs=200, val_pairs=50, test_pairs=200,
                         weight_decays=(3e-3,), epochs=(10,))  # fmt: skip
    written = run_demo(tmp_path, base=tiny(timesteps=1024), workers=2, paired_config=paired)
    out = capsys.readouterr().out
    assert "| R^3M (default) |" in out and "| Dr. DPO |" in out and "of 3 |" in out
    assert "precision (flagged pairs that were corrupted)" in out and "recall" in out
    for method in ("oracle", "r3m"):
        assert f"| {method} | 1 | 1024 |" in out
    assert [p.name for p in written] == ["demo.png", "table.md"]
    rows = (tmp_path / "paired" / "results.jsonl").read_text().splitlines()
    assert len(rows) == 9  # 3 seeds x CE, R^3M, Dr. DPO


def test_tensorboard_scalars_written(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    train_control(tiny(timesteps=1024, tensorboard=True), tmp_path)
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))


def test_lam_auto_sets_lam_each_stage_and_resumes_exactly(tmp_path: Path) -> None:
    config = tiny(lam="auto", noise="flip:0.2", initial_pairs=200, pairs_per_stage=200)
    train_control(config, tmp_path / "whole")
    stages = [r for r in read_metrics(tmp_path / "whole" / "metrics.jsonl") if r["kind"] == "stage"]
    assert stages[0]["lam"] is None  # the first fit is CE
    for row in stages[1:]:
        assert 0 < row["lam"] < 1 and 0 <= row["corruption_estimate"] <= 0.5
    train_control(dataclasses.replace(config, timesteps=2048), tmp_path / "part")
    train_control(config, tmp_path / "part", resume=True)
    assert (tmp_path / "part" / "metrics.jsonl").read_text() == (
        tmp_path / "whole" / "metrics.jsonl"
    ).read_text()
    assert (
        main(["control", "train", *TINY_ARGS, "--lam", "auto", "--out", str(tmp_path / "c")]) == 0
    )
    assert json.loads((tmp_path / "c" / "config.json").read_text())["lam"] == "auto"


def test_demo_twice_with_resume_reuses_the_runs(tmp_path: Path) -> None:
    from r3m.bench.config import BenchConfig
    from r3m.demo import run_demo

    paired = BenchConfig(pools=("linear",), noises=("flip:eps=0.3",), seeds=2,
                         train_pairs=100, val_pairs=50, test_pairs=100,
                         weight_decays=(3e-3,), epochs=(10,))  # fmt: skip
    run_demo(tmp_path, base=tiny(timesteps=512), workers=1, resume=True, paired_config=paired)
    before = (tmp_path / "r3m" / "metrics.jsonl").read_text()
    run_demo(tmp_path, base=tiny(timesteps=512), workers=1, resume=True, paired_config=paired)
    assert (tmp_path / "r3m" / "metrics.jsonl").read_text() == before


def _lam_forms() -> list[tuple[str, str]]:
    from r3m.losses import available_losses

    return [(loss, form) for loss in available_losses() for form in ("raw", "share", "auto")]


@pytest.mark.parametrize(("loss", "form"), _lam_forms())
def test_every_loss_and_lambda_form_trains_as_it_says_or_is_refused(loss: str, form: str) -> None:
    """Each registry loss x each form of R^3M's lambda: the reward trainer gets the loss the
    config names, or the config is refused with one line (``lam auto`` with ``r3mm`` once
    trained silently at lam 0.5). Losses that take no lam ignore it, so one grid can list
    them beside CE (``configured_loss``)."""
    from r3m.errors import InputError
    from r3m.losses import loss_info

    value = {"raw": {"lam": 0.3}, "share": {"lam_share": 0.3}, "auto": {"lam": "auto"}}[form]
    info = loss_info(loss)
    takes_lam = info.param == "lam"
    refused = (form == "auto" and loss != "r3m") or (
        form == "share" and takes_lam and info.share_form is None
    )
    if refused:
        with pytest.raises(InputError, match=r"lam auto is R\^3M's|takes lam, not lam_share"):
            tiny(loss=loss, **value)
        return
    built = tiny(loss=loss, **value).reward_config().pair_loss
    if form == "raw" and takes_lam:
        assert (built.name, built.param) == (loss, 0.3)
    elif form == "share" and takes_lam:  # the scale-free form: the batch quantile
        assert (built.name, built.param) == (info.share_form, 0.3)
    elif form == "auto":  # the loop refits R^3M at its estimate each stage (first fit: CE)
        assert built.name == "r3m"
    else:
        assert built.name == loss and built.param == info.default
