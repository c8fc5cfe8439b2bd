"""RL Zoo integration: ``dvmpc-zoo`` drives rl_zoo3's own train / enjoy / record_video / Optuna tuning.

The subprocess tests run the real CLI with tiny budgets (``-n 200``) in ``tmp_path`` and check the files RL Zoo
writes: the model zip (loaded back), ``config.yml``/``args.yml`` (the packaged hyperparameters really were used), the
TensorBoard events (read back), the video, the Optuna study. Episodes are shortened to 5 s (50 steps) with
``--env-kwargs`` so that a 200-step run has whole episodes to log and replay.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pytest
import yaml
from huggingface_sb3 import EnvironmentName

import sb3_dvmpc.zoo as zoo
from sb3_dvmpc import DVMPC

ENV = "UGV/PathTracking-v0"
SPARSE_ENV = "UGV/PathTrackingSparse-v0"
CARTPOLE_ENVS = ("CartPole/SwingUp-v0", "CartPole/SwingUpSparse-v0")  # the second robot's ids (cartpole_envs)
FOLDER = str(EnvironmentName(ENV))  # RL Zoo's folder name: "UGV-PathTracking-v0"
SHORT_EPISODES = ["--env-kwargs", "episode_duration:5.0"]
# One torch thread: the critic nets are tiny and a second thread only adds contention on a shared 2-core machine.
COMMON = ["--seed", "0", "--num-threads", "1", "--eval-freq", "-1", *SHORT_EPISODES]
BASELINES = ("sac", "td3", "ppo")


def run_zoo(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """Run ``python -m sb3_dvmpc.zoo ARGS`` in ``cwd``; fail with its output if it fails."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_dvmpc.zoo", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )
    assert proc.returncode == 0, f"dvmpc-zoo {' '.join(args)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


