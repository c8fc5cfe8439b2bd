"""The cart-pole benchmark runs end to end: ``benchmarks/cartpole.py --quick`` (1 seed per learner, a few hundred
steps, 2 evaluation starts) as a subprocess, writing only under ``tmp_path``; its JSON has the structure and the
bounds the table is built from."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cartpole.py"
LEARNERS = ("dvmpc_dense", "dmpc_sparse", "sac_dense")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    tmp = tmp_path_factory.mktemp("cartpole_benchmark")
    out = tmp / "cartpole.json"
    subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(out)], check=True, timeout=300, cwd=tmp)
    return json.loads(out.read_text()), tmp


def test_quick_benchmark_writes_every_learner_and_yardstick(quick_run: tuple[dict, Path]) -> None:
    data, tmp = quick_run
    assert set(data) >= {"config", "summary", "ratios", "yardsticks", "runs", "benchmark_wall_s"}
    assert set(data["summary"]) == set(LEARNERS) == set(data["runs"])
    for mode in ("expert", "naive"):
        assert 0.0 <= data["yardsticks"][mode]["success"] <= 1.0
        assert len(data["yardsticks"][mode]["episodes"]) == len(data["config"]["eval_seeds"]) == 2
    assert sorted(p.name for p in (tmp / "cartpole_quick").iterdir()) == sorted(
        [f"{name}_seed0.json" for name in LEARNERS] + ["yardsticks.json"]
    )
    assert {p.name for p in (tmp / "figures" / "cartpole").iterdir()} >= {"success_curves.png", "theta_traces.png"}


@pytest.mark.parametrize("learner", LEARNERS)
def test_quick_benchmark_curves_and_bounds(quick_run: tuple[dict, Path], learner: str) -> None:
    data, tmp = quick_run
    spec, summary = data["config"]["learners"][learner], data["summary"][learner]
    (run_file,) = data["runs"][learner]  # the per-seed record, relative to the JSON's folder
    run = json.loads((tmp / run_file).read_text())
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
