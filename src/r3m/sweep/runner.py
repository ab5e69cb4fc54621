"""Run a sweep on local worker processes or on a Ray cluster: one task function, two engines.

:func:`execute` is the whole life of one run and is what either engine calls: skip a run
whose ``summary.json`` exists, otherwise start it or resume it from its last checkpoint
(``ControlRun`` with ``resume=True`` does both), and retry a failure up to ``retries`` times,
each retry resuming from the last checkpoint. It never raises: a failed run is reported in
``sweep.json`` and the sweep goes on. r3m does not schedule; the engine does (a
``ProcessPoolExecutor`` locally, Ray tasks with ``num_cpus=1`` on a cluster, where the sweep
folder must be on a file system every node sees).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import secrets
import statistics
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from r3m.bench.cells import run_bench
from r3m.bench.config import BenchConfig
from r3m.console import show_progress
from r3m.control.config import ControlConfig
from r3m.errors import InputError
from r3m.lm.experiment import SentimentConfig, run_sentiment
from r3m.lm.training import train_lm_run  # restarts from the reference: no TRL checkpoints
from r3m.runs import (
    append_jsonl,
    atomic_write_json,
    atomic_write_text,
    claim_locked,
    config_to_dict,
    read_timing,
    record_output,
)
from r3m.sweep.grid import SweepSpec
from r3m.workers import run_in_processes, usable_cores

__all__ = ["cost_key", "estimate_cost", "execute", "run_sweep", "sweep_status"]

RUNS = "runs"
STATUS = "sweep.json"
INVOCATIONS = "invocations.jsonl"
"""The sweep folder's log of each ``r3m sweep`` that ran it: a start row (time, workers,
backend, runs finished before), a row per run as it ends and an end row, each appended and
flushed as it happens, so a killed invocation's log still ends at its last finished run."""


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


@dataclasses.dataclass(frozen=True)
class Invocation:
    """One ``r3m sweep`` of a sweep folder, as its invocations.jsonl rows tell it."""

    start: datetime.datetime
    """When it started."""
    last: datetime.datetime
    """Its last row: the end, or the last run it finished where it was killed."""
    workers: int
    """Parallel runs it used."""
    finished: int
    """Runs it finished."""
    ended: bool
    """Whether it wrote its end row (False: killed)."""

    @property
    def hours(self) -> float:
        """Wall time from its start to its last row."""
        return (self.last - self.start).total_seconds() / 3600


