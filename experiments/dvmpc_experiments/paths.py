"""Paths (the paper's Figures 4 and 5): cumulative reward and lateral error against the progress along the path.

Naive, Expert, TDMPC, DMPC, sparse DMPC and the best model-free baseline (of SAC, TD3 and PPO, the one with the
highest final mean return on the evaluation set) drive the fixed starts of straight, curves and tight_turn at the
training tau. Every controller is judged on the dense return (sparse DMPC too) and on the sparse one (and the share
of steps in the 0.1 m box). Pictures: the cumulative dense reward and the lateral error against the progress along
each path (seed 0 of every learned controller), and the lateral error of dense against sparse DMPC.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from dvmpc_experiments import plotting
from dvmpc_experiments.config import MODEL_FREE, Config
from dvmpc_experiments.evaluation import EVAL_PATHS, TRACKING_KEYS, EvalEpisode, drive, episode_summary
from dvmpc_experiments.report import mean_std, significant, table, write
from dvmpc_experiments.runs import load_agent, parallel, seeds_of, stored_run

NAME = "paths"
CONTROLLER_NAMES: tuple[str, ...] = ("Naive", "Expert", "TDMPC", "DMPC", "sparse DMPC")
RUNS: tuple[str, ...] = ("dvmpc", "dvmpc_sparse", *MODEL_FREE)
METRICS: dict[str, str] = {"return": "dense return", "lateral_rmse": "lateral RMSE [m]", "sparse_return": "sparse return",
                           "sparse_inside_box": "steps in the box (sparse episode)"}  # fmt: skip


def best_model_free(out: Path, cfg: Config) -> tuple[str, dict[str, float]]:
    """The model-free controller with the highest final mean return over the evaluation set (mean over seeds), and
    every one's."""
    finals = {}
    for algo in MODEL_FREE:
        name = algo.upper()
        records = [stored_run(out, cfg, algo, seed) for seed in range(cfg.runs[algo].seeds)]
        finals[name] = float(np.mean([np.mean(r["curve"][-1][name]["returns"]) for r in records if r is not None]))
    return max(finals, key=lambda k: finals[k]), finals


def evaluate_seed(out: Path, cfg: Config, name: str, seed: int) -> dict[str, dict[str, Any]]:
    """One seed of a controller on every path's fixed start, on the dense and on the sparse reward."""
    th.set_num_threads(1)
    agent = load_agent(out, cfg, name, seed)
    rows = {}
    for path in EVAL_PATHS:
        episode, tau = EvalEpisode(path), cfg.train_tau
        dense = drive(agent.predictor, episode, "dense", tau, (*TRACKING_KEYS, "progress"), agent.wrap_env, **cfg.env_kwargs)
        sparse = episode_summary(drive(agent.predictor, episode, "sparse", tau, TRACKING_KEYS, agent.wrap_env,
                                       **cfg.env_kwargs), path)  # fmt: skip
        rows[path] = {
            **episode_summary(dense, path),
            "sparse_return": sparse["return"],
            "sparse_inside_box": sparse["inside_box"],
            "progress": dense.trace("progress"),
            "cumulative_reward": np.cumsum(dense.rewards),
            "y_e": dense.trace("y_e"),
        }
    return rows


def summarise(evals: dict[str, list[dict[str, dict[str, Any]]]], finals: dict[str, float]) -> dict[str, Any]:
    """Per controller and path: the metrics per seed, episodes off the track, and seed 0's traces (to four significant
    digits, for their plot)."""
    controllers: dict[str, Any] = {}
    for name, seeds in evals.items():
        controllers[name] = {
            path: {
                **{m: [s[path][m] for s in seeds] for m in METRICS},
                "off_track": sum(s[path]["terminated"] for s in seeds),
                "traces": significant({k: seeds[0][path][k] for k in ("progress", "cumulative_reward", "y_e")}, 4),
            }
            for path in EVAL_PATHS
        }
    return {"paths": list(EVAL_PATHS), "model_free_final_returns": finals, "controllers": controllers}


def markdown(summary: dict[str, Any]) -> str:
    paths, ctrl = summary["paths"], summary["controllers"]
    finals = ", ".join(f"{k} {v:.2f}" for k, v in summary["model_free_final_returns"].items())
    parts = [f"Paths: fixed starts, mean ± std over seeds. Model-free final mean returns on the evaluation set: {finals}."]
    for metric, title in METRICS.items():
        digits = 3 if metric == "lateral_rmse" else 2
        rows = [[name, *(mean_std(c[p][metric], digits) for p in paths)] for name, c in ctrl.items()]
        parts += [f"\n{title}\n", table(["controller", *paths], rows)]
    rows = [[name, *(c[p]["off_track"] for p in paths)] for name, c in ctrl.items()]
    parts += ["\nepisodes that left the track (dense)\n", table(["controller", *paths], rows)]
    return "\n".join(parts)


def run(out: Path, cfg: Config) -> dict[str, Any]:
    """Pick the best model-free baseline, evaluate every controller's seeds, then write the JSON, PNG and tables."""
    best, finals = best_model_free(out, cfg)
    names = (*CONTROLLER_NAMES, best)
    tasks = [(out, cfg, name, seed) for name in names for seed in range(seeds_of(cfg, name))]
    results = parallel(cfg, evaluate_seed, tasks)
    evals: dict[str, list[Any]] = {name: [] for name in names}
    for task, result in zip(tasks, results, strict=True):
        evals[task[2]].append(result)
    summary = summarise(evals, finals)
    folder = write(out, NAME, summary, markdown(summary))
    plotting.plot_paths_experiment(summary, folder / f"{NAME}.png")
    return summary
