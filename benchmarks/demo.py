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
import matplotlib
import numpy as np
import torch as th
from evaluation import ENV_IDS, EVAL_PATHS, EvalEpisode, baseline_policy, episode_scores, evaluate

from sb3_dvmpc import DVMPC
from sb3_dvmpc.policies import DEFAULT_HORIZON

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the file-only backend)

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
COLORS = {
    "naive": "tab:red",
    "naive (N=5)": "tab:pink",
    "expert": "tab:green",
    "tdmpc": "tab:blue",
    "dmpc": "tab:purple",
    "dmpc+reward": "tab:orange",
}


def control_point(pose: np.ndarray, l: float) -> np.ndarray:  # noqa: E741
    return pose[:, :2] + l * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)


def plot_paths(results: dict[str, list[dict]], l: float, out: Path) -> None:  # noqa: E741
    fig, axes = plt.subplots(1, len(EVAL_PATHS), figsize=(5 * len(EVAL_PATHS), 4.8))
    for ax, (i, path) in zip(axes, enumerate(EVAL_PATHS), strict=True):
        ref = results["naive"][i]["reference_pose"]
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=2, label="reference")
        for name, res in results.items():
            p = control_point(res[i]["pose"], l)
            ax.plot(p[:, 0], p[:, 1], color=COLORS[name], lw=1.2, label=name)
        ax.plot(*ref[0, :2], "o", color="tab:green")
        ax.plot(*ref[-1, :2], "o", color="tab:red")
        ax.set_title(path)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(fontsize=8)
    fig.suptitle("Driven paths of the control point (tau = 0.6 s)")
    fig.tight_layout()
    fig.savefig(out / "paths.png", dpi=110)
    plt.close(fig)


def plot_lateral(results: dict[str, list[dict]], out: Path) -> None:
    fig, axes = plt.subplots(len(EVAL_PATHS), 1, figsize=(9, 2.6 * len(EVAL_PATHS)), sharex=False)
    for ax, (i, path) in zip(axes, enumerate(EVAL_PATHS), strict=True):
        for name, res in results.items():
            ax.plot(res[i]["progress"], res[i]["y_e"], color=COLORS[name], lw=1.1, label=name)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(path)
        ax.set_ylabel("y_e [m]")
    axes[-1].set_xlabel("progress along the path [m]")
    axes[0].legend(fontsize=8, ncol=len(results))
    fig.tight_layout()
    fig.savefig(out / "lateral_error.png", dpi=110)
    plt.close(fig)


def plot_value(model: DVMPC, out: Path) -> None:
    """V over (x_e, y_e) at psi_e = 0, v = v_ref, omega = 0 (the paper's Figure 3), and over (x_e, v) at y_e = psi_e =
    omega = 0, where the along-path ridge lies (the value input is [x_e, y_e, psi_e, v, omega])."""
    xs = np.linspace(-1.0, 1.0, 81)
    X, Y = np.meshgrid(xs, xs)
    s = np.stack([X, Y, np.zeros_like(X), np.full_like(X, 0.5), np.zeros_like(X)], axis=-1)
    vs = np.linspace(-0.5, 1.0, 61)
    XV, VV = np.meshgrid(xs, vs)
    s_v = np.stack([XV, np.zeros_like(XV), np.zeros_like(XV), VV, np.zeros_like(XV)], axis=-1)
    with th.no_grad():
        V = model.policy.value_net(th.as_tensor(s, dtype=th.float32)).numpy()
        V_v = model.policy.value_net(th.as_tensor(s_v, dtype=th.float32)).numpy()
    fig = plt.figure(figsize=(16, 4.6))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot_surface(X, Y, V, cmap="viridis", linewidth=0)
    ax.set_xlabel("x_e [m]")
    ax.set_ylabel("y_e [m]")
    ax.set_zlabel("V")
    ax.set_title("psi_e = 0, v = 0.5 m/s, omega = 0")
    for k, (A, B, C, ylabel) in enumerate(((X, Y, V, "y_e [m]"), (XV, VV, V_v, "v [m/s]"))):
        axk = fig.add_subplot(1, 3, k + 2)
        cs = axk.contourf(A, B, C, levels=20, cmap="viridis")
        fig.colorbar(cs, ax=axk)
        i_max = np.unravel_index(np.argmax(C), C.shape)
        axk.plot(A[i_max], B[i_max], "r+", ms=12, mew=2, label="maximum")
        axk.set_xlabel("x_e [m]")
        axk.set_ylabel(ylabel)
        axk.legend(fontsize=8, loc="lower right")
    fig.axes[-2].set_title("y_e = psi_e = omega = 0")
    fig.suptitle("Learned value V(x_e, y_e, psi_e, v, omega)")
    fig.tight_layout()
    fig.savefig(out / "value_surface.png", dpi=110)
    plt.close(fig)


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
    plot_paths(results, l, args.out)
    plot_lateral(results, args.out)
    plot_value(model, args.out)
    print(f"Pictures and the model in {args.out}/; learning curves: tensorboard --logdir {args.logdir}")


if __name__ == "__main__":
    main()
