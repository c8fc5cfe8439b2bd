"""Identification benchmark: does DVMPC find the UGV's turning lag from its replay, at every lag, from the prior?

DVMPC trains with its defaults (TDMPC, the gate on) on ``path="random"`` with ``model_turn_lag=True``: the MPC's
model carries the lag, its time constant declared with the prior 0 (the nominal model), so that every lag here is
also a wrong prior (1 s against 0 at ``tau = 1.0``). The identified ``tau`` is read at every identification update
(every 250 env steps). Printed and merged into ``benchmarks/results/identification.json`` under ``--tag``: per true
``tau`` and seed the identified value after ``--steps`` env steps, its relative error, the first step from which it
stays within 10%, and the updates by status; each (tau, seed) is a run of the run store ``--store``
(:class:`~dvmpc_experiments.store.RunStore`), reused when stored with the same settings.

Whether the identified model then controls better is :mod:`benchmarks.learning`'s question (its tables have the
oracle, Naive and Expert with the true lag): ``python benchmarks/learning.py target1 --env model_turn_lag=True``.

Example::

    python benchmarks/identification.py                       # tau 0.2, 0.6, 0.8, 1.0; 5 seeds; 3,000 steps
    python benchmarks/identification.py --taus 0.6 --seeds 2 --steps 1000 --tag quick
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from dvmpc_experiments import scheduler
from dvmpc_experiments.evaluation import ENV_IDS
from dvmpc_experiments.report import write_tagged
from dvmpc_experiments.store import RunStore, package_defaults
from sb3_dvmpc import DVMPC

RESULTS = Path(__file__).resolve().parent / "results" / "identification.json"
STORE = Path(__file__).resolve().parent / "results" / "runs"
"""The default run store of the benchmarks (not committed: ``identification_runs.jsonl.gz`` keeps the records)."""
WITHIN = 0.1
"""The relative error the benchmark asks for (the issue's 10%)."""


class ParameterTrace(BaseCallback):
    """Records ``(env steps, identified parameters)`` whenever the policy's model parameters change."""

    def __init__(self) -> None:
        super().__init__()
        self.points: list[tuple[int, list[float]]] = []

    def _on_step(self) -> bool:
        params = self.model.policy.model_parameters.cpu().numpy().tolist()
        if not self.points or params != self.points[-1][1]:
            self.points.append((int(self.num_timesteps), params))
        return True


def run_key(tau: float, steps: int) -> dict[str, Any]:
    """What a seed's result depends on: the plant's lag, the budget and the package's defaults."""
    return {"tau": tau, "steps": steps, "defaults": package_defaults()}


def run_seed(tau: float, steps: int, seed: int) -> dict[str, Any]:
    """One seed at one true lag: the identified lag's trace and the updates by status."""
    th.set_num_threads(1)
    env = gym.make(ENV_IDS["dense"], path="random", turn_time_constant=tau, model_turn_lag=True)
    model = DVMPC("MpcPolicy", env, seed=seed)
    trace = ParameterTrace()
    t0 = time.perf_counter()
    model.learn(steps, callback=trace)
    final = float(model.policy.model_parameters[0])
    error = abs(final - tau) / tau
    within_from = next((s for s, _ in _suffix_within(trace.points, tau)), None)
    return {
        "tau": tau, "seed": seed, "identified": final, "relative_error": error, "within_from": within_from,
        "trace": trace.points, "counts": dict(model.identification_counts), "wall_s": time.perf_counter() - t0,
        "gate_env_steps": 0 if model.gate is None else model.gate.env_steps,
    }  # fmt: skip


def _suffix_within(points: list[tuple[int, list[float]]], tau: float) -> list[tuple[int, list[float]]]:
    """The trace from the first point after which every point is within :data:`WITHIN` of ``tau``."""
    inside = [abs(p[0] - tau) <= WITHIN * tau for _, p in points]
    k = len(inside)
    while k > 0 and inside[k - 1]:
        k -= 1
    return points[k:]


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for tau in sorted({r["tau"] for r in runs}):
        rows = [r for r in runs if r["tau"] == tau]
        ident = np.array([r["identified"] for r in rows])
        out[str(tau)] = {
            "identified_mean": float(ident.mean()), "identified_per_seed": ident.tolist(),
            "relative_error_max": float(max(r["relative_error"] for r in rows)),
            "within_in_every_seed": all(r["relative_error"] <= WITHIN for r in rows),
            "within_from_per_seed": [r["within_from"] for r in rows],
        }  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--taus", type=float, nargs="+", default=[0.2, 0.6, 0.8, 1.0], help="the plant's true lags")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3_000)
    scheduler.add_arguments(parser)
    parser.add_argument("--tag", default="default")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--store", type=Path, default=STORE, help="the run store (a stored seed of these settings is reused)")
    args = parser.parse_args(argv)
    store = RunStore(args.store)
    t0 = time.perf_counter()
    with scheduler.from_args(args) as pool:  # every (tau, seed) submitted, then waited for
        futures = [store.submit(pool, "identification", run_key(tau, args.steps), seed, run_seed, tau, args.steps)
                   for tau in args.taus for seed in range(args.seeds)]  # fmt: skip
        runs = [f.result() for f in futures]
    summary = summarise(runs)
    print(f"\n== identification {args.tag}: {args.steps} env steps, {args.seeds} seeds, prior tau = 0")
    print(f"{'true tau':>9}{'identified (per seed)':>44}{'max error':>11}{'within 10% from step (per seed)':>36}")
    for tau, s in summary.items():
        ident = ", ".join(f"{x:.3f}" for x in s["identified_per_seed"])
        print(f"{tau:>9}{ident:>44}{s['relative_error_max']:>10.1%}{str(s['within_from_per_seed']):>36}")
    print(f"   wall {time.perf_counter() - t0:.0f} s with {args.workers} workers (load {os.getloadavg()[0]:.1f})")
    command = " ".join(["python benchmarks/identification.py", *(argv if argv is not None else sys.argv[1:])])
    config = {"taus": args.taus, "seeds": args.seeds, "steps": args.steps, "command": command}
    write_tagged(args.out, args.tag, {"config": config, "summary": summary, "runs": runs})


if __name__ == "__main__":
    main()
