"""The audit's report: scoring the pairs (:func:`score_pairs`), their ranked rows, and the
files a data team can act on (:func:`write_outputs`; :mod:`r3m.audit.api` runs them).

Outputs (each written by an atomic rename, summary.json last, so an audit never leaves a
partial report): ``suspects.jsonl`` and
``suspects.csv`` (every pair, most suspicious first: id, rank, delta, margins, fold, flags,
excerpts), ``delta_hist.png``, ``summary.json``, ``report.md`` and ``report.html`` (the
ranked pairs with their whole responses, to search and sort in a browser).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from r3m.audit.config import AuditConfig
from r3m.audit.core import PairScores, audit_features, audit_margins
from r3m.audit.features import encoder_for, pair_features
from r3m.audit.html import HTML_ROWS, render_html
from r3m.audit.scorers import implicit_reward_margins, reward_model_margins
from r3m.data import TextPair
from r3m.losses import r3m_threshold
from r3m.plots import plot_audit_margins
from r3m.runs import (
    atomic_write_json,
    atomic_write_text,
    default_cache_dir,
    write_jsonl,
)

__all__ = [
    "AUDIT_FILES",
    "build_rows",
    "default_cache_dir",
    "excerpt",
    "markdown_cell",
    "prompt_tail",
    "score_pairs",
    "write_outputs",
]

EXCERPT = 240
"""Characters of each text that suspects.jsonl/csv and report.md keep."""
PROMPT_TAIL = 1500
"""Characters of each prompt's end that report.html shows (responses: whole)."""
FLAGGED_BY = {"r3m": "delta > 0", "cleanlab": "cleanlab's find_label_issues on the CE margins"}
"""How each scorer of ``AuditConfig.scorer`` picks its suspects, in words."""


def _describe_encoder(name: str) -> str:
    """One encoder of ``--encoder`` in words (``smollm2@20``: layer 20 of SmolLM2)."""
    if name == "minilm":
        return "all-MiniLM-L6-v2 embeddings"
    base, _, layer = name.partition("@")
    model = "SmolLM2-135M-Instruct" if base == "smollm2" else base
    where = f"layer-{layer}" if layer else "last-layer"
    return f"{model} {where} features (token mean, last token)"


def excerpt(text: str, limit: int = EXCERPT, tail: bool = False) -> str:
    """``text`` on one line (each run of whitespace one space), cut to its first ``limit``
    characters (its last when ``tail``) with an ellipsis where it was cut."""
    flat = " ".join(text.split())
    if len(flat) <= limit:
        return flat
    return "…" + flat[-limit:] if tail else flat[:limit] + "…"


def prompt_tail(prompt: str, limit: int = PROMPT_TAIL) -> str:
    """The last ``limit`` characters of ``prompt`` (lines kept), with an ellipsis where it
    was cut."""
    return prompt if len(prompt) <= limit else "…" + prompt[-limit:]


def build_rows(pairs: list[TextPair], result: PairScores) -> list[dict[str, Any]]:
    """Every pair's row of suspects.jsonl, most suspicious first."""
    injected = result.injected if result.injected.size else np.zeros(len(pairs), bool)
    fold = result.fold if result.fold.size else None
    quality = result.label_quality if result.label_quality.size else None
    rows = []
    for i in np.argsort(result.rank):
        pair = pairs[i]
        chosen, rejected = (
            (pair.rejected, pair.chosen) if injected[i] else (pair.chosen, pair.rejected)
        )
        row: dict[str, Any] = {
            "id": pair.id,
            "rank": int(result.rank[i]),
            "delta": round(float(result.delta[i]), 6),
            "margin": round(float(result.margin[i]), 6),
            "ce_margin": round(float(result.ce_margin[i]), 6),
            "flagged": bool(result.flagged[i]),
            "injected_flip": bool(injected[i]),
            "fold": int(fold[i]) if fold is not None else None,
            "line": pair.line,
            "prompt": excerpt(pair.prompt, tail=True),
            "chosen": excerpt(chosen),
            "rejected": excerpt(rejected),
        }
        if quality is not None:
            row["label_quality"] = round(float(quality[i]), 6)
        rows.append(row)
    return rows


def markdown_cell(text: str) -> str:
    """``text`` safe inside a markdown table cell (pipes escaped, on one line)."""
    return text.replace("|", "\\|").replace("\n", " ")