def read_invocations(out: Path) -> list[Invocation]:
    """The invocations logged in ``out/invocations.jsonl`` (none where it does not exist);
    a line torn by a killed writer is skipped."""
    path = out / INVOCATIONS
    if not path.exists():
        return []
    found: list[dict[str, Any]] = []
    for line in path.read_text("utf-8").splitlines():
        try:
            row = json.loads(line)
            time = datetime.datetime.fromisoformat(row["time"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        if row.get("kind") == "start":
            found.append({"start": time, "last": time, "workers": int(row.get("workers", 1)),
                          "finished": 0, "ended": False})  # fmt: skip
        elif found:
            found[-1]["last"] = time
            found[-1]["finished"] += row.get("kind") == "run" and row.get("status") == "finished"
            found[-1]["ended"] = row.get("kind") == "end"
    return [Invocation(**item) for item in found]


def _train(config: Any, path: Path) -> None:
    if isinstance(config, ControlConfig):
        from r3m.control.loop import train_control  # lazy: gymnasium

        train_control(config, path, resume=True)
    elif isinstance(config, BenchConfig):  # resumes cell by cell; summary.json when done
        run_bench(config, path)
    else:
        if isinstance(config, SentimentConfig):  # data shared: the sweep's data/ beside runs/
            run_sentiment(config, path, path.parent.parent / "data")
            return

        train_lm_run(config, path)


def execute(config: Any, folder: str, retries: int) -> dict[str, Any]:
    """Finish one run in ``folder``; returns ``{"status", "attempts", "error"}``."""
    path = Path(folder)
    if (path / "summary.json").exists():
        return {"status": "finished", "attempts": 0, "error": None}
    error = None
    for attempt in range(1, retries + 2):
        try:
            _train(config, path)
            return {"status": "finished", "attempts": attempt, "error": None}
        except Exception as err:  # a failing run must never stop the sweep
            error = f"{type(err).__name__}: {err}"
            (path / "errors.log").parent.mkdir(parents=True, exist_ok=True)
            with open(path / "errors.log", "a", encoding="utf-8") as handle:
                handle.write(f"attempt {attempt}:\n{traceback.format_exc()}\n")
    return {"status": "failed", "attempts": retries + 1, "error": error}


def sweep_status(spec: SweepSpec, out: Path) -> list[dict[str, Any]]:
    """One row per run: key, config, and status from the run folder."""
    rows = []
    for run in spec.runs:
        folder = out / RUNS / run.key
        status = (
            "finished"
            if (folder / "summary.json").exists()
            else "interrupted"
            if (folder / "checkpoints").exists()
            else "pending"
        )
        rows.append({"key": run.key, "status": status, "config": config_to_dict(run.config)})
    return rows


def _local(
    tasks: list[tuple[str, ControlConfig, str]], workers: int, retries: int
) -> Iterator[tuple[str, dict[str, Any]]]:
    """Runs in ``workers`` local processes (:func:`r3m.workers.run_in_processes`): on Ctrl-C
    the queued runs are cancelled and the workers terminated, and a run in progress resumes
    from its last checkpoint next time."""
    calls = [(config, folder, retries) for _, config, folder in tasks]
    for index, result in run_in_processes(execute, calls, workers):
        yield tasks[index][0], result


INFRASTRUCTURE_RETRIES = 20
"""How many times Ray reschedules a run whose worker process or node died (a system failure:
a preempted node, an OOM kill). Ray never retries a run's own exception, and :func:`execute`
catches those anyway and counts them against the sweep's ``retries``."""


def _on_node(config: Any, folder: str, retries: int, board: Any) -> dict[str, Any]:
    """A Ray task: tell the board which node runs it, then :func:`execute` (resuming from the
    run's last checkpoint when Ray reschedules it after a lost node)."""
    import ray  # lazy: ray

    node = ray.get_runtime_context().get_node_id()
    board.started.remote(folder, node)
    return {**execute(config, folder, retries), "node": node}


class _Board:
    """Which node runs which run (a Ray actor, updated by the tasks as they start)."""

    def __init__(self) -> None:
        self.running: dict[str, str] = {}

    def started(self, folder: str, node: str) -> None:
        self.running[folder] = node

    def snapshot(self) -> dict[str, str]:
        return dict(self.running)


def _visible_here(folder: str, token: str) -> str | None:
    """On a node: None where the sweep folder's probe file holds ``token``, else the node's
    address (a node that does not see the driver's folder)."""
    import ray  # lazy: ray

    probe = Path(folder) / RUNS / f".r3m-probe-{token}"
    try:
        if probe.read_text("utf-8") == token:
            return None
    except OSError:
        pass
    return str(ray.util.get_node_ip_address())  # type: ignore[no-untyped-call]


def _check_shared_folder(ray: Any, out: Path) -> None:
    """Refuse a sweep folder that some alive node cannot see (results written there would be
    lost to the driver): every node reads a probe file the driver writes.

    Raises:
        InputError: naming the nodes and what to do.
    """

    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy  # lazy: ray

    token = secrets.token_hex(8)
    probe = out / RUNS / f".r3m-probe-{token}"
    probe.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(probe, token)
    try:
        check = ray.remote(num_cpus=0)(_visible_here)
        refs = [
            check.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], False))
            .remote(str(out), token)
            for n in ray.nodes() if n["Alive"]
        ]  # fmt: skip
        blind = [address for address in ray.get(refs) if address is not None]
    finally:
        probe.unlink(missing_ok=True)  # r3m's own probe
    if blind:
        raise InputError(
            f"{out}: the sweep folder is not visible on node(s) {', '.join(sorted(blind))}; "
            "put it on storage every node mounts at the same path (NFS, a mounted bucket)"
        )


def _say(line: str) -> None:
    """One line on stderr, above the progress bar (tqdm.write keeps the bar whole)."""

    tqdm.write(f"r3m sweep: {line}", file=sys.stderr)


