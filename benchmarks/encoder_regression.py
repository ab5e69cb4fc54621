"""MiniLM float32 on one thread, the same texts, under whichever r3m is on the path.

Times ``MiniLMEncoder(cache_dir=None).encode`` (an API every version since the audit's
first has) on texts written by ``benchmarks/encoder_paths.py --dump-texts``, after an
8-text warm-up, ``--repeats`` times. Run it once per checkout to compare two commits on
one machine::

    python benchmarks/encoder_paths.py --dump-texts /tmp/texts.json
    git worktree add /tmp/old 8d4cf4f
    for src in /tmp/old/src src; do
        PYTHONPATH=$src python benchmarks/encoder_regression.py /tmp/texts.json --label $src
    done
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from r3m.audit.features import MiniLMEncoder


def main() -> None:
    """Time the encodings and print one line each."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("texts", help="a JSON list of texts")
    parser.add_argument("--label", default="r3m")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with open(args.texts, encoding="utf-8") as handle:
        texts = json.load(handle)
    encoder = MiniLMEncoder(cache_dir=None)
    encoder.encode(texts[:8])
    for repeat in range(args.repeats):
        encoder.cache.vectors.clear()
        start = time.perf_counter()
        encoder.encode(texts)
        seconds = time.perf_counter() - start
        print(f"{args.label} repeat {repeat}: {seconds:.2f} s, {len(texts) / seconds:.1f} texts/s")


if __name__ == "__main__":
    main()