def _markdown(summary: dict[str, Any], rows: list[dict[str, Any]], top: int) -> str:
    s = summary
    folds = s["config"]["folds"]
    fitting = (
        f"with {folds}-fold cross-fitting (each pair scored by a model that never saw it)"
        if folds > 1
        else "in-sample (each pair scored by a model trained on it)"
    )
    intro = (
        f"{s['pairs']} pairs. A reward head on {s['features']} was fitted {fitting}; "
        if s["scorer"] == "head"
        else f"{s['pairs']} pairs, scored by {s['features']}; "
    )
    lines = [
        f"# Preference audit of `{s['data']}`",
        "",
        intro + f"its margin agrees with the label on {s['heldout_accuracy']:.1%} of pairs.",
        "",
        f"- **Suspects ({FLAGGED_BY[s['config']['scorer']]}): {s['flagged']} of {s['pairs']}, "
        f"share {s['sparsity']:.2%}**",
        f"- lambda = {s['lam']:.4f} ({s['lam_rule']}); estimated corruption rate "
        f"{s['corruption_estimate']:.1%}",
        f"- time: {s['seconds']:.1f} s",
        "",
    ]
    if "detection" in s:
        d = s["detection"]
        lines += [
            f"Injected flips: {d['k']} pairs ({s['config']['inject_flips']:.0%}) were swapped "
            f"before the audit. Against that truth: AUROC {d['auroc']:.3f}, precision@{d['k']} "
            f"{d['precision_at_k']:.3f} (random: {d['random_precision']:.3f}), recall@{d['k']} "
            f"{d['recall_at_k']:.3f}; the flagged set has precision {d['flagged_precision']:.3f} "
            f"and recall {d['flagged_recall']:.3f}.",
            "",
        ]
    lines += [
        "![delta histogram](delta_hist.png)",
        "",
        "How to act: re-annotate or drop the pairs at the top of the list; a large delta means "
        "the reward learned from all other pairs strongly prefers the *rejected* response. "
        "Every pair is in suspects.csv / suspects.jsonl, ranked.",
        "",
        f"## Top {min(top, len(rows))} suspects",
        "",
        "| rank | id | delta | margin | prompt (end) | chosen | rejected |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows[:top]:
        mark = " (injected)" if row["injected_flip"] else ""
        lines.append(
            f"| {row['rank'] + 1} | {row['id']}{mark} | {row['delta']:.3f} | {row['margin']:.3f} "
            f"| {markdown_cell(row['prompt'][-120:])} | {markdown_cell(row['chosen'][:160])} "
            f"| {markdown_cell(row['rejected'][:160])} |"
        )
    return "\n".join(lines) + "\n"


def _histogram(result: PairScores, path: Path) -> None:
    plot_audit_margins(result.margin, result.flagged, r3m_threshold(result.lam), path)


def score_pairs(
    pairs: list[TextPair],
    config: AuditConfig,
    cache_dir: Path | None,
    reward_model: Path | None,
    dpo_pair: tuple[Path, Path] | None,
    beta: float,
    encoder: str,
    precision: str = "float32",
) -> tuple[PairScores, str]:
    """The audit result and a description of the features it used: an external reward model,
    a DPO policy's implicit reward, or cross-fitted heads on encoder features."""
    if reward_model is not None:
        result = audit_margins(reward_model_margins(reward_model, pairs), config)
        return result, f"the reward model {reward_model} (no head trained, no cross-fitting)"
    if dpo_pair is not None:
        margins = implicit_reward_margins(dpo_pair[0], dpo_pair[1], pairs, beta)
        policy, reference = dpo_pair
        return audit_margins(margins, config), (
            f"the implicit reward of policy {policy} vs reference {reference}"
        )

    cache = cache_dir if cache_dir is not None else default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)  # a cache the system refuses: found before the work
    chosen, rejected = pair_features(
        pairs, encoder_for(encoder, cache, cache / "models", precision)
    )
    described = " + ".join(_describe_encoder(part) for part in encoder.split("+"))
    return audit_features(chosen, rejected, config), (
        f"{described} of prompt+response and response (left-truncated to 256 tokens), {precision}"
    )


def _page_rows(pairs: list[TextPair], rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``rows``, the first :data:`HTML_ROWS` (those the page lists) with the whole responses
    (sides as audited) and the prompt's end; the rest as they are, for the page's counts and
    detection curve."""
    by_id = {pair.id: pair for pair in pairs}
    page = []
    for row in rows[:HTML_ROWS]:
        pair = by_id[row["id"]]
        chosen, rejected = (
            (pair.rejected, pair.chosen) if row["injected_flip"] else (pair.chosen, pair.rejected)
        )
        page.append(
            {
                **row,
                "prompt": prompt_tail(pair.prompt).strip(),
                "chosen": chosen,
                "rejected": rejected,
            }
        )
    return page + rows[HTML_ROWS:]


def write_outputs(
    out: Path,
    pairs: list[TextPair],
    rows: list[dict[str, Any]],
    result: PairScores,
    summary: dict[str, Any],
) -> None:
    """The audit's files, each by an atomic rename; summary.json, last, marks it complete."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    write_jsonl(out / "suspects.jsonl", rows, ensure_ascii=False)
    atomic_write_text(out / "suspects.csv", buffer.getvalue())
    _histogram(result, out / "delta_hist.png")
    atomic_write_text(out / "report.md", _markdown(summary, rows, summary["config"]["top"]))
    atomic_write_text(
        out / "report.html",
        render_html(summary, _page_rows(pairs, rows), result.delta, result.margin),
    )
    atomic_write_json(out / "summary.json", summary)


AUDIT_FILES = (
    "suspects.jsonl",
    "suspects.csv",
    "delta_hist.png",
    "report.md",
    "report.html",
    "summary.json",
)
"""What an audit writes into its folder."""