def _ray(
    tasks: list[tuple[str, ControlConfig, str]],
    workers: int,
    retries: int,
    address: str | None,
    out: Path,
    progress: bool = True,
) -> Iterator[tuple[str, dict[str, Any]]]:
    """Runs as Ray tasks (one CPU each). A run whose node is lost is rescheduled on a
    surviving node and resumes from its last checkpoint (:data:`INFRASTRUCTURE_RETRIES`);
    each lost node is one line on stderr; progress per node after every finished run."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray: pip install 'r3m-rlhf[sweep]'") from None
    from ray.exceptions import RayError  # lazy: ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy  # lazy: ray

    started_here = not ray.is_initialized()
    if started_here:
        if address is None:
            # "local": a new instance of its own, never another Ray cluster on this machine
            ray.init(address="local", num_cpus=workers, include_dashboard=False,
                     log_to_driver=False)  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        _check_shared_folder(ray, out.resolve())
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), True)
        board = (
            ray.remote(num_cpus=0, max_restarts=-1)(_Board)
            .options(scheduling_strategy=here)
            .remote()
        )  # on the driver's node, restarted empty if that node's worker dies
        remote = ray.remote(num_cpus=1, max_retries=INFRASTRUCTURE_RETRIES)(_on_node)
        pending = {remote.remote(c, f, retries, board): (key, f) for key, c, f in tasks}
        alive = _alive_nodes(ray)
        clock = _Progress(len(tasks))
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            alive = _report_lost_nodes(ray, alive)
            for ref in done:
                key, _ = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except RayError as err:  # rescheduled INFRASTRUCTURE_RETRIES times already
                    message = " ".join(str(err).split())[:300]
                    result = {"status": "interrupted", "attempts": 0,
                              "error": f"lost to infrastructure failures: {message}"}  # fmt: skip
                clock.finished(result.get("node"))
                if progress:
                    running = _running_on(ray, board)
                    unfinished = {folder for _, folder in pending.values()}
                    in_flight = [n for f, n in running.items() if f in unfinished and n in alive]
                    _say(clock.line(in_flight, alive))
                yield key, result
    finally:
        if started_here:
            ray.shutdown()


def _running_on(ray: Any, board: Any) -> dict[str, str]:
    """The board's run folder -> node map; empty while the board restarts."""
    from ray.exceptions import RayError  # lazy: ray

    try:
        return dict(ray.get(board.snapshot.remote(), timeout=10))
    except RayError:
        return {}


def _alive_nodes(ray: Any) -> dict[str, str]:
    """Alive node id -> its address."""
    return {n["NodeID"]: n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]}


def _report_lost_nodes(ray: Any, before: dict[str, str]) -> dict[str, str]:
    """One line per node that was alive and is not now; returns the alive nodes."""
    now = _alive_nodes(ray)
    for node, address in before.items():
        if node not in now:
            _say(f"lost node {address} ({node[:8]}); its runs in flight are rescheduled and "
                 "resume from their last checkpoints")  # fmt: skip
    return now


class _Progress:
    """Runs finished / running / queued, per node, and an ETA from the finished runs' pace."""

    def __init__(self, total: int) -> None:
        self.total, self.done, self.start = total, 0, time.monotonic()
        self.by_node: dict[str, int] = {}

    def finished(self, node: str | None) -> None:
        self.done += 1
        if node is not None:
            self.by_node[node] = self.by_node.get(node, 0) + 1

    def line(self, running_on: list[str], alive: dict[str, str]) -> str:
        running = len(running_on)
        queued = self.total - self.done - running
        nodes = sorted(set(self.by_node) | set(running_on))
        per_node = ", ".join(
            f"{alive.get(n, 'lost')}/{n[:8]}: {self.by_node.get(n, 0)} done, "
            f"{running_on.count(n)} running"
            for n in nodes
        )
        elapsed = time.monotonic() - self.start
        left = self.total - self.done
        # elapsed / done is already the wall time per run at the sweep's parallelism
        eta_text = f"{elapsed / self.done * left / 60:.1f} min" if self.done else "unknown"
        return (f"{self.done}/{self.total} finished, {running} running, {max(queued, 0)} "
                f"queued ({per_node}); ETA {eta_text}")  # fmt: skip