def scalar_tags(tb_root: Path) -> set[str]:
    """All scalar tags in the TensorBoard event files under ``tb_root``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = list(tb_root.rglob("events.out.tfevents.*"))
    assert files, f"no TensorBoard event file under {tb_root}"
    tags: set[str] = set()
    for f in files:
        acc = EventAccumulator(str(f))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


def episode_rewards(stdout: str) -> list[float]:
    return [float(line.split(":")[1]) for line in stdout.splitlines() if line.startswith("Episode Reward:")]


def yaml_entry(algo: str, env_id: str) -> dict[str, Any]:
    path = zoo.config_path(algo)
    assert path is not None, f"no packaged zoo_configs/{algo}.yml"
    return yaml.safe_load(path.read_text())[env_id]


def entry_policy_kwargs(algo: str, env_id: str) -> dict[str, Any]:
    """The entry's policy_kwargs as RL Zoo evaluates them (a string, evaluated in its experiment manager's namespace)."""
    import rl_zoo3.exp_manager

    policy_kwargs = yaml_entry(algo, env_id)["policy_kwargs"]
    return eval(policy_kwargs, vars(rl_zoo3.exp_manager)) if isinstance(policy_kwargs, str) else policy_kwargs


def replay_first_episode(algo_cls: Any, model_path: Path, env_kwargs: dict[str, Any], seed: int = 0) -> float:
    """The first episode's return of a saved model, replayed deterministically the way RL Zoo's enjoy does it."""
    from stable_baselines3.common.env_util import make_vec_env

    import ugv_envs  # noqa: F401

    env = make_vec_env(ENV, n_envs=1, seed=seed, env_kwargs=env_kwargs)
    model = algo_cls.load(model_path, device="cpu")
    obs, total, episode_start = env.reset(), 0.0, np.ones(1, dtype=bool)
    while True:
        action, _ = model.predict(obs, episode_start=episode_start, deterministic=True)
        obs, reward, done, _ = env.step(action)
        total += float(reward[0])
        episode_start = done
        if done[0]:
            return total


def trained(tmp_path_factory: pytest.TempPathFactory, algo: str, extra: list[str]) -> Path:
    cwd = tmp_path_factory.mktemp(f"zoo_{algo}")
    budget = ["-n", "200", "-f", "logs", "-tb", "runs", "--log-interval", "1"]
    run_zoo(["train", "--algo", algo, "--env", ENV, *budget, *COMMON, *extra], cwd)
    return cwd


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 100 updates instead of the config's 1000-step warm-up, so that the 200 steps train.
    return trained(tmp_path_factory, "sac", ["-params", "learning_starts:100", "train_freq:1", "gradient_steps:1"])


@pytest.fixture(scope="module")
def dvmpc_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return trained(tmp_path_factory, "dvmpc", ["-params", "learning_starts:100"])


# ----------------------------------------------------------------------------------------------------------- train
@pytest.mark.parametrize("algo", ["sac", "dvmpc"])
def test_train_writes_rl_zoo_files(algo: str, request: pytest.FixtureRequest) -> None:
    from rl_zoo3.utils import ALGOS

    zoo.register()
    cwd: Path = request.getfixturevalue(f"{algo}_run")
    run_dir = cwd / "logs" / algo / f"{FOLDER}_1"
    model = ALGOS[algo].load(run_dir / f"{FOLDER}.zip", device="cpu")
    assert model.num_timesteps == 200

    # The packaged YAML was the default conf file, and its values (bar the -params overrides) were used.
    args = yaml.load((run_dir / FOLDER / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert args["env"] == ENV and Path(args["conf_file"]) == zoo.config_path(algo)
    assert args["env_kwargs"] == {"episode_duration": 5.0}
    config = dict(yaml.load((run_dir / FOLDER / "config.yml").read_text(), Loader=yaml.UnsafeLoader))
    overrides = args["hyperparams"]
    expected = {**yaml_entry(algo, ENV), **overrides}
    assert config == expected
    assert model.gamma == pytest.approx(expected["gamma"]) and model.batch_size == expected["batch_size"]

    # Four 50-step episodes: the monitor file has their rows, TensorBoard their logs.
    monitor = (run_dir / "0.monitor.csv").read_text().splitlines()
    assert len(monitor) - 2 >= 3
    tags = scalar_tags(cwd / "runs" / FOLDER)
    assert {"rollout/ep_rew_mean", "train/critic_loss"} <= tags
    if algo == "dvmpc":
        assert {"mpc/solve_ms", "rollout/tracking_rmse"} <= tags


# ----------------------------------------------------------------------------------------------------------- enjoy
def test_enjoy_replays_the_saved_model(dvmpc_run: Path) -> None:
    from sb3_dvmpc import DVMPC

    # No --no-render: the bridge adds it, since the UGV envs have no "human" window.
    proc = run_zoo(["enjoy", "--algo", "dvmpc", "--env", ENV, "-f", "logs", "-n", "60", "--deterministic"], dvmpc_run)
    assert "--no-render" in proc.stdout
    rewards = episode_rewards(proc.stdout)
    assert len(rewards) >= 1
    # enjoy found the trained model and the env kwargs of training (args.yml): the same replay in-process agrees.
    model_path = dvmpc_run / "logs" / "dvmpc" / f"{FOLDER}_1" / f"{FOLDER}.zip"
    expected = replay_first_episode(DVMPC, model_path, {"episode_duration": 5.0})
    assert rewards[0] == pytest.approx(expected, abs=0.006)  # enjoy prints two decimals


# ---------------------------------------------------------------------------------------------------- record-video
def test_record_video_writes_an_mp4(dvmpc_run: Path) -> None:
    import gymnasium as gym
    from moviepy import VideoFileClip

    import ugv_envs  # noqa: F401

    n_steps = 10  # the env's matplotlib frames are slow to draw
    run_zoo(["record-video", "--algo", "dvmpc", "--env", ENV, "-f", "logs", "-n", str(n_steps), "-o", "videos"], dvmpc_run)
    videos = list((dvmpc_run / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].name.startswith(f"final-model-dvmpc-{FOLDER}")
    env = gym.make(ENV, render_mode="rgb_array")
    env.reset(seed=0)
    height, width, _ = env.render().shape
    with VideoFileClip(str(videos[0])) as clip:
        assert tuple(clip.size) == (width, height)
        assert clip.fps == env.metadata["render_fps"]
        # The recorder hands over the reset frame and one per step; moviepy's duration rounding may drop the last.
        n_frames = sum(1 for _ in clip.iter_frames())
        assert n_steps <= n_frames <= n_steps + 1


# -------------------------------------------------------------------------------------------------------- optimize
def test_optimize_two_trials_in_the_default_journal(tmp_path: Path) -> None:
    run_zoo(
        [
            "train", "--algo", "dvmpc", "--env", ENV, "-n", "100", "-f", "logs", "-optimize", "--n-trials", "2",
            "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random", "--pruner", "none", "--no-optim-plots",
            "-params", "learning_starts:50", *COMMON,
        ],
        tmp_path,
    )  # fmt: skip
    journal = tmp_path / "logs" / "dvmpc" / f"{FOLDER}_optuna.log"
    assert journal.is_file()
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(journal)))
    study = optuna.load_study(study_name=f"dvmpc_{FOLDER}", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 2
    probe = optuna.create_study().ask()
    zoo.sample_dvmpc_params(probe, 2, 1, {})
    assert all(set(t.params) == set(probe.params) for t in complete)  # the trials were drawn by the DVMPC sampler
    for trial in complete:
        # A dense reward is <= 0 per step; the objective is the evaluation's mean return.
        assert math.isfinite(trial.value) and trial.value <= 0.0
    assert list((tmp_path / "logs" / "dvmpc").glob(f"report_{FOLDER}_2-trials-100-random-none_*.csv"))

    # Training from a stored trial (--trial-id) finds the same default study and gets that trial's parameters.
    from rl_zoo3.exp_manager import ExperimentManager

    zoo.register()
    argv = zoo._prepare_train(["--algo", "dvmpc", "--env", ENV, "-f", str(tmp_path / "logs"), "--trial-id", "1"])
    assert argv[-4:] == ["--storage", str(journal), "--study-name", f"dvmpc_{FOLDER}"]
    manager = ExperimentManager(
        argparse.Namespace(), "dvmpc", ENV, str(tmp_path / "logs"), storage=str(journal), study_name=f"dvmpc_{FOLDER}",
        trial_id=1, config=argv[argv.index("--conf-file") + 1],
    )  # fmt: skip
    hyperparams, _ = manager.read_hyperparameters()
    params = study.trials[1].params
    assert hyperparams["gamma"] == pytest.approx(1.0 - params["one_minus_gamma"])
    assert hyperparams["n_steps"] == params["n_steps"] and hyperparams["beta"] == params["beta"]
    entry_policy = entry_policy_kwargs("dvmpc", ENV)
    tuned = {"horizon": params["horizon"], "sqp_iterations": params["sqp_iterations"]}
    assert hyperparams["policy_kwargs"] == {**entry_policy, **tuned}


def test_two_workers_share_one_sqlite_study(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'study.db'}"
    args = [
        "train", "--algo", "sac", "--env", ENV, "-n", "50", "-f", "logs", "-optimize", "--n-trials", "1",
        "--storage", url, "--study-name", "shared", "--n-evaluations", "1", "--eval-episodes", "1",
        "--pruner", "none", "--no-optim-plots", "-params", "learning_starts:1000", *COMMON,
    ]  # fmt: skip
    # (No gradient step: learning_starts > n. What is tested is the shared study, and the tests above train.)
    # Create the study first (as the README's `optuna create-study` does), so that the workers only join it: two
    # processes creating SQLite's tables at the same instant can collide.
    optuna.create_study(storage=url, study_name="shared", direction="maximize")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    workers = [
        subprocess.Popen([sys.executable, "-m", "sb3_dvmpc.zoo", *args], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
        for _ in range(2)
    ]  # fmt: skip
    outputs = [w.communicate(timeout=600)[0] for w in workers]
    assert [w.returncode for w in workers] == [0, 0], "\n".join(o[-3000:] for o in outputs)
    study = optuna.load_study(study_name="shared", storage=url)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert sorted(t.number for t in complete) == [0, 1]
    # Each worker ran one of the two (Optuna logs "Trial k finished with value: ..." for the trials it runs).
    finished = [re.findall(r"Trial (\d+) finished with value", o) for o in outputs]
    assert sorted(n for f in finished for n in f) == ["0", "1"] and all(len(f) == 1 for f in finished)


# ----------------------------------------------------------------------------------------------------- the configs
def build_from_config(algo: str, env_id: str, log_folder: Path) -> Any:
    """Build the model as ``dvmpc-zoo train`` does (``zoo.build_model``: RL Zoo's ExperimentManager on the packaged
    YAML, whose ``gym_packages:`` register the ids)."""
    model = zoo.build_model(algo, env_id, log_folder)
    model.env.close()
    return model


def test_build_model_applies_overrides_env_kwargs_and_module_ids(tmp_path: Path) -> None:
    from stable_baselines3 import TD3

    model = zoo.build_model("td3", f"ugv_envs:{ENV}", tmp_path, seed=3, env_kwargs={"path": "straight"},
                            hyperparams={"learning_starts": 7, "gamma": 0.9})  # fmt: skip
    assert isinstance(model, TD3) and model.learning_starts == 7 and model.gamma == 0.9 and model.seed == 3
    assert model.env.get_attr("path_name")[0] == "straight"
    # RL Zoo's record of the run, with the overrides, under the given log folder.
    (config_yml,) = tmp_path.rglob("config.yml")
    saved = dict(yaml.load(config_yml.read_text(), Loader=yaml.UnsafeLoader))
    assert saved["learning_starts"] == 7 and saved["gamma"] == 0.9
    with pytest.raises(FileNotFoundError, match="no_such_algo"):
        zoo.build_model("no_such_algo", ENV, tmp_path)


@pytest.mark.parametrize("algo", ["dvmpc", *BASELINES])
def test_every_config_key_is_a_valid_argument(algo: str, tmp_path: Path) -> None:
    from rl_zoo3.utils import ALGOS

    zoo.register()
    path = zoo.config_path(algo)
    assert path is not None and path.parent.name == "zoo_configs"
    entries = yaml.safe_load(path.read_text())
    assert {ENV, SPARSE_ENV, *CARTPOLE_ENVS} <= set(entries)
    assert {"ugv_envs", "cartpole_envs"} <= set(entries[zoo.CONFIG_PACKAGES_KEY])
    # Keys RL Zoo consumes itself (env set-up, noise, budget); every other key must be a constructor argument.
    zoo_keys = {"n_timesteps", "n_envs", "normalize", "env_kwargs", "noise_type", "noise_std", "env_wrapper", "callback"}
    ctor = set(inspect.signature(ALGOS[algo].__init__).parameters)
    for env_id in (key for key in entries if key != zoo.CONFIG_PACKAGES_KEY):  # DMC's entries too, where a file has them
        entry = entries[env_id]
        unknown = set(entry) - zoo_keys - ctor
        assert not unknown, f"{algo}.yml[{env_id}]: not {ALGOS[algo].__name__} arguments: {sorted(unknown)}"
        # Building the model checks the values too, policy_kwargs and replay_buffer_kwargs included.
        model = build_from_config(algo, env_id, tmp_path)
        assert isinstance(model, ALGOS[algo])
        assert model.gamma == pytest.approx(entry["gamma"])


def test_dvmpc_sampler_builds_models_and_keeps_the_entry_policy(tmp_path: Path) -> None:
    """Sampled points build a DVMPC the way RL Zoo's objective does; tuned MPC knobs merge into the entry's policy."""
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    import ugv_envs  # noqa: F401

    zoo.register()
    assert HYPERPARAMS_SAMPLER["dvmpc"] is zoo.sample_dvmpc_params
    assert HYPERPARAMS_CONVERTER["dvmpc"] is zoo.convert_dvmpc_params
    conf = str(zoo.config_path("dvmpc"))
    zoo._base_policy_kwargs.clear()
    zoo._base_policy_kwargs.update(zoo._entry_policy_kwargs(["--conf-file", conf], SPARSE_ENV))
    entry_policy = entry_policy_kwargs("dvmpc", SPARSE_ENV)
    assert zoo._base_policy_kwargs == entry_policy

    manager = ExperimentManager(
        argparse.Namespace(), "dvmpc", SPARSE_ENV, str(tmp_path), eval_freq=-1, optimize_hyperparameters=True,
        env_kwargs={"episode_duration": 5.0}, seed=0, verbose=0, device="cpu", config=conf,
    )  # fmt: skip
    assert manager.setup_experiment() is None  # -optimize: RL Zoo keeps the entry's hyperparameters for the objective
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(2):
        trial = study.ask()
        sampled = zoo.sample_dvmpc_params(trial, 2, 1, {})
        # The converter maps stored trial parameters to the same arguments (RL Zoo's --trial-id path).
        assert sampled == zoo.convert_dvmpc_params(trial.params)
        assert sampled["gamma"] == pytest.approx(1.0 - trial.params["one_minus_gamma"])
        assert sampled["policy_kwargs"] == {**entry_policy, "horizon": trial.params["horizon"],
                                            "sqp_iterations": trial.params["sqp_iterations"]}  # fmt: skip
        kwargs = {**manager._hyperparams, **sampled}  # what ExperimentManager.objective builds the model from
        model = ALGOS["dvmpc"](env=manager.create_envs(1, no_log=True), **kwargs)
        assert model.gamma == pytest.approx(sampled["gamma"]) and model.batch_size == sampled["batch_size"]
        assert model.n_steps == sampled["n_steps"] and model.beta == pytest.approx(sampled["beta"])
        assert model.policy.mode == entry_policy["mode"]
        model.env.close()
        study.tell(trial, 0.0)


# ------------------------------------------------------------------------------------------------- argument defaults
def test_train_defaults_conf_file_env_id_and_journal() -> None:
    argv = zoo._prepare_train(["--algo", "sac", "--env", "ugv_envs:UGV/PathTracking-v0", "-f", "out"])
    assert argv[:4] == ["--algo", "sac", "--env", ENV]  # "module:Id" -> "Id", which RL Zoo finds in the registry
    assert argv[-2:] == ["--conf-file", str(zoo.config_path("sac"))]

    argv = zoo._prepare_train(["--algo", "dvmpc", f"--env={SPARSE_ENV}", "-f", "out", "-optimize"])
    sparse = str(EnvironmentName(SPARSE_ENV))
    assert argv[-4:] == ["--storage", str(Path("out") / "dvmpc" / f"{sparse}_optuna.log"), "--study-name", f"dvmpc_{sparse}"]
    assert zoo._base_policy_kwargs == entry_policy_kwargs("dvmpc", SPARSE_ENV)
    override = ["-params", "policy_kwargs:dict(mode='naive', horizon=10)"]
    zoo._prepare_train(["--algo", "dvmpc", "--env", SPARSE_ENV, *override])
    assert zoo._base_policy_kwargs == {"mode": "naive", "horizon": 10}  # -params replaces the entry's, as in RL Zoo

    # What the user gave stays; envs the packaged files do not cover get RL Zoo's own hyperparameters.
    given = ["--algo", "dvmpc", "--env", ENV, "-optimize", "--storage", "sqlite:///x", "--study-name", "s", "-conf", "m.yml"]
    assert zoo._prepare_train(given) == given
    assert "--conf-file" not in zoo._prepare_train(["--algo", "sac", "--env", "Pendulum-v1"])


def test_env_packages_come_from_the_conf_file_or_the_command_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The bridge names no env package: it imports what ``gym_packages:`` in the conf file or ``--gym-packages`` lists."""
    import gymnasium as gym

    for name in ("conf_pkg", "cli_pkg"):
        body = f"import gymnasium\ngymnasium.register('{name}/Pendulum-v0', 'gymnasium.envs.classic_control:PendulumEnv')\n"
        (tmp_path / f"{name}_{tmp_path.name}.py").write_text(body)
    monkeypatch.syspath_prepend(str(tmp_path))
    conf = tmp_path / "sac.yml"
    conf.write_text(f"gym_packages: [conf_pkg_{tmp_path.name}]\nconf_pkg/Pendulum-v0:\n  n_timesteps: 10\n")
    assert "conf_pkg/Pendulum-v0" not in gym.registry
    zoo._prepare_train(["--algo", "sac", "--env", "conf_pkg/Pendulum-v0", "-conf", str(conf)])
    assert "conf_pkg/Pendulum-v0" in gym.registry
    cli = ["--algo", "sac", "--env", "cli_pkg/Pendulum-v0", "--gym-packages", f"cli_pkg_{tmp_path.name}"]
    zoo._prepare_replay(cli, "enjoy")
    assert "cli_pkg/Pendulum-v0" in gym.registry
    # The packaged configs name the robot packages, so their ids need no flag.
    assert zoo._config_packages(zoo.config_path("dvmpc")) == ["ugv_envs", "cartpole_envs", "dmc_envs"]


