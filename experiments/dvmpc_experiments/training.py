"""Training (the paper's Figure 3): the evaluation return against env steps and against training wall-clock seconds,
dense and sparse, with the learned values over ``(x_e, y_e)``.

The dense run (TDMPC roll-outs) is scored as TDMPC on the dense reward, the sparse run (DMPC roll-outs) as DMPC on the
sparse reward, each on the evaluation set before training and every ``eval_every`` env steps; the wall clock is the
training's own, without the evaluations. Mean and band (min to max) over seeds; Naive and Expert on the same episodes
as yardsticks. The value surfaces are seed 0's final values.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dvmpc_experiments import plotting
from dvmpc_experiments.config import Config
from dvmpc_experiments.report import mean_std, table, write
from dvmpc_experiments.runs import curve_arrays, parallel, records_of, run_files, yardstick_returns
from sb3_dvmpc import DVMPC

NAME = "training"
RUNS: tuple[str, ...] = ("dvmpc", "dvmpc_sparse")
CURVES: dict[str, str] = {"dvmpc": "TDMPC", "dvmpc_sparse": "sparse DMPC"}
"""The controller whose return each run's curve shows (its training actor)."""


def summarise(out: Path, cfg: Config) -> dict[str, Any]:
    """Every run's curve, training time and env steps, and the yardsticks' mean returns with its reward."""
    tasks = [(cfg, name, cfg.runs[run].reward) for run in RUNS for name in ("Naive", "Expert")]
    yard = {task[1:]: returns for task, returns in zip(tasks, parallel(cfg, yardstick_returns, tasks), strict=True)}
    runs = {}
    for run in RUNS:
        records, reward = records_of(out, cfg, run), cfg.runs[run].reward
        runs[run] = {
            "controller": CURVES[run],
            "reward": reward,
            "curve": curve_arrays(records, CURVES[run]),
            "train_s": [r["train_s"] for r in records],
            "env_steps": [r["env_steps"] for r in records],
            "yardsticks": {name: float(np.mean(yard[(name, reward)])) for name in ("Naive", "Expert")},
        }
    return {"runs": runs}


def markdown(summary: dict[str, Any]) -> str:
    rows = []
    for s in summary["runs"].values():
        returns = np.array(s["curve"]["returns"])  # (seeds, points)
        rows.append([s["controller"], s["reward"], s["curve"]["steps"][-1], mean_std(s["train_s"], 0),
                     mean_std(returns[:, 0]), mean_std(returns[:, -1]), f"{s['yardsticks']['Naive']:.2f}",
                     f"{s['yardsticks']['Expert']:.2f}"])  # fmt: skip
    header = ["controller", "reward", "env steps", "training wall s", "return untrained", "final return", "Naive",
              "Expert"]  # fmt: skip
    intro = "Training: mean return over the evaluation set, mean ± std over seeds (wall time without evaluations)."
    return intro + "\n\n" + table(header, rows)


def run(out: Path, cfg: Config) -> dict[str, Any]:
    """Collect the runs' curves, then write the JSON, the curves' and the value surfaces' PNGs and the table."""
    summary = summarise(out, cfg)
    folder = write(out, NAME, summary, markdown(summary))
    plotting.plot_training(summary, folder / f"{NAME}.png")
    models = {f"{CURVES[run]} (seed 0)": DVMPC.load(run_files(out, cfg, run, 0)["model"], device="cpu") for run in RUNS}
    plotting.plot_value_surfaces(models, folder / "value_surfaces.png")
    return summary
