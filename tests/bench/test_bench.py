"""``r3m bench``: the quick run's known answer, resume, pool cache integrity."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from r3m.bench.cells import run_bench
from r3m.bench.config import BenchConfig, quick_config
from r3m.bench.pools import PoolConfig, load_pool
from r3m.bench.report import compare
from r3m.cli import main
from r3m.errors import InputError
from r3m.runs import MANIFEST, digest_bytes, read_metrics


def _r3m_ahead(rows: list[dict[str, object]]) -> bool:
    """The quick run's known answer: R^3M ahead of CE on every seed, interval above 0."""
    (comparison,) = compare(rows, "oracle")
    d = comparison.difference
    return d.ahead == d.n == 5 and d.difference.low > 0


def test_quick_bench_gives_the_known_answer(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--out", str(out), "--cache", str(tmp_path / "cache")]) == 0
    rows = read_metrics(out / "results.jsonl")
    assert len(rows) == 5 * 6  # seeds x (ce + five lambdas)
    assert _r3m_ahead(rows)
    written = {"config.json", "results.jsonl", "cells.jsonl", "table.md", "heatmap.png"}
    assert {p.name for p in out.iterdir()} >= written | {"heatmap-noisy.png"}
    table = (out / "table.md").read_text()
    assert "r3m bench --quick" in table and "| linear | irrational:p=1/2 |" in table
    printed = capsys.readouterr().out
    assert "linear" in printed and "r3m" in printed and "ahead 5/5" in printed


def test_the_answer_fails_when_r3m_is_swapped_for_ce(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import r3m.losses as losses

    swapped = dataclasses.replace(losses._REGISTRY["ce"], param="lam", default=0.5,
                                  bounds=(0.0, 1.0, False, False), grid=(0.1, 0.5))  # fmt: skip
    monkeypatch.setitem(losses._REGISTRY, "r3m", swapped)
    rows = run_bench(quick_config(), tmp_path / "bench", cache=tmp_path / "cache")
    assert not _r3m_ahead(rows)


def test_resume_skips_finished_cells_and_reruns_a_torn_one(tmp_path: Path) -> None:
    config = dataclasses.replace(quick_config(), seeds=3)
    cache = tmp_path / "cache"
    clean = run_bench(config, tmp_path / "clean", cache=cache)
    out = tmp_path / "resumed"
    run_bench(config, out, cache=cache)
    cells = (out / "cells.jsonl").read_text().splitlines()
    (out / "cells.jsonl").write_text("\n".join(cells[:1]) + "\n")  # the last two unfinished
    manifest = json.loads((out / MANIFEST).read_text())  # as r3m recorded it after one cell
    manifest["digests"]["cells.jsonl"] = [digest_bytes((out / "cells.jsonl").read_bytes())]
    (out / MANIFEST).write_text(json.dumps(manifest))
    with open(out / "results.jsonl", "a") as handle:
        handle.write('{"pool": "linear", "noi')  # torn mid-append
    resumed = run_bench(dataclasses.replace(config, workers=2), out, cache=cache)
    assert resumed == clean  # another workers count continues the same results
    assert len((out / "cells.jsonl").read_text().splitlines()) == 3


@pytest.mark.hostile
def test_another_config_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    run_bench(dataclasses.replace(quick_config(), seeds=1), tmp_path / "b", cache=cache)
    before = (tmp_path / "b" / "results.jsonl").read_bytes()
    with pytest.raises(InputError, match="results of another bench config"):
        run_bench(dataclasses.replace(quick_config(), seeds=2), tmp_path / "b", cache=cache)
    assert (tmp_path / "b" / "results.jsonl").read_bytes() == before


def _arrays(pool: object) -> dict[str, np.ndarray]:
    return {f: getattr(pool, f) for f in ("features", "rewards", "starts", "policy", "split")}


@pytest.mark.hostile
def test_pool_is_deterministic_and_a_corrupt_cache_is_rebuilt(tmp_path: Path) -> None:
    config = PoolConfig(env="linear", steps=3000, max_steps=500, seed=4)
    first = _arrays(load_pool(config, tmp_path / "a"))
    second = _arrays(load_pool(config, tmp_path / "b"))
    for name in first:
        np.testing.assert_array_equal(first[name], second[name])
    assert sorted(np.unique(first["split"])) == [0, 1, 2]
    (folder,) = (tmp_path / "a").iterdir()
    data = bytearray((folder / "pool.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (folder / "pool.npz").write_bytes(bytes(data))  # torn or altered: the hash no longer matches
    rebuilt = _arrays(load_pool(config, tmp_path / "a"))
    for name in first:
        np.testing.assert_array_equal(first[name], rebuilt[name])
    meta = json.loads((folder / "pool.json").read_text())
    assert meta["steps"] == 3000 and meta["trajectories"] == 6 and meta["feature_dim"] == 8


def _planted(folder: Path, arrays: dict[str, np.ndarray]) -> None:
    """Replace the cached pool's arrays with ``arrays`` and record their hash, as a hostile
    user would: only the pool's own validation can tell."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]
    (folder / "pool.npz").write_bytes(buffer.getvalue())
    meta = json.loads((folder / "pool.json").read_text())
    meta["sha256"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    (folder / "pool.json").write_text(json.dumps(meta))


@pytest.mark.hostile
@pytest.mark.parametrize(
    "plant",
    ["nan features", "rewards too short", "starts out of range", "split code 7", "json list"],
)
def test_a_planted_pool_with_a_matching_hash_is_rebuilt_with_one_line(
    tmp_path: Path, plant: str, capsys: pytest.CaptureFixture[str]
) -> None:
    config = PoolConfig(env="linear", steps=3000, max_steps=500, seed=4)
    first = _arrays(load_pool(config, tmp_path))
    (folder,) = tmp_path.iterdir()
    bad = {name: values.copy() for name, values in first.items()}
    if plant == "nan features":
        bad["features"][3, 0] = np.nan
    elif plant == "rewards too short":
        bad["rewards"] = bad["rewards"][:-1]
    elif plant == "starts out of range":
        bad["starts"][-1] += 10
    elif plant == "split code 7":
        bad["split"][0] = 7
    _planted(folder, bad)
    if plant == "json list":
        (folder / "pool.json").write_text("[]")
    capsys.readouterr()
    rebuilt = _arrays(load_pool(config, tmp_path))
    for name in first:
        np.testing.assert_array_equal(first[name], rebuilt[name])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ignoring the cached pool" in err[0] and "rebuilt" in err[0], err


@pytest.mark.hostile
def test_pool_keys_differ_by_config_and_bad_pools_are_refused(tmp_path: Path) -> None:
    assert PoolConfig(env="linear").key() != PoolConfig(env="linear", seed=1).key()
    for bad, message in [
        ({"env": "NoSuchEnv-v0"}, "NoSuchEnv-v0"),
        ({"budgets": (3, 3)}, "increase strictly"),
        ({"steps": 0}, "steps must be a positive integer"),
        ({"env": ""}, "pool env must be"),
    ]:
        with pytest.raises(InputError, match=message):
            PoolConfig(**bad)  # type: ignore[arg-type]
    folder = tmp_path / "cache" / f"linear-{PoolConfig(env='linear').key()}"
    folder.mkdir(parents=True)
    (folder / "mine.txt").write_text("not r3m's")
    with pytest.raises(InputError, match="holds files r3m did not write"):
        load_pool(PoolConfig(env="linear"), tmp_path / "cache")


def test_bench_config_validation() -> None:
    assert BenchConfig().cells()[0] == ("HalfCheetah-v5", "stochastic:tau=1", 0)
    assert BenchConfig().segment_length("myopic:gamma=0.3") == 16
    with pytest.raises(InputError, match="noises has duplicates"):
        BenchConfig(noises=("flip:eps=0.1", "flip:eps=0.1"))


def test_a_bench_grid_runs_through_r3m_sweep(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    spec = tmp_path / "bench.yaml"
    spec.write_text(
        "name: bench-grid\npipeline: bench\n"
        "base: {pools: linear, methods: [ce, r3m], seeds: 2, train_pairs: 200, val_pairs: 100,\n"
        "       test_pairs: 200, weight_decays: 0.0, epochs: 5, pool_steps: 3000}\n"
        "grids:\n  - {noises: ['irrational:p=1/2', 'flip:eps=0.3']}\n"
    )
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1"]) == 0
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == 2
    for run in runs:
        assert (run / "summary.json").exists()
        rows = read_metrics(run / "results.jsonl")
        assert len(rows) == 2 * 6 and len({r["noise"] for r in rows}) == 1
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "1"]) == 0  # all finished


def test_a_pool_too_small_to_split_is_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="leave no test trajectory; raise steps"):
        load_pool(PoolConfig(env="linear", steps=2000, max_steps=1000), tmp_path)


def _text_bench(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, seeds: int) -> BenchConfig:
    """A bench config on a 30-pair text pool; the encoder's cache stays under tmp_path."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    data = tmp_path / "prefs.jsonl"
    data.write_text(
        "".join(
            json.dumps(
                {
                    "prompt": f"q{i}",
                    "chosen": f"a kind helpful answer {i}",
                    "rejected": f"a rude harmful answer {i}",
                }
            )
            + "\n"
            for i in range(30)
        )
    )
    return BenchConfig(pools=(f"text:{data}",), noises=("flip:eps=0.2",), methods=("ce", "r3m"),
                       seeds=seeds, train_pairs=50, val_pairs=50, test_pairs=50,
                       weight_decays=(0.0,), epochs=(5,), workers=1)  # fmt: skip


def test_text_pool_holds_fixed_pairs_and_admits_only_label_flips(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = _text_bench(tmp_path, monkeypatch, seeds=1)
    data = tmp_path / "prefs.jsonl"
    rows = run_bench(config, tmp_path / "bench", cache=tmp_path / "cache")
    assert {r["pool"] for r in rows} == {f"text:{data}"} and len(rows) == 6
    # rows name their cell as cells.jsonl does, so a rerun keeps them
    assert run_bench(config, tmp_path / "bench", cache=tmp_path / "cache") == rows
    assert all(0.0 <= r["test_acc"] <= 1.0 for r in rows)
    pool = load_pool(config.pool_config(f"text:{data}"), tmp_path / "cache")
    chosen, rejected = pool.pair_segments("train")
    assert (
        len(chosen) == 18
        and (chosen.true_rewards == 1).all()
        and (rejected.true_rewards == 0).all()
    )
    with pytest.raises(InputError, match="needs a true reward; the text pool"):
        dataclasses.replace(config, noises=("stochastic:tau=1",))
    with pytest.raises(InputError, match="text pool: data must be preference data"):
        BenchConfig(pools=("text:/no/such/file.jsonl",))
    import datasets  # the same pairs as Parquet: a pool of the same pairs

    datasets.load_dataset("json", data_files=str(data), split="train").to_parquet(
        str(tmp_path / "prefs.parquet")
    )
    parquet = load_pool(config.pool_config(f"text:{tmp_path / 'prefs.parquet'}"), tmp_path / "c")
    assert (parquet.pair_segments("train")[0].features == chosen.features).all()


def test_bench_cells_in_worker_processes_equal_one_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = _text_bench(tmp_path, monkeypatch, seeds=2)
    one = run_bench(config, tmp_path / "one", cache=tmp_path / "cache")
    two = run_bench(
        dataclasses.replace(config, workers=2), tmp_path / "two", cache=tmp_path / "cache"
    )
    assert len(one) == 12 and sorted(map(json.dumps, one)) == sorted(map(json.dumps, two))


def test_from_rows_regenerates_the_table_byte_for_byte(tmp_path: Path) -> None:
    import gzip
    import shutil

    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--out", str(out), "--cache", str(tmp_path / "cache")]) == 0
    packed = tmp_path / "results.jsonl.gz"
    with open(out / "results.jsonl", "rb") as source, gzip.open(packed, "wb") as target:
        shutil.copyfileobj(source, target)
    again = tmp_path / "again"
    assert main(["bench", "--from-rows", str(packed), "--out", str(again)]) == 0
    first, second = (out / "table.md").read_text(), (again / "table.md").read_text()
    strip = lambda text: text.split("```", 2)[2]  # noqa: E731 (the command line differs)
    assert strip(first) == strip(second)
    (tmp_path / "bad.jsonl").write_text('{"pool": "x"}\n')
    assert (
        main(["bench", "--from-rows", str(tmp_path / "bad.jsonl"), "--out", str(tmp_path / "b")])
        == 2
    )


def test_pools_only_builds_and_describes_the_pools(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "cache"
    argv = [
        "bench",
        "--pools",
        "linear",
        "--pool-steps",
        "3000",
        "--pools-only",
        "--cache",
        str(cache),
    ]
    assert main(argv) == 0
    line = capsys.readouterr().out.strip()
    assert (
        line.startswith("linear: ")
        and "3000 steps, 3 trajectories (train 1, val 1, test 1)" in line
    )
    assert len(list(cache.iterdir())) == 1


def test_the_audit_cross_fit_takes_any_registry_loss() -> None:
    from r3m.audit.config import AuditConfig
    from r3m.audit.core import cross_fit

    rng = np.random.default_rng(0)
    first = rng.standard_normal((40, 6)).astype(np.float32)
    second = rng.standard_normal((40, 6)).astype(np.float32)
    config = AuditConfig(folds=2, epochs=2)
    for loss in ("holder", "smallloss", "r3mq"):
        margins = cross_fit(first, second, config, loss, 0.5)
        assert margins.shape == (40,) and np.isfinite(margins).all()


def test_benches_in_one_process_use_the_pool_of_their_own_config(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    small = dataclasses.replace(quick_config(), seeds=1, pool_steps=3000)
    large = dataclasses.replace(quick_config(), seeds=1, pool_steps=5000)
    run_bench(small, tmp_path / "small", cache=cache)
    rows = run_bench(large, tmp_path / "large", cache=cache)
    from r3m.bench.cells import run_cell

    pool = load_pool(large.pool_config("linear"), cache)
    assert len(pool.features) == 5000
    expected = run_cell(large, pool, large.noises[0], large.seed)
    assert [r["test_acc"] for r in rows] == [r["test_acc"] for r in expected]


def test_constant_picked_fits_are_named_per_cell_and_rule() -> None:
    from r3m.bench.report import _constant_fits

    def row(seed: int, method: str, val: float, pearson: float) -> dict[str, object]:
        return {"pool": "P", "noise": "n", "seed": seed, "method": method, "param": None,
                "val_true": val, "val_noisy": val, "test_acc": 0.5, "pearson": pearson}  # fmt: skip

    nan = float("nan")
    rows = [
        row(0, "ce", 0.6, nan), row(0, "ce", 0.5, 0.3),  # the picked fit (0.6) is constant
        row(1, "ce", 0.6, 0.2), row(1, "ce", 0.7, nan),  # picked: 0.7, constant
        row(2, "ce", 0.9, 0.1), row(2, "ce", 0.5, nan),  # picked: 0.9, not constant
        row(0, "r3m", 0.8, 0.4), row(1, "r3m", 0.8, 0.4), row(2, "r3m", 0.8, 0.4),
    ]  # fmt: skip
    assert _constant_fits(rows, "oracle") == ["- P n ce: 2 of 3 seeds (0, 1)"]
    assert _constant_fits([r for r in rows if r["method"] == "r3m"], "noisy") == []
    # rows read back from results.jsonl carry a NaN correlation as null
    read_back = [{**r, "pearson": None if r["pearson"] != r["pearson"] else r["pearson"]}
                 for r in rows]  # fmt: skip
    assert _constant_fits(read_back, "oracle") == ["- P n ce: 2 of 3 seeds (0, 1)"]


def test_a_bench_folder_has_one_writer_and_a_failed_bench_lets_go(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import r3m.bench.cells as bench_run
    from r3m.runs import claim_output, lock_folder

    config = dataclasses.replace(quick_config(), seeds=1)
    cache, out = tmp_path / "cache", tmp_path / "bench"
    held = lock_folder(claim_output(out, "bench"), "bench")
    with pytest.raises(InputError, match="writing this bench"):
        run_bench(config, out, cache=cache)
    held.close()

    def fail(*args: object) -> None:
        raise RuntimeError("a cell failed")

    monkeypatch.setattr(bench_run, "_worker", fail)
    with pytest.raises(RuntimeError, match="a cell failed") as failed:
        run_bench(config, out, cache=cache)
    monkeypatch.undo()
    assert failed.value is not None  # the traceback, which holds the failed call, is alive
    assert len(run_bench(config, out, cache=cache)) == 6  # ce + five lambdas, one seed


@pytest.mark.parametrize("folder", ["bench", "bench-new-losses"])
def test_the_committed_bench_tables_regenerate_from_their_rows(folder: str, tmp_path: Path) -> None:
    committed = Path(__file__).resolve().parents[2] / "docs" / "results" / folder
    out = tmp_path / "again"
    assert (
        main(["bench", "--from-rows", str(committed / "results.jsonl.gz"), "--out", str(out)]) == 0
    )
    strip = lambda text: text.split("```", 2)[2]  # noqa: E731 (the command line differs)
    assert strip((out / "table.md").read_text()) == strip((committed / "table.md").read_text())
