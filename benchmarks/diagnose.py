"""Diagnostics of a trained DVMPC model: the pictures issue 4 asks for where a learning goal is missed.

Given a model saved by ``benchmarks/learning.py --save-dir`` (or by ``model.save``), it drives one evaluation episode
and writes to ``--out``:

* ``value_surface.png``: the learned value over ``(x_e, y_e)`` at ``psi_e = 0``, ``v = 0.5 m/s``, ``omega = 0`` (the
  paper's Figure 3), with the sparse reward's box drawn;
* ``predictions.png``: the driven path of the control point against the MPC's predicted paths (every ``--every``
  steps, in the map frame), and the predicted against the realised lateral error along each plan;
* ``learning_curve.png`` (with ``--results`` and ``--tag``): the evaluation return against env steps for every seed
  of a ``learning.py`` run made with ``--curve-every``;
* ``compare.png`` (with ``--compare``): several models side by side, e.g. one seed's models at its curve points
  (``learning.py --curve-every K --save-dir D`` saves them): the errors of one episode and the value across the path.

Example::

    python benchmarks/learning.py target4 --seeds 1 --curve-every 2000 --save-dir /tmp/t4 --tag t4_diag
    python benchmarks/diagnose.py /tmp/t4/t4_diag_seed0.zip --reward sparse --path curves --results \\
        benchmarks/results/learning.json --tag t4_diag --out diag_out
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from dvmpc_experiments.evaluation import BOX, ENV_IDS, EVAL_PATHS, EvalEpisode, drive
from dvmpc_experiments.plotting import control_point, plot_value, pyplot
from dvmpc_experiments.report import read_tagged, save_figure
from sb3_dvmpc import DVMPC

plt = pyplot()


def to_map(plan: np.ndarray, ref_pose: np.ndarray, l: float) -> np.ndarray:  # noqa: E741
    """Control-point positions ``(N+1, 2)`` in the map frame of MPC states ``(N+1, nx)`` given in the frame of the
    reference pose ``(3,)`` of the step they were planned at (the UGV prediction model's convention)."""
    c, s = np.cos(ref_pose[2]), np.sin(ref_pose[2])
    px = plan[:, 0] + l * np.cos(plan[:, 2])
    py = plan[:, 1] + l * np.sin(plan[:, 2])
    return np.stack([ref_pose[0] + c * px - s * py, ref_pose[1] + s * px + c * py], axis=1)


def drive_with_plans(model: DVMPC, reward: str, path: str, tau: float) -> dict[str, Any]:
    """One fixed-start episode with the model's actor, keeping every plan (the traces start at the reset)."""
    keys = ("pose", "reference_pose", "y_e", "x_e", "tracking_error")
    run = drive(model, EvalEpisode(path), reward, tau, keys, record_plans=True)
    return {
        "pose": run.trace("pose", with_reset=True),
        "ref": run.trace("reference_pose", with_reset=True),
        "plans": [r.x_plan for r in run.mpc_steps],
        "y_e": run.trace("y_e", with_reset=True),
        "terminated": run.terminated,
    }


def plot_predictions(run: dict[str, Any], l: float, every: int, out: Path, title: str) -> None:  # noqa: E741
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    ref, pose = run["ref"], run["pose"]
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.5, label="reference")
    p = control_point(pose, l)
    ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.5, label="driven")
    shown = range(0, len(run["plans"]), every)
    mapped = {k: to_map(run["plans"][k], ref[k], l) for k in shown}  # (N+1, 2) each
    for k, q in mapped.items():
        ax.plot(q[:, 0], q[:, 1], color="tab:orange", lw=0.8, alpha=0.8, label="predicted" if k == 0 else None)
        ax.plot(*q[0], ".", color="tab:orange")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=8)
    # Predicted lateral error of the plan's states against the lateral error the robot then had, along each plan.
    n = len(run["plans"][0]) - 1
    for k, q in mapped.items():
        steps = np.arange(k, min(k + n + 1, len(ref)))
        # Lateral error w.r.t. the reference pose of the step each state belongs to.
        d = q[: len(steps)] - ref[steps, :2]
        lat = -np.sin(ref[steps, 2]) * d[:, 0] + np.cos(ref[steps, 2]) * d[:, 1]
        ax2.plot(steps, lat, color="tab:orange", lw=0.8, label="predicted" if k == 0 else None)
    ax2.plot(np.arange(len(run["y_e"])), run["y_e"], color="tab:blue", lw=1.5, label="realised")
    ax2.axhspan(-BOX, BOX, color="tab:green", alpha=0.15, label="sparse reward box")
    ax2.set_xlabel("step")
    ax2.set_ylabel("y_e [m]")
    ax2.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, out / "predictions.png", 110)
    plt.close(fig)