def test_unknown_command_is_refused() -> None:
    with pytest.raises(SystemExit, match="unknown command 'fly'.*train, enjoy, record-video"):
        zoo.main(["fly"])


@pytest.mark.skipif(importlib.util.find_spec("seaborn") is None, reason="RL Zoo's plots need seaborn (rl_zoo3[plots])")
def test_plot_writes_a_png(sac_run: Path) -> None:
    run_zoo(["plot", "--algo", "sac", "--env", ENV, "-f", "logs", "-w", "1", "-o", "curve.png"], sac_run)
    assert (sac_run / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.skipif(importlib.util.find_spec("seaborn") is not None, reason="seaborn is installed")
def test_plot_without_seaborn_says_what_to_install() -> None:
    with pytest.raises(SystemExit, match="seaborn"):
        zoo.main(["plot", "--algo", "sac", "--env", ENV, "-f", "logs"])


# ------------------------------------------------------------------------------------- no entry, and the template
def test_train_without_an_entry_names_the_id_the_file_and_the_template(tmp_path: Path) -> None:
    template = zoo.config_path(zoo.TEMPLATE)
    assert template is not None and template.name == "template.yml"
    message = rf"no entry for MyRobot/Task-v0 in {re.escape(str(zoo.config_path('dvmpc')))} .*pass -conf FILE"
    with pytest.raises(SystemExit, match=message + rf".*template to copy: {re.escape(str(template))}"):
        zoo.main(["train", "--algo", "dvmpc", "--env", "MyRobot/Task-v0", "-f", str(tmp_path)])
    conf = tmp_path / "mine.yml"
    conf.write_text(f"{ENV}:\n  n_timesteps: 10\n")
    with pytest.raises(SystemExit, match=rf"no entry for {SPARSE_ENV} in {re.escape(str(conf))} .*template.yml"):
        zoo._prepare_train(["--algo", "dvmpc", "--env", SPARSE_ENV, "-conf", str(conf)])


def test_the_template_has_every_key_of_the_dvmpc_entries_and_builds(tmp_path: Path) -> None:
    import rl_zoo3.exp_manager

    template = zoo.config_path(zoo.TEMPLATE)
    text = template.read_text()
    entries = yaml.safe_load(text)
    assert entries[zoo.CONFIG_PACKAGES_KEY] == ["my_robot"] and set(entries) == {zoo.CONFIG_PACKAGES_KEY, "MyRobot/Task-v0"}
    entry = entries["MyRobot/Task-v0"]
    packaged = {k: v for k, v in yaml.safe_load(zoo.config_path("dvmpc").read_text()).items() if k != zoo.CONFIG_PACKAGES_KEY}
    # Every key the packaged entries use; replay_buffer_kwargs (the mirror maps) only as a comment, for a robot with them;
    # and the gate, which the entries leave at DVMPC's defaults, at those defaults.
    gate = {"gate_every", "gate_first", "gate_episodes", "gate_to_replay", "gate_confirm_episodes"}
    assert set(entry) | {"replay_buffer_kwargs"} == set().union(*packaged.values()) | gate
    defaults = inspect.signature(DVMPC.__init__).parameters
    assert {k: entry[k] for k in gate} == {k: defaults[k].default for k in gate}
    assert "# replay_buffer_kwargs:" in text and "#   mirror_obs:" in text
    policy_keys = set().union(*(eval(e["policy_kwargs"], vars(rl_zoo3.exp_manager)) for e in packaged.values()))
    assert set(eval(entry["policy_kwargs"], vars(rl_zoo3.exp_manager))) == policy_keys
    # Copied for a robot (here the UGV), it builds the model the way dvmpc-zoo train does.
    conf = tmp_path / "ugv.yml"
    conf.write_text(text.replace("MyRobot/Task-v0", ENV).replace("[my_robot]", "[ugv_envs]"))
    model = zoo.build_model("dvmpc", ENV, tmp_path / "logs", conf_file=conf)
    assert model.gamma == entry["gamma"] and model.policy.mode == "tdmpc" and model.policy.net_arch == (64, 64)
    model.env.close()


# ------------------------------------------------------------------------------ enjoy imports the run's packages
def test_train_records_the_env_packages_for_replay(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    argv = zoo._prepare_train(["--algo", "sac", "--env", "ugv_envs:UGV/PathTracking-v0", "--gym-packages", "json"])
    assert argv[argv.index("--gym-packages") :][:4] == ["--gym-packages", "json", "ugv_envs", "cartpole_envs"]
    assert argv.count("--gym-packages") == 1

    # A run whose packages only its args.yml names: a package of its own, and a conf file naming another.
    import gymnasium as gym

    names = {kind: f"{kind}_pkg_{tmp_path.name}" for kind in ("run", "conf")}
    for kind, name in names.items():
        env_id = f"replay_{kind}/Pendulum-v0"
        (tmp_path / f"{name}.py").write_text(f"import gymnasium\ngymnasium.register('{env_id}', "
                                             "'gymnasium.envs.classic_control:PendulumEnv')\n")  # fmt: skip
    monkeypatch.syspath_prepend(str(tmp_path))
    conf = tmp_path / "conf.yml"
    conf.write_text(f"gym_packages: [{names['conf']}]\n")
    env_name = str(EnvironmentName("replay_run/Pendulum-v0"))
    run_dir = tmp_path / "logs" / "sac" / f"{env_name}_2" / env_name
    run_dir.mkdir(parents=True)
    (run_dir / "args.yml").write_text(yaml.dump({"gym_packages": [names["run"]], "conf_file": str(conf)}))
    assert "replay_run/Pendulum-v0" not in gym.registry and "replay_conf/Pendulum-v0" not in gym.registry
    zoo._prepare_replay(["--algo", "sac", "--env", "replay_run/Pendulum-v0", "-f", str(tmp_path / "logs")], "record-video")
    assert "replay_run/Pendulum-v0" in gym.registry and "replay_conf/Pendulum-v0" in gym.registry


def test_the_trained_run_lists_its_packages(dvmpc_run: Path) -> None:
    args = yaml.load((dvmpc_run / "logs" / "dvmpc" / f"{FOLDER}_1" / FOLDER / "args.yml").read_text(),
                     Loader=yaml.UnsafeLoader)  # fmt: skip
    assert args["gym_packages"] == ["ugv_envs", "cartpole_envs", "dmc_envs"]  # the packaged config's, in its order
