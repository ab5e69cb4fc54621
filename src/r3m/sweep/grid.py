"""Sweep specs: YAML grids over control configs, expanded to runs keyed by config hash.

A spec file::

    name: reduced
    retries: 2                 # a failing run is retried this many times, then reported
    base:                      # ControlConfig fields shared by every run (ppo: {...} too)
      timesteps: 50000
    grids:                     # each grid is a product of its lists; the sweep is the union
      - {loss: [ce], reward_lr: [0.005, 0.001], seed: [0, 1]}
      - {loss: [r3m], lam: [0.5, 0.7], seed: [0, 1]}
      - {oracle: [true], seed: [0, 1]}

A scalar is a one-value list. Each run's folder is ``runs/<key>`` where ``key`` hashes the
resolved config (display-only fields such as ``progress`` excluded), so the same run in two
grids is one run, a CE run does not multiply over ``lam``, and an oracle run over any
reward setting, and a restarted sweep finds its runs again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from r3m.bench.config import BenchConfig
from r3m.config import DISPLAY_ONLY, read_yaml
from r3m.control.config import ControlConfig, control_config_from_dict, resolve_preset
from r3m.errors import InputError
from r3m.lm.baselines import DPOSettings
from r3m.lm.experiment import sentiment_config
from r3m.lm.training import LMRunConfig
from r3m.losses import loss_info
from r3m.models import check_model_folder
from r3m.runs import to_jsonable

__all__ = ["SweepRun", "SweepSpec", "expand", "load_spec", "run_key"]

REWARD_FIELDS = (
    "noise",
    "loss",
    "lam",
    "lam_share",
    "reward_epochs",
    "reward_batch_size",
    "reward_lr",
    "reward_weight_decay",
    "preset",
    "segment_length",
    "initial_pairs",
    "pairs_per_stage",
    "test_fraction",
    "normalize_reward",
)
"""Fields an oracle run ignores (set to their defaults so oracle runs deduplicate)."""


_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
"""A sweep's name: the default --out is runs/sweeps/NAME, so never a path."""
MAX_RUNS = 100_000
"""The most runs one sweep expands to (counted before any is built: no hang on a huge grid)."""
MAX_RETRIES = 100
"""The most retries a sweep file may ask for a failing run."""


class SweepSpecError(InputError):
    """A bad sweep file; the message names the file, the place and what is allowed."""


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep."""

    key: str
    """Hash of the resolved config; the run's folder name."""
    config: Any
    """The resolved config: a ControlConfig (preset applied), an LMRunConfig or a
    BenchConfig."""


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file."""

    name: str
    """The sweep's name."""
    runs: tuple[SweepRun, ...]
    """The expanded, deduplicated runs, in grid order."""
    retries: int = 2
    """Extra attempts of a failing run before it is reported as failed."""
    source: str = ""
    """The YAML text the spec was read from (saved as the sweep's spec.yaml)."""


def _canonical(config: Any) -> dict[str, Any]:
    data = to_jsonable(config)
    for part in (data, data.get("settings") or {}):  # an LM run's settings too
        for name in DISPLAY_ONLY:
            part.pop(name, None)
    return dict(data)


def run_key(config: Any) -> str:
    """12 hex digits of the SHA-256 of the config's canonical JSON (display fields left out)."""
    text = json.dumps(_canonical(config), sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]


def _normalize(config: ControlConfig) -> ControlConfig:
    """Apply the preset; reset what the run ignores so equal runs hash equal."""
    config = resolve_preset(config)
    defaults = ControlConfig()
    if config.oracle:
        config = dataclasses.replace(
            config, **{name: getattr(defaults, name) for name in REWARD_FIELDS}
        )
    elif loss_info(config.loss).param != "lam":
        config = dataclasses.replace(config, lam=defaults.lam, lam_share=defaults.lam_share)
    return dataclasses.replace(config, progress=False)


