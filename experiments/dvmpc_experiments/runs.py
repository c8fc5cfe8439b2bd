"""Training runs and the agents of the evaluated controllers.

A run (:class:`~dvmpc_experiments.config.RunSpec`) trains one seed of DVMPC (the package's defaults, TDMPC roll-outs on
the dense reward, DMPC roll-outs on the sparse one) or of a model-free baseline (SB3, built by RL Zoo's
``ExperimentManager`` from the packaged config ``zoo_configs/<algo>.yml``), on random paths at the training tau, with a
learning curve on the evaluation set. Every seed is stored in the run store ``OUT/runs/``
(:class:`~dvmpc_experiments.store.RunStore`: the model, and a record with its curve, keyed by the run's
:meth:`~dvmpc_experiments.config.Config.key`), and a stored seed is reused: an interrupted reproduction resumes where it
stopped, and a changed run is a new one.
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from dvmpc_experiments.config import CONTROLLERS, Config, RunSpec
from dvmpc_experiments.evaluation import ENV_IDS, EnvWrapper, baseline_policy, eval_episodes, evaluate, oracle_policy
from dvmpc_experiments.report import read_json
from dvmpc_experiments.scheduler import Task
from dvmpc_experiments.store import RunStore
from sb3_dvmpc import DVMPC, zoo
from sb3_dvmpc.evaluation import CurveCallback

MODEL_FREE_CLASSES: dict[str, type[BaseAlgorithm]] = {"sac": SAC, "td3": TD3, "ppo": PPO}
STEP_COST: dict[str, float] = {"dvmpc": 7.0, "sac": 20.0, "td3": 20.0, "ppo": 1.0}
"""Rough relative cost of one training env step (an MPC solve and a critic update; SAC's and TD3's updates of large
networks; PPO's cheap rollouts), to start the longest runs first."""


@dataclass
class Agent:
    """An evaluated controller: what drives (anything with ``predict``) and what it needs around an env."""

    predictor: Any
    wrap_env: EnvWrapper | None = None


# ------------------------------------------------------------------------------------------------ model-free, zoo
def build_model_free(
    algo: str, reward: str, seed: int, env_kwargs: dict[str, Any], log_folder: Path, **overrides: Any
) -> BaseAlgorithm:
    """An SB3 model from the packaged zoo config, built by RL Zoo itself (:func:`sb3_dvmpc.zoo.build_model`), as
    ``dvmpc-zoo train`` builds it.

    :param algo: ``"sac"``, ``"td3"`` or ``"ppo"``
    :param reward: ``"dense"`` or ``"sparse"``: the env id of :data:`~dvmpc_experiments.evaluation.ENV_IDS`
    :param seed: the model's and the envs' seed
    :param env_kwargs: arguments of the training env
    :param log_folder: RL Zoo's log folder (its monitor files and the ``config.yml`` of the run)
    :param overrides: hyperparameters replacing the config entry's (RL Zoo's ``--hyperparams``)
    """
    return zoo.build_model(algo, ENV_IDS[reward], log_folder, seed=seed, env_kwargs=env_kwargs, hyperparams=overrides)


def normalized_env(statistics: bytes) -> EnvWrapper:
    """Evaluation envs with a model's observation normalisation (``statistics``: its pickled ``VecNormalize``), frozen
    and without reward scaling."""

    def wrap(env: gym.Env) -> VecEnv:
        vec_normalize: VecNormalize = pickle.loads(statistics)
        vec_normalize.set_venv(DummyVecEnv([lambda: env]))
        vec_normalize.training, vec_normalize.norm_reward = False, False
        return vec_normalize

    return wrap


def _statistics(model: BaseAlgorithm) -> bytes | None:
    vec_normalize = model.get_vec_normalize_env()
    return None if vec_normalize is None else pickle.dumps(vec_normalize)


# ------------------------------------------------------------------------------------------------ agents
@cache
def yardstick(mode: str, tau: float, oracle: bool = False) -> Any:
    """Naive or Expert MPC at its defaults, with the plant's lag ``tau`` in its model if ``oracle`` (one per process and
    tau: the policy keeps no state across episodes)."""
    return oracle_policy(mode, "dense", tau) if oracle else baseline_policy(mode, "dense", tau)


def agent_of(name: str, model: Any = None, statistics: bytes | None = None, tau: float = 0.6) -> Agent:
    """The agent of controller ``name`` (:data:`~dvmpc_experiments.config.CONTROLLERS`) from a trained ``model``: DVMPC's
    value in the controller's MPC mode (a copy, so that training is untouched), or the model-free model itself."""
    controller = CONTROLLERS[name]
    if controller.run is None:
        return Agent(yardstick(controller.mode, tau, controller.oracle))
    if isinstance(model, DVMPC):
        return Agent(model.policy.clone(controller.mode))
    return Agent(model, normalized_env(statistics) if statistics is not None else None)


def store_of(out: Path) -> RunStore:
    """The store of the UGV's runs: ``OUT/runs/``, keyed by :meth:`~dvmpc_experiments.config.Config.key`."""
    return RunStore(out / "runs")


def run_files(out: Path, cfg: Config, run: str, seed: int) -> dict[str, Path]:
    """The stored files of one seed of a run: its record, its model, the observation statistics and (model-free runs)
    RL Zoo's log folder, beside one another in the store (those of a record stored before the digests beside it)."""
    store, key = store_of(out), cfg.key(run)
    found = store.locate(run, key, seed)
    if found is not None and found != store.path(run, key, seed):  # stored before the digests: <run>_seed<k>.json
        base = found.with_name(found.name.split(".json")[0])
        files = {suffix: base.with_name(base.name + suffix) for suffix in (".zip", ".pkl", "_zoo")}
    else:
        files = {suffix: store.beside(run, key, seed, suffix) for suffix in (".zip", ".pkl", "_zoo")}
    return {"record": found or store.path(run, key, seed), "model": files[".zip"], "statistics": files[".pkl"],
            "zoo_logs": files["_zoo"]}  # fmt: skip


def load_agent(out: Path, cfg: Config, name: str, seed: int, tau: float | None = None) -> Agent:
    """The agent of controller ``name`` from seed ``seed`` of its stored run (a yardstick needs no run; an oracle plans
    with the plant's lag ``tau``, default the training one)."""
    run = CONTROLLERS[name].run
    if run is None:
        return agent_of(name, tau=cfg.train_tau if tau is None else tau)
    files = run_files(out, cfg, run, seed)
    algo = cfg.runs[run].algo
    model_class = DVMPC if algo == "dvmpc" else MODEL_FREE_CLASSES[algo]
    model = model_class.load(files["model"], device="cpu")
    statistics = files["statistics"].read_bytes() if files["statistics"].exists() else None
    return agent_of(name, model, statistics, cfg.train_tau)


def yardstick_returns(cfg: Config, name: str, reward: str) -> list[float]:
    """Naive's or Expert's returns on the evaluation set at the training tau (planning on the dense reward, also when
    judged on the sparse one, which no gradient-based MPC could use)."""
    th.set_num_threads(1)
    agent = agent_of(name, tau=cfg.train_tau)
    res = evaluate(agent.predictor, eval_episodes(cfg.n_spread), reward, cfg.train_tau, **cfg.env_kwargs)
    return [r["return"] for r in res]


def seeds_of(cfg: Config, name: str) -> int:
    """Seeds of a controller: its run's, or one for a yardstick (deterministic, untrained)."""
    run = CONTROLLERS[name].run
    return 1 if run is None else cfg.runs[run].seeds


# ------------------------------------------------------------------------------------------------ training
def _make_model(cfg: Config, spec: RunSpec, seed: int, log_folder: Path) -> BaseAlgorithm:
    hyperparams = dict(spec.hyperparams)
    env_kwargs = {**cfg.env_kwargs, **dict(spec.env_kwargs), "path": "random", "turn_time_constant": cfg.train_tau}
    if spec.algo != "dvmpc":
        return build_model_free(spec.algo, spec.reward, seed, env_kwargs, log_folder, **hyperparams)
    return DVMPC("MpcPolicy", gym.make(ENV_IDS[spec.reward], **env_kwargs), seed=seed, **hyperparams)


def curve_point(model: Any, spec: RunSpec, cfg: Config) -> dict[str, Any]:
    """Every curve controller of the run on the evaluation set: its returns and terminations."""
    point = {}
    for name in spec.curve:
        agent = agent_of(name, model, _statistics(model), cfg.train_tau)
        res = evaluate(agent.predictor, eval_episodes(cfg.n_spread), spec.reward, cfg.train_tau, wrap_env=agent.wrap_env,
                       **cfg.env_kwargs)  # fmt: skip
        point[name] = {"returns": [r["return"] for r in res], "terminated": sum(r["terminated"] for r in res)}
    return point


def stored_run(out: Path, cfg: Config, run: str, seed: int) -> dict[str, Any] | None:
    """The stored record of a run's seed if it was made with this configuration (else None: train it)."""
    return store_of(out).get(run, cfg.key(run), seed)


def curve_arrays(records: list[dict[str, Any]], controller: str) -> dict[str, Any]:
    """A controller's curve over seeds: ``steps (P,)``, ``train_s (S, P)``, ``returns (S, P)`` (mean over the
    evaluation set) and the episodes that left the track at every point ``(S, P)``."""
    points = [r["curve"] for r in records]
    return {
        "steps": [p["steps"] for p in points[0]],
        "train_s": [[p["train_s"] for p in seed] for seed in points],
        "returns": [[float(np.mean(p[controller]["returns"])) for p in seed] for seed in points],
        "terminated": [[p[controller]["terminated"] for p in seed] for seed in points],
    }


def records_of(out: Path, cfg: Config, run: str) -> list[dict[str, Any]]:
    """The stored records of every seed of a trained run."""
    records = [stored_run(out, cfg, run, seed) for seed in range(cfg.runs[run].seeds)]
    missing = [seed for seed, r in enumerate(records) if r is None]
    if missing:
        raise FileNotFoundError(f"run {run!r} has no stored seeds {missing} under {out / 'runs'}; train it first.")
    return records  # type: ignore[return-value]


def train_run(out: Path, cfg: Config, run: str, seed: int) -> dict[str, Any]:
    """Train one seed of a run (unless it is stored), store it, and return its record: the curve (env steps, training
    wall seconds without the evaluations, the curve controllers' returns), the training time and env steps."""
    stored = stored_run(out, cfg, run, seed)
    if stored is not None:
        return stored
    th.set_num_threads(1)  # one process per seed, one core each
    spec = cfg.runs[run]
    files = run_files(out, cfg, run, seed)
    model = _make_model(cfg, spec, seed, files["zoo_logs"])
    curve = CurveCallback(spec.eval_every, lambda m: curve_point(m, spec, cfg), at_start=True, timed=True)
    t0 = time.perf_counter()
    model.learn(spec.steps, callback=curve)
    train_s = time.perf_counter() - t0 - curve.eval_time
    files["record"].parent.mkdir(parents=True, exist_ok=True)
    model.save(files["model"])
    statistics = _statistics(model)
    if statistics is not None:
        files["statistics"].write_bytes(statistics)
    record = {"run": run, "seed": seed, "train_s": train_s, "env_steps": int(model.num_timesteps),
              "eval_s": curve.eval_time, "curve": curve.points}  # fmt: skip
    path = store_of(out).put(run, cfg.key(run), seed, record)  # written last: a record means a complete run
    return read_json(path)


def schedule_seconds(records: dict[str, list[dict[str, Any]]], workers: int) -> dict[str, float]:
    """What the stored runs cost, as measured when each was trained (a reproduction that reuses them takes none of it):
    the summed process seconds (training and curve evaluations), and the wall time of the longest-first schedule on
    ``workers`` processes, the order :func:`train_runs` runs them in."""
    seconds = sorted((r["train_s"] + r["eval_s"] for seeds in records.values() for r in seeds), reverse=True)
    loads = [0.0] * max(workers, 1)
    for s in seconds:
        loads[loads.index(min(loads))] += s
    return {"process_s": float(sum(seconds)), "schedule_s": max(loads)}


def parallel(cfg: Config, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]]) -> list[Any]:
    """``[fn(*task) for task in tasks]`` on the configuration's scheduler (one task, e.g. one seed, per process at a
    time), in the order of the tasks."""
    with cfg.scheduler() as pool:
        return pool.map(fn, tasks)


def run_tasks(out: Path, cfg: Config, runs: Sequence[str]) -> list[Task]:
    """Every seed of every run, each a :class:`~dvmpc_experiments.scheduler.Task` of :func:`train_run` costed by its
    env steps (:data:`STEP_COST`)."""
    return [Task(cfg.runs[run].steps * STEP_COST[cfg.runs[run].algo], train_run, (out, cfg, run, seed))
            for run in runs for seed in range(cfg.runs[run].seeds)]  # fmt: skip


def train_runs(out: Path, cfg: Config, runs: Sequence[str], others: Sequence[Task] = ()) -> dict[str, list[dict[str, Any]]]:
    """Every seed of every run, as ``run -> [record per seed]``; ``others`` (e.g. another experiment's runs, which
    store their own results) join the same batch, all of it longest first so that the workers stay busy to the end."""
    tasks = run_tasks(out, cfg, runs)
    with cfg.scheduler() as pool:
        records = pool.run([*tasks, *others])[: len(tasks)]
    out_records: dict[str, list[dict[str, Any]]] = {run: [] for run in runs}
    for record in sorted(records, key=lambda r: (r["run"], r["seed"])):
        out_records[record["run"]].append(record)
    return out_records