def run_sweep(
    spec: SweepSpec,
    out: Path,
    workers: int | None = None,
    use_ray: bool = False,
    ray_address: str | None = None,
    progress: bool = True,
    on_result: Callable[[str, dict[str, Any]], None] | None = None,
    overwrite: bool = False,
) -> list[dict[str, Any]]:
    """Run every unfinished run of ``spec`` under ``out/runs/<key>``; returns the status rows
    (also ``out/sweep.json``, rewritten atomically after every run; the text of a
    spec read from YAML goes to ``out/spec.yaml``). The invocation is logged
    in ``out/invocations.jsonl``; the folder is locked meanwhile.

    Raises:
        InputError: ``out`` is not a sweep's folder (without ``overwrite``: then r3m writes
            beside the files there and never replaces them), or another process is writing
            it (the holder's pid named); before anything is written.
    """
    workers = workers or usable_cores()
    claim = {"overwrite": overwrite, "writes": SWEEP_WRITES}
    folder, lock = claim_locked(out, "sweep", "sweep", **claim)
    with lock:
        return _run_locked(spec, folder, workers, use_ray, ray_address, progress, on_result)


SWEEP_WRITES = ("spec.yaml", "sweep.json", "invocations.jsonl", "runs", "data")
"""Top-level names ``r3m sweep`` writes into its folder (``data``: what the runs of a
sentiment sweep share)."""


def _run_locked(
    spec: SweepSpec,
    out: Path,
    workers: int,
    use_ray: bool,
    ray_address: str | None,
    progress: bool,
    on_result: Callable[[str, dict[str, Any]], None] | None,
) -> list[dict[str, Any]]:
    """:func:`run_sweep` once the sweep folder is locked."""
    for name in (RUNS, "data"):  # folders the runs fill: r3m's, recorded before they exist
        record_output(out / name)
    if spec.source:
        text = spec.source if spec.source.endswith("\n") else spec.source + "\n"
        atomic_write_text(out / "spec.yaml", text)
    rows = {row["key"]: row for row in sweep_status(spec, out)}

    def save() -> None:
        atomic_write_json(out / STATUS, {"name": spec.name, "runs": list(rows.values())})

    save()
    tasks = [  # absolute: a Ray worker's working directory is not the driver's
        (run.key, run.config, str(out.resolve() / RUNS / run.key))
        for run in spec.runs
        if rows[run.key]["status"] != "finished"
    ]
    results = (
        _ray(tasks, workers, spec.retries, ray_address, out, progress=show_progress(progress))
        if use_ray
        else _local(tasks, workers, spec.retries)
    )
    bar = tqdm(
        total=len(spec.runs),
        initial=len(spec.runs) - len(tasks),
        desc=spec.name,
        unit="run",
        disable=not show_progress(progress),
    )
    log = out / INVOCATIONS
    backend = "ray" if use_ray else "local"
    append_jsonl(
        log,
        {"kind": "start", "time": _now(), "workers": workers, "backend": backend,
         "finished": len(spec.runs) - len(tasks), "runs": len(spec.runs)},
    )  # fmt: skip
    try:
        for key, result in results:
            rows[key].update(result)
            save()
            append_jsonl(log, {"kind": "run", "time": _now(), "key": key, **_brief(result)})
            bar.update(1)
            if on_result is not None:
                on_result(key, result)
    finally:
        bar.close()
        finished = sum(row["status"] == "finished" for row in rows.values())
        append_jsonl(log, {"kind": "end", "time": _now(), "finished": finished})
    return list(rows.values())


def _brief(result: dict[str, Any]) -> dict[str, Any]:
    """What the invocation log keeps of a run's result: its status and attempts."""
    return {k: result[k] for k in ("status", "attempts") if k in result}


