"""Judges and the win-rate protocol (no model, no network beyond a loopback stub)."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, HTTPServer
from pathlib import Path

import pytest

from r3m.lm.judges import (
    PROMPTS,
    GoldJudge,
    HTTPJudge,
    judge_prompt,
    parse_verdict,
    win_rate,
)

PAPER = Path(__file__).resolve().parents[3] / "shared" / "paper" / "r3m-paper.tex"


def test_prompts_are_the_papers() -> None:
    text = judge_prompt("dialogue", "Q?", "ra", "rb")
    assert text.startswith("Human: For the following query to a chatbot, which response is more")
    assert "Query: Q?" in text and "Response A: ra" in text and "Response B: rb" in text
    assert text.rstrip().endswith("Assistant:")
    if PAPER.exists():
        paper = " ".join(PAPER.read_text().split())
        for key in ("summarization", "dialogue"):
            first = PROMPTS[key].split("\n")[0].removeprefix("Human: ")
            assert first in paper


@pytest.mark.parametrize(
    ("reply", "task", "verdict"),
    [
        ("Comparison: B is kinder.\n\nMore helpful: B", "dialogue", "B"),
        ('Comparison: x\nMore helpful: "A"', "dialogue", "A"),
        ("Comparison: x\nPreferred: A.", "summarization", "A"),
        ("**Preferred:** B", "summarization", "B"),
        ("I like A better.", "dialogue", None),
        ("More helpful: A or B", "dialogue", None),
        ("Preferred: A", "dialogue", None),
    ],
)
def test_parse_verdict(reply: str, task: str, verdict: str | None) -> None:
    assert parse_verdict(reply, task) == verdict  # type: ignore[arg-type]


class _Scripted:
    def __init__(self, answers: list[str | None]) -> None:
        self.answers, self.malformed = iter(answers), 0

    def compare(self, prompt: str, a: str, b: str) -> str | None:
        answer = next(self.answers)
        self.malformed += answer is None
        return answer


def test_win_needs_both_orders() -> None:
    # prompt 1: policy wins both (A then B); 2: loses both; 3: position bias (A, A): tie;
    # 4: malformed once: tie
    judge = _Scripted(["A", "B", "B", "A", "A", "A", None, "B"])
    result = win_rate(judge, ["p"] * 4, ["x"] * 4, ["y"] * 4)  # type: ignore[arg-type]
    assert (result.wins, result.losses, result.ties, result.malformed) == (1, 1, 2, 1)
    assert result.win_rate == 0.25 and result.winning_score == 1.0


def test_gold_judge() -> None:
    judge = GoldJudge(lambda prompt, response: float(response.count("good")))
    result = win_rate(judge, ["p", "p"], ["good good", "bad"], ["good", "bad"])
    assert (result.wins, result.losses, result.ties) == (1, 0, 1)


@pytest.fixture()
def stub() -> Iterator[tuple[str, list[dict[str, object]]]]:
    """A loopback chat-completions stub: fails the first request with 500, then answers
    'A' for prompts whose response A says 'good', else a malformed reply."""
    seen: list[dict[str, object]] = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            seen.append({"body": body, "auth": self.headers.get("Authorization")})
            if len(seen) == 1:
                self.send_response(500)
                self.end_headers()
                return
            text = body["messages"][0]["content"]
            good_a = "Response A: good" in text
            reply = "Comparison: fine.\nMore helpful: A" if good_a else "no idea"
            payload = json.dumps({"choices": [{"message": {"content": reply}}]}).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.end_headers()
            self.wfile.write(payload)

        def log_message(self, *args: object) -> None:
            pass

    server = HTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_port}/v1", seen
    server.shutdown()


def test_http_judge_retries_caches_and_hides_the_key(
    stub: tuple[str, list[dict[str, object]]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    url, seen = stub
    monkeypatch.setenv("R3M_JUDGE_BASE_URL", url)
    monkeypatch.setenv("R3M_JUDGE_MODEL", "stub-model")
    monkeypatch.setenv("R3M_JUDGE_API_KEY", "sk-secret-123")
    judge = HTTPJudge("dialogue", tmp_path / "cache", backoff=0.01)
    assert "sk-secret" not in repr(judge) and "sk-secret" not in str(vars(judge).get("model"))
    result = win_rate(judge, ["q"], ["good"], ["bad"])
    # policy as A: "A" (good is A); policy as B: malformed -> tie, counted
    assert (result.wins, result.ties, result.malformed) == (0, 1, 1)
    assert len(seen) == 3 and seen[1]["auth"] == "Bearer sk-secret-123"
    again = HTTPJudge("dialogue", tmp_path / "cache", backoff=0.01)
    win_rate(again, ["q"], ["good"], ["bad"])
    assert again.requests == 0 and len(seen) == 3  # all from the cache
    for path in (tmp_path / "cache").rglob("*.json"):
        assert "sk-secret" not in path.read_text()


def test_http_judge_needs_configuration(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("R3M_JUDGE_BASE_URL", raising=False)
    with pytest.raises(ValueError, match="R3M_JUDGE_BASE_URL"):
        HTTPJudge("dialogue", tmp_path)


def test_cli_lm_eval_with_http_judge(
    stub: tuple[str, list[dict[str, object]]],
    tiny_policy: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from r3m.cli import main

    url, _ = stub
    monkeypatch.setenv("R3M_JUDGE_BASE_URL", url)
    monkeypatch.setenv("R3M_JUDGE_MODEL", "stub-model")
    data = tmp_path / "d.jsonl"
    data.write_text(
        "".join(
            json.dumps({"id": i, "prompt": "the answer is", "chosen": " good", "rejected": " bad"})
            + "\n"
            for i in range(3)
        )
    )
    out = tmp_path / "eval"
    args = [
        "lm",
        "eval",
        "--policy",
        str(tiny_policy),
        "--reference",
        str(tiny_policy),
        "--data",
        str(data),
        "--max-new-tokens",
        "3",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    summary = json.loads((out / "winrate.json").read_text())
    assert summary["prompts"] == 3
    assert summary["wins"] + summary["losses"] + summary["ties"] == 3
    assert len((out / "generations.jsonl").read_text().splitlines()) == 3


def test_agreement_by_delta_splits_by_delta() -> None:
    from r3m.lm.judges import agreement_by_delta

    judge = GoldJudge(lambda prompt, response: float(response.count("good")))
    # pairs 0, 1: annotated correctly, delta 0; pair 2: flipped annotation, delta > 0;
    # pair 3: a tie for the judge, delta > 0
    result = agreement_by_delta(
        judge,
        ["p"] * 4,
        ["good", "good good", "bad", "same"],
        ["bad", "good", "good", "same"],
        [0.0, 0.0, 1.3, 0.2],
    )
    assert (result.pairs_delta_pos, result.pairs_delta_zero) == (2, 2)
    assert result.agree_delta_zero == 1.0 and result.disagree_delta_zero == 0.0
    assert result.agree_delta_pos == 0.0 and result.disagree_delta_pos == 0.5
    with pytest.raises(ValueError, match="one entry per pair"):
        agreement_by_delta(judge, ["p"], ["a"], ["b"], [0.0, 1.0])


def test_cli_lm_agreement_on_a_run_folder(tmp_path: Path) -> None:
    pytest.importorskip("vaderSentiment")
    from r3m.cli import main

    data = tmp_path / "pairs.jsonl"
    texts = [("What a wonderful, lovely day!", "This is awful and sad."),
             ("I love this great movie.", "I hate this terrible movie.")]  # fmt: skip
    data.write_text(
        "".join(
            json.dumps({"id": i, "prompt": "Review:", "chosen": c, "rejected": r}) + "\n"
            for i, (c, r) in enumerate(texts)
        )
    )
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"data": str(data), "format": "trl"}))
    (run / "flipped.jsonl").write_text(json.dumps({"id": 1}) + "\n")
    (run / "delta.jsonl").write_text(
        json.dumps({"id": 0, "margin": 1.0, "delta": 0.0})
        + "\n"
        + json.dumps({"id": 1, "margin": -2.0, "delta": 1.2})
        + "\n"
    )
    out = tmp_path / "agree"
    assert main(["lm", "agreement", "--run", str(run), "--judge", "vader", "--out", str(out)]) == 0
    summary = json.loads((out / "agreement.json").read_text())
    assert summary["agree_delta_zero"] == 1.0  # the clean pair
    assert summary["disagree_delta_pos"] == 1.0  # the flipped pair, flagged by delta
    assert summary["judge"] == "gold:vader"
    assert main(["lm", "agreement", "--run", str(tmp_path), "--judge", "vader",
                 "--out", str(out)]) == 2  # fmt: skip


@pytest.mark.hostile
def test_http_judge_stops_at_once_on_401(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Credentials a retry cannot fix: one request, then r3m's input error naming the status."""
    import time

    from r3m.errors import InputError

    hits: list[int] = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            hits.append(1)
            self.send_response(401, "Unauthorized")
            self.end_headers()

        def log_message(self, *args: object) -> None:
            pass

    server = HTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    monkeypatch.setenv("R3M_JUDGE_BASE_URL", f"http://127.0.0.1:{server.server_port}/v1")
    monkeypatch.setenv("R3M_JUDGE_MODEL", "stub-model")
    judge = HTTPJudge("dialogue", tmp_path / "cache", backoff=1.0)
    start = time.perf_counter()
    try:
        with pytest.raises(InputError, match=r"refused the request \(HTTP 401"):
            judge.compare("q", "a", "b")
    finally:
        server.shutdown()
    assert hits == [1] and time.perf_counter() - start < 1.0


