"""Sample efficiency: DVMPC (as TDMPC and DMPC) against SAC, TD3 and PPO, in env steps and in wall-clock seconds.

Every learner trains on the dense reward at the training tau and is scored during training on the same evaluation set:
DVMPC every 1,000 env steps over 5 seeds, the model-free ones (SB3 from the packaged zoo configs) every 5,000 over 3
seeds, with 100k steps for SAC and TD3 and 300k for PPO; beside them TDMPC and DMPC with the turning lag identified
online (the run ``dvmpc_ident``). The yardsticks are the default Naive and Expert MPC on the same episodes, and the
oracle (Naive with the plant's true lag in its model, the physical limit). For every learner and seed: the first
evaluation whose mean return reaches Naive's, half the Naive-to-Expert gap, Expert's and the oracle's, in env steps and
in training wall-clock seconds (without the evaluations). The table gives the median over the seeds that reached it and
how many did, or "not reached within B steps".
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dvmpc_experiments import plotting
from dvmpc_experiments.config import Config
from dvmpc_experiments.report import table, write
from dvmpc_experiments.runs import curve_arrays, parallel, records_of, yardstick_returns

NAME = "sample-efficiency"
LEARNERS: dict[str, str] = {"TDMPC": "dvmpc", "DMPC": "dvmpc", "TDMPC identified": "dvmpc_ident",
                             "DMPC identified": "dvmpc_ident", "SAC": "sac", "TD3": "td3", "PPO": "ppo"}  # fmt: skip
"""Each scored controller and the run it comes from."""
RUNS: tuple[str, ...] = tuple(dict.fromkeys(LEARNERS.values()))


def thresholds(naive: float, expert: float, oracle: float | None = None) -> dict[str, float]:
    """The returns to reach: Naive's, half-way from Naive's to Expert's, Expert's, and the oracle's if given."""
    levels = {"Naive": naive, "half gap": naive + 0.5 * (expert - naive), "Expert": expert}
    return levels if oracle is None else {**levels, "oracle": oracle}


def first_reach(steps: list[int], train_s: list[float], returns: list[float], level: float) -> dict[str, float] | None:
    """Env steps and training seconds of the first curve point whose return is at least ``level`` (None: never)."""
    i = next((i for i, r in enumerate(returns) if r >= level), None)
    return None if i is None else {"steps": steps[i], "train_s": train_s[i]}


def worst_drop(steps: list[int], scores: list[float], after: int) -> dict[str, float]:
    """How far a learning curve falls back: from the points at ``after`` env steps on, the lowest score and the largest
    drop below the best score of any earlier point (0 for a curve that never falls)."""
    steps_a, scores_a = np.asarray(steps), np.asarray(scores, dtype=float)
    best_before = np.r_[-np.inf, np.maximum.accumulate(scores_a)[:-1]]
    late = steps_a >= after
    if not late.any():
        return {"lowest": float("nan"), "worst_drop": float("nan")}
    drop = float(np.max(best_before[late] - scores_a[late]))
    return {"lowest": float(scores_a[late].min()), "worst_drop": max(drop, 0.0)}


def summarise(out: Path, cfg: Config) -> dict[str, Any]:
    """The yardsticks, every learner's curve, and per threshold the seeds' first points that reach it."""
    tasks = [(cfg, name, "dense") for name in ("Naive", "Expert", "Naive oracle")]
    naive, expert, oracle = (float(np.mean(returns)) for returns in parallel(cfg, yardstick_returns, tasks))
    levels = thresholds(naive, expert, oracle)
    learners = {}
    for name, run in LEARNERS.items():
        curve = curve_arrays(records_of(out, cfg, run), name)
        reach = {
            label: [first_reach(curve["steps"], s, r, level) for s, r in zip(curve["train_s"], curve["returns"], strict=True)]
            for label, level in levels.items()
        }
        learners[name] = {"run": run, "budget": cfg.runs[run].steps, "eval_every": cfg.runs[run].eval_every, "curve": curve,
                          "reach": reach}  # fmt: skip
    yardsticks = {"Naive": naive, "Expert": expert, "Naive oracle": oracle}
    return {"yardsticks": yardsticks, "thresholds": levels, "learners": learners}


def _cell(reached: list[dict[str, float] | None], budget: int) -> str:
    hits = [r for r in reached if r is not None]
    if not hits:
        return f"not reached within {budget:,} steps"
    steps, seconds = np.median([h["steps"] for h in hits]), np.median([h["train_s"] for h in hits])
    return f"{steps:,.0f} steps, {seconds:.0f} s ({len(hits)}/{len(reached)} seeds)"


def markdown(summary: dict[str, Any]) -> str:
    levels = summary["thresholds"]
    header = ["learner", "budget", "eval every", *(f"reach {k} ({v:.2f})" for k, v in levels.items())]
    rows = [[name, f"{s['budget']:,}", f"{s['eval_every']:,}", *(_cell(s["reach"][k], s["budget"]) for k in levels)]
            for name, s in summary["learners"].items()]  # fmt: skip
    intro = ("Sample efficiency: env steps and training wall time (median over the seeds that reached it) until the mean "
             "return on the evaluation set reaches each level.")  # fmt: skip
    return intro + "\n\n" + table(header, rows)


def run(out: Path, cfg: Config) -> dict[str, Any]:
    """Score the stored curves against the yardsticks, then write the JSON, PNG and table."""
    summary = summarise(out, cfg)
    folder = write(out, NAME, summary, markdown(summary))
    plotting.plot_sample_efficiency(summary, folder / f"{NAME}.png")
    return summary
