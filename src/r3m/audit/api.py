"""The audit from Python: :func:`audit` reads a preference data set and returns an
:class:`AuditResult` (a table to sort, the summary, the cleaned data set, the report files).
``r3m audit`` is a thin wrapper over it.

    >>> from r3m.audit import audit
    >>> result = audit("prefs.parquet", inject_flips=0.1)   # doctest: +SKIP
    >>> result.table.head()                                   # doctest: +SKIP
    >>> result.export("clean/train.parquet", drop=0.05)       # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from r3m.audit.cli import check_cleanlab_installed
from r3m.audit.config import AuditConfig
from r3m.audit.core import detection
from r3m.audit.export import check_share, check_target, clean_rows, write_export
from r3m.audit.features import PRESETS, resolve_precision
from r3m.audit.report import AUDIT_FILES, build_rows, score_pairs, write_outputs
from r3m.config import MAX_COUNT
from r3m.data import DataError, Format, Records, TextPair, load_records
from r3m.errors import InputError
from r3m.runs import claim_locked, claim_output
from r3m.workers import usable_cores

if TYPE_CHECKING:
    import datasets
    import pandas

    from r3m.audit.core import PairScores

__all__ = ["AuditResult", "audit"]

_OPTIONS = tuple(f.name for f in dataclasses.fields(AuditConfig))


@dataclass
class AuditResult:
    """What :func:`audit` found: one row a pair, the summary, and what to do with them.

    Attributes:
        rows: every pair's row, most suspicious first (what ``suspects.jsonl`` holds).
        summary: the numbers ``summary.json`` holds (pairs, lambda, flagged, detection when
            flips were injected, ...).
        records: the source's records as read, every column kept (for :meth:`clean`).
        pairs: the records as validated text pairs.
        scores: the per-pair arrays behind the rows.
        provenance: what a dataset card names: source, its SHA-256, options, command.
    """

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    records: Records
    pairs: list[TextPair]
    scores: PairScores
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def table(self) -> pandas.DataFrame:
        """The rows as a pandas DataFrame, most suspicious first: ``id``, ``rank``,
        ``delta``, ``margin``, ``ce_margin``, ``flagged``, ``injected_flip`` (True only for
        pairs swapped by ``inject_flips``), ``fold``, ``line`` and excerpts of the texts."""
        import pandas as pd  # lazy: pandas

        return pd.DataFrame(self.rows)

    def clean(self, *, drop: float | None = None, flip: float | None = None) -> datasets.Dataset:
        """The audited data with the top ``drop`` share of suspects removed, or the top
        ``flip`` share's labels swapped, as a ``datasets.Dataset`` in the input's format with
        every input column (and ``id``: the record's own, else its row index).

        Raises:
            InputError: neither or both of drop / flip, a share outside (0, 0.5], or an
                audit run with injected flips (its labels are not the data's).
        """
        import datasets  # lazy: datasets

        kept, _ = clean_rows(self._records_checked(), self.rows, *_mode(drop, flip))
        return datasets.Dataset.from_list(kept)

    def export(
        self,
        target: str | Path,
        *,
        drop: float | None = None,
        flip: float | None = None,
        removed: str | Path | None = None,
    ) -> dict[str, Any]:
        """Write :meth:`clean`'s data set to ``target`` (``.jsonl``, ``.jsonl.gz``,
        ``.parquet``, or a new folder: ``save_to_disk``) with a dataset card ``README.md``
        beside it (in the folder for a folder), and the rows taken out to ``removed``
        (JSONL, with their rank and delta) when given. Nothing is replaced.

        Returns:
            the counts (rows written, pairs dropped or flipped) and the paths written.
        """
        mode, share = _mode(drop, flip)
        check_target(Path(target), self.records)
        kept, taken = clean_rows(self._records_checked(), self.rows, mode, share)
        return write_export(
            Path(target), kept, taken, mode, share, self.summary, self.provenance,
            None if removed is None else Path(removed),
        )  # fmt: skip

    def save(self, out: str | Path, *, overwrite: bool = False) -> Path:
        """Write the report files ``r3m audit`` writes into folder ``out`` (report.html,
        report.md, suspects.jsonl/csv, delta_hist.png, summary.json); an audit folder is
        updated file by file, any other folder refused unless ``overwrite`` (and then only
        r3m's files are replaced). Returns the folder."""
        claim = {"overwrite": overwrite, "writes": AUDIT_FILES}
        folder, lock = claim_locked(Path(out), "audit", "audit", **claim)
        with lock:
            write_outputs(folder, self.pairs, self.rows, self.scores, self.summary)
        return folder

    def _records_checked(self) -> Records:
        if self.summary["config"]["inject_flips"]:
            raise InputError(
                "this audit injected flips: its labels are not the data's; audit without "
                "inject_flips to clean the data"
            )
        return self.records


def _mode(drop: float | None, flip: float | None) -> tuple[str, float]:
    if (drop is None) == (flip is None):
        raise InputError("give exactly one of drop=SHARE or flip=SHARE")
    mode, share = ("drop", drop) if drop is not None else ("flip", flip)
    assert share is not None
    check_share(mode, share)
    return mode, share


def _encoder_choice(preset: str | None, encoder: str | None) -> tuple[str | None, str]:
    if preset is not None and encoder is not None:
        raise InputError("preset names an encoder; give preset or encoder, not both")
    if encoder is not None:
        return None, encoder
    preset = preset or "fast"
    if preset not in PRESETS:
        raise InputError(f"preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    return preset, PRESETS[preset]


def _config(options: dict[str, Any]) -> AuditConfig:
    unknown = sorted(set(options) - set(_OPTIONS))
    if unknown:
        raise InputError(f"unknown audit option {unknown[0]!r}; options: {', '.join(_OPTIONS)}")
    return AuditConfig(**options)


def _check_pairs(name: str, pairs: list[TextPair], config: AuditConfig) -> None:
    empty = sum(1 for pair in pairs if not pair.chosen.strip() or not pair.rejected.strip())
    if empty == len(pairs):
        raise DataError(
            f"{name}: every pair has an empty response ({empty} of {len(pairs)} rows); "
            "an audit needs pairs of two different, non-empty responses"
        )
    if len(pairs) < max(2, config.folds):
        raise DataError(
            f"{name}: {len(pairs)} pairs; an audit with {config.folds} folds needs more"
        )


def audit(
    data: Any,
    *,
    format: Format = "auto",
    split: str | None = None,
    preset: str | None = None,
    encoder: str | None = None,
    reward_model: str | Path | None = None,
    policy: str | Path | None = None,
    reference: str | Path | None = None,
    beta: float = 0.1,
    cache: str | Path | None = None,
    threads: int | None = None,
    precision: str = "auto",
    command: str | None = None,
    **options: Any,
) -> AuditResult:
    """Audit a preference data set: rank its pairs by how corrupted their labels look.

    Args:
        data: a path (JSONL(.gz), Parquet, a ``datasets`` folder, a folder of data files),
            a Hub id (``owner/name`` or ``owner/name:split``; offline from the datasets
            cache), a ``datasets.Dataset``/``DatasetDict``, a pandas DataFrame or a list of
            dicts, in TRL's standard or conversational format, HH transcripts or TL;DR.
        format: ``auto``, ``trl``, ``hh`` or ``tldr``.
        split: the split of a multi-split source (default ``train``, else its only split).
        preset: ``fast`` (default) or ``strong``; or give ``encoder`` instead.
        encoder: features for the head (``minilm``, ``smollm2@20``, a local causal LM, ...).
        reward_model: score pairs with this local sequence-classification reward model.
        policy: score pairs by this DPO policy's implicit reward (with ``reference``).
        reference: the policy's reference model.
        beta: the policy's DPO beta.
        cache: the feature and model cache folder (default ``~/.cache/r3m``).
        threads: torch threads (default: every core this process may use).
        precision: the encoder's arithmetic: ``auto`` (bfloat16 where the CPU runs it
            natively, else float32), ``float32``, ``bfloat16`` or ``int8``
            (:data:`r3m.audit.features.PRECISIONS`).
        command: how the card names the call (the CLI passes its command line).
        **options: :class:`~r3m.audit.config.AuditConfig` fields (``folds``, ``lam``,
            ``flag_share``, ``inject_flips``, ``seed``, ``scorer``, ...).

    Raises:
        InputError: bad data (naming the source, line or row and field) or bad options;
            nothing is written.
    """

    config = _config(options)
    preset, encoder = _encoder_choice(preset, encoder)
    if config.scorer == "cleanlab":
        check_cleanlab_installed()
    if (policy is None) != (reference is None):
        raise InputError("policy and reference go together (a DPO policy and its reference)")
    if threads is None:
        threads = usable_cores()
    if isinstance(threads, bool) or not isinstance(threads, int) or not 1 <= threads <= MAX_COUNT:
        raise InputError(f"threads must be an integer in [1, {MAX_COUNT}], got {threads!r}")

    precision = resolve_precision(precision)
    if not (isinstance(beta, (int, float)) and math.isfinite(beta) and beta > 0):
        raise InputError(f"beta (the policy's DPO beta) must be a finite number > 0, got {beta!r}")
    torch.set_num_threads(threads)
    start = time.perf_counter()
    records = load_records(data, split)
    pairs = records.pairs(format)
    _check_pairs(records.name, pairs, config)
    dpo_pair = None if policy is None else (Path(policy), Path(reference))  # type: ignore[arg-type]
    scores, features = score_pairs(
        pairs, config, None if cache is None else Path(cache),
        None if reward_model is None else Path(reward_model), dpo_pair, beta, encoder,
        precision,
    )  # fmt: skip
    summary: dict[str, Any] = {
        "data": records.name,
        "pairs": len(pairs),
        "features": features,
        "preset": preset,
        "precision": precision,
        "threads": threads,
        "scorer": "reward_model" if reward_model else "dpo" if dpo_pair else "head",
        "config": dataclasses.asdict(config),
        "lam": scores.lam,
        "lam_rule": config.lam_rule,
        "corruption_estimate": scores.corruption_estimate,
        "flagged": int(scores.flagged.sum()),
        "sparsity": scores.sparsity,
        "heldout_accuracy": scores.accuracy,
        "seconds": time.perf_counter() - start,
    }
    if scores.injected.size:
        summary["detection"] = detection(scores)
    sha, sha_of = records.sha256()
    provenance = {
        "source": records.name,
        "source_kind": records.kind,
        "sha256": sha,
        "sha256_of": sha_of,
        "encoder": encoder if reward_model is None and policy is None else None,
        "command": command or _call(data, preset, encoder, options),
    }
    return AuditResult(build_rows(pairs, scores), summary, records, pairs, scores, provenance)


def _call(data: Any, preset: str | None, encoder: str, options: dict[str, Any]) -> str:
    """How a Python call reads in the card: ``r3m.audit.audit('file', preset='fast', ...)``."""
    shown = repr(str(data)) if isinstance(data, (str, Path)) else f"<{type(data).__name__}>"
    given = {"preset": preset} if preset else {"encoder": encoder}
    given.update(options)
    return f"r3m.audit.audit({shown}, {', '.join(f'{k}={v!r}' for k, v in given.items())})"


def run_audit_folder_check(out: Path, overwrite: bool) -> None:
    """Refuse an ``--out`` that is not r3m's audit folder before any work is done."""
    claim_output(out, "audit", overwrite=overwrite, create=False, writes=AUDIT_FILES)
