"""The experiments (``dvmpc_experiments``): their pieces on hand-computed values, and the whole quick reproduction."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from stable_baselines3.common.vec_env import VecNormalize

from dvmpc_experiments.config import TAUS, make_config
from dvmpc_experiments.evaluation import episode_scores, episode_summary, eval_episodes, make_eval_env
from dvmpc_experiments.mismatch import heading_wraps
from dvmpc_experiments.runs import build_model_free, schedule_seconds
from dvmpc_experiments.sample_efficiency import first_reach, thresholds
from dvmpc_experiments.store import RunStore
from sb3_dvmpc.evaluation import EpisodeRecord

EXPERIMENTS = ("mismatch", "training", "paths", "sample-efficiency", "cartpole")


def test_heading_wraps_count_the_passes_through_pi() -> None:
    assert heading_wraps(np.array([0.0, 1.0, 2.0, 3.0, 3.1])) == 0  # turning, but never facing backwards
    assert heading_wraps(np.array([3.0, 3.1, -3.1, -3.0])) == 1
    assert heading_wraps(np.array([3.1, -3.1, 3.1, 0.5])) == 2


def test_levels_and_the_first_point_that_reaches_them() -> None:
    assert thresholds(-4.0, -2.0) == {"Naive": -4.0, "half gap": -3.0, "Expert": -2.0}
    assert thresholds(-4.0, -2.0, -0.5) == {"Naive": -4.0, "half gap": -3.0, "Expert": -2.0, "oracle": -0.5}
    steps, seconds, returns = [0, 10, 20], [0.0, 1.5, 3.0], [-3.0, -2.0, -1.0]
    assert first_reach(steps, seconds, returns, -2.0) == {"steps": 10, "train_s": 1.5}
    assert first_reach(steps, seconds, returns, -3.5) == {"steps": 0, "train_s": 0.0}
    assert first_reach(steps, seconds, returns, 0.0) is None


def test_episode_summary_and_score_by_hand() -> None:
    infos = {"x_e": np.array([0.05, 0.2]), "y_e": np.array([0.05, -0.4]), "tracking_error": np.array([0.1, 0.5])}
    record = EpisodeRecord(-1.5, 2, True, False, np.array([-1.0, -0.5]), np.zeros((2, 3)), np.zeros((2, 2)), infos)
    s = episode_summary(record, "curves")
    assert (s["return"], s["steps"], s["terminated"], s["failures"]) == (-1.5, 2, True, 0)
    assert s["inside_box"] == 0.5 and s["final_abs_y_e"] == 0.4
    assert s["lateral_rmse"] == pytest.approx(math.sqrt((0.05**2 + 0.4**2) / 2))
    assert s["tracking_rmse"] == pytest.approx(math.sqrt((0.01 + 0.25) / 2))
    scores = episode_scores([{"return": -2.0}, {"return": -1.0}], [{"return": -4.0}] * 2, [{"return": -2.0}] * 2)
    np.testing.assert_allclose(scores, [1.0, 1.5])


def test_random_evaluation_paths_are_seeded_and_not_the_training_paths() -> None:
    episodes = eval_episodes(1, ("curves", "random"))
    assert [e.name for e in episodes] == ["curves", "curves/spread0", "random/spread0", "random/spread1"]

    def reference(episode, seed):  # the reference of the first steps after a seeded reset
        env = make_eval_env(episode)
        env.reset(seed=seed)
        path = env.unwrapped.reference
        env.close()
        return np.array([path.pose(t) for t in np.linspace(0.0, 10.0, 21)])

    first, again, second = (reference(e, e.seed) for e in (episodes[2], episodes[2], episodes[3]))
    np.testing.assert_array_equal(first, again)  # the same path on every run
    assert not np.allclose(first, second)
    for training_seed in range(5):  # training seeds its env with small integers
        assert not np.allclose(first, reference(episodes[2], training_seed))


def test_the_full_protocol_is_the_issues() -> None:
    cfg = make_config(workers=2)
    assert cfg.taus == TAUS == (0.0, 0.2, 0.4, 0.6, 0.8, 1.0) and cfg.train_tau == 0.6 and cfg.n_spread == 2
    runs = cfg.runs
    assert [runs[r].seeds for r in ("dvmpc", "dvmpc_sparse", "sac", "td3", "ppo")] == [5, 5, 3, 3, 3]
    assert runs["dvmpc"].eval_every == runs["dvmpc_sparse"].eval_every == 1_000
    assert {runs[r].eval_every for r in ("sac", "td3", "ppo")} == {5_000}
    assert runs["sac"].steps >= 100_000 and runs["td3"].steps >= 100_000 and runs["ppo"].steps >= 300_000
    assert all(not r.hyperparams for name, r in runs.items() if name != "dvmpc_sparse")  # the packaged configs as they are
    assert dict(runs["dvmpc_sparse"].hyperparams) == {"policy_kwargs": {"value_envelope": 1.0}}  # the sparse one setting


def test_model_free_baselines_are_built_by_rl_zoo_from_the_zoo_configs(tmp_path: Path) -> None:
    td3 = build_model_free("td3", "dense", 0, {"episode_duration": 5.0}, tmp_path / "td3")
    assert td3.gamma == 0.98 and td3.learning_starts == 1000 and td3.batch_size == 256
    np.testing.assert_allclose(td3.action_noise._sigma, [0.1, 0.1])
    assert td3.policy.net_arch == [400, 300]
    ppo = build_model_free("ppo", "dense", 0, {"episode_duration": 5.0}, tmp_path / "ppo", n_steps=64)
    assert isinstance(ppo.get_env(), VecNormalize) and ppo.get_env().gamma == 0.98
    assert ppo.n_envs == 4 and ppo.n_steps == 64 and ppo.use_sde
    # RL Zoo's own record of the run: the entry with the override, and the env arguments.
    config_yml = next((tmp_path / "ppo").rglob("config.yml")).read_text()
    saved = yaml.load(config_yml, Loader=yaml.UnsafeLoader)  # an OrderedDict, read as RL Zoo's enjoy reads it
    assert dict(saved)["n_steps"] == 64 and dict(saved)["policy"] == "MlpPolicy"


def test_the_oracle_plans_with_each_taus_lag_and_the_runs_keys_keep_their_env() -> None:
    from dvmpc_experiments.runs import agent_of

    for tau in (0.0, 0.8):
        policy = agent_of("Naive oracle", tau=tau).predictor
        assert policy.mode == "naive" and policy.model_parameters.tolist() == [tau]
    assert agent_of("Naive", tau=0.8).predictor.model_parameters.numel() == 0  # the nominal model: no lag to know
    cfg = make_config()
    assert "model_turn_lag" not in cfg.key("dvmpc")["env_kwargs"]  # the stored runs' keys are unchanged
    assert cfg.key("dvmpc_ident")["env_kwargs"] == {"model_turn_lag": True}
    assert cfg.runs["dvmpc_ident"].curve == ("TDMPC identified", "DMPC identified")


def test_schedule_seconds_by_hand() -> None:
    # Process seconds 5 + 1, 4 + 0, 3 + 0, 3 + 0: longest first on two workers, 6 | 4 + 3 | + 3 -> 6 + 3 = 9 and 7.
    runs = {"a": [{"train_s": 5.0, "eval_s": 1.0}, {"train_s": 4.0, "eval_s": 0.0}],
            "b": [{"train_s": 3.0, "eval_s": 0.0}, {"train_s": 3.0, "eval_s": 0.0}]}  # fmt: skip
    assert schedule_seconds(runs, 2) == {"process_s": 16.0, "schedule_s": 9.0}
    assert schedule_seconds(runs, 1)["schedule_s"] == 16.0


def _quick(args: list[str], out: Path) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "dvmpc_experiments", *args, "--quick", "--out", str(out), "--workers", "2"],
        capture_output=True, text=True, timeout=600, env={**os.environ, "MPLBACKEND": "Agg"},
    )  # fmt: skip
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


@pytest.fixture(scope="module")
def quick_all(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``all --quick`` on the local backend, shared by the tests of its files and of the Ray backend."""
    out = tmp_path_factory.mktemp("quick_local")
    _quick(["all"], out)
    return out


