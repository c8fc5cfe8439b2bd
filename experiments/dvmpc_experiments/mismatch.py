"""Model mismatch (the paper's Figure 2): return and lateral RMSE against the plant's turning lag tau.

Naive, Expert, TDMPC, DMPC, sparse DMPC and SAC (the learned ones trained at tau = 0.6) drive the evaluation set on the
dense reward at every tau of :data:`~dvmpc_experiments.config.TAUS`; their MPCs' models assume tau = 0. Beside them,
the true-model yardstick and the identified controllers: Naive and Expert with the plant's true lag in their model at
each tau (the oracles), and TDMPC and DMPC trained with the lag in the MPC's model, its time constant identified
online at the training tau and planned with at every evaluation tau. Per controller and tau: the mean return over the
set and its lateral RMSE (each as mean and spread over seeds), the score against Naive and Expert at the same tau, the
cost ratio to Naive oracle's return at the same tau (1 is the physical limit), the episodes that left the track and
those that looped (the heading error wrapped through +-pi), and the first tau at which each happened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from dvmpc_experiments import plotting
from dvmpc_experiments.config import CONTROLLERS, Config
from dvmpc_experiments.evaluation import TRACKING_KEYS, drive, episode_scores, episode_summary, eval_episodes
from dvmpc_experiments.report import mean_std, table, write
from dvmpc_experiments.runs import load_agent, parallel, seeds_of

NAME = "mismatch"
CONTROLLER_NAMES: tuple[str, ...] = ("Naive", "Expert", "Naive oracle", "Expert oracle", "TDMPC", "DMPC",
                                     "TDMPC identified", "DMPC identified", "sparse DMPC", "SAC")  # fmt: skip
RUNS: tuple[str, ...] = ("dvmpc", "dvmpc_sparse", "dvmpc_ident", "sac")
ORACLE = "Naive oracle"
"""The cost ratio's denominator: Naive with the true lag, the MPC whose objective is the return itself."""


def heading_wraps(psi_e: np.ndarray) -> int:
    """How often the heading error ``(T,)``, wrapped to (-pi, pi], jumped by more than pi between two steps: each is
    a pass through +-pi, the robot facing backwards along the path (it turned a loop)."""
    return int(np.sum(np.abs(np.diff(psi_e)) > np.pi))


def evaluate_seed(out: Path, cfg: Config, name: str, seed: int) -> dict[str, list[dict[str, Any]]]:
    """One seed of a controller on the evaluation set at every tau: ``str(tau) -> [episode summary]``."""
    th.set_num_threads(1)
    agent = load_agent(out, cfg, name, seed)
    results: dict[str, list[dict[str, Any]]] = {}
    for tau in cfg.taus:
        if CONTROLLERS[name].oracle:  # the plant's lag in its model: one yardstick per tau
            agent = load_agent(out, cfg, name, seed, tau)
        rows = []
        for episode in eval_episodes(cfg.n_spread):
            run = drive(agent.predictor, episode, "dense", tau, (*TRACKING_KEYS, "psi_e"), agent.wrap_env, **cfg.env_kwargs)
            loops = heading_wraps(run.trace("psi_e", with_reset=True))
            rows.append({**episode_summary(run, episode.name), "loops": loops})
        results[str(tau)] = rows
    return results


def _first(per_tau: dict[str, dict[str, Any]], key: str) -> float | None:
    return next((float(tau) for tau, row in per_tau.items() if row[key] > 0), None)


def summarise(cfg: Config, evals: dict[str, list[dict[str, list[dict]]]]) -> dict[str, Any]:
    """Per controller and tau: per-seed mean return, lateral RMSE and score, episodes off the track and looped."""
    naive, expert, oracle = evals["Naive"][0], evals["Expert"][0], evals[ORACLE][0]
    controllers: dict[str, Any] = {}
    for name, seeds in evals.items():
        per_tau = {}
        for tau in map(str, cfg.taus):
            rows = [seed[tau] for seed in seeds]  # (seeds, episodes)
            per_tau[tau] = {
                "return": [float(np.mean([e["return"] for e in r])) for r in rows],
                "lateral_rmse": [float(np.mean([e["lateral_rmse"] for e in r])) for r in rows],
                "score": [float(episode_scores(r, naive[tau], expert[tau]).mean()) for r in rows],
                "oracle_cost_ratio": [float(np.mean([e["return"] for e in r]) / np.mean([e["return"] for e in oracle[tau]]))
                                      for r in rows],  # fmt: skip
                "off_track": sum(e["terminated"] for r in rows for e in r),
                "looped": sum(e["loops"] > 0 for r in rows for e in r),
                "episodes": sum(len(r) for r in rows),
            }
        controllers[name] = {
            "seeds": len(seeds),
            "per_tau": per_tau,
            "first_off_track_tau": _first(per_tau, "off_track"),
            "first_loop_tau": _first(per_tau, "looped"),
        }
    return {"taus": list(cfg.taus), "train_tau": cfg.train_tau, "controllers": controllers, "episodes": evals}


def markdown(summary: dict[str, Any]) -> str:
    """The return, lateral RMSE and score tables, and where each controller first failed."""
    taus = [str(t) for t in summary["taus"]]
    ctrl = summary["controllers"]
    parts = [f"Model mismatch: mean over the evaluation set, mean ± std over seeds; trained at tau = {summary['train_tau']}."]
    for metric, title, digits in (("return", "return", 2), ("lateral_rmse", "lateral RMSE [m]", 3), ("score", "score", 2),
                                  ("oracle_cost_ratio", f"cost / {ORACLE}'s (1: the physical limit)", 2)):  # fmt: skip
        rows = [[name, *(mean_std(c["per_tau"][t][metric], digits) for t in taus)] for name, c in ctrl.items()]
        parts += [f"\n{title}\n", table(["controller", *(f"tau = {t}" for t in taus)], rows)]

    def first(c: dict[str, Any], key: str, count: str) -> str:
        tau = c[key]
        return "never" if tau is None else f"tau = {tau:g} ({c['per_tau'][str(tau)][count]} episodes)"

    rows = [[n, first(c, "first_off_track_tau", "off_track"), first(c, "first_loop_tau", "looped")] for n, c in ctrl.items()]
    parts += ["\nfirst failure\n", table(["controller", "first leaves the track", "first loops"], rows)]
    return "\n".join(parts)


def run(out: Path, cfg: Config) -> dict[str, Any]:
    """Evaluate every controller's seeds at every tau (one process per seed), then write the JSON, PNG and table."""
    tasks = [(out, cfg, name, seed) for name in CONTROLLER_NAMES for seed in range(seeds_of(cfg, name))]
    results = parallel(cfg, evaluate_seed, tasks)
    evals: dict[str, list[Any]] = {name: [] for name in CONTROLLER_NAMES}
    for (_, _, name, _), result in zip(tasks, results, strict=True):
        evals[name].append(result)
    summary = summarise(cfg, evals)
    folder = write(out, NAME, summary, markdown(summary))
    plotting.plot_mismatch(summary, folder / f"{NAME}.png")
    return summary
