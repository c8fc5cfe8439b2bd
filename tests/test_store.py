"""The run store: content keys, resumption, records stored before the digests, partial records."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from dvmpc_experiments.report import read_json, write_json
from dvmpc_experiments.store import RunStore, canonical, digest


def test_the_digest_is_the_sha256_of_the_canonical_json() -> None:
    key = {"b": (1, 2), "a": np.float64(0.5)}
    text = '{"a":0.5,"b":[1,2]}'  # sorted keys, no spaces, the tuple a list, numpy's float a Python one
    assert digest(key) == hashlib.sha256(text.encode()).hexdigest()[:12]
    assert digest({"a": 0.5, "b": [1, 2]}) == digest(key) != digest({"a": 0.5, "b": [1, 3]})
    assert canonical(key) == {"b": [1, 2], "a": 0.5}


def test_a_changed_key_is_a_new_run_and_the_old_one_is_kept(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    old, new = {"steps": 10}, {"steps": 20}
    p_old = store.put("dvmpc", old, 0, {"curve": [1.0]})
    assert p_old.name == f"dvmpc_seed0.{digest(old)}.json.gz"
    assert store.get("dvmpc", old, 0) == {"curve": [1.0], "key": old}
    assert store.get("dvmpc", new, 0) is None and store.get("dvmpc", old, 1) is None
    store.put("dvmpc", new, 0, {"curve": [2.0]})
    assert store.get("dvmpc", old, 0)["curve"] == [1.0] and store.get("dvmpc", new, 0)["curve"] == [2.0]
    with pytest.raises(ValueError, match="2 stored keys"):
        store.records("dvmpc")
    assert store.beside("dvmpc", new, 0, ".zip").name == f"dvmpc_seed0.{digest(new)}.zip"


def test_a_complete_record_replaces_the_partial_one(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    store.put("x", {"k": 1}, 3, {"curve": [0.5]}, partial=True)
    assert store.get("x", {"k": 1}, 3) is None and store.get("x", {"k": 1}, 3, partial=True)["curve"] == [0.5]
    store.put("x", {"k": 1}, 3, {"curve": [0.5, 0.7]})
    assert store.get("x", {"k": 1}, 3, partial=True) is None
    assert [p.name for p in tmp_path.iterdir()] == [f"x_seed3.{digest({'k': 1})}.json.gz"]


def test_records_stored_before_the_digests_are_reused_where_their_key_matches(tmp_path: Path) -> None:
    key = {"budget": 5, "env": (1, 2)}
    (tmp_path / "a_seed0.json").write_text(json.dumps({"key": {"budget": 5, "env": [1, 2]}, "curve": [1]}))
    write_json(tmp_path / "a_seed1.json.gz", {"key": {"budget": 6}, "curve": [2]})
    write_json(tmp_path / "yardsticks.json", {"key": key, "expert": 1.0})
    store = RunStore(tmp_path)
    assert store.get("a", key, 0)["curve"] == [1] and store.get("a", key, 1) is None  # seed 1 has another key
    assert store.locate("a", key, 0) == tmp_path / "a_seed0.json"
    assert store.get("yardsticks", key)["expert"] == 1.0  # a seedless record
    store.put("a", key, 1, {"curve": [3]})
    assert [r["curve"] for r in store.records("a")] == [[1], [3]]  # seed 1's keyed record before its old one


def test_a_store_matches_with_its_own_rule(tmp_path: Path) -> None:
    def at_least(stored: dict, key: dict) -> bool:
        return stored["budget"] >= key["budget"]

    write_json(tmp_path / "run_seed0.json.gz", {"signature": {"budget": 10}})
    store = RunStore(tmp_path, key_field="signature", match=at_least)
    assert store.get("run", {"budget": 8}, 0) is not None and store.get("run", {"budget": 12}, 0) is None
    path = store.put("run", {"budget": 12}, 0, {"curve": []})
    assert read_json(path) == {"curve": [], "signature": {"budget": 12}}


@pytest.mark.parametrize("name", ["a/b", "x_seed1", "", "a b"])
def test_a_bad_run_name_is_named(tmp_path: Path, name: str) -> None:
    with pytest.raises(ValueError, match="is not allowed"):
        RunStore(tmp_path).path(name, {}, 0)


def test_a_run_keyed_before_the_package_gained_an_option_is_still_found(tmp_path: Path) -> None:
    store = RunStore(tmp_path)
    before = {"steps": 5, "defaults": {"MpcPolicy": {"horizon": 5}}}
    store.put("r", before, 0, {"curve": [1]})
    gained = {"steps": 5, "defaults": {"MpcPolicy": {"horizon": 5, "new_option": 1.0}}}  # a new digest
    assert digest(gained) != digest(before) and store.get("r", gained, 0)["curve"] == [1]
    changed = {"steps": 5, "defaults": {"MpcPolicy": {"horizon": 10, "new_option": 1.0}}}  # a changed default
    assert store.get("r", changed, 0) is None
    assert store.get("r", {"steps": 5}, 0) is None  # a key without defaults: plain equality


def _record(scale: float, seed: int) -> dict:
    return {"seed": seed, "value": scale * seed}


@pytest.mark.parametrize("workers", [1, 2])
def test_run_trains_only_the_missing_seeds_and_stores_them(tmp_path: Path, workers: int) -> None:
    from dvmpc_experiments.scheduler import Scheduler

    store, key = RunStore(tmp_path), {"scale": 2.0}
    store.put("b", key, 1, {"seed": 1, "value": -1.0})  # stored: reused as it is, not recomputed
    with Scheduler("local", workers) as pool:
        assert store.run(pool, "b", key, range(3), _record, 2.0) == [{"seed": 0, "value": 0.0}, {"seed": 1, "value": -1.0},
                                                                    {"seed": 2, "value": 4.0}]  # fmt: skip
        assert store.get("b", key, 2) == {"seed": 2, "value": 4.0, "key": key}
        assert store.run(pool, "b", key, [1], _record, 2.0, fresh=True) == [{"seed": 1, "value": 2.0}]
    assert store.get("b", key, 1)["value"] == 2.0


def test_the_learning_benchmark_resumes_from_its_run_store(tmp_path: Path) -> None:
    """``benchmarks/learning.py`` twice with the same settings: the second trains nothing (the stored seed is read
    back as it is) and writes the same figures; another tag of the same settings shares the run."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "learning.py"
    spec = importlib.util.spec_from_file_location("learning_benchmark", path)
    learning = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(learning)
    out, store = tmp_path / "learning.json", tmp_path / "runs"
    argv = ["target1", "--steps", "30", "--seeds", "1", "--n-spread", "0", "--eval-paths", "straight", "--no-untrained",
            "--workers", "1", "--out", str(out), "--store", str(store)]  # fmt: skip
    learning.main([*argv, "--tag", "a"])
    (record,) = store.iterdir()
    stamp = record.stat().st_mtime_ns
    learning.main([*argv, "--tag", "b"])
    assert list(store.iterdir()) == [record] and record.stat().st_mtime_ns == stamp
    from dvmpc_experiments.report import read_tagged

    entries = read_tagged(out)
    assert entries["a"]["runs"] == entries["b"]["runs"] and entries["a"]["summary"] == entries["b"]["summary"]
    assert entries["a"]["runs"][0]["env_steps"] == 30 and "key" not in entries["a"]["runs"][0]