def _build(values: dict[str, Any], where: str) -> ControlConfig:
    names = {f.name for f in dataclasses.fields(ControlConfig)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise SweepSpecError(
            f"{where}: unknown field(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}"
        )
    try:
        return control_config_from_dict(values)
    except (TypeError, ValueError) as err:
        raise SweepSpecError(f"{where}: {err}") from None


def _build_lm(values: dict[str, Any], where: str) -> Any:
    run_fields = {f.name for f in dataclasses.fields(LMRunConfig)} - {"settings"}
    setting_fields = {f.name for f in dataclasses.fields(DPOSettings)}
    unknown = sorted(set(values) - run_fields - setting_fields)
    if unknown:
        valid = ", ".join(sorted(run_fields | setting_fields))
        raise SweepSpecError(f"{where}: unknown field(s) {', '.join(unknown)}; valid: {valid}")
    settings = {k: v for k, v in values.items() if k in setting_fields}
    if values.get("method", "r3m") != "r3m":
        settings.pop("lam", None)  # only R^3M reads lam: equal runs hash equal
        settings.pop("lam_share", None)
    try:
        return LMRunConfig(
            **{k: v for k, v in values.items() if k in run_fields}, settings=DPOSettings(**settings)
        )
    except (TypeError, ValueError) as err:
        raise SweepSpecError(f"{where}: {err}") from None


def _build_sentiment(values: dict[str, Any], where: str) -> Any:
    """A :class:`~r3m.lm.experiment.SentimentConfig` from a grid point (``spec`` strings
    and/or run fields, task fields)."""

    try:
        return sentiment_config(values)
    except (InputError, TypeError, ValueError) as err:
        raise SweepSpecError(f"{where}: {err}") from None


def _build_bench(values: dict[str, Any], where: str) -> Any:
    """A :class:`~r3m.bench.cells.BenchConfig` from a grid point; a scalar given to a tuple
    field (``pools: HalfCheetah-v5``) is a one-value tuple, a list is the tuple itself
    (``pools: [[HalfCheetah-v5, Hopper-v5]]`` is one run over both)."""

    fields = {f.name: f for f in dataclasses.fields(BenchConfig)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        valid = ", ".join(sorted(fields))
        raise SweepSpecError(f"{where}: unknown field(s) {', '.join(unknown)}; valid: {valid}")
    tuples = {name for name, f in fields.items() if str(f.type).startswith("tuple")}
    resolved: dict[str, Any] = {
        k: (tuple(v) if isinstance(v, list) else (v,)) if k in tuples else v
        for k, v in values.items()
    }
    try:
        return BenchConfig(**{**resolved, "workers": 1})
    except (TypeError, ValueError) as err:
        raise SweepSpecError(f"{where}: {err}") from None


def _build_checked_lm(values: dict[str, Any], where: str) -> Any:
    """An LM run's config whose model folder exists."""
    config = _build_lm(values, where)
    try:
        check_model_folder(config.model, "model")
    except InputError as err:
        raise SweepSpecError(f"{where}: {err}") from None
    return config


def _build_control(values: dict[str, Any], where: str) -> Any:
    """A control run's config, normalized (fields that do not change the run dropped)."""
    try:
        return _normalize(_build(values, where))
    except SweepSpecError:
        raise
    except ValueError as err:
        raise SweepSpecError(f"{where}: {err}") from None


# What a sweep's runs are (its ``pipeline``): control runs, LM alignment runs on a preference
# file, benchmark cells, or runs of the gold-judged sentiment experiment
# (:mod:`r3m.lm.experiment`); each builds one run's config from a grid point's field values.
_BUILDERS: dict[str, Callable[[dict[str, Any], str], Any]] = {
    "control": _build_control,
    "lm": _build_checked_lm,
    "bench": _build_bench,
    "sentiment": _build_sentiment,
}


def expand(spec: dict[str, Any], where: str = "sweep") -> SweepSpec:
    """Expand a parsed spec into runs (see the module doc).

    Raises:
        SweepSpecError: naming the grid and field for any bad value.
    """
    if not isinstance(spec, dict) or "grids" not in spec:
        raise SweepSpecError(f"{where}: a sweep file needs 'grids' (a list of field: values)")
    allowed = {"name", "retries", "base", "grids", "pipeline"}
    extra = sorted(set(spec) - allowed)
    if extra:
        raise SweepSpecError(
            f"{where}: unknown key(s) {', '.join(extra)}; valid: {sorted(allowed)}"
        )
    base = spec.get("base") or {}
    if not isinstance(base, dict):
        raise SweepSpecError(f"{where}: base must be a mapping of field: value, got {base!r}")
    grids = spec["grids"]
    if not isinstance(grids, list) or not grids:
        raise SweepSpecError(
            f"{where}: grids must be a non-empty list of mappings field: [values], got {grids!r}"
        )
    name = spec.get("name", "sweep")
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise SweepSpecError(
            f"{where}: name must be a plain name (letters, digits, '.', '_', '-', starting "
            f"with a letter or digit, at most 100 characters; not a path), got {name!r}"
        )
    retries = spec.get("retries", 2)
    if not isinstance(retries, int) or isinstance(retries, bool) or not 0 <= retries <= MAX_RETRIES:
        raise SweepSpecError(
            f"{where}: retries must be an integer in [0, {MAX_RETRIES}], got {retries!r}"
        )
    pipeline = spec.get("pipeline", "control")
    if pipeline not in _BUILDERS:
        raise SweepSpecError(
            f"{where}: pipeline must be one of {', '.join(_BUILDERS)}, got {pipeline!r}"
        )
    runs: dict[str, SweepRun] = {}
    for index, grid in enumerate(grids):
        place = f"{where}: grids[{index}]"
        if not isinstance(grid, dict) or not grid:
            raise SweepSpecError(f"{place}: must be a mapping of field: [values]")
        axes = {k: v if isinstance(v, list) else [v] for k, v in grid.items()}
        for name, options in axes.items():
            if not isinstance(name, str):
                raise SweepSpecError(f"{place}: field names must be strings, got {name!r}")
            if not options:
                raise SweepSpecError(f"{place}: field {name!r} has no values")
        size = math.prod(len(options) for options in axes.values())
        if len(runs) + size > MAX_RUNS:
            raise SweepSpecError(
                f"{place}: {size} combinations ({' x '.join(str(len(v)) for v in axes.values())})"
                f"; a sweep holds at most {MAX_RUNS} runs (split it into several sweeps)"
            )
        for combination in itertools.product(*axes.values()):
            values: dict[str, Any] = {**base, **dict(zip(axes, combination, strict=True))}
            if isinstance(base.get("ppo"), dict) and isinstance(values.get("ppo"), dict):
                values["ppo"] = {**base["ppo"], **values["ppo"]}
            config = _BUILDERS[pipeline](values, place)
            key = run_key(config)
            runs.setdefault(key, SweepRun(key, config))
    if pipeline == "control":
        from r3m.control.envs import check_env_id  # lazy: gymnasium

        for env_id in sorted({run.config.env_id for run in runs.values()}):
            try:
                check_env_id(env_id)
            except InputError as err:
                raise SweepSpecError(f"{where}: {err}") from None
    return SweepSpec(str(spec.get("name", "sweep")), tuple(runs.values()), retries)


def load_spec(path: str | os.PathLike[str]) -> SweepSpec:
    """Read and expand a sweep YAML file (a bare name finds a shipped preset,
    e.g. ``paper-robotics`` or ``reduced``).

    Raises:
        SweepSpecError: for a missing file or a bad spec, naming the file.
    """
    path = Path(path)
    if not path.exists():
        shipped = resources.files("r3m.presets").joinpath(f"{path.stem}.yaml")
        if (path.parent == Path(".") or path.parent.name == "presets") and shipped.is_file():
            text = shipped.read_text("utf-8")
            return dataclasses.replace(expand(read_yaml(text), f"presets/{path.stem}"), source=text)
        names = sorted(
            item.name[:-5]
            for item in resources.files("r3m.presets").iterdir()
            if item.name.endswith(".yaml")
        )
        raise SweepSpecError(f"{path}: no such sweep file (shipped presets: {', '.join(names)})")
    try:
        text = path.read_text("utf-8")
        data = read_yaml(text)
    except (OSError, UnicodeDecodeError) as err:
        raise SweepSpecError(f"{path}: cannot read ({err})") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(err, "problem", None) or "not valid YAML"
        raise SweepSpecError(f"{where}: not valid YAML ({problem})") from None
    except RecursionError:
        raise SweepSpecError(f"{path}: nested too deeply to be a sweep file") from None
    return dataclasses.replace(expand(data, str(path)), source=text)