def test_the_quick_reproduction_writes_every_experiment(quick_all: Path, tmp_path: Path) -> None:
    tmp_path = quick_all
    for name in EXPERIMENTS:
        folder = tmp_path / name
        assert (folder / f"{name}.json").is_file() and (folder / f"{name}.md").is_file(), name
        assert list(folder.glob("*.png")), name
    assert {"summary.md", "summary.json", "summary.png"} <= {p.name for p in tmp_path.iterdir()}

    mismatch = json.loads((tmp_path / "mismatch" / "mismatch.json").read_text())
    assert set(mismatch["controllers"]) == {"Naive", "Expert", "Naive oracle", "Expert oracle", "TDMPC", "DMPC",
                                             "TDMPC identified", "DMPC identified", "sparse DMPC", "SAC"}  # fmt: skip
    for name, c in mismatch["controllers"].items():
        assert list(c["per_tau"]) == [str(t) for t in TAUS], name
        assert all(math.isfinite(x) for row in c["per_tau"].values() for x in row["score"] + row["return"]), name
    for tau in map(str, TAUS):  # the yardsticks score 0 and 1 by construction, the oracle costs 1 of itself
        assert mismatch["controllers"]["Naive"]["per_tau"][tau]["score"] == [0.0]
        assert mismatch["controllers"]["Expert"]["per_tau"][tau]["score"] == [1.0]
        assert mismatch["controllers"]["Naive oracle"]["per_tau"][tau]["oracle_cost_ratio"] == [1.0]
    (ident,) = RunStore(tmp_path / "runs").records("dvmpc_ident")
    assert ident["key"]["env_kwargs"]["model_turn_lag"] is True

    paths = json.loads((tmp_path / "paths" / "paths.json").read_text())
    best = max(paths["model_free_final_returns"], key=paths["model_free_final_returns"].get)
    assert set(paths["controllers"]) == {"Naive", "Expert", "TDMPC", "DMPC", "sparse DMPC", best}
    efficiency = json.loads((tmp_path / "sample-efficiency" / "sample-efficiency.json").read_text())
    assert set(efficiency["learners"]) == {"TDMPC", "DMPC", "TDMPC identified", "DMPC identified", "SAC", "TD3", "PPO"}
    levels = efficiency["thresholds"]
    assert levels["Naive"] < levels["half gap"] < levels["Expert"] < levels["oracle"]  # the oracle: the physical limit
    training = json.loads((tmp_path / "training" / "training.json").read_text())
    assert [s["curve"]["steps"] for s in training["runs"].values()] == [[0, 150, 300]] * 2
    summary = (tmp_path / "summary.md").read_text()
    assert all(f"| {name} |" in summary for name in ("Naive", "Expert", "TDMPC", "DMPC", "sparse DMPC", "SAC"))
    assert all(f"| {name} |" in summary for name in ("dvmpc_dense", "dmpc_sparse", "sac_dense"))  # the second robot
    cost = json.loads((tmp_path / "summary.json").read_text())["training_runs"]
    assert 0 < cost["schedule_s"] <= cost["process_s"]

    # A second command reuses the stored training runs (a full reproduction resumes the same way).
    stored = {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*.json.gz")}
    assert len(stored) == len(make_config(quick=True).runs)  # one record per run and seed
    _quick(["training"], tmp_path)
    assert {p: p.stat().st_mtime_ns for p in stored} == stored


def _results(out: Path) -> dict[str, object]:
    """Every JSON file of a reproduction, without what the scheduler may change: the measured seconds, and the output
    folder's own path (in the runs' TensorBoard folders)."""

    def timing(key: str) -> bool:
        return key.endswith("_s") or "_s_to_" in key or "wall" in key or key in ("tensorboard_log", "training runs")

    def strip(x: object) -> object:
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if not timing(k)}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x.replace(str(out), "<out>") if isinstance(x, str) else x

    from dvmpc_experiments.report import read_json

    files = sorted([*out.rglob("*.json"), *out.rglob("*.json.gz")])  # the cart-pole's run records are gzipped
    return {str(p.relative_to(out)): strip(read_json(p)) for p in files}


