"""The audits behind docs/results/audit.md, on the real HH-RLHF harmless-base test file.

Each variant is one ``r3m audit`` command (printed before it runs); reports go to
``docs/results/audit/<variant>/`` (report.md, summary.json, delta_hist.png; the full suspect
lists stay in ``runs/audit/``), then a summary table is printed. ``--cold`` first times one
audit with an empty embedding cache.

Run: ``python scripts/audit_results.py [--cold] [--warm-layers] [--only VARIANT ...]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT.parent / "shared" / "data" / "hh-rlhf-harmless-base" / "test.jsonl.gz"
DOCS = ROOT / "docs" / "results" / "audit"
RUNS = ROOT / "runs" / "audit"
CACHE = ROOT / "runs" / "cache"
LAYER20 = ["--inject-flips", "0.1", "--encoder", "smollm2@20"]
RIDGE = ["--head", "linear", "--weight-decay", "1.0", "--epochs", "40"]
"""A linear head with strong L2 (ridge-like), 40 epochs: the audit default."""
VARIANTS = {
    "real": [],
    "real-lam0.7": ["--lam", "0.7"],
    "real-lam0.1": ["--lam", "0.1"],
    "flip10": ["--inject-flips", "0.1"],
    "flip10-linear": ["--inject-flips", "0.1", "--head", "linear"],
    "flip10-ensemble5": ["--inject-flips", "0.1", "--ensemble", "5"],
    "flip10-in-sample": ["--inject-flips", "0.1", "--folds", "1"],
    # a stronger reward signal: SmolLM2-135M-Instruct features, alone and joined
    "flip10-smollm2": ["--inject-flips", "0.1", "--encoder", "smollm2"],
    "flip10-smollm2-linear": ["--inject-flips", "0.1", "--encoder", "smollm2", "--head", "linear"],
    "flip10-both-linear": [
        "--inject-flips",
        "0.1",
        "--encoder",
        "minilm+smollm2",
        "--head",
        "linear",
    ],
    "flip10-both-ensemble5": [
        "--inject-flips",
        "0.1",
        "--encoder",
        "minilm+smollm2",
        "--ensemble",
        "5",
    ],
    "real-smollm2": ["--encoder", "smollm2"],
    # which SmolLM2 layer (of 30): middle layers often carry more of what a probe reads
    **{
        f"flip10-smollm2-layer{layer}": ["--inject-flips", "0.1", "--encoder", f"smollm2@{layer}"]
        for layer in (10, 15, 20, 25)
    },
    "flip10-smollm2-layer20-ensemble5": [
        "--inject-flips",
        "0.1",
        "--encoder",
        "smollm2@20",
        "--ensemble",
        "5",
    ],
    "flip10-both-layer20-ensemble5": [
        "--inject-flips",
        "0.1",
        "--encoder",
        "minilm+smollm2@20",
        "--ensemble",
        "5",
    ],
    # a ridge head: linear, strong L2, longer training; seeds 1-2 re-draw the
    # folds, the injected flips and the heads (for the MLP layer-20 row too)
    **{f"flip10-smollm2-layer20-seed{seed}": [*LAYER20, "--seed", seed] for seed in "12"},
    "flip10-ridge": ["--inject-flips", "0.1", *RIDGE],
    "flip10-smollm2-layer20-ridge": [*LAYER20, *RIDGE],
    **{
        f"flip10-smollm2-layer20-ridge-seed{seed}": [*LAYER20, *RIDGE, "--seed", seed]
        for seed in "12"
    },
    "flip10-both-layer20-ridge": [*LAYER20[:3], "minilm+smollm2@20", *RIDGE],
    "real-smollm2-layer20-ridge": ["--encoder", "smollm2@20", *RIDGE],
    "real-ridge": RIDGE,
    # does cross-fitting still matter when the head is too constrained to memorize?
    "flip10-ridge-in-sample": ["--inject-flips", "0.1", *RIDGE, "--folds", "1"],
    "flip10-smollm2-layer20-ridge-in-sample": [*LAYER20, *RIDGE, "--folds", "1"],
}
MLP_HEAD = ["--head", "mlp", "--weight-decay", "0.01", "--epochs", "20"]
"""The MLP head (later flags override) that the variants without their own head settings use."""
VARIANTS = {
    name: flags if "--weight-decay" in flags else [*MLP_HEAD, *flags]
    for name, flags in VARIANTS.items()
}
WARM_LAYERS = (10, 15, 20, 25)
"""SmolLM2 layers ``--warm-layers`` encodes in one pass (one forward a batch for all)."""


def warm_layers(layers: tuple[int, ...], cache: Path, threads: int) -> float:
    """Fill the embedding caches of ``smollm2@L`` for every ``L`` in one pass over the HH
    texts; returns the wall time."""
    import torch

    from r3m.audit.features import encode_jointly, encoder_for, pair_texts
    from r3m.data import load_pairs

    torch.set_num_threads(threads)
    start = time.perf_counter()
    encoders = [encoder_for(f"smollm2@{layer}", cache, cache / "models") for layer in layers]
    for encoder in encoders[1:]:
        encoder.model = encoders[0].model  # type: ignore[union-attr]  # one model serves all
    encode_jointly(encoders, pair_texts(load_pairs(DATA)))  # type: ignore[arg-type]
    return time.perf_counter() - start


def audit(name: str, args: list[str], cache: Path, threads: int = 1) -> float:
    """Run one variant; returns its wall time."""
    command = [
        sys.executable,
        "-m",
        "r3m.cli",
        "audit",
        str(DATA),
        "--out",
        str(RUNS / name),
        "--cache",
        str(cache),
        "--threads",
        str(threads),
        *args,
    ]
    print("$ r3m audit", " ".join(command[4:]), flush=True)
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    """Run the variants and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cold", action="store_true", help="also time a cold-cache audit")
    parser.add_argument("--only", nargs="*", default=None, help="run just these variants")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per audit")
    parser.add_argument(
        "--warm-layers", action="store_true", help=f"first encode SmolLM2 layers {WARM_LAYERS}"
    )
    args = parser.parse_args()
    timings = {}
    if args.warm_layers:
        seconds = warm_layers(WARM_LAYERS, CACHE, args.threads)
        print(f"SmolLM2 layers {WARM_LAYERS} encoded in one pass: {seconds:.0f} s", flush=True)
    if args.cold:
        with tempfile.TemporaryDirectory() as empty:
            timings["cold"] = audit("real", [], Path(empty))
    for name, extra in VARIANTS.items():
        if args.only is not None and name not in args.only:
            continue
        timings[name] = audit(name, extra, CACHE, args.threads)
        target = DOCS / name
        target.mkdir(parents=True, exist_ok=True)
        for file in ("report.md", "summary.json", "delta_hist.png"):
            shutil.copy2(RUNS / name / file, target / file)
    print(
        "\n| variant | features | head | folds | lam | sparsity | held-out accuracy | AUROC | "
        "precision@k | flagged precision / recall | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in VARIANTS:
        if not (DOCS / name / "summary.json").exists():
            continue
        s = json.loads((DOCS / name / "summary.json").read_text())
        flags = dict(zip(VARIANTS[name][::2], VARIANTS[name][1::2], strict=False))
        encoder = flags.get("--encoder", "minilm")
        c, d = s["config"], s.get("detection")
        head = c["head"] + (f" x{c['ensemble']}" if c["ensemble"] > 1 else "")
        if (c["weight_decay"], c["epochs"]) != (0.01, 20):  # other than MLP_HEAD's
            head += f" (L2 {c['weight_decay']:g}, {c['epochs']} ep)"
        if c["seed"]:
            head += f", seed {c['seed']}"
        quality = (
            f"{d['auroc']:.3f} | {d['precision_at_k']:.3f} | "
            f"{d['flagged_precision']:.2f} / {d['flagged_recall']:.2f}"
            if d
            else "- | - | -"
        )
        wall = f"{timings[name]:.0f}" if name in timings else "(not rerun)"
        print(
            f"| {name} | {encoder} | {head} | {c['folds']} | {s['lam']:.3g} ({c['lam']}) | "
            f"{s['sparsity']:.2%} | {s['heldout_accuracy']:.1%} | {quality} | {wall} |"
        )
    if "cold" in timings:
        print(f"\ncold cache (embedding all 9,248 texts): {timings['cold']:.0f} s")


if __name__ == "__main__":
    main()