def _serve(body: bytes) -> tuple[HTTPServer, list[int]]:
    """A loopback server answering every POST with ``body`` (status 200)."""
    hits: list[int] = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            hits.append(1)
            self.send_response(200)
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    server = HTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, hits


@pytest.mark.hostile
def test_http_judge_stops_at_once_on_what_a_retry_cannot_fix(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A refused connection and an answer that is not chat-completions JSON end at once with
    one line; a file:// URL and unbounded retries are refused before any request."""
    import socket
    import time

    from r3m.errors import InputError

    monkeypatch.setenv("R3M_JUDGE_MODEL", "stub-model")
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    monkeypatch.setenv("R3M_JUDGE_BASE_URL", f"http://127.0.0.1:{port}/v1")
    start = time.perf_counter()
    with pytest.raises(InputError, match="connection refused"):
        HTTPJudge("dialogue", tmp_path / "c", backoff=5.0).compare("q", "a", "b")
    assert time.perf_counter() - start < 2.0
    server, hits = _serve(b"<html>a proxy's page</html>")
    monkeypatch.setenv("R3M_JUDGE_BASE_URL", f"http://127.0.0.1:{server.server_port}/v1")
    try:
        with pytest.raises(InputError, match="not an OpenAI chat-completions reply"):
            HTTPJudge("dialogue", tmp_path / "c", backoff=5.0).compare("q", "a", "b")
    finally:
        server.shutdown()
    assert hits == [1]
    for url, message in [("file:///etc/passwd", "http:// or https://"), ("ftp://x", "http")]:
        monkeypatch.setenv("R3M_JUDGE_BASE_URL", url)
        with pytest.raises(InputError, match=message):
            HTTPJudge("dialogue", tmp_path / "c")
    monkeypatch.setenv("R3M_JUDGE_BASE_URL", "http://127.0.0.1:1/v1")
    with pytest.raises(InputError, match="judge retries must lie in"):
        HTTPJudge("dialogue", tmp_path / "c", retries=10**12)


@pytest.mark.hostile
def test_a_torn_judge_cache_is_asked_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    reply = json.dumps({"choices": [{"message": {"content": "More helpful: A"}}]}).encode()
    server, hits = _serve(reply)
    monkeypatch.setenv("R3M_JUDGE_BASE_URL", f"http://127.0.0.1:{server.server_port}/v1")
    monkeypatch.setenv("R3M_JUDGE_MODEL", "stub-model")
    try:
        judge = HTTPJudge("dialogue", tmp_path / "c", backoff=0.01)
        assert judge.compare("q", "a", "b") == "A" and hits == [1]
        (cached,) = (tmp_path / "c").rglob("*.json")
        cached.write_text('{"reply": "More hel')  # torn
        assert HTTPJudge("dialogue", tmp_path / "c").compare("q", "a", "b") == "A"
        assert hits == [1, 1] and json.loads(cached.read_text())["reply"] == "More helpful: A"
    finally:
        server.shutdown()
