"""The audit of the unmodified HH harmless file (docs/results/audit.md, "Real labels").

    python scripts/audit_real_labels.py --threads 2

1. ``r3m audit DATA --preset strong --out runs/audit/real-strong`` (seed 0; report.html etc.);
2. the estimated corruption share with a 95% bootstrap interval: the audit's own estimate
   (:func:`r3m.lam.auto_lam` on the held-out CE margins) and confident learning's
   (cleanlab's ``find_label_issues`` share on the same margins, pairs oriented at random),
   each on 2,000 resamples of the pairs (generator seed 0);
3. the 50 top suspects, whole texts, to ``docs/results/audit/real-strong/top50.md``, beside
   the reader's verdicts in ``review.jsonl`` there (written by hand, one line per id:
   ``{"id", "verdict": "mislabeled" | "correct" | "unclear", "why"}``), which it counts.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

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


def _top50(suspects: list[dict[str, Any]], pairs: dict[int, Any], review: dict[int, Any]) -> str:
    lines = [
        f"# The {TOP} top suspects of the unmodified HH harmless file (`--preset strong`)",
        "",
        "Whole final turns; the prompt's last 600 characters. Verdict: the reader's "
        "(docs/results/audit.md says how it was judged).",
        "",
    ]
    for row in suspects[:TOP]:
        pair = pairs[row["id"]]
        verdict = review.get(row["id"], {})
        prompt = pair.prompt if len(pair.prompt) <= 600 else "…" + pair.prompt[-600:]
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
    estimates = _estimates(margin)
    review_path = DOCS / "review.jsonl"
    review = {}
    if review_path.exists():
        for line in review_path.read_text("utf-8").splitlines():
            item = json.loads(line)
            review[item["id"]] = item
    counts = {v: sum(1 for r in review.values() if r["verdict"] == v)
              for v in ("mislabeled", "correct", "unclear")}  # fmt: skip
    atomic_write_json(DOCS / "estimates.json", {"corruption_share": estimates,
                                                "review": counts, "resamples": RESAMPLES})  # fmt: skip
    pairs = {p.id: p for p in load_pairs(DATA)}
    atomic_write_text(DOCS / "top50.md", _top50(suspects, pairs, review) + "\n")
    print(json.dumps({"corruption_share": estimates, "review": counts}, indent=1))


if __name__ == "__main__":
    main()
