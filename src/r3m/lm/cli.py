"""The ``r3m lm`` subcommands (sft, dpo, eval, agreement, reward). Heavy imports stay inside
the handlers, so ``r3m --help`` does not load transformers or TRL."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from r3m.config import (
    MAX_INT,
    UsageError,
    add_config_arguments,
    add_config_file,
    add_overwrite,
    check_count_flag,
    config_from_args,
)
from r3m.data import FORMATS, SOURCE_HELP, load_pairs
from r3m.lm.generate import generate
from r3m.lm.judges import GoldJudge, HTTPJudge, LocalHFJudge, agreement_by_delta, win_rate
from r3m.lm.local import HF_WRITES, check_device_available
from r3m.lm.sentiment import gold_reward
from r3m.models import check_model_folder
from r3m.runs import atomic_write_json, claim_output, read_json, write_jsonl

__all__ = ["COMMANDS", "add_parser"]


COMMANDS = {
    "lm": "language models on TRL (needs the text extra)",
}
"""The top-level commands ``add_parser`` adds and their one-line help."""


def _cmd_lm_reward(args: argparse.Namespace) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from r3m.lm.deltas import read_delta_file  # lazy: torch
    from r3m.lm.reward import train_reward_model  # lazy: torch
    from r3m.lm.settings import RewardSettings  # lazy: torch

    settings = config_from_args(RewardSettings, args)
    check_device_available(settings.device)
    check_model_folder(args.model)
    pairs = load_pairs(args.data, fmt=args.format)
    claim_output(args.out, "lm-reward", overwrite=args.overwrite, writes=HF_WRITES)
    path = train_reward_model(args.model, pairs, args.out, settings)
    deltas = [row["delta"] for row in read_delta_file(path)]
    share = sum(d > 0 for d in deltas) / max(len(deltas), 1)
    print(f"trained on {len(deltas)} pairs ({settings.loss}); sparsity (delta > 0) {share:.2%}")
    print(f"wrote the reward model to {args.out} and per-pair delta to {path}")
    return 0


def _dpo_settings_class() -> type:
    from r3m.lm.baselines import DPOSettings  # lazy: torch

    return DPOSettings


def _cmd_lm_dpo(args: argparse.Namespace) -> int:
    from r3m.lm.baselines import DPOSettings  # lazy: torch
    from r3m.lm.training import LMRunConfig, train_lm_run  # lazy: torch

    settings = config_from_args(DPOSettings, args)
    if not 0.0 <= args.inject_flips < 0.5:
        raise UsageError(f"--inject-flips must lie in [0, 0.5), got {args.inject_flips}")
    config = LMRunConfig(
        model=str(args.model),
        data=str(args.data),
        format=args.format,
        method=args.method,
        inject_flips=args.inject_flips,
        inject_noise=args.inject_noise,
        inject_seed=args.inject_seed,
        settings=settings,
    )
    summary = train_lm_run(config, args.out, overwrite=args.overwrite)
    print(json.dumps(summary, indent=2))
    return 0


def _make_judge(args: argparse.Namespace) -> Any:
    """The judge named by ``--judge`` (http, local or vader)."""

    if args.judge == "http":
        return HTTPJudge(args.task, args.out / "judge-cache")
    if args.judge == "vader":
        return GoldJudge(lambda prompt, response: float(gold_reward([response])[0]))
    if args.judge_model is None:
        raise UsageError("--judge local needs --judge-model PATH")
    return LocalHFJudge(args.judge_model, args.task, gguf_file=args.judge_gguf)


def _judge_name(args: argparse.Namespace, judge: Any) -> str:
    if args.judge == "http":
        return repr(judge)  # shows base URL and model, never the key
    return f"local:{args.judge_model}" if args.judge == "local" else "gold:vader"


def _cmd_lm_agreement(args: argparse.Namespace) -> int:
    from r3m.lm.deltas import read_delta_file  # lazy: torch
    from r3m.lm.training import RUN_CONFIG, read_flipped  # lazy: torch

    run = args.run
    check_count_flag("--pairs", args.pairs)
    for name in (RUN_CONFIG, "delta.jsonl"):
        if not (run / name).is_file():
            raise UsageError(f"--run {run}: no {name} (an r3m lm dpo --method r3m|cdpo run folder)")
    config = read_json(run / RUN_CONFIG, "run config")
    if not isinstance(config, dict) or not isinstance(config.get("data"), str):
        raise UsageError(f"{run}/{RUN_CONFIG}: not an r3m lm dpo run config (no 'data' path)")
    flipped = read_flipped(run)
    by_id = {p.id: p for p in load_pairs(config["data"], fmt=config.get("format", "auto"))}
    deltas = read_delta_file(run / "delta.jsonl")
    missing = [d["id"] for d in deltas if d["id"] not in by_id]
    if missing:
        raise UsageError(f"--run {run}: delta.jsonl id {missing[0]} is not in {config['data']}")
    pairs = [by_id[d["id"]] for d in deltas][: args.pairs]
    chosen = [p.rejected if p.id in flipped else p.chosen for p in pairs]
    rejected = [p.chosen if p.id in flipped else p.rejected for p in pairs]
    claim = {"overwrite": args.overwrite, "writes": ("agreement.json",)}
    claim_output(args.out, "lm-agreement", create=False, **claim)  # refused before judging
    judge = _make_judge(args)
    result = agreement_by_delta(
        judge,
        [p.prompt for p in pairs],
        chosen,
        rejected,
        [d["delta"] for d in deltas][: len(pairs)],
    )
    summary = {**dataclasses.asdict(result), "judge": _judge_name(args, judge), "run": str(run)}
    claim_output(args.out, "lm-agreement", **claim)
    atomic_write_json(args.out / "agreement.json", summary)
    print(json.dumps(summary, indent=2))
    return 0


def _add_judge_arguments(parser: Any) -> None:
    parser.add_argument("--task", choices=["dialogue", "summarization"], default="dialogue")
    parser.add_argument(
        "--judge",
        choices=["http", "local", "vader"],
        default="http",
        help="http: R3M_JUDGE_BASE_URL/MODEL/API_KEY; local: --judge-model; vader: the gold "
        "sentiment reward of the controlled-sentiment task",
    )
    parser.add_argument("--judge-model", type=Path, default=None)
    parser.add_argument("--judge-gguf", default=None, help="GGUF file name in --judge-model")


def _cmd_lm_eval(args: argparse.Namespace) -> int:
    if not (1 <= args.prompts <= MAX_INT and 1 <= args.max_new_tokens <= MAX_INT):
        raise UsageError(
            f"--prompts and --max-new-tokens must be >= 1 and at most 2**53, got "
            f"{args.prompts}, {args.max_new_tokens}"
        )
    check_model_folder(args.policy, "--policy")
    check_model_folder(args.reference, "--reference")
    pairs = load_pairs(args.data, fmt=args.format)[: args.prompts]
    prompts = [p.prompt for p in pairs]
    writes = ("winrate.json", "generations.jsonl", "judge-cache")
    claim_output(args.out, "lm-eval", overwrite=args.overwrite, writes=writes, create=False)
    judge = _make_judge(args)  # a judge that cannot be set up: refused before the folder exists
    claim_output(args.out, "lm-eval", overwrite=args.overwrite, writes=writes)
    policy = generate(args.policy, prompts, args.max_new_tokens)
    reference = generate(args.reference, prompts, args.max_new_tokens)
    result = win_rate(judge, prompts, policy, reference)
    summary = {
        "prompts": len(prompts),
        "wins": result.wins,
        "losses": result.losses,
        "ties": result.ties,
        "malformed_judgments": result.malformed,
        "win_rate": result.win_rate,
        "winning_score": result.winning_score,
        "judge": _judge_name(args, judge),
    }
    atomic_write_json(args.out / "winrate.json", summary)
    write_jsonl(
        args.out / "generations.jsonl",
        (
            {"id": p.id, "prompt": p.prompt, "policy": a, "reference": b}
            for p, a, b in zip(pairs, policy, reference, strict=True)
        ),
    )
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_lm_sft(args: argparse.Namespace) -> int:
    from r3m.lm.settings import SFTSettings  # lazy: torch
    from r3m.lm.sft import train_sft  # lazy: torch

    settings = config_from_args(SFTSettings, args)
    check_device_available(settings.device)
    check_model_folder(args.model)
    pairs = load_pairs(args.data, fmt=args.format)
    claim_output(args.out, "lm-sft", overwrite=args.overwrite, writes=HF_WRITES)
    rows = [{"prompt": p.prompt, "chosen": p.chosen} for p in pairs]
    out = train_sft(args.model, rows, args.out, settings)
    print(f"SFT on {len(rows)} preferred responses -> {out} (the reference policy for DPO)")
    return 0


def add_parser(sub: Any) -> None:
    """Add ``lm`` and its actions to the top-level subparsers ``sub``."""
    lm = sub.add_parser("lm", help=COMMANDS["lm"])
    lm_sub = lm.add_subparsers(dest="lm_command", required=True, metavar="ACTION")
    _add_reward(lm_sub)
    _add_sft(lm_sub)
    _add_dpo(lm_sub)
    _add_eval(lm_sub)
    _add_agreement(lm_sub)


def _add_reward(lm_sub: Any) -> None:
    """``lm reward``: a text reward model with R^3M or CE."""
    reward = lm_sub.add_parser(
        "reward",
        help="train a text reward model (sequence classifier) with R^3M or CE",
        description="TRL's RewardTrainer with the R^3M loss; writes the model and delta.jsonl "
        "(final delta of every training pair by id).",
    )
    reward.add_argument("--model", type=Path, required=True, help="local Hugging Face model")
    reward.add_argument("--data", type=Path, required=True, help=SOURCE_HELP)
    reward.add_argument("--format", choices=FORMATS, default="auto")
    reward.add_argument("--out", type=Path, required=True, help="output folder")
    add_overwrite(reward)
    from r3m.lm.settings import RewardSettings  # lazy: torch

    add_config_arguments(reward, RewardSettings)
    add_config_file(reward, (RewardSettings, ""))
    reward.set_defaults(handler=_cmd_lm_reward)


def _add_sft(lm_sub: Any) -> None:
    """``lm sft``: the reference policy."""
    sft = lm_sub.add_parser("sft", help="supervised fine-tuning: the reference policy for DPO")
    sft.add_argument("--model", type=Path, required=True, help="local causal LM folder")
    sft.add_argument(
        "--data", type=Path, required=True, help=SOURCE_HELP + "; SFT trains on chosen"
    )
    sft.add_argument("--format", choices=FORMATS, default="auto")
    sft.add_argument("--out", type=Path, required=True)
    add_overwrite(sft)
    from r3m.lm.settings import SFTSettings  # lazy: torch

    add_config_arguments(sft, SFTSettings)
    add_config_file(sft, (SFTSettings, ""))
    sft.set_defaults(handler=_cmd_lm_sft)


def _add_dpo(lm_sub: Any) -> None:
    """``lm dpo``: R^3M-DPO or a baseline."""
    from r3m.lm.baselines import METHODS  # lazy: torch

    dpo = lm_sub.add_parser(
        "dpo",
        help="align a policy with R^3M-DPO or a baseline (--method: any registry loss, or "
        "dpo, slic, kto, dropout, filter)",
        description="Train from a local reference policy on preference pairs; optional injected "
        "label noise (the swapped pairs' ids recorded in OUT/flipped.jsonl).",
    )
    dpo.add_argument("--model", type=Path, required=True, help="local reference policy folder")
    dpo.add_argument("--data", type=Path, required=True, help=SOURCE_HELP)
    dpo.add_argument("--format", choices=FORMATS, default="auto")
    dpo.add_argument("--out", type=Path, required=True, help="output folder")
    add_overwrite(dpo)
    dpo.add_argument(
        "--method",
        default="r3m",
        choices=list(METHODS),
        help="r3m (R^3M-DPO), a registry loss, or a baseline trainer (default: r3m)",
    )
    dpo.add_argument(
        "--inject-flips",
        type=float,
        default=0.0,
        metavar="EPS",
        help="swap exactly an EPS share of the pairs, drawn at random, first",
    )
    dpo.add_argument(
        "--inject-noise",
        default=None,
        metavar="SPEC",
        help="instead of --inject-flips: a teacher of r3m.noise applied to the labels first "
        "(flip:eps=E, flip_exact:share=S, mistake:eps=E, or a + of them)",
    )
    dpo.add_argument("--inject-seed", type=int, default=0, help="seed of the injected noise")
    add_config_arguments(dpo, _dpo_settings_class())
    from r3m.lm.training import LMRunConfig  # lazy: torch

    # an lm dpo run's run.json: LMRunConfig's fields, the trainer's under "settings"
    add_config_file(dpo, (LMRunConfig, ""), (_dpo_settings_class(), "settings"),
                    skip=("settings",), flat=("settings",))  # fmt: skip
    dpo.set_defaults(handler=_cmd_lm_dpo)


def _add_eval(lm_sub: Any) -> None:
    """``lm eval``: judged win rate against the reference."""
    evaluate = lm_sub.add_parser(
        "eval",
        help="judged win rate of a policy against its reference (both orders, paper protocol)",
    )
    evaluate.add_argument("--policy", type=Path, required=True, help="local policy folder")
    evaluate.add_argument("--reference", type=Path, required=True, help="local reference folder")
    evaluate.add_argument("--data", type=Path, required=True, help="held-out prompts (pairs file)")
    evaluate.add_argument("--format", choices=FORMATS, default="auto")
    evaluate.add_argument("--prompts", type=int, default=800, help="first N prompts")
    _add_judge_arguments(evaluate)
    evaluate.add_argument("--max-new-tokens", type=int, default=128)
    evaluate.add_argument("--out", type=Path, required=True, help="output folder")
    add_overwrite(evaluate)
    evaluate.set_defaults(handler=_cmd_lm_eval)


def _add_agreement(lm_sub: Any) -> None:
    """``lm agreement``: judge agreement by delta."""
    agreement = lm_sub.add_parser(
        "agreement",
        help="judge agreement with the annotated labels on pairs with delta > 0 vs delta = 0",
        description="The paper's agreement analysis on an r3m lm dpo --method r3m run folder: its "
        "training pairs as annotated (flips included) and its delta.jsonl.",
    )
    agreement.add_argument("--run", type=Path, required=True, help="run folder with delta.jsonl")
    agreement.add_argument("--pairs", type=int, default=None, help="first N pairs (default all)")
    _add_judge_arguments(agreement)
    agreement.add_argument("--out", type=Path, required=True, help="output folder")
    add_overwrite(agreement)
    agreement.set_defaults(handler=_cmd_lm_agreement)
