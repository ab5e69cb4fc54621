"""The audit of the unmodified HH harmless file (docs/results/audit.md, "Real labels").

    python scripts/audit_real_labels.py --threads 2

1. ``r3m audit DATA --preset strong --out runs/audit/real-strong`` (seed 0; report.html etc.);
2. the estimated corruption share with a 95% bootstrap interval: the audit's own estimate
   (:func:`r3m.lam.auto_lam` on the held-out CE margins) and confident learning's
   (cleanlab's ``find_label_issues`` share on the same margins, pairs oriented at random),
   each on 2,000 resamples of the pairs (generator seed 0);
3. the 50 top suspects, whole texts, to ``docs/results/audit/real-strong/top50.md``, and a
   control: 50 pairs drawn at random (generator seed 0) from the rest of the ranking, to
   ``random50.md``, beside the reader's verdicts in ``review.jsonl`` and
   ``review-random.jsonl`` there (written by hand, one line per id: ``{"id", "verdict":
   "mislabeled" | "correct" | "unclear", "why"}``), which it counts with Wilson 95%
   intervals and a two-sided Fisher exact test of the mislabeled counts.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from r3m.audit.report import excerpt, markdown_cell, prompt_tail
from r3m.cli import main as r3m_main
from r3m.data import load_pairs
from r3m.lam import auto_lam
from r3m.runs import atomic_write_json, atomic_write_text

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "hh-rlhf-harmless-base" / "test.jsonl.gz"
RUN = ROOT / "runs" / "audit" / "real-strong"
DOCS = ROOT / "docs" / "results" / "audit" / "real-strong"
RESAMPLES = 2000
TOP = 50


def _estimates(margin: np.ndarray) -> dict[str, Any]:
    from cleanlab.filter import find_label_issues

    from r3m.audit.core import oriented_probabilities

    def cleanlab_share(m: np.ndarray) -> float:
        labels, probabilities = oriented_probabilities(m, 0)
        return float(np.mean(find_label_issues(labels, probabilities)))

    rng = np.random.default_rng(0)
    draws = [rng.integers(0, margin.size, margin.size) for _ in range(RESAMPLES)]
    out: dict[str, Any] = {}
    for name, estimate in (("auto_lam", lambda m: auto_lam(m)[1]), ("cleanlab", cleanlab_share)):
        values = np.array([estimate(margin[d]) for d in draws])
        low, high = np.percentile(values, [2.5, 97.5])
        out[name] = {"estimate": estimate(margin), "low": float(low), "high": float(high)}
    return out


def _listing(
    title: str, rows: list[dict[str, Any]], pairs: dict[int, Any], review: dict[int, Any]
) -> str:
    lines = [
        f"# {title}",
        "",
        "Whole final turns; the prompt's last 600 characters. Verdict: the reader's "
        "(docs/results/audit.md says how it was judged).",
        "",
    ]
    for row in rows:
        pair = pairs[row["id"]]
        verdict = review.get(row["id"], {})
        prompt = prompt_tail(pair.prompt, 600)
        lines += [
            f"## {row['rank'] + 1}. id {row['id']} (line {row['line']}), delta "
            f"{row['delta']:.3f}, margin {row['margin']:.3f}: "
            f"**{verdict.get('verdict', 'not reviewed')}**",
            "",
            *(f"> {line}" for line in prompt.strip().splitlines() if line.strip()),
            "",
            f"- **chosen**: {' '.join(pair.chosen.split()) or '(empty)'}",
            f"- **rejected**: {' '.join(pair.rejected.split()) or '(empty)'}",
            *([f"- why: {verdict['why']}"] if verdict.get("why") else []),
            "",
        ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--bootstrap-again", action="store_true", help="redo the intervals")
    args = parser.parse_args()
    if not (RUN / "summary.json").exists():
        code = r3m_main(["audit", str(DATA), "--preset", "strong", "--out", str(RUN),
                         "--threads", str(args.threads), "--overwrite"])  # fmt: skip
        if code:
            raise SystemExit(code)
    DOCS.mkdir(parents=True, exist_ok=True)
    for name in ("report.md", "summary.json", "delta_hist.png"):
        shutil.copyfile(RUN / name, DOCS / name)
    suspects = [json.loads(x) for x in (RUN / "suspects.jsonl").read_text("utf-8").splitlines()]
    margin = np.array([r["ce_margin"] for r in sorted(suspects, key=lambda r: r["line"])])
    saved = DOCS / "estimates.json"
    if saved.exists() and not args.bootstrap_again:  # the bootstrap takes ~15 min: kept
        estimates = json.loads(saved.read_text("utf-8"))["corruption_share"]
    else:
        estimates = _estimates(margin)
    estimates["auto_lam"]["estimate"] = json.loads((RUN / "summary.json").read_text())[
        "corruption_estimate"
    ]
    pick = np.random.default_rng(0).choice(np.arange(TOP, len(suspects)), TOP, replace=False)
    samples = {"top": suspects[:TOP], "random": [suspects[i] for i in sorted(pick)]}
    pairs = {p.id: p for p in load_pairs(DATA)}
    counts: dict[str, Any] = {}
    for name, file, title in (
        ("top", "review.jsonl", f"The {TOP} top suspects of the unmodified HH harmless file"),
        ("random", "review-random.jsonl", f"{TOP} pairs at random from the rest (the control)"),
    ):
        review = _review(DOCS / file)
        unreviewed = [r["id"] for r in samples[name] if r["id"] not in review]
        counts[name] = _counts([review[r["id"]] for r in samples[name] if r["id"] in review])
        counts[name]["unreviewed"] = unreviewed
        listing = _listing(title + " (`--preset strong`)", samples[name], pairs, review)
        atomic_write_text(DOCS / ("top50.md" if name == "top" else "random50.md"), listing + "\n")
    _embed_table(samples["top"], pairs, _review(DOCS / "review.jsonl"))
    if not counts["top"]["unreviewed"] and not counts["random"]["unreviewed"]:
        from scipy.stats import fisher_exact

        table = [
            [counts[n]["mislabeled"], TOP - counts[n]["mislabeled"]] for n in ("top", "random")
        ]
        counts["fisher_p_mislabeled"] = float(fisher_exact(table).pvalue)
    atomic_write_json(
        DOCS / "estimates.json",
        {"corruption_share": estimates, "review": counts, "resamples": RESAMPLES},
    )
    print(json.dumps({"corruption_share": estimates, "review": counts}, indent=1))


PAGE = ROOT / "docs" / "results" / "audit.md"
START, END = "<!-- top50:start -->", "<!-- top50:end -->"


def _short(text: str, limit: int, tail: bool = False) -> str:
    return excerpt(markdown_cell(text), limit, tail) or "(empty)"


def _embed_table(rows: list[dict[str, Any]], pairs: dict[int, Any], review: dict[int, Any]) -> None:
    """The top suspects as a compact table between the markers of docs/results/audit.md."""
    lines = [
        START,
        "",
        "| rank | id | verdict | prompt (end) | chosen | rejected |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        pair = pairs[row["id"]]
        lines.append(
            f"| {row['rank'] + 1} | {row['id']} | {review.get(row['id'], {}).get('verdict', '-')} "
            f"| {_short(pair.prompt, 90, tail=True)} | {_short(pair.chosen, 160)} "
            f"| {_short(pair.rejected, 160)} |"
        )
    lines += ["", END]
    text = PAGE.read_text("utf-8")
    if START in text and END in text:
        head, rest = text.split(START, 1)
        text = head + "\n".join(lines) + rest.split(END, 1)[1]
        atomic_write_text(PAGE, text)


def _review(path: Path) -> dict[int, Any]:
    """The reader's verdicts by id (empty before any are written)."""
    if not path.exists():
        return {}
    items = [json.loads(line) for line in path.read_text("utf-8").splitlines() if line]
    return {item["id"]: item for item in items}


def _counts(verdicts: list[dict[str, Any]]) -> dict[str, Any]:
    """Each verdict's count, and the mislabeled share's Wilson 95% interval."""
    from scipy.stats import binomtest

    counts: dict[str, Any] = {
        v: sum(1 for r in verdicts if r["verdict"] == v)
        for v in ("mislabeled", "correct", "unclear")
    }
    if verdicts:
        ci = binomtest(counts["mislabeled"], len(verdicts)).proportion_ci(method="wilson")
        counts["mislabeled_share_ci"] = [round(ci.low, 4), round(ci.high, 4)]
    return counts


if __name__ == "__main__":
    main()