def plot_curve(results: Path, tag: str, out: Path) -> None:
    entry = read_tagged(results)[tag]
    fig, ax = plt.subplots(figsize=(7, 4))
    for run in entry["runs"]:
        pts = run["curve"]
        if pts:
            ax.plot([p["steps"] for p in pts], [np.mean(p["returns"]) for p in pts], marker="o", label=f"seed {run['seed']}")
    n_fixed = len(EVAL_PATHS)  # the first episodes of the evaluation set are the fixed starts
    tau = entry["config"]["eval_taus"][0]
    for mode, style in (("naive", "r--"), ("expert", "g--")):
        baseline = entry["baselines"].get(f"{mode}@{tau}")
        if baseline:
            ax.axhline(np.mean([e["return"] for e in baseline[:n_fixed]]), color=style[0], ls="--", lw=1, label=mode)
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean evaluation return (fixed starts)")
    ax.set_title(f"{tag}: learning curves")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "learning_curve.png", 110)
    plt.close(fig)


def plot_compare(paths: list[Path], reward: str, path: str, tau: float, mode: str | None, out: Path) -> None:
    """Several saved models (e.g. one run at several budgets) side by side: the lateral and along-track errors of one
    episode, and the value across the path, ``V(0, y_e, 0, v_ref, 0)``."""
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    ys = np.linspace(-0.6, 0.6, 61)
    for model_path in paths:
        model = DVMPC.load(model_path)
        policy = model.policy.clone(mode) if mode else model.policy
        run = drive(policy, EvalEpisode(path), reward, tau)
        y_e, x_e = run.trace("y_e", with_reset=True), run.trace("x_e", with_reset=True)
        label = f"{model_path.stem} (R = {run.episode_return:.1f})"
        axes[0].plot(y_e, label=label)
        axes[1].plot(x_e, label=label)
        with th.no_grad():
            goal = list(model.policy.prediction_model.value_input_goal)  # on the reference, moving as it does
            s = th.tensor([[goal[0], y, *goal[2:]] for y in ys], dtype=th.float32)
            axes[2].plot(ys, model.policy.value_net(s).numpy(), label=model_path.stem)
    axes[0].set(title=f"{mode or 'saved mode'} on {path}: y_e [m]", xlabel="step")
    axes[1].set(title="x_e [m]", xlabel="step")
    axes[2].set(title="V across the path, at the goal's heading and rates", xlabel="y_e [m]")
    for ax in axes:
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "compare.png", 100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", type=Path, help="a saved DVMPC .zip")
    parser.add_argument("--reward", choices=sorted(ENV_IDS), default="dense")
    parser.add_argument("--path", default="curves", help="evaluation path of the episode")
    parser.add_argument("--tau", type=float, default=0.6)
    parser.add_argument("--mode", default=None, help="actor mode (default: the saved one)")
    parser.add_argument("--every", type=int, default=10, help="draw every this many steps' plan")
    parser.add_argument("--results", type=Path, default=None, help="learning.json with the run's curves")
    parser.add_argument("--tag", default=None, help="the run in --results")
    parser.add_argument("--out", type=Path, default=Path("diag_out"))
    parser.add_argument("--compare", type=Path, nargs="*", default=[], help="more saved models for compare.png")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.compare:
        plot_compare([args.model, *args.compare], args.reward, args.path, args.tau, args.mode, args.out)

    env = gym.make(ENV_IDS[args.reward], path=args.path, turn_time_constant=args.tau)
    model = DVMPC.load(args.model, env=env, prediction_model="saved")  # diagnose the model as saved, on any reward
    if args.mode:
        model.policy.mode = args.mode
    l = model.policy.prediction_model.params.l  # noqa: E741
    plot_value(model, args.out / "value_surface.png")
    run = drive_with_plans(model, args.reward, args.path, args.tau)
    title = f"{args.model.name}: {model.policy.mode} on {args.path}, tau {args.tau}, terminated={run['terminated']}"
    plot_predictions(run, l, args.every, args.out, title)
    inside = np.mean(np.abs(run["y_e"]) <= BOX)
    print(f"{args.path}: {len(run['plans'])} steps, terminated={run['terminated']}, |y_e| <= {BOX} on {inside:.0%} of them")
    if args.results and args.tag:
        plot_curve(args.results, args.tag, args.out)
    print(f"pictures in {args.out}/")


if __name__ == "__main__":
    main()
