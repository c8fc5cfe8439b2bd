"""The cart-pole experiment runs end to end: ``python -m dvmpc_experiments.cartpole --quick`` (1 seed per learner, a
few hundred steps, 2 evaluation starts) as a subprocess, writing only under ``tmp_path``; its JSON has the structure
and the bounds the table is built from, and its pieces compute what they say on hand-made curves."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dvmpc_experiments.cartpole import (
    add_variant,
    entry_hyperparams,
    first_reach,
    learner_specs,
    run_store,
    step_ratio,
)
from dvmpc_experiments.report import read_json, write_json
from dvmpc_experiments.sample_efficiency import worst_drop

LEARNERS = ("dvmpc_dense", "dmpc_sparse", "sac_dense")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    tmp = tmp_path_factory.mktemp("cartpole_experiment")
    command = [sys.executable, "-m", "dvmpc_experiments.cartpole", "--quick", "--out", str(tmp)]
    subprocess.run(command, check=True, timeout=300, cwd=tmp, env={**os.environ, "MPLBACKEND": "Agg"})
    return json.loads((tmp / "cartpole" / "cartpole.json").read_text()), tmp / "cartpole"


def test_quick_benchmark_writes_every_learner_and_yardstick(quick_run: tuple[dict, Path]) -> None:
    data, tmp = quick_run
    assert set(data) >= {"config", "learners", "ratios", "yardsticks", "runs", "training_runs"}
    assert set(data["learners"]) == set(LEARNERS) == set(data["runs"])
    for mode in ("expert", "naive"):
        assert 0.0 <= data["yardsticks"][mode]["success"] <= 1.0
        assert len(data["yardsticks"][mode]["episodes"]) == len(data["config"]["eval_seeds"]) == 2
    names = sorted(p.name for p in (tmp / "runs").iterdir())  # one record per run, content-keyed; no partial left
    keyed = r"\.[0-9a-f]{12}\.json\.gz"
    expected = sorted([*(f"{name}_seed0{keyed}" for name in LEARNERS), f"yardsticks{keyed}"])
    assert len(names) == len(expected) and all(re.fullmatch(e, n) for e, n in zip(expected, names, strict=True)), names
    assert {p.name for p in tmp.iterdir()} >= {"success_curves.png", "theta_traces.png", "cartpole.md"}
    assert 0 < data["training_runs"]["schedule_s"] <= data["training_runs"]["process_s"]


@pytest.mark.parametrize("learner", LEARNERS)
def test_quick_benchmark_curves_and_bounds(quick_run: tuple[dict, Path], learner: str) -> None:
    data, tmp = quick_run
    spec, summary = data["config"]["learners"][learner], data["learners"][learner]
    (run_file,) = data["runs"][learner]  # the per-seed record, relative to the JSON's folder
    run = read_json(tmp / run_file)
    steps = [p["steps"] for p in run["curve"]]
    assert steps[0] == 0 and steps[-1] == spec["budget"] == run["env_steps"]
    assert steps == list(range(0, spec["budget"] + 1, spec["every"]))
    for point in run["curve"]:
        assert 0.0 <= point["success"] <= 1.0 and point["train_s"] >= 0.0
        assert -200.0 * 2 <= point["dense_return"] <= 0.0 and -200.0 * 2 <= point["sparse_return"] <= 0.0
    assert 0.0 <= summary["final_success"] <= 1.0 and summary["seeds"] == [0]
    for key in ("steps_to_80", "steps_to_100"):
        assert all(v is None or 0 <= v <= spec["budget"] for v in summary[key])
    assert ("value_surface" in run) == (spec["algo"] == "dvmpc")


def test_first_reach_and_the_step_ratio_by_hand() -> None:
    curve = [{"steps": 0, "train_s": 0.0, "success": 0.0}, {"steps": 10, "train_s": 2.0, "success": 0.8},
             {"steps": 20, "train_s": 4.0, "success": 1.0}]  # fmt: skip
    assert first_reach(curve, 0.8, "steps") == 10 and first_reach(curve, 1.0, "train_s") == 4.0
    assert first_reach(curve[:2], 1.0, "steps") is None
    sac, dvmpc = {"steps_to_80": [30_000, 50_000]}, {"steps_to_80": [2_000, 6_000]}
    assert step_ratio(sac, dvmpc, "80")["ratio"] == 10.0  # 40k over 4k
    assert step_ratio(sac, {"steps_to_80": [0, 0]}, "80")["ratio"] is None  # there at step 0
    assert step_ratio(sac, {"steps_to_80": [2_000, None]}, "80")["ratio"] is None  # a seed never reached it


def test_worst_drop_by_hand() -> None:
    steps, scores = [0, 2000, 4000, 6000, 8000, 10000], [1.0, 0.6, 1.0, 0.7, 0.9, 0.2]
    # From 5000 on: 0.7 (best before 1.0: drop 0.3), 0.9 (0.1), 0.2 (0.8): the worst drop 0.8, the lowest 0.2.
    assert worst_drop(steps, scores, 5000) == pytest.approx({"lowest": 0.2, "worst_drop": 0.8})
    assert worst_drop([0, 6000], [0.0, 0.5], 5000) == {"lowest": 0.5, "worst_drop": 0.0}  # rising: no drop


def test_a_variant_replaces_hyperparameters_and_merges_policy_kwargs() -> None:
    specs = learner_specs(quick=False)
    text = 'dmpc_sparse_n10:dmpc_sparse:{"policy_kwargs": {"horizon": 10}, "gate_every": 2000, "budget": 100}'
    name = add_variant(specs, text)
    spec = specs[name]
    assert spec.budget == 100 and spec.overrides == {"policy_kwargs": {"horizon": 10}, "gate_every": 2000}
    assert specs["dmpc_sparse"].overrides == {} and "overrides" not in specs["dmpc_sparse"].as_dict()  # base unchanged
    assert spec.as_dict() == {**specs["dmpc_sparse"].as_dict(), "budget": 100, "overrides": spec.overrides}
    hyper = entry_hyperparams("dvmpc", spec.env_id, spec.overrides, {})
    assert hyper["gate_every"] == 2000
    # The entry's own policy_kwargs stay, the horizon is replaced.
    assert hyper["policy_kwargs"]["horizon"] == 10 and hyper["policy_kwargs"]["mode"] == "dmpc"
    with pytest.raises(SystemExit, match="NAME:BASE:JSON"):
        add_variant(specs, "x:no_such_learner:{}")


def test_a_stored_run_stays_valid_under_a_new_option_but_not_a_changed_default(tmp_path: Path) -> None:
    old = {"learner": "x", "defaults": {"DVMPC": {"gate_every": 4000}, "MpcPolicy": {"horizon": 5}}}
    (tmp_path / "x_seed0.json").write_text(json.dumps({"signature": old, "curve": []}))  # stored before the digests
    store = run_store(tmp_path)
    # New options: one whose default is as it was added, and one whose default changed since (the run ran with its
    # first default, 0, not with a later one).
    for confirm, valid in ((0, True), (10, False)):
        gate = {"gate_every": 4000, "gate_tolerance": 0.0, "gate_confirm_episodes": confirm}
        assert (store.get("x", {**old, "defaults": {"DVMPC": gate, "MpcPolicy": {"horizon": 5}}}, 0) is not None) is valid
    changed = {**old, "defaults": {"DVMPC": {"gate_every": 0}, "MpcPolicy": {"horizon": 5}}}
    assert store.get("x", changed, 0) is None
    assert store.get("x", {**old, "learner": "y"}, 0) is None


def test_a_run_record_is_stored_gzipped_and_one_stored_before_is_still_found(tmp_path: Path) -> None:
    sig = {"learner": "x", "budget": 10}
    record = {"seed": 1, "curve": [{"steps": 0, "success": np.float64(0.5)}]}
    store = run_store(tmp_path)
    path = store.put("x", sig, 1, record)
    assert path.name.startswith("x_seed1.") and path.name.endswith(".json.gz")
    assert store.get("x", sig, 1) == {**record, "signature": sig, "curve": [{"steps": 0, "success": 0.5}]}
    first = path.read_bytes()
    store.put("x", sig, 1, record)
    assert path.read_bytes() == first  # no time stamp in the gzip header: the same record, the same bytes
    path.unlink()
    legacy = tmp_path / "x_seed1.json"  # a record written before the compression and the digests
    legacy.write_text(json.dumps({**record, "signature": sig, "curve": []}))
    assert store.get("x", sig, 1)["curve"] == [] and store.get("x", {**sig, "budget": 11}, 1) is None
    write_json(tmp_path / "x_seed0.json.gz", {**record, "signature": sig, "seed": 0})
    assert [r["seed"] for r in store.records("x")] == [0, 1]
