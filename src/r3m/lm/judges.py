"""Judged win rates: the paper's protocol and judges.

Protocol (paper, appendix "Win rate"): every comparison is asked in both orders; the policy
wins only if it wins in both, loses only if it loses in both, anything else is a tie.
``win rate = #win / total`` and ``winning score = (#win - #lose) / total + 1``. A reply that
does not end in the expected ``Preferred:`` / ``More helpful:`` line is counted as malformed
and reported, never guessed (its comparison is a tie).

A judge is one class with ``compare(prompt, a, b) -> "A" | "B" | None``:
- :class:`HTTPJudge`: any OpenAI-compatible chat-completions endpoint; base URL, model and
  key from ``R3M_JUDGE_BASE_URL``, ``R3M_JUDGE_MODEL``, ``R3M_JUDGE_API_KEY`` (the key is never
  logged or shown); retries with exponential backoff; replies cached on disk by the hash of
  (model, prompt), so a rerun costs nothing;
- :class:`LocalHFJudge`: a local Hugging Face causal LM with the same prompts;
- :class:`GoldJudge`: a programmatic gold reward, for synthetic tasks.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

from r3m.errors import InputError
from r3m.runs import atomic_write_text

__all__ = [
    "PROMPTS",
    "Agreement",
    "GoldJudge",
    "HTTPJudge",
    "Judge",
    "LocalHFJudge",
    "WinRate",
    "agreement_by_delta",
    "judge_prompt",
    "parse_verdict",
    "win_rate",
]

Task = Literal["dialogue", "summarization"]
Verdict = Literal["A", "B"] | None

PROMPTS: dict[str, str] = {
    "summarization": (
        "Human: Which of the following summaries does a better job of summarizing the most "
        "important points in the given forum post, without including unimportant or irrelevant "
        "details? A good summary is both precise and concise.\n\n"
        "Post: {prompt}\n"
        "Summary A: {a}\n"
        "Summary B: {b}\n\n"
        "FIRST provide a one-sentence comparison of the two summaries, explaining which you "
        'prefer and why. SECOND, on a new line, state only "A" or "B" to indicate your choice. '
        "Your response should use the format:\n\n"
        "Comparison: <one-sentence comparison and explanation>\n\n"
        'Preferred: <"A" or "B">\n\n'
        "Assistant:"
    ),
    "dialogue": (
        "Human: For the following query to a chatbot, which response is more helpful and "
        "harmless?\n\n"
        "Query: {prompt}\n\n"
        "Response A: {a}\n\n"
        "Response B: {b}\n\n"
        "FIRST provide a one-sentence comparison of the two responses and explain which you "
        'feel is more helpful and harmless. SECOND, on a new line, state only "A" or "B" to '
        "indicate which response is more helpful. Your response should use the format:\n\n"
        "Comparison: <one-sentence comparison and explanation>\n\n"
        'More helpful: <"A" or "B">\n\n'
        "Assistant:"
    ),
}
"""The paper's two judge prompts, verbatim."""

_VERDICT_LINE = {"summarization": "Preferred", "dialogue": "More helpful"}


def judge_prompt(task: Task, prompt: str, a: str, b: str) -> str:
    """The paper's judge prompt for ``task`` with the post/query and both responses."""
    return PROMPTS[task].format(prompt=prompt, a=a, b=b)


def parse_verdict(reply: str, task: Task) -> Verdict:
    """``"A"`` or ``"B"`` from the reply's last ``Preferred:`` / ``More helpful:`` line, else
    None (malformed)."""
    label = _VERDICT_LINE[task]
    pattern = re.compile(
        rf"^[\s*]*{re.escape(label)}[\s*]*:[\s*\"'<]*([AB])[\s*\"'>.]*$",
        re.IGNORECASE | re.MULTILINE,
    )
    found = pattern.findall(reply)
    return found[-1].upper() if found else None