def test_the_quick_reproduction_on_ray_equals_the_local_one(quick_all: Path, tmp_path: Path) -> None:
    pytest.importorskip("ray")
    _quick(["all", "--backend", "ray"], tmp_path)
    local, ray = _results(quick_all), _results(tmp_path)
    assert len(local) >= 16 and local.keys() == ray.keys()  # every run record, every experiment, the summary
    for name in local:
        assert ray[name] == local[name], name


def test_tagged_results_keep_summaries_readable_and_records_compressed(tmp_path: Path) -> None:
    from dvmpc_experiments.report import read_tagged, records_path, write_tagged

    path = tmp_path / "learning.json"
    first = {"config": {"steps": 3}, "summary": {"score": np.float64(0.5)}, "runs": [{"seed": 0, "curve": [1.0, np.nan]}],
             "baselines": {"naive": [{"return": -1.23456789}]}}  # fmt: skip
    write_tagged(path, "a", first)
    write_tagged(path, "b", {"config": {}, "summary": {"score": 1.0}})  # no records: nothing of it in the gz file
    write_tagged(path, "a", {**first, "summary": {"score": 0.75}})  # a tag written again replaces its entry in place
    assert json.loads(path.read_text()) == {"a": {"config": {"steps": 3}, "summary": {"score": 0.75}},
                                            "b": {"config": {}, "summary": {"score": 1.0}}}  # fmt: skip
    assert records_path(path).name == "learning_runs.jsonl.gz"
    assert read_tagged(path)["a"]["runs"] == [{"seed": 0, "curve": [1.0, None]}]  # NaN as JSON's null
    assert read_tagged(path)["a"]["baselines"] == {"naive": [{"return": -1.23457}]}  # in the records, to 6 digits
    assert "runs" not in read_tagged(path)["b"] and "runs" not in read_tagged(path, records=False)["a"]
    before = records_path(path).read_bytes()
    write_tagged(path, "b", {"config": {}, "summary": {"score": 1.0}})
    assert records_path(path).read_bytes() == before  # the same records, the same bytes: no diff in git
    assert read_tagged(tmp_path / "missing.json") == {}


