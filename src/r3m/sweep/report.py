"""``r3m report SWEEP_DIR``: the paper's selection rule and its table layout.

Selection (the paper, section "Robotic control"): for each (task, noise model, rate,
method), among its hyperparameter settings pick the one whose policy is best, i.e. with the
highest average true return over evaluation points (averaged over the setting's seeds); then
report the mean ± std over seeds of its normalized return (see :mod:`r3m.control.report`:
average over evaluation points, divided by the oracle's average over evaluation points and
seeds). Ties go to the first setting in sorted order.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from r3m.control.config import noise_name_and_rate
from r3m.control.report import ControlRunData, GroupSummary, load_runs, summarize_groups
from r3m.errors import InputError
from r3m.lm.default_choice import write_design, write_summary
from r3m.lm.experiment import SentimentConfig
from r3m.lm.experiment_report import figure_lam, write_sentiment_report
from r3m.losses import LAM_SHARE_DEFAULT
from r3m.plots import plot_control, plot_paired_cells
from r3m.runs import atomic_write_text, claim_output, read_json
from r3m.stats import Paired, paired, summarize
from r3m.sweep.grid import load_spec
from r3m.sweep.runner import INVOCATIONS, Invocation, cost_key, read_invocations

__all__ = ["Selection", "select", "write_report"]

HYPERPARAMETERS = ("lam", "reward_lr", "reward_epochs", "reward_batch_size")
"""The fields the paper tunes; the rest of a group's config is fixed."""


@dataclasses.dataclass(frozen=True)
class Selection:
    """The chosen setting of one (task, noise, method)."""

    env_id: str
    noise: str
    method: str
    hyperparameters: dict[str, Any]
    """The winning values (lam only for R^3M)."""
    score: float
    """Its average return over evaluation points and seeds."""
    candidates: int
    """How many settings competed."""
    runs: list[ControlRunData]
    """The winning setting's runs (one per seed)."""


def _setting(run: ControlRunData) -> tuple[tuple[str, Any], ...]:
    """The run's config without its seed: what the seeds of one setting share."""
    config = {k: v for k, v in run.config.items() if k not in ("seed", "progress", "tensorboard")}
    return tuple(sorted((k, json.dumps(v, sort_keys=True)) for k, v in config.items()))


def _value(config: dict[str, Any], name: str) -> Any:
    """A hyperparameter's value as the tables show it: ``lam`` unset is R^3M's scale-free
    form at its share (``share 0.2``)."""
    if name == "lam" and config.get("lam") is None:
        return f"share {config.get('lam_share') or LAM_SHARE_DEFAULT:g}"
    return config.get(name)


