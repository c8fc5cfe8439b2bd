"""`make demo`: train DVMPC on the UGV with the package defaults (dense reward, tau = 0.6, TDMPC roll-outs), then
compare it with Naive and Expert MPC on the evaluation paths, print the table and write pictures to ``demo_out/``.

    python benchmarks/demo.py                 # 3,000 env steps, progress bar, TensorBoard logs in runs/
    python benchmarks/demo.py --steps 10000   # longer training
    tensorboard --logdir runs                 # the learning curves (rollout/ep_rew_mean, train/critic_loss, mpc/...)

Pictures: ``paths.png`` (the driven paths of the control point against the reference), ``lateral_error.png`` (the
lateral error against the progress along the path, as the paper plots it), ``value_surface.png`` (the learned value
over ``(x_e, y_e)``, like the paper's Figure 3).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from dvmpc_experiments.evaluation import ENV_IDS, EVAL_PATHS, EvalEpisode, baseline_policy, episode_scores, evaluate
from dvmpc_experiments.plotting import plot_lateral, plot_paths, plot_value
from sb3_dvmpc import DVMPC
from sb3_dvmpc.policies import DEFAULT_HORIZON

CONTROLLERS: dict[str, dict[str, Any]] = {
    "naive": {"mode": "naive"},
    "naive (N=5)": {"mode": "naive", "horizon": DEFAULT_HORIZON},
    "expert": {"mode": "expert"},
    "tdmpc": {"mode": "tdmpc"},
    "dmpc": {"mode": "dmpc"},
    "dmpc+reward": {"mode": "dmpc", "reward_weight": 1.0},
}
"""Evaluated controllers: the two baselines at their defaults (N = 20), Naive with the learned controllers' horizon
(the same-settings control), and the learned value in the paper's two actors at the policy's defaults (DMPC also with
the reward kept as a stage cost)."""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3_000, help="env steps of training")
    parser.add_argument("--tau", type=float, default=0.6, help="turning time constant of the simulated robot")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--logdir", default="runs", help="TensorBoard log folder")
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="folder of the pictures and the model")
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    env = gym.make(ENV_IDS["dense"], path="random", turn_time_constant=args.tau)
    model = DVMPC("MpcPolicy", env, seed=args.seed, tensorboard_log=args.logdir, verbose=0)
    print(f"Training DVMPC (TDMPC roll-outs) for {args.steps} env steps on random paths, tau = {args.tau} s ...")
    t0 = time.perf_counter()
    model.learn(args.steps, progress_bar=not args.no_progress_bar, tb_log_name="DVMPC_demo")
    train_s = time.perf_counter() - t0
    model.save(args.out / "dvmpc_ugv.zip")

    episodes = [EvalEpisode(p) for p in EVAL_PATHS]
    results: dict[str, list[dict]] = {}
    for name, spec in CONTROLLERS.items():
        spec = dict(spec)
        mode = spec.pop("mode")
        baseline = mode in ("naive", "expert")
        policy = baseline_policy(mode, "dense", args.tau, **spec) if baseline else model.policy.clone(mode, **spec)
        results[name] = evaluate(policy, episodes, "dense", args.tau, record=True)

    print(f"\nTrained in {train_s:.0f} s ({args.steps} steps). Evaluation at tau = {args.tau} s (fixed starts):\n")
    header = "| controller | " + " | ".join(f"return {p}" for p in EVAL_PATHS) + " | lateral RMSE [m] | score | left track |"
    print(header)
    print("|" + "---|" * (len(EVAL_PATHS) + 4))
    for name, res in results.items():
        score = episode_scores(res, results["naive"], results["expert"]).mean()
        rmse = np.mean([r["lateral_rmse"] for r in res])
        term = sum(r["terminated"] for r in res)
        print(f"| {name} | " + " | ".join(f"{r['return']:.2f}" for r in res) + f" | {rmse:.3f} | {score:.2f} | {term} |")
    print("\nscore = (R - R_naive) / (R_expert - R_naive), averaged over the paths (0: Naive, 1: Expert)")

    l = model.policy.prediction_model.params.l  # noqa: E741
    plot_paths(results, l, args.out / "paths.png", title=f"Driven paths of the control point (tau = {args.tau:g} s)")
    plot_lateral(results, args.out / "lateral_error.png")
    plot_value(model, args.out / "value_surface.png")
    print(f"Pictures and the model in {args.out}/; learning curves: tensorboard --logdir {args.logdir}")


if __name__ == "__main__":
    main()