def test_significant_rounds_floats_only() -> None:
    from dvmpc_experiments.report import significant

    data = {"V": np.array([[123.456, -0.0012345]]), "n": [3, True, None], "x": np.float32(2.5), "bad": float("inf")}
    assert significant(data) == {"V": [[123.0, -0.00123]], "n": [3, True, None], "x": 2.5, "bad": None}
    assert significant([9.87654], 2) == [9.9]


def test_an_experiments_episodes_are_written_beside_its_summary(tmp_path: Path) -> None:
    from dvmpc_experiments.report import read_json, write

    folder = write(tmp_path, "demo", {"controllers": {"a": 1}, "episodes": {"a": [{"return": -1.5}]}}, "| t |")
    assert json.loads((folder / "demo.json").read_text()) == {"controllers": {"a": 1}}
    assert read_json(folder / "demo_episodes.json.gz") == {"a": [{"return": -1.5}]}
    write(tmp_path, "plain", {"controllers": {}}, "x")
    assert not (tmp_path / "plain" / "plain_episodes.json.gz").exists()


def test_figures_are_saved_with_a_palette_of_at_most_256_colours(tmp_path: Path) -> None:
    from PIL import Image

    from dvmpc_experiments.plotting import pyplot
    from dvmpc_experiments.report import save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.contourf(np.random.default_rng(0).normal(size=(20, 20)), levels=30)
    save_figure(fig, tmp_path / "f.png", 50)
    plt.close(fig)
    image = Image.open(tmp_path / "f.png")
    assert image.mode == "P" and image.size == (150, 100)  # 3 x 2 inches at 50 dpi
    assert len(image.getcolors()) <= 256
