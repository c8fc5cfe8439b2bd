"""Classical controllers under model mismatch: Naive and Expert MPC on every path at several turn lags tau.

The paper's model-mismatch experiment (Section 4.2) for the two fixed-weight controllers: each runs one episode on
every evaluation path (the paper's fixed starts) with the plant's turning lag tau in {0, 0.2, 0.6, 0.8}; the MPC's
model always assumes tau = 0. Reported: RMS tracking error of the control point (m), the episode return, whether
the episode terminated (left the track), MPC failures, and the median step time.

``--tune`` first runs the grid search from which the Expert MPC's weights (``ugv_envs.prediction.EXPERT_*``) were
taken, at tau = 0 only, on every path. The objective is the mean RMS tracking error over the paths. The grid is flat
near its optimum (the RMS-best weights make Expert MPC nearly the Naive one); the script reports the RMS-best weights
and, as "chosen", the least-effort weights within 5% of it. The shipped Expert uses another point of that plateau, with
a real heading weight (see the comment on ``EXPERT_Q``): 15% above the optimum at tau = 0 and the strongest candidate
under mismatch, so that scores against Expert are conservative. ``--prototype`` also runs those weights' table.
The grid and its results go to the JSON too.

Run: ``python benchmarks/classic_tracking.py [--tune]`` (about a minute without ``--tune``, a few with it).
Writes ``benchmarks/results/classic_tracking.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from dvmpc_experiments.evaluation import baseline_policy
from sb3_dvmpc.evaluation import run_episode
from ugv_envs.prediction import UGVPredictionModel

PATHS = ("straight", "curves", "tight_turn", "figure_eight")
TAUS = (0.0, 0.2, 0.6, 0.8)
RESULTS = Path(__file__).resolve().parent / "results" / "classic_tracking.json"


class _WeightedModel(UGVPredictionModel):
    """The UGV model with other Expert weights (for the grid search)."""

    def __init__(self, base: UGVPredictionModel, q: np.ndarray, r: np.ndarray, qn: np.ndarray) -> None:
        super().__init__(base.params, base.preview_steps, base.reward_type)
        self._weights = (q, r, qn)

    def expert_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._weights


def episode_metrics(path: str, tau: float, mode: str, model: UGVPredictionModel | None = None, seed: int = 0) -> dict:
    """One episode of ``mode`` on ``path`` with turn lag ``tau``; returns its metrics."""
    env = gym.make("ugv_envs:UGV/PathTracking-v0", path=path, turn_time_constant=tau)
    model = model if model is not None else env.unwrapped.prediction_model()
    # The classical controller at MpcSettings' defaults (N = 20), on this (possibly re-weighted) model.
    policy = baseline_policy(mode, "dense", tau, prediction_model=model)
    run = run_episode(policy, env, seed=seed, info_keys=("tracking_error",), record_plans=True)
    env.close()
    errors = run.infos["tracking_error"]
    efforts = run.u_plans[:, 0] / model.bounds()[3]  # (T, nu): the first planned input over its bound
    return {
        "rms_error": float(np.sqrt(np.mean(np.square(errors)))),
        "max_error": float(np.max(errors)),
        "effort": float(np.sqrt(np.mean(np.square(efforts)))),
        "return": run.episode_return,
        "terminated": run.terminated,
        "steps": run.length,
        "failures": run.mpc_failures,
        "median_step_ms": float(np.median([r.solve_time for r in run.mpc_steps]) * 1e3),
    }


def tune() -> dict:
    """Grid search of the Expert weights at tau = 0: mean RMS error over the paths."""
    base = UGVPredictionModel()
    grid = {"q_pos": (1.0, 5.0, 20.0), "q_psi": (0.1, 0.5, 2.0), "q_vel": (0.01, 0.1, 1.0), "r": (0.001, 0.01, 0.1)}
    rows = []
    for q_pos, q_psi, q_vel, r in itertools.product(*grid.values()):
        q = np.array([q_pos, q_pos, q_psi, q_vel, q_vel])
        model = _WeightedModel(base, q, np.array([r, r]), q)
        per_path = {p: episode_metrics(p, 0.0, "expert", model) for p in PATHS}
        score = float(np.mean([m["rms_error"] for m in per_path.values()]))
        effort = float(np.mean([m["effort"] for m in per_path.values()]))
        rows.append(
            {
                "q_pos": q_pos,
                "q_psi": q_psi,
                "q_vel": q_vel,
                "r": r,
                "mean_rms": score,
                "mean_effort": effort,
                "rms": {p: m["rms_error"] for p, m in per_path.items()},
                "terminated": any(m["terminated"] for m in per_path.values()),
            }
        )
        print(
            f"q_pos={q_pos:5.1f} q_psi={q_psi:4.1f} q_vel={q_vel:5.2f} r={r:6.3f}  mean RMS {score:.4f} m effort {effort:.3f}",
            flush=True,
        )
    rows.sort(key=lambda row: (row["terminated"], row["mean_rms"]))
    best = rows[0]["mean_rms"]
    ties = [row for row in rows if not row["terminated"] and row["mean_rms"] <= 1.05 * best]
    chosen = min(ties, key=lambda row: row["mean_effort"])
    print("RMS-best:", rows[0])
    print("chosen (least effort within 5% of the best RMS):", chosen)
    return {
        "grid": grid,
        "objective": "mean over paths of the RMS tracking error at tau=0; ties within 5% broken by the least mean effort",
        "rms_best": rows[0],
        "chosen": chosen,
        "results": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tune", action="store_true", help="run the Expert weight grid search first")
    parser.add_argument("--tune-only", action="store_true", help="run only the grid search (keep the table)")
    parser.add_argument(
        "--prototype",
        action="store_true",
        help="also run Expert MPC with the weights of the notes' prototype (position 5, psi 0.5, velocities 0.1, inputs 0.01)",
    )
    args = parser.parse_args()
    if args.tune_only:
        previous = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
        previous["tuning"] = tune()
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(previous, indent=1))
        return
    out: dict = {"paths": PATHS, "taus": TAUS, "expert_weights": [w.tolist() for w in UGVPredictionModel().expert_weights()]}
    if args.tune:
        out["tuning"] = tune()
    start = time.perf_counter()
    table = []
    print(
        f"{'mode':7s} {'path':13s} {'tau':>4s} {'RMS m':>8s} {'max m':>7s} {'return':>9s} {'term':>5s} {'fail':>4s} {'ms':>6s}"
    )
    for mode in ("naive", "expert"):
        for path in PATHS:
            for tau in TAUS:
                m = episode_metrics(path, tau, mode)
                table.append({"mode": mode, "path": path, "tau": tau, **m})
                print(
                    f"{mode:7s} {path:13s} {tau:4.1f} {m['rms_error']:8.4f} {m['max_error']:7.3f} {m['return']:9.2f} "
                    f"{str(m['terminated']):>5s} {m['failures']:4d} {m['median_step_ms']:6.2f}",
                    flush=True,
                )
    out["table"] = table
    if args.prototype:
        q = np.array([5.0, 5.0, 0.5, 0.1, 0.1])
        model = _WeightedModel(UGVPredictionModel(), q, np.array([0.01, 0.01]), q)
        proto = []
        for path in PATHS:
            for tau in TAUS:
                m = episode_metrics(path, tau, "expert", model)
                proto.append({"mode": "expert (prototype weights)", "path": path, "tau": tau, **m})
                print(
                    f"{'expert*':7s} {path:13s} {tau:4.1f} {m['rms_error']:8.4f} {m['max_error']:7.3f} {m['return']:9.2f} "
                    f"{str(m['terminated']):>5s} {m['failures']:4d} {m['median_step_ms']:6.2f}",
                    flush=True,
                )
        out["expert_prototype_weights"] = {"q": q.tolist(), "r": [0.01, 0.01], "table": proto}
    out["wall_time_s"] = time.perf_counter() - start
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    # Keep an earlier tuning run when this one did not tune.
    if not args.tune and RESULTS.exists():
        previous = json.loads(RESULTS.read_text())
        if "tuning" in previous:
            out["tuning"] = previous["tuning"]
    RESULTS.write_text(json.dumps(out, indent=1))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