def select(runs: list[ControlRunData]) -> tuple[list[Selection], list[ControlRunData]]:
    """Apply the selection rule; returns the selections and the oracle runs."""
    oracles = [r for r in runs if r.method == "oracle"]
    settings: dict[tuple[str, str, str], dict[Any, list[ControlRunData]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for run in runs:
        if run.method != "oracle":
            settings[(run.env_id, run.noise, run.method)][_setting(run)].append(run)
    selections = []
    for (env_id, noise, method), candidates in sorted(settings.items()):
        scored = sorted(
            candidates.items(),
            key=lambda item: (-float(np.mean([r.returns.mean() for r in item[1]])), item[0]),
        )
        best_runs = sorted(scored[0][1], key=lambda r: r.seed)
        config = best_runs[0].config
        names = [h for h in HYPERPARAMETERS if method == "r3m" or h != "lam"]
        selections.append(
            Selection(
                env_id=env_id,
                noise=noise,
                method=method,
                hyperparameters={h: _value(config, h) for h in names},
                score=float(np.mean([r.returns.mean() for r in best_runs])),
                candidates=len(candidates),
                runs=best_runs,
            )
        )
    return selections, oracles


def _cell(group: GroupSummary | None) -> str:
    if group is None or not group.normalized:
        return "-"
    summary = summarize(group.normalized)
    return f"{summary.mean:.2f} ± {summary.sd:.2f}"


def _sentiment_rows(sweep_dir: Path) -> list[dict[str, Any]] | None:
    """The results rows of a sentiment sweep's finished runs, in grid order (None for any
    other sweep)."""
    status, spec = sweep_dir / "sweep.json", sweep_dir / "spec.yaml"
    if status.exists():
        stored = read_json(status, "sweep status file")
        runs = stored.get("runs") if isinstance(stored, dict) else None
        sentiment = all(
            (r.get("config") or {}).get("_type") == "SentimentConfig" for r in runs or []
        )
        keys = [str(r["key"]) for r in runs] if runs and sentiment else []
    elif spec.exists():  # a committed sweep folder: its spec and rows, no status file
        expanded = load_spec(spec).runs
        keys = [r.key for r in expanded if isinstance(r.config, SentimentConfig)]
        keys = keys if len(keys) == len(expanded) else []
    else:
        return None
    if not keys:
        return None
    rows = []
    for key in keys:
        summary = sweep_dir / "runs" / key / "summary.json"
        if summary.exists():
            rows.append(read_json(summary, "run summary"))
    if not rows:
        raise InputError(f"{sweep_dir}: no finished runs to report yet")
    return rows


def _sweep_runs(sweep_dir: Path) -> list[ControlRunData]:
    """The sweep's own runs (sweep.json's keys), not stale folders of an older grid."""
    runs = load_runs([sweep_dir / "runs" if (sweep_dir / "runs").is_dir() else sweep_dir])
    status = sweep_dir / "sweep.json"
    if not status.exists():
        return runs
    stored = read_json(status, "sweep status file")
    try:
        keys = {row["key"] for row in stored["runs"]}
    except (KeyError, TypeError):
        raise InputError(f"{status}: not a sweep status file (needs runs[].key)") from None
    return [r for r in runs if r.path.name in keys]


LABEL = {"ce": "CE", "r3m": "R^3M"}


def _markdown(selections: list[Selection], groups: dict[tuple[str, str, str], Any]) -> str:
    envs = sorted({s.env_id for s in selections})
    noises = sorted({s.noise for s in selections}, key=lambda n: noise_name_and_rate(n))
    methods = [m for m in ("ce", "r3m") if any(s.method == m for s in selections)]
    lines = [
        "Normalized return, mean ± std over seeds, of the setting selected by the paper's "
        "rule (highest average return over evaluation points).",
        "",
        "| task | method | " + " | ".join(noises) + " |",
        "|---|---|" + "---|" * len(noises),
    ]
    for env_id in envs:
        for method in methods:
            cells = [_cell(groups.get((env_id, n, method))) for n in noises]
            lines.append(f"| {env_id} | {LABEL[method]} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Selected hyperparameters (the paper's table of chosen hyperparameters):",
        "",
        "| task | noise | method | settings tried | seeds | " + " | ".join(HYPERPARAMETERS) + " |",
        "|---|---|---|---|---|" + "---|" * len(HYPERPARAMETERS),
    ]
    for s in selections:
        values = [str(s.hyperparameters.get(h, "-")) for h in HYPERPARAMETERS]
        lines.append(
            f"| {s.env_id} | {s.noise} | {LABEL[s.method]} | {s.candidates} | {len(s.runs)} | "
            + " | ".join(values)
            + " |"
        )
    return "\n".join(lines) + "\n"


def _paired_cells(
    groups: dict[tuple[str, str, str], Any],
) -> list[tuple[str, str, int, Paired, Paired]]:
    """Per (task, noise) with CE and R^3M: the seeds both have, and R^3M - CE over them in
    normalized return and in its offset variant."""
    cells = []
    for (env_id, noise, method), r3m in sorted(groups.items()):
        ce = groups.get((env_id, noise, "ce"))
        if method != "r3m" or ce is None or not r3m.normalized:
            continue
        seeds = sorted(set(r3m.seeds) & set(ce.seeds))
        results = []
        for field in ("normalized", "normalized_offset"):
            a, b = (dict(zip(g.seeds, getattr(g, field), strict=True)) for g in (r3m, ce))
            results.append(paired([a[s] for s in seeds], [b[s] for s in seeds]))
        cells.append((env_id, noise, len(seeds), results[0], results[1]))
    return cells


def _paired(cells: list[tuple[str, str, int, Paired, Paired]]) -> str:
    """R^3M minus CE seed by seed (common random numbers: a seed gives both the same initial
    networks, environment seeds and first pairs and labels) on the selected settings:
    normalized return and its offset variant, mean with 95% interval and the share of seeds
    where R^3M is ahead."""
    if not cells:
        return ""
    lines = [
        "",
        "Paired R^3M - CE over the seeds both have (the selected settings; mean [95% "
        "interval], seeds ahead). Bold: the mean whose interval excludes 0.",
        "",
        "| task | noise | seeds | normalized return | R^3M ahead | offset variant | R^3M ahead |",
        "|---|---|---|---|---|---|---|",
    ]
    for env_id, noise, seeds, plain, offset in cells:
        numbers = [plain.markdown(), f"{plain.ahead}/{plain.n}"]
        numbers += [offset.markdown(), f"{offset.ahead}/{offset.n}"]
        lines.append(f"| {env_id} | {noise} | {seeds} | " + " | ".join(numbers) + " |")
    return "\n".join(lines) + "\n"


def _constant_share(stages: list[dict[str, Any]]) -> float:
    """The share of a run's reward stages whose learned reward was constant: its held-out
    correlation undefined, every held-out segment given the same learned return."""
    values = [row["test_correlation"] for row in stages if "test_correlation" in row]
    constant = [v is None or not math.isfinite(v) for v in values]
    return sum(constant) / len(constant) if constant else 0.0


def _constant_rewards(runs: list[ControlRunData]) -> str:
    """The cells where the learned reward was constant at some stages (PPO trained on no
    signal through them): runs affected, and the share of their stages."""
    found: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for run in runs:
        if run.method != "oracle":
            found[(run.env_id, run.noise, run.method)].append(_constant_share(run.stages))
    cells = []
    for (env_id, noise, method), shares in sorted(found.items()):
        hit = np.array([s for s in shares if s > 0]) * 100
        if hit.size:
            cells.append(
                f"{env_id} {noise} {LABEL[method]}: {hit.size} of {len(shares)} runs, "
                f"{np.median(hit):.0f}% [{hit.min():.0f}%, {hit.max():.0f}%] of their stages"
            )
    if not cells:
        return ""
    return (
        "\nStages with a constant learned reward (every held-out segment gets the same learned "
        "return, so PPO trains on no signal until the next fit), where there were any; the "
        "share of a run's stages, median [min, max] over the runs with any: "
        + "; ".join(cells)
        + ".\n"
    )


def _compute(runs: list[ControlRunData]) -> str:
    """CPU and wall time of the sweep's finished runs, per task, from their timing.json."""
    finished = [r for r in runs if r.finished]
    timed = [(r.env_id, r.timing) for r in finished if r.timing is not None]
    if not timed:
        return ""
    lines = [
        "",
        "Compute of the finished runs (their timing.json: CPU time of the run's process and "
        "wall time, summed over resumes; runs in parallel overlap in wall time).",
        "",
        "| task | runs timed | CPU-hours | CPU-minutes a run, median [min, max] | wall-hours |",
        "|---|---|---|---|---|",
    ]
    for env_id in sorted({env for env, _ in timed}):
        times = [t for env, t in timed if env == env_id]
        cpu = np.array([t.cpu_seconds for t in times]) / 60
        wall = sum(t.wall_seconds for t in times) / 3600
        lines.append(
            f"| {env_id} | {len(times)} | {cpu.sum() / 60:.1f} | "
            f"{np.median(cpu):.1f} [{cpu.min():.1f}, {cpu.max():.1f}] | {wall:.1f} |"
        )
    partial = sum(not t.counted_from_start for _, t in timed)
    missing = []
    if len(timed) < len(finished):
        missing.append(f"{len(finished) - len(timed)} finished runs without a timing.json")
    if partial:
        missing.append(
            f"the time before the resume of {partial} runs resumed from a checkpoint without timing"
        )
    if missing:
        lines += ["", "Missing from the sums: " + "; ".join(missing) + "."]
        lines += ["", _estimated_total(finished)]
    return "\n".join(lines) + "\n"


def _wall_time(invocations: list[Invocation], finished: int) -> str:
    """The sweep's wall time from its invocation log: each ``r3m sweep`` from its start to
    its last row, summed, and how many of the finished runs finished in them."""
    if not invocations:
        return ""
    hours = sum(i.hours for i in invocations)
    logged = sum(i.finished for i in invocations)
    workers = "/".join(str(w) for w in sorted({i.workers for i in invocations}))
    plural = "s" if len(invocations) > 1 else ""
    text = (
        f"Wall time of the sweep ({INVOCATIONS}): {hours:.1f} h in {len(invocations)} "
        f"invocation{plural} of r3m sweep ({workers} workers), each from its start to its last "
        f"row; {logged} of the {finished} finished runs finished in them"
    )
    if logged < finished:
        text += f", the other {finished - logged} before the log began or outside it"
    killed = sum(not i.ended for i in invocations)
    if killed:
        text += f"; {killed} without an end row (killed or still running), counted to its last row"
    return "\n" + text + ".\n"


def _estimated_total(finished: list[ControlRunData]) -> str:
    """All finished runs' CPU time where some have no full record: the full records, plus
    each other run at the median of the full records of its twins (same task, method and
    budget: :func:`r3m.sweep.runner.cost_key`, the key ``r3m sweep --dry-run`` uses)."""
    full: dict[tuple[Any, ...], list[float]] = {}
    others: list[tuple[Any, ...]] = []  # the cost keys of the runs without a full record
    for run in finished:
        if run.timing is not None and run.timing.counted_from_start:
            full.setdefault(cost_key(run.config), []).append(run.timing.cpu_seconds)
        else:
            others.append(cost_key(run.config))
    recorded = sum(sum(times) for times in full.values()) / 3600
    medians = {group: float(np.median(times)) for group, times in full.items()}
    estimated = [medians[key] for key in others if key in medians]
    unknown = Counter(_twin_label(key) for key in others if key not in full)
    text = (
        f"Estimated CPU time of all {len(finished)} finished runs: about "
        f"{recorded + sum(estimated) / 3600:.1f} CPU-hours, of which {recorded:.1f} recorded "
        f"in full by {len(finished) - len(others)} runs and about {sum(estimated) / 3600:.1f} "
        f"for the {len(estimated)} runs without a full record, each at the median CPU time of "
        "the full records of its task, method and budget (an estimate)"
    )
    if unknown:
        named = ", ".join(
            f"{group} ({n} run{'s' if n > 1 else ''})" for group, n in sorted(unknown.items())
        )
        text += f"; not estimated, no full record of their task, method and budget: {named}"
    return text + "."


def _twin_label(key: tuple[Any, ...]) -> str:
    """A cost key as text: task and method, then the timesteps where the config names them."""
    env_id, method, timesteps = key[:3]
    return f"{env_id} {method}" + (f" at {timesteps:,} timesteps" if timesteps is not None else "")


def _csv(selections: list[Selection], groups: dict[tuple[str, str, str], Any]) -> str:
    rows = [
        "task,noise,rate,method,seeds,normalized_mean,normalized_std,normalized_final_mean,"
        + ",".join(HYPERPARAMETERS)
    ]
    for s in selections:
        values = [str(s.hyperparameters.get(h, "-")) for h in HYPERPARAMETERS]
        group = groups.get((s.env_id, s.noise, s.method))
        normalized = summarize(group.normalized if group else [])
        final = summarize(group.normalized_final if group else [])
        name, rate = noise_name_and_rate(s.noise)
        numbers = (
            [f"{normalized.mean:.6g}", f"{normalized.sd:.6g}", f"{final.mean:.6g}"]
            if normalized.n
            else ["", "", ""]
        )
        hyper = ("" if v == "-" else v for v in values)
        rows.append(
            ",".join([s.env_id, name, f"{rate:g}", s.method, str(len(s.runs)), *numbers, *hyper])
        )
    return "\n".join(rows) + "\n"


SEED_COLUMNS = (
    "task,noise,rate,method,seed,run,mean_return,final_return,normalized,normalized_final,"
    "normalized_offset,sparsity,corrupted_among_delta_pos"
)


def _number(value: float) -> str:
    return "" if not np.isfinite(value) else f"{value:.6g}"


def _seeds_csv(groups: dict[tuple[str, str, str], Any], runs: list[ControlRunData]) -> str:
    """One row per run of the selected settings and the oracles: its seed, folder, returns
    and normalized returns (the numbers every table and interval of the report comes from)."""
    folder = {(r.env_id, r.noise, r.method, r.seed): r.path.name for r in runs}
    rows = [SEED_COLUMNS]
    for (env_id, noise, method), group in sorted(groups.items()):
        name, rate = noise_name_and_rate(noise) if noise else ("", float("nan"))
        for i, seed in enumerate(group.seeds):
            values = [
                group.mean_return[i],
                group.final_return[i],
                *(
                    getattr(group, f)[i] if getattr(group, f) else float("nan")
                    for f in ("normalized", "normalized_final", "normalized_offset")
                ),
                group.sparsity[i] if method == "r3m" else float("nan"),
                group.corrupted_pos[i] if method == "r3m" else float("nan"),
            ]
            key = folder[(env_id, noise, method, seed)]
            head = [env_id, name, _number(rate), method, str(seed), key]
            rows.append(",".join(head + [_number(v) for v in values]))
    return "\n".join(rows) + "\n"


def _paired_csv(cells: list[tuple[str, str, int, Paired, Paired]]) -> str:
    """The paired section as data: per (task, noise) and measure, the mean R^3M - CE
    difference, its 95% interval, the seeds R^3M is ahead and the seeds paired."""
    rows = ["task,noise,rate,measure,mean,low,high,ahead,seeds"]
    for env_id, noise, _, plain, offset in cells:
        name, rate = noise_name_and_rate(noise)
        for measure, result in (("normalized", plain), ("normalized_offset", offset)):
            d = result.difference
            numbers = [_number(d.mean), _number(d.low), _number(d.high)]
            rows.append(
                ",".join([env_id, name, _number(rate), measure, *numbers])
                + f",{result.ahead},{result.n}"
            )
    return "\n".join(rows) + "\n"


def write_report(
    sweep_dir: Path, out: Path | None = None, overwrite: bool = False
) -> tuple[str, list[Path]]:
    """Select, tabulate (Markdown in the paper's layout, CSV long form, one CSV row per seed,
    the paired comparison as CSV) and draw the figures of the selected settings; every file
    is written atomically. Returns the Markdown and the written paths.

    Raises:
        InputError: for a folder without control runs, a torn sweep.json, or an --out that
            is not a report folder (without ``overwrite``).
    """

    out = out or sweep_dir / "report"
    sentiment = _sentiment_rows(sweep_dir)
    if sentiment is not None:  # the gold-judged LM experiment: its own table and figures
        claim_output(out, "report", overwrite=overwrite)
        written = write_sentiment_report(sentiment, out, figure_lam(sentiment))
        # the lm-default plan's choice and held-out summary, once their rows are in
        written += write_design(sentiment, out) + write_summary(sentiment, out)
        return (out / "table.md").read_text("utf-8"), written
    runs = _sweep_runs(sweep_dir)
    claim_output(out, "report", overwrite=overwrite)
    selections, oracles = select(runs)
    chosen = [r for s in selections for r in s.runs]
    groups = {(g.env_id, g.noise, g.method): g for g in summarize_groups(chosen + oracles)}
    cells = _paired_cells(groups)
    markdown = _markdown(selections, groups) + _paired(cells) + _constant_rewards(chosen)
    finished = sum(r.finished for r in runs)
    markdown += _compute(runs) + _wall_time(read_invocations(sweep_dir), finished)
    written = [
        atomic_write_text(out / "table.md", markdown),
        atomic_write_text(out / "table.csv", _csv(selections, groups)),
        atomic_write_text(out / "seeds.csv", _seeds_csv(groups, chosen + oracles)),
        *([atomic_write_text(out / "paired.csv", _paired_csv(cells))] if cells else []),
        *plot_control(chosen + oracles, out / "figures"),
    ]
    if cells:
        written.append(
            plot_paired_cells(
                [(f"{env_id} {noise}", plain) for env_id, noise, _, plain, _ in cells],
                out / "figures" / "paired.png",
                "R^3M - CE, normalized return (mean, 95% interval; seeds R^3M ahead)",
            )
        )
    return markdown, written