def _measure(env_id: str) -> tuple[float, float, int]:
    """(PPO timesteps/s, evaluation steps/s, max episode steps) of ``env_id``, one thread."""
    import gymnasium as gym  # lazy: gymnasium
    from stable_baselines3 import PPO  # lazy: stable_baselines3
    from stable_baselines3.common.vec_env import DummyVecEnv  # lazy: stable_baselines3

    from r3m.control.envs import make_vec_env  # lazy: gymnasium
    from r3m.control.loop import silent_logger  # lazy: gymnasium

    torch.set_num_threads(1)
    venv = make_vec_env(env_id, 4, 0)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=64, device="cpu", seed=0)
    model.set_logger(silent_logger())
    start = time.perf_counter()
    model.learn(2048)
    train_sps = 2048 / (time.perf_counter() - start)
    single = DummyVecEnv([lambda: gym.make(env_id)])
    obs = single.reset()
    start = time.perf_counter()
    for _ in range(500):
        obs = single.step(model.predict(obs, deterministic=True)[0])[0]  # type: ignore[arg-type]
    eval_sps = 500 / (time.perf_counter() - start)
    spec = gym.spec(env_id)
    return train_sps, eval_sps, int(spec.max_episode_steps or 1000)


def cost_key(config: Mapping[str, Any]) -> tuple[Any, ...]:
    """What makes two control runs cost alike, from a config's JSON form (a run's
    config.json): task, method and budget (timesteps, evaluation interval and episodes; a key
    the config lacks counts as None). ``r3m sweep --dry-run`` and ``r3m report`` both count a
    run without a CPU-time record at the median of its twins under this key."""
    method = "oracle" if config.get("oracle") else str(config.get("loss"))
    budget = (config.get("timesteps"), config.get("eval_every"), config.get("eval_episodes"))
    return (str(config.get("env_id")), method, *budget)


def estimate_cost(spec: SweepSpec, out: Path | None = None) -> dict[str, Any]:
    """Number of runs and CPU-hours for the unfinished control runs, the unfinished runs of
    other pipelines (not estimated), and the CPU-hours the finished runs recorded in their
    timing.json.

    An unfinished run whose twins (same task, method and budget) finished with a full
    timing.json is counted at their median CPU time; any other at the speeds measured here
    for its env: timesteps / PPO steps/s (x 1.11 for RLHF runs, BENCHMARKS.md), plus every
    evaluation point's eval_episodes x max episode steps at evaluation steps/s (an upper
    bound where episodes end early).
    """
    control = [r for r in spec.runs if isinstance(r.config, ControlConfig)]
    done = {
        r.key
        for r in spec.runs
        if out is not None and (out / RUNS / r.key / "summary.json").exists()
    }
    keys = {r.key: cost_key(dataclasses.asdict(r.config)) for r in control}
    timed, recorded = 0, 0.0
    twins: dict[tuple[Any, ...], list[float]] = {}
    for run in control:
        timing = read_timing(out / RUNS / run.key) if out is not None and run.key in done else None
        if timing is not None:
            timed, recorded = timed + 1, recorded + timing.cpu_seconds
            if timing.counted_from_start:
                twins.setdefault(keys[run.key], []).append(timing.cpu_seconds)
    rest = [r for r in control if r.key not in done]
    modelled = [r for r in rest if keys[r.key] not in twins]
    speeds = {env: _measure(env) for env in sorted({r.config.env_id for r in modelled})}
    from_twins = sum(statistics.median(twins[keys[r.key]]) for r in rest if keys[r.key] in twins)
    seconds = 0.0
    for run in modelled:
        cfg = run.config
        train_sps, eval_sps, episode = speeds[cfg.env_id]
        overhead = 1.0 if cfg.oracle else 1.11
        evals = cfg.timesteps // cfg.eval_every + 1
        seconds += cfg.timesteps / train_sps * overhead
        seconds += evals * cfg.eval_episodes * episode / eval_sps
    return {
        "runs": len(spec.runs),
        "control_left": len(rest),
        "lm_runs_not_estimated": sum(
            1 for r in spec.runs if not isinstance(r.config, ControlConfig) and r.key not in done
        ),
        "finished": len(done),
        "cpu_hours": (seconds + from_twins) / 3600,
        "runs_from_twins": len(rest) - len(modelled),
        "twin_cpu_hours": from_twins / 3600,
        "runs_from_speeds": len(modelled),
        "timed_runs": timed,
        "recorded_cpu_hours": recorded / 3600,
        "speeds": {
            env: {"ppo_steps_per_s": round(s[0]), "eval_steps_per_s": round(s[1])}
            for env, s in speeds.items()
        },
    }
