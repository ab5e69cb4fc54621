"""The gold-judged LM experiment of docs/results/lm.md as configs and one run function.

Controlled sentiment (:mod:`r3m.lm.sentiment`): SmolLM2-135M-Instruct is the reference
policy; of 400 templated opinion requests the first ``train_prompts`` get ``samples``
temperature-1 samples each (every two of a prompt make a pair), labelled by VADER (the gold
reward); the last ``eval_prompts`` are held out. A run corrupts the training labels (a random
share, or a stochastic teacher), optionally audits and cleans the file first, trains one
method with LoRA from the reference and is judged by the gold reward against the reference's
samples on the held-out prompts.

A run is a :class:`SentimentRun`; its spec ``method:flip:seed[:lam][:lr=LR][:beta=B]
[:share=Q][:clean=MODE]`` (flip ``st<tau>``: a stochastic teacher) is the run's name in
results tables (:attr:`SentimentRun.name`), and :func:`plan` lists the named designs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from r3m.config import check_positive_floats, check_positive_ints, check_seed, is_number
from r3m.data import load_pairs
from r3m.errors import InputError
from r3m.lm import sentiment
from r3m.models import materialize_smollm2
from r3m.noise import label_ordered_pairs
from r3m.runs import atomic_write_json, atomic_write_text, default_cache_dir, write_jsonl
from r3m.seeding import generator
from r3m.stats import auroc, corruption_split

__all__ = [
    "DEFAULT_BETA",
    "DEFAULT_LR",
    "LAM",
    "SentimentConfig",
    "SentimentRun",
    "SentimentTask",
    "build_data",
    "plan",
    "run_sentiment",
    "sentiment_config",
]

DEFAULT_LR = 5e-3
"""The shared learning rate (a run's name states its lr only where it differs)."""
DEFAULT_BETA = 0.5
"""The shared DPO beta (likewise)."""
LAM = 0.5
"""R^3M-DPO's lambda when neither lam nor lam_share is given: threshold log(1/lam - 1) = 0
caps exactly the pairs the policy disagrees with."""
PLANS = (
    "main", "baselines", "flips", "lam", "stochastic", "design-c", "lam-share", "audit-clean",
    "audit-both",
)  # fmt: skip


@dataclass(frozen=True)
class SentimentTask:
    """The data every run of one design shares."""

    samples: int = 4
    """Responses sampled per training prompt (every two make a pair)."""
    train_prompts: int = 50
    """Training prompts (the first of the shuffled 400)."""
    eval_prompts: int = 200
    """Held-out prompts (the last of the shuffled 400)."""
    epochs: float = 2.0
    """Training epochs of every run."""

    def __post_init__(self) -> None:
        check_positive_ints(self, ("samples", "train_prompts", "eval_prompts"))
        if self.samples < 2:
            raise InputError(f"samples must be at least 2 (a pair), got {self.samples}")
        if self.train_prompts + self.eval_prompts > 400:
            raise InputError(
                f"train_prompts + eval_prompts must be at most 400, got "
                f"{self.train_prompts + self.eval_prompts}"
            )
        check_positive_floats(self, ("epochs",))

    @property
    def data_name(self) -> str:
        """The folder name of this task's pairs and reference samples."""
        return f"k{self.samples}-p{self.train_prompts}-e{self.eval_prompts}"


@dataclass(frozen=True)
class SentimentRun:
    """One run of the experiment."""

    method: str = "dpo"
    """A method of ``r3m lm dpo --method`` (``r3m.lm.baselines.METHODS``)."""
    flip: float = 0.0
    """Share of the training labels swapped at random, in [0, 0.5)."""
    tau: float | None = None
    """A stochastic teacher instead of random flips: each pair keeps the gold order with
    probability sigmoid(gold gap / tau)."""
    seed: int = 0
    """Seeds the flips (or the teacher), the training and the audit."""
    lam: float | None = None
    """R^3M-DPO's raw lambda (unset: :data:`LAM`, unless lam_share is given)."""
    lam_share: float | None = None
    """R^3M-DPO at lam_share instead of a raw lambda."""
    lr: float | None = None
    """Learning rate (unset: :data:`DEFAULT_LR`)."""
    beta: float | None = None
    """DPO beta (unset: :data:`DEFAULT_BETA`)."""
    clean: Literal["drop", "flip"] | None = None
    """Audit the corrupted file first (r3m audit, fast preset) and drop or flip back as many
    top suspects as the audit's estimated corruption rate says."""

    def __post_init__(self) -> None:
        from r3m.lm.baselines import METHODS  # lazy: torch

        if self.method not in METHODS:
            raise InputError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not is_number(self.flip) or not 0.0 <= self.flip < 0.5:
            raise InputError(f"flip must lie in [0, 0.5), got {self.flip!r}")
        if self.tau is not None and (not is_number(self.tau) or not 0 < self.tau < math.inf):
            raise InputError(f"tau must be a positive number, got {self.tau!r}")
        if self.tau is not None and self.flip:
            raise InputError("give flip or tau (a stochastic teacher), not both")
        check_seed(self)
        if self.lam is not None and self.lam_share is not None:
            raise InputError("give lam or lam_share, not both")
        check_positive_floats(
            self, tuple(n for n in ("lr", "beta") if getattr(self, n) is not None)
        )
        if self.clean not in (None, "drop", "flip"):
            raise InputError(f"clean must be drop or flip, got {self.clean!r}")
        if self.clean is not None and self.tau is not None:
            raise InputError("clean= audits random flips; not with a stochastic teacher")

    @classmethod
    def from_spec(cls, spec: str) -> SentimentRun:
        """``method:flip:seed[:lam][:lr=LR][:beta=B][:share=Q][:clean=MODE]`` as a run.

        Raises:
            InputError: for a malformed spec or a value out of range.
        """
        parts = spec.split(":")
        if len(parts) < 3:
            raise InputError(f"run spec {spec!r}: need method:flip:seed[:...]")
        method, flip, seed, *rest = parts

        def number(text: str) -> float:
            try:
                return float(text)
            except ValueError:
                raise InputError(f"run spec {spec!r}: {text!r} is not a number") from None

        fields: dict[str, Any] = {"method": method}
        fields["tau" if flip.startswith("st") else "flip"] = number(flip.removeprefix("st"))
        if not seed.isdigit():
            raise InputError(f"run spec {spec!r}: seed {seed!r} is not an integer >= 0")
        fields["seed"] = int(seed)
        for part in rest:
            key, _, value = part.partition("=")
            if not value:
                fields["lam"] = number(key)
            elif key in ("lr", "beta"):
                fields[key] = number(value)
            elif key == "share":
                fields["lam_share"] = number(value)
            elif key == "clean":
                fields["clean"] = value
            else:
                raise InputError(f"run spec {spec!r}: unknown field {key!r}")
        return cls(**fields)

    @property
    def name(self) -> str:
        """The run's folder and results-row name (``-lrX`` / ``-betaY`` only when given)."""
        flip = f"st{self.tau:g}" if self.tau is not None else f"{self.flip!r}"
        name = f"{self.method}-f{flip}-s{self.seed}"
        name += f"-lam{self.lam!r}" if self.lam is not None else ""
        name += f"-lr{self.lr:g}" if self.lr is not None else ""
        name += f"-beta{self.beta:g}" if self.beta is not None else ""
        name += f"-share{self.lam_share:g}" if self.lam_share is not None else ""
        return name + (f"-audit{self.clean}" if self.clean is not None else "")


@dataclass(frozen=True)
class SentimentConfig:
    """One run with everything it needs: a sweep's config (``pipeline: sentiment``)."""

    run: SentimentRun = dataclasses.field(default_factory=SentimentRun)
    """The run: method, corruption, seed and hyperparameters."""
    task: SentimentTask = dataclasses.field(default_factory=SentimentTask)
    """The data it shares with the other runs of its design."""
    model: str = ""
    """Reference policy folder; empty: SmolLM2-135M-Instruct from the offline package."""
    lora_top_layers: int = 8
    """LoRA on the top this many layers (the backward pass stops there); 0: every layer."""
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to train and sample."""
    threads: int = 2
    """Torch threads of the run (2 in the shipped sweeps)."""

    def __post_init__(self) -> None:
        check_positive_ints(self, ("threads",))
        if not isinstance(self.lora_top_layers, int) or self.lora_top_layers < 0:
            raise InputError(
                f"lora_top_layers must be an integer >= 0, got {self.lora_top_layers!r}"
            )
        if self.device not in ("cpu", "cuda"):
            raise InputError(f"device must be cpu or cuda, got {self.device!r}")


def sentiment_config(values: dict[str, Any]) -> SentimentConfig:
    """A :class:`SentimentConfig` from flat fields (a sweep grid point): ``spec`` (a run
    spec string) and/or :class:`SentimentRun` fields, :class:`SentimentTask` fields,
    ``model``, ``lora_top_layers``, ``device``, ``threads``.

    Raises:
        InputError: for an unknown field or a bad value.
    """
    run_fields = {f.name for f in dataclasses.fields(SentimentRun)}
    task_fields = {f.name for f in dataclasses.fields(SentimentTask)}
    top_fields = {"model", "lora_top_layers", "device", "threads"}
    unknown = sorted(set(values) - run_fields - task_fields - top_fields - {"spec"})
    if unknown:
        valid = ", ".join(sorted(run_fields | task_fields | top_fields | {"spec"}))
        raise InputError(f"unknown field(s) {', '.join(unknown)}; valid: {valid}")
    run = SentimentRun.from_spec(values["spec"]) if "spec" in values else SentimentRun()
    run = dataclasses.replace(run, **{k: v for k, v in values.items() if k in run_fields})
    task = SentimentTask(**{k: v for k, v in values.items() if k in task_fields})
    return SentimentConfig(run, task, **{k: v for k, v in values.items() if k in top_fields})


def plan(name: str) -> list[str]:
    """The run specs of a named design (:data:`PLANS`; docs/results/lm.md says which
    produced which rows).

    Raises:
        InputError: for an unknown name.
    """
    if name == "main":
        return [
            f"{m}:{f}:{s}" for s in (0, 1, 2) for m, f in (("dpo", 0.0), ("dpo", 0.3), ("r3m", 0.3))
        ]
    if name == "baselines":
        return [f"{m}:0.3:0" for m in ("rdpo", "cdpo", "ipo", "slic", "filter")]
    if name == "flips":
        return [f"{m}:{f}:0" for f in (0.1, 0.4, 0.2) for m in ("dpo", "r3m")]
    if name == "stochastic":
        return [f"{m}:st0.25:0" for m in ("dpo", "r3m")]
    if name == "lam":
        return [f"r3m:0.3:0:{lam}" for lam in (0.3, 0.7, 0.9, 0.1)]
    if name == "lam-share":  # R^3M-DPO at its default lam_share 0.2, lr 5e-3, beta 0.1
        return [f"r3m:0.3:{s}:beta=0.1:share=0.2" for s in (0, 1, 2)]
    if name == "audit-clean":  # audit -> clean -> DPO at lr 5e-3, beta 0.1
        return [f"dpo:0.3:{s}:beta=0.1:clean={m}" for s in (0, 1, 2) for m in ("drop", "flip")]
    if name == "audit-both":  # R^3M-DPO at its default on the audit-dropped file
        return [f"r3m:0.3:{s}:beta=0.1:share=0.2:clean=drop" for s in (0, 1, 2)]
    if name == "design-c":  # exactly the runs of docs/results/lm.md, design C (four samples)
        return [
            *(f"dpo:0.0:{s}" for s in (0, 1, 2)), *(f"dpo:0.3:{s}" for s in (0, 1, 2)),
            "r3m:0.3:0", *(f"r3m:0.3:{s}:0.1" for s in (0, 1, 2)),
            *(f"{m}:0.3:0" for m in ("rdpo", "cdpo", "ipo", "slic", "filter")),
            *(f"{m}:{f}:0{lam}" for f in (0.1, 0.4) for m, lam in (("dpo", ""), ("r3m", ":0.1"))),
            "r3m:0.3:0:0.3", "r3m:0.3:0:0.7", "dpo:0.3:0:lr=0.0125",
            "dpo:st0.25:0", "r3m:st0.25:0:0.1",
            # the 20% rate, and each main method at a smaller and larger lr
            "dpo:0.2:0", "r3m:0.2:0:0.1",
            "dpo:0.3:0:lr=0.0025", "r3m:0.3:0:0.1:lr=0.0025", "r3m:0.3:0:0.1:lr=0.01",
            "ipo:0.3:0:lr=0.0025", "rdpo:0.3:0:lr=0.0025", "dpo:0.0:0:lr=0.0025",
            "dpo:0.0:0:lr=0.01",
            # then the seed-0 picks at seeds 1-2 (R^3M's pick is the shared lr)
            "dpo:0.3:1:lr=0.0025", "dpo:0.3:2:lr=0.0025", "dpo:0.0:1:lr=0.01", "dpo:0.0:2:lr=0.01",
            "cdpo:0.3:0:lr=0.01", "slic:0.3:0:lr=0.01", "ipo:0.3:0:lr=0.01",
            # the seed-0 lr picks at seeds 3-4; beta 0.1 and 2 at those lrs (seed
            # 0); corrupted DPO's lr again at beta 0.1; the beta-0.1 picks at seeds 1-2
            *(spec for s in (3, 4) for spec in
              (f"r3m:0.3:{s}:0.1", f"dpo:0.3:{s}:lr=0.0025", f"dpo:0.0:{s}:lr=0.01")),
            *(f"{m}:beta={b}" for b in (0.1, 2) for m in
              ("dpo:0.3:0:lr=0.0025", "r3m:0.3:0:0.1", "dpo:0.0:0:lr=0.01")),
            "dpo:0.3:0:lr=0.005:beta=0.1", "dpo:0.3:0:lr=0.01:beta=0.1",
            *(spec for s in (1, 2) for spec in (f"r3m:0.3:{s}:0.1:beta=0.1",
              f"dpo:0.3:{s}:lr=0.005:beta=0.1", f"dpo:0.0:{s}:lr=0.01:beta=0.1")),
            "ipo:0.3:0:beta=0.1", "rdpo:0.3:0:beta=0.1",
            # the baselines' missing lrs and beta 0.1; IPO and rDPO at seeds 1-2
            "rdpo:0.3:0:lr=0.01", "cdpo:0.3:0:lr=0.0025", "slic:0.3:0:lr=0.0025",
            *(f"{m}:0.3:0:beta=0.1" for m in ("cdpo", "slic", "filter")),
            *(f"{m}:0.3:{s}{b}" for b in (":beta=0.1", "") for s in (1, 2)
              for m in ("ipo", "rdpo")),
            "filter:0.3:0:lr=0.0025", "filter:0.3:0:lr=0.01",
        ]  # fmt: skip
    raise InputError(f"unknown plan {name!r}; valid: {', '.join(PLANS)}")


def build_data(folder: Path, model: Path, task: SentimentTask, device: str = "cpu") -> Path:
    """The task's pairs (``pairs.jsonl``) and the reference's held-out samples
    (``eval.jsonl``) in ``folder``, made once (``done`` marks them complete)."""
    from transformers import AutoModelForCausalLM, AutoTokenizer  # lazy: transformers

    if (folder / "done").exists():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    prompts = sentiment.make_prompts(generator(0))
    train = prompts[: task.train_prompts]
    held_out = prompts[len(prompts) - task.eval_prompts :]
    tokenizer = AutoTokenizer.from_pretrained(str(model))
    policy = AutoModelForCausalLM.from_pretrained(str(model))
    policy = policy.eval().to(device)  # type: ignore[no-untyped-call]
    seeds = [1, 2] + [5 + k for k in range(task.samples - 2)]  # 3, 4: evaluation
    samples = [sentiment.sample(policy, tokenizer, train, seed=s) for s in seeds]
    rows = sentiment.label_pairs(train, *samples)
    reference = sentiment.sample(policy, tokenizer, held_out, seed=3)
    write_jsonl(folder / "pairs.jsonl", rows)
    evals = [{"prompt": p, "reference": r} for p, r in zip(held_out, reference, strict=True)]
    write_jsonl(folder / "eval.jsonl", evals)
    atomic_write_text(folder / "done", f"{len(rows)} pairs, {len(evals)} eval prompts\n")
    return folder


def stochastic_labels(data: Path, tau: float, seed: int) -> tuple[Path, list[int | str]]:
    """The pairs relabelled by a stochastic teacher: each keeps the gold order with
    probability ``sigmoid(gold_gap / tau)``, else it is swapped; returns the file and the
    swapped ids (written once per ``(tau, seed)``)."""

    path = data / f"stochastic-tau{tau:g}-s{seed}.jsonl"
    rows = [json.loads(x) for x in (data / "pairs.jsonl").read_text().splitlines()]
    rng = generator(seed, 7)
    gaps = np.array([r["gold_gap"] for r in rows], dtype=np.float64)
    keep = label_ordered_pairs(f"stochastic:tau={tau!r}", len(rows), rng, gaps).labels == 1
    flipped = [r["id"] for r, k in zip(rows, keep, strict=True) if not k]
    if not path.exists():
        lines = []
        for r, k in zip(rows, keep, strict=True):
            chosen, rejected = (r["chosen"], r["rejected"]) if k else (r["rejected"], r["chosen"])
            lines.append({**r, "chosen": chosen, "rejected": rejected})
        write_jsonl(path, lines)
    return path, flipped


def audit_and_clean(
    pairs_file: Path, work: Path, rate: float, seed: int, mode: str
) -> tuple[Path, list[int | str], dict[str, Any]]:
    """The pairs with ``rate`` of them flipped (as a run with that rate and seed flips them),
    audited with ``r3m audit``'s fast preset at ``seed`` (``work/audit``), and exported with
    the top suspects dropped or flipped back (``mode``), as many as the audit's estimated
    corruption rate (capped at 0.5), all in ``work``; returns the cleaned file, the injected
    flips' ids, and the audit's numbers on those flips."""
    import torch  # lazy: torch

    from r3m.audit.api import audit  # lazy: torch
    from r3m.lm.training import with_flips  # lazy: torch

    rows, flipped = with_flips(load_pairs(pairs_file, fmt="trl"), rate, seed)
    if work.exists():
        shutil.rmtree(work)  # an unfinished run restarts from scratch
    work.mkdir(parents=True)
    noisy = work / "noisy.jsonl"
    write_jsonl(noisy, rows)
    result = audit(noisy, seed=seed, preset="fast", threads=torch.get_num_threads())
    result.save(work / "audit")
    summary, suspects = result.summary, result.rows
    share = min(float(summary["corruption_estimate"]), 0.5)
    cleaned = work / "clean.jsonl"
    if round(share * len(rows)) == 0:  # the audit estimates no corruption: train on the file
        atomic_write_text(cleaned, noisy.read_text())
        taken: set[int] = set()
    else:
        result.export(cleaned, **{mode: share}, removed=work / "audit" / "removed.jsonl")
        removed = (work / "audit" / "removed.jsonl").read_text().splitlines()
        taken = {json.loads(x)["id"] for x in removed}
    injected = set(flipped)
    truth = np.array([s["id"] in injected for s in suspects])
    hits = len(taken & injected)
    numbers = {
        "audit_estimate": round(float(summary["corruption_estimate"]), 4),
        "audit_taken": len(taken),
        "audit_precision": hits / len(taken) if taken else float("nan"),
        "audit_recall": hits / len(flipped) if flipped else float("nan"),
        "audit_auroc": auroc(-np.array([s["rank"] for s in suspects], float), truth),
        "audit_heldout_accuracy": round(float(summary["heldout_accuracy"]), 4),
    }
    return cleaned, flipped, numbers


def flip_identification(run: Path) -> dict[str, float]:
    """Flipped share among pairs with delta > 0 and with delta = 0 (R^3M runs)."""
    from r3m.lm.deltas import read_delta_file  # lazy: torch
    from r3m.lm.training import read_flipped  # lazy: torch

    flipped = read_flipped(run)
    rows = read_delta_file(run / "delta.jsonl")
    split = corruption_split([r["delta"] for r in rows], [r["id"] in flipped for r in rows])
    return {
        "sparsity": split.flagged,
        "flipped_share_delta_pos": split.among_flagged,
        "flipped_share_delta_zero": split.among_unflagged,
        "margin_median_abs": float(np.median([abs(r["margin"]) for r in rows])),
    }


@dataclass(frozen=True)
class _Labels:
    """The labels one run trains on."""

    pairs_file: Path
    """The preference file handed to the trainer."""
    inject_rate: float
    """The share of its labels the trainer flips at random (0 for a teacher's or a cleaned
    file)."""
    true_rate: float
    """The share of labels that disagree with the gold order before any cleaning."""
    flipped: list[int | str] | None = None
    """The ids of the wrong labels when they are not the trainer's own injected flips (the
    stochastic teacher's, or the injected flips the audit then cleaned)."""
    audit: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The audit's numbers for the row (cleaned runs only)."""


def _labels(spec: SentimentRun, data: Path, folder: Path) -> _Labels:
    """The run's labels: the stochastic teacher's file (P(gold order) = sigmoid(gap / tau)),
    or the gold file with ``spec.flip`` of its labels flipped at random, either by the
    trainer or, for a cleaned run, here, then audited and cleaned in ``folder/audit-clean``."""
    if spec.tau is not None:
        pairs_file, flipped = stochastic_labels(data, spec.tau, spec.seed)
        true_rate = len(flipped) / len(pairs_file.read_text().splitlines())
        return _Labels(pairs_file, 0.0, true_rate, flipped)
    if spec.clean is None:
        return _Labels(data / "pairs.jsonl", spec.flip, spec.flip)
    cleaned, flipped, audit = audit_and_clean(
        data / "pairs.jsonl", folder / "audit-clean", spec.flip, spec.seed, spec.clean
    )
    return _Labels(cleaned, 0.0, spec.flip, flipped, audit)


def run_sentiment(config: SentimentConfig, folder: Path, data_root: Path) -> dict[str, Any]:
    """Train and judge one run in ``folder`` (the trainer's files in ``train/``, the audit's
    in ``audit-clean/``), on the task's data under ``data_root`` (built there once); writes
    the results row as ``folder/summary.json``, last, and returns it. An unfinished folder
    restarts from scratch."""

    import torch  # lazy: torch

    from r3m.lm.baselines import DPOSettings  # lazy: torch
    from r3m.lm.training import LMRunConfig, train_lm_run, write_flipped  # lazy: torch

    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # every model is a local folder
    torch.set_num_threads(config.threads)
    spec, task, device = config.run, config.task, config.device
    model = (
        Path(config.model)
        if config.model
        else materialize_smollm2(default_cache_dir() / "models" / "smollm2-135m-instruct")
    )
    data = build_data(data_root / task.data_name, model, task, device)
    lam = None if spec.lam_share is not None else LAM if spec.lam is None else spec.lam
    lr = DEFAULT_LR if spec.lr is None else spec.lr
    beta = DEFAULT_BETA if spec.beta is None else spec.beta
    for part in ("train", "audit-clean"):
        if (folder / part).exists():
            shutil.rmtree(folder / part)  # an unfinished run restarts from scratch
    run = folder / "train"
    labels = _labels(spec, data, folder)
    pairs_file, rate, true_rate = labels.pairs_file, labels.inject_rate, labels.true_rate
    settings = DPOSettings(
        beta=beta, lam=lam, lam_share=spec.lam_share,
        loss_param=true_rate if spec.method in ("rdpo", "cdpo") else None,  # told the true rate
        filter_threshold=0.0, epochs=task.epochs, lr=lr, batch_size=8, max_length=256,
        lora=True, lora_top_layers=config.lora_top_layers, precompute_ref=True,
        seed=spec.seed, device=device,
    )  # fmt: skip
    lm_config = LMRunConfig(
        model=str(model), data=str(pairs_file), format="trl", method=spec.method,
        inject_flips=rate, inject_seed=spec.seed, settings=settings,
    )  # fmt: skip
    start = time.time()
    summary = train_lm_run(lm_config, run)
    if labels.flipped is not None:
        write_flipped(run, labels.flipped)
    trained = time.time() - start
    evals = [json.loads(x) for x in (data / "eval.jsonl").read_text().splitlines()]
    result, responses = sentiment.gold_evaluate(
        model, run, [e["prompt"] for e in evals], [e["reference"] for e in evals], seed=4,
        device=device,
    )  # fmt: skip
    write_jsonl(run / "responses.jsonl", ({"response": r} for r in responses))
    row: dict[str, Any] = {
        "name": spec.name, "method": spec.method, "flip": true_rate,
        "noise": "random" if spec.tau is None else "stochastic",
        "tau": spec.tau, "seed": spec.seed, "lam": lam, "lr": lr, "beta": beta,
        **({"lam_share": spec.lam_share} if spec.lam_share is not None else {}),
        **({"clean": spec.clean, **labels.audit} if spec.clean is not None else {}),
        **dataclasses.asdict(result), "train_s": round(trained, 1),
        "total_s": round(time.time() - start, 1), "pairs": summary["pairs"],
        "kept": summary.get("kept"),
    }  # fmt: skip
    if (run / "delta.jsonl").exists():
        row.update(flip_identification(run))
    for heavy in run.glob("**/adapter_model.safetensors"):
        heavy.unlink()  # adapters are re-creatable by the command; keep run folders light
    atomic_write_json(folder / "summary.json", row)
    return row