def test_the_oracle_value_probe_collects_an_oracles_returns_with_model_lag() -> None:
    """``oracle_value.collect(lagged=True)``: the collector plans with the plant's lag, so one episode's returns at
    tau 0.6 are far better than the nominal collector's from the same start."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "oracle_value.py"
    spec = importlib.util.spec_from_file_location("oracle_value_benchmark", path)
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    nominal = probe.collect(0, 1, 0.98, 0.05, 0.6, lagged=False, collector="naive")
    oracle = probe.collect(0, 1, 0.98, 0.05, 0.6, lagged=True, collector="naive")
    assert len(nominal["returns"]) == len(oracle["returns"]) > 0 and np.all(np.isfinite(oracle["returns"]))
    assert oracle["returns"][0] > 0.5 * nominal["returns"][0]  # both negative: less than half the cost


def test_writers_of_one_record_at_once_leave_a_whole_record(tmp_path: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    store, key = RunStore(tmp_path), {"k": 1}
    records = [{"seed": 0, "curve": [float(i)] * 2000} for i in range(8)]
    with ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda r: store.put("w", key, 0, r), records))
    assert store.get("w", key, 0)["curve"] in [r["curve"] for r in records]  # one writer's, whole
    assert [p.name for p in tmp_path.iterdir()] == [store.path("w", key, 0).name]  # no temporary file left