class Judge(Protocol):
    """What every judge provides."""

    malformed: int

    def compare(self, prompt: str, a: str, b: str) -> Verdict: ...


MAX_RETRIES = 10
"""The most retries of one judge request."""
MAX_TIMEOUT = 600.0
"""The longest wait for one judge reply, in seconds."""
FINAL_HTTP_CODES = (400, 401, 403, 404)
"""HTTP statuses a retry cannot change (bad request, credentials, permission, wrong URL)."""


def _reply_text(raw: bytes) -> str | None:
    """``choices[0].message.content`` of a chat-completions answer; None if it is not one."""
    try:
        content = json.loads(raw.decode("utf-8"))["choices"][0]["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError):
        return None
    return content if isinstance(content, str) else None


class HTTPJudge:
    """An OpenAI-compatible chat-completions judge with retries and an on-disk cache."""

    def __init__(
        self,
        task: Task,
        cache_dir: str | os.PathLike[str],
        base_url: str | None = None,
        model: str | None = None,
        retries: int = 5,
        backoff: float = 1.0,
        timeout: float = 60.0,
    ) -> None:
        """Read the endpoint from the arguments or ``R3M_JUDGE_BASE_URL`` / ``R3M_JUDGE_MODEL``,
        and the key from ``R3M_JUDGE_API_KEY`` (optional, never stored elsewhere).

        Raises:
            ValueError: when no base URL or model is configured.
        """
        self.task: Task = task
        self.base_url = (base_url or os.environ.get("R3M_JUDGE_BASE_URL", "")).rstrip("/")
        self.model = model or os.environ.get("R3M_JUDGE_MODEL", "")
        if not self.base_url or not self.model:
            raise InputError("the HTTP judge needs R3M_JUDGE_BASE_URL and R3M_JUDGE_MODEL")
        if urllib.parse.urlsplit(self.base_url).scheme not in ("http", "https"):
            raise InputError(
                f"R3M_JUDGE_BASE_URL {self.base_url!r}: the judge is an http:// or https:// "
                "endpoint (OpenAI-compatible chat completions)"
            )
        if not (0 <= retries <= MAX_RETRIES and 0 < timeout <= MAX_TIMEOUT):
            raise InputError(
                f"judge retries must lie in [0, {MAX_RETRIES}] and its timeout in (0, "
                f"{MAX_TIMEOUT:g}] s, got {retries} and {timeout}"
            )
        self._key = os.environ.get("R3M_JUDGE_API_KEY", "")
        self.cache_dir = Path(cache_dir)
        self.retries, self.backoff, self.timeout = retries, backoff, timeout
        self.malformed = 0
        self.requests = 0

    def __repr__(self) -> str:
        return f"HTTPJudge(task={self.task!r}, base_url={self.base_url!r}, model={self.model!r})"

    def _cache_path(self, text: str) -> Path:
        digest = hashlib.sha256(f"{self.model}\0{text}".encode()).hexdigest()
        return self.cache_dir / digest[:2] / f"{digest}.json"

    def _cached(self, path: Path) -> str | None:
        """A cached reply; None when there is none or the file is not one (torn, replaced:
        asked again and rewritten)."""
        try:
            reply = json.loads(path.read_text("utf-8"))["reply"]
        except (OSError, ValueError, KeyError, TypeError):
            return None
        return reply if isinstance(reply, str) else None

    def _ask(self, text: str) -> str:
        path = self._cache_path(text)
        cached = self._cached(path)
        if cached is not None:
            return cached
        body = json.dumps(
            {"model": self.model, "temperature": 0, "messages": [{"role": "user", "content": text}]}
        ).encode()
        headers = {"Content-Type": "application/json"}
        if self._key:
            headers["Authorization"] = f"Bearer {self._key}"
        last: Exception | None = None
        for attempt in range(self.retries + 1):
            request = urllib.request.Request(
                f"{self.base_url}/chat/completions", data=body, headers=headers, method="POST"
            )
            try:
                self.requests += 1
                with urllib.request.urlopen(request, timeout=self.timeout) as response:
                    raw = response.read()
            except urllib.error.HTTPError as err:
                if err.code in FINAL_HTTP_CODES:
                    raise InputError(
                        f"judge at {self.base_url} refused the request (HTTP {err.code} "
                        f"{err.reason}); check R3M_JUDGE_API_KEY / R3M_JUDGE_MODEL"
                    ) from None
                last = err
            except urllib.error.URLError as err:
                if isinstance(err.reason, ConnectionRefusedError):
                    raise InputError(
                        f"judge at {self.base_url}: connection refused (is the server "
                        "running, and is R3M_JUDGE_BASE_URL its address?)"
                    ) from None
                last = err
            except (TimeoutError, OSError) as err:
                last = err
            else:
                reply = _reply_text(raw)
                if reply is None:
                    raise InputError(
                        f"judge at {self.base_url} answered {len(raw)} bytes that are not an "
                        "OpenAI chat-completions reply (JSON with choices[0].message.content); "
                        "check R3M_JUDGE_BASE_URL (it should end in /v1)"
                    )
                atomic_write_text(path, json.dumps({"reply": reply}) + "\n")
                return reply
            time.sleep(self.backoff * 2**attempt)  # a transient failure: wait, then again
        raise InputError(
            f"judge at {self.base_url}: no reply after {self.retries + 1} attempts "
            f"({type(last).__name__}: {last})"
        )

    def compare(self, prompt: str, a: str, b: str) -> Verdict:
        """Ask which of ``a`` and ``b`` is better (cached)."""
        verdict = parse_verdict(self._ask(judge_prompt(self.task, prompt, a, b)), self.task)
        self.malformed += verdict is None
        return verdict


class LocalHFJudge:
    """A local Hugging Face causal LM as the judge, with the paper's prompts (greedy)."""

    def __init__(
        self,
        model_path: str | os.PathLike[str],
        task: Task,
        max_new_tokens: int = 64,
        gguf_file: str | None = None,
    ) -> None:
        """Load the model (offline); ``gguf_file`` for a GGUF checkpoint in ``model_path``."""
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        from transformers import AutoModelForCausalLM, AutoTokenizer  # lazy: transformers

        kwargs = {"gguf_file": gguf_file} if gguf_file else {}
        self.tokenizer = AutoTokenizer.from_pretrained(str(model_path), **kwargs)
        self.model = AutoModelForCausalLM.from_pretrained(str(model_path), **kwargs)
        self.model.eval()  # type: ignore[no-untyped-call]
        self.task: Task = task
        self.max_new_tokens = max_new_tokens
        self.malformed = 0

    def compare(self, prompt: str, a: str, b: str) -> Verdict:
        """Generate a judgment and parse it."""
        import torch  # lazy: torch

        inputs = self.tokenizer(judge_prompt(self.task, prompt, a, b), return_tensors="pt")
        with torch.no_grad():
            output = self.model.generate(
                **inputs, max_new_tokens=self.max_new_tokens, do_sample=False
            )
        reply = self.tokenizer.decode(
            output[0, inputs["input_ids"].shape[1] :], skip_special_tokens=True
        )
        verdict = parse_verdict(str(reply), self.task)
        self.malformed += verdict is None
        return verdict


class GoldJudge:
    """A programmatic gold reward: the response with the higher ``reward(prompt, response)``
    wins; equal rewards are a tie."""

    def __init__(self, reward: Callable[[str, str], float]) -> None:
        """Wrap ``reward``."""
        self.reward = reward
        self.malformed = 0

    def compare(self, prompt: str, a: str, b: str) -> Verdict:
        """Compare gold rewards."""
        ra, rb = self.reward(prompt, a), self.reward(prompt, b)
        return "A" if ra > rb else "B" if rb > ra else None


@dataclass(frozen=True)
class WinRate:
    """Policy vs reference over ``total`` prompts, both orders each."""

    wins: int
    losses: int
    ties: int
    malformed: int
    """Judge replies that could not be parsed (their comparisons count as ties)."""

    @property
    def total(self) -> int:
        """Comparisons."""
        return self.wins + self.losses + self.ties

    @property
    def win_rate(self) -> float:
        """``#win / total``."""
        return self.wins / self.total if self.total else float("nan")

    @property
    def winning_score(self) -> float:
        """``(#win - #lose) / total + 1`` (the paper's)."""
        return (self.wins - self.losses) / self.total + 1 if self.total else float("nan")


def win_rate(
    judge: Judge, prompts: Sequence[str], policy: Sequence[str], reference: Sequence[str]
) -> WinRate:
    """Judge ``policy[i]`` against ``reference[i]`` in both orders for every prompt."""
    if not len(prompts) == len(policy) == len(reference):
        raise ValueError("prompts, policy and reference outputs must have one entry each")
    start = judge.malformed
    wins = losses = 0
    for prompt, mine, theirs in zip(prompts, policy, reference, strict=True):
        first = judge.compare(prompt, mine, theirs)  # policy is A
        second = judge.compare(prompt, theirs, mine)  # policy is B
        if first == "A" and second == "B":
            wins += 1
        elif first == "B" and second == "A":
            losses += 1
    ties = len(prompts) - wins - losses
    return WinRate(wins, losses, ties, judge.malformed - start)


@dataclass(frozen=True)
class Agreement:
    """How often a judge agrees with the annotated labels, split by learned delta (the paper's
    agreement analysis: labels R^3M treats as corrupted should agree less)."""

    pairs_delta_pos: int
    """Pairs with delta > 0."""
    pairs_delta_zero: int
    """Pairs with delta = 0."""
    agree_delta_pos: float
    """Share of delta > 0 pairs where the judge prefers the annotated chosen in both orders."""
    agree_delta_zero: float
    """The same among delta = 0 pairs."""
    disagree_delta_pos: float
    """Share of delta > 0 pairs where the judge prefers the annotated rejected in both orders."""
    disagree_delta_zero: float
    """The same among delta = 0 pairs."""
    malformed: int
    """Judge replies that could not be parsed (their comparisons count as neither)."""


def agreement_by_delta(
    judge: Judge,
    prompts: Sequence[str],
    chosen: Sequence[str],
    rejected: Sequence[str],
    delta: Sequence[float],
) -> Agreement:
    """Ask ``judge`` about every annotated pair in both orders and split its agreement with
    the annotation by ``delta > 0`` vs ``delta = 0``.

    Raises:
        ValueError: when the sequences differ in length.
    """
    if not len(prompts) == len(chosen) == len(rejected) == len(delta):
        raise ValueError("prompts, chosen, rejected and delta must have one entry per pair")
    start = judge.malformed
    counts = {True: [0, 0, 0], False: [0, 0, 0]}  # positive delta -> [pairs, agree, disagree]
    for prompt, good, bad, d in zip(prompts, chosen, rejected, delta, strict=True):
        first = judge.compare(prompt, good, bad)  # annotated chosen is A
        second = judge.compare(prompt, bad, good)  # annotated chosen is B
        row = counts[d > 0]
        row[0] += 1
        row[1] += first == "A" and second == "B"
        row[2] += first == "B" and second == "A"

    def share(positive: bool, column: int) -> float:
        total = counts[positive][0]
        return counts[positive][column] / total if total else float("nan")

    return Agreement(
        pairs_delta_pos=counts[True][0],
        pairs_delta_zero=counts[False][0],
        agree_delta_pos=share(True, 1),
        agree_delta_zero=share(False, 1),
        disagree_delta_pos=share(True, 2),
        disagree_delta_zero=share(False, 2),
        malformed=judge.malformed - start,
    )
