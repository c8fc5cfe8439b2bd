"""Figures of the UGV experiments and benchmarks (matplotlib, from the ``[plots]`` extra, imported on first use).

Every function writes one PNG; the controllers keep one colour across figures (:func:`color`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from dvmpc_experiments.evaluation import BOX, EVAL_PATHS
from dvmpc_experiments.report import save_figure

_COLORS: dict[str, str] = {
    "naive": "tab:red",
    "naive (n=5)": "tab:pink",
    "expert": "tab:green",
    "tdmpc": "tab:blue",
    "dmpc": "tab:purple",
    "dmpc+reward": "tab:orange",
    "sparse dmpc": "tab:olive",
    "naive oracle": "darkred",
    "expert oracle": "darkgreen",
    "tdmpc identified": "navy",
    "dmpc identified": "indigo",
    "sac": "tab:brown",
    "td3": "tab:gray",
    "ppo": "tab:cyan",
}


def color(name: str) -> str | None:
    """The colour of a controller (case-insensitive; None lets matplotlib choose)."""
    return _COLORS.get(name.lower())


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the file-only backend (the import is here: matplotlib is an optional extra)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, out_file: Path, dpi: int = 110) -> None:
    fig.tight_layout()
    save_figure(fig, out_file, dpi)
    pyplot().close(fig)


def control_point(pose: np.ndarray, l: float) -> np.ndarray:  # noqa: E741
    """Control-point positions ``(T, 2)`` of axle poses ``(T, 3)``, ``l`` ahead of the axle."""
    return pose[:, :2] + l * np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=1)


def value_on_grid(model: Any, a: np.ndarray, b: np.ndarray, axes: tuple[int, int], base: Sequence[float]) -> np.ndarray:
    """The learned value ``V`` over a grid ``(len(b), len(a))`` of two value-input entries ``axes`` (the others at
    ``base``; the UGV value input is ``[x_e, y_e, psi_e, v, omega]``)."""
    A, B = np.meshgrid(a, b)
    s = np.broadcast_to(np.asarray(base, dtype=float), (*A.shape, len(base))).copy()
    s[..., axes[0]], s[..., axes[1]] = A, B
    with th.no_grad():
        return model.policy.value_net(th.as_tensor(s, dtype=th.float32)).numpy()


XS = np.linspace(-1.0, 1.0, 81)
"""The x_e and y_e grid of the value pictures, in m."""


def goal_state(model: Any) -> tuple[float, ...]:
    """The value input where only the plotted entries vary: the model's goal (on the reference, moving as it does;
    with the UGV's relative rates the origin, with absolute ones v = v_ref = 0.5 m/s and omega = 0)."""
    return tuple(float(g) for g in model.policy.prediction_model.value_input_goal)


def plot_value(model: Any, out_file: Path) -> None:
    """V over (x_e, y_e) at psi_e = 0, v = v_ref, omega = 0 (the paper's Figure 3), and over (x_e, v) at y_e = psi_e =
    omega = 0, where the along-path ridge lies."""
    plt = pyplot()
    base = goal_state(model)
    vs = base[3] + np.linspace(-1.0, 0.5, 61)  # v from -0.5 to 1.0 m/s at the reference speed 0.5 m/s
    X, Y = np.meshgrid(XS, XS)
    V = value_on_grid(model, XS, XS, (0, 1), base)
    XV, VV = np.meshgrid(XS, vs)
    V_v = value_on_grid(model, XS, vs, (0, 3), base)
    fig = plt.figure(figsize=(16, 4.6))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot_surface(X, Y, V, cmap="viridis", linewidth=0)
    ax.set(xlabel="x_e [m]", ylabel="y_e [m]", zlabel="V", title="psi_e = 0, moving as the reference")
    v_label = "v - v_ref [m/s]" if base[3] == 0 else "v [m/s]"
    for k, (A, B, C, ylabel) in enumerate(((X, Y, V, "y_e [m]"), (XV, VV, V_v, v_label))):
        axk = fig.add_subplot(1, 3, k + 2)
        cs = axk.contourf(A, B, C, levels=20, cmap="viridis")
        fig.colorbar(cs, ax=axk)
        i_max = np.unravel_index(np.argmax(C), C.shape)
        axk.plot(A[i_max], B[i_max], "r+", ms=12, mew=2, label="maximum")
        axk.set(xlabel="x_e [m]", ylabel=ylabel)
        axk.legend(fontsize=8, loc="lower right")
    fig.axes[-2].set_title("y_e = psi_e = omega = 0")
    fig.suptitle("Learned value V(x_e, y_e, psi_e, v, omega) (rates relative to the reference's where the model says so)")
    _save(fig, out_file)


def plot_value_surfaces(models: Mapping[str, Any], out_file: Path) -> None:
    """The value of each model over (x_e, y_e) at psi_e = 0, v = v_ref, omega = 0, side by side (the paper's Figure 3),
    with the sparse reward's box drawn on the floor."""
    plt = pyplot()
    fig = plt.figure(figsize=(6 * len(models), 4.8))
    X, Y = np.meshgrid(XS, XS)
    for k, (name, model) in enumerate(models.items()):
        V = value_on_grid(model, XS, XS, (0, 1), goal_state(model))
        ax = fig.add_subplot(1, len(models), k + 1, projection="3d")
        ax.plot_surface(X, Y, V, cmap="viridis", linewidth=0)
        box = np.array([[-BOX, -BOX], [BOX, -BOX], [BOX, BOX], [-BOX, BOX], [-BOX, -BOX]])
        ax.plot(box[:, 0], box[:, 1], np.full(len(box), V.min()), color="tab:red", lw=1.5)
        ax.set(xlabel="x_e [m]", ylabel="y_e [m]", zlabel="V", title=name)
    fig.suptitle("Learned value over (x_e, y_e) at psi_e = 0, v = 0.5 m/s, omega = 0")
    _save(fig, out_file)


def plot_paths(
    results: Mapping[str, list[dict]],
    l: float,  # noqa: E741
    out_file: Path,
    paths: Sequence[str] = EVAL_PATHS,
    title: str = "Driven paths of the control point",
) -> None:
    """The driven paths of the control point against the reference, one panel per path (episode ``i`` of every
    controller's results is on ``paths[i]``; they need the ``pose`` and ``reference_pose`` traces)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(paths), figsize=(5 * len(paths), 4.8), squeeze=False)
    for ax, (i, path) in zip(axes[0], enumerate(paths), strict=True):
        ref = next(iter(results.values()))[i]["reference_pose"]
        ax.plot(ref[:, 0], ref[:, 1], "k--", lw=2, label="reference")
        for name, res in results.items():
            p = control_point(res[i]["pose"], l)
            ax.plot(p[:, 0], p[:, 1], color=color(name), lw=1.2, label=name)
        ax.plot(*ref[0, :2], "o", color="tab:green")
        ax.plot(*ref[-1, :2], "o", color="tab:red")
        ax.set_title(path)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
    axes[0, 0].set_ylabel("y [m]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    _save(fig, out_file)


def along_progress(ax: Any, traces: Mapping[str, tuple[np.ndarray, np.ndarray]], ylabel: str, title: str) -> None:
    """Curves ``name -> (progress (T,), values (T,))`` against the progress along the path (the paper's x axis)."""
    for name, (progress, values) in traces.items():
        ax.plot(progress, values, color=color(name), lw=1.1, label=name)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set(title=title, ylabel=ylabel)


def plot_lateral(results: Mapping[str, list[dict]], out_file: Path, paths: Sequence[str] = EVAL_PATHS) -> None:
    """The lateral error against the progress along each path (the ``progress`` and ``y_e`` traces)."""
    plt = pyplot()
    fig, axes = plt.subplots(len(paths), 1, figsize=(9, 2.6 * len(paths)), squeeze=False)
    for ax, (i, path) in zip(axes[:, 0], enumerate(paths), strict=True):
        along_progress(ax, {n: (r[i]["progress"], r[i]["y_e"]) for n, r in results.items()}, "y_e [m]", path)
    axes[-1, 0].set_xlabel("progress along the path [m]")
    axes[0, 0].legend(fontsize=8, ncol=len(results))
    _save(fig, out_file)


def band(ax: Any, x: np.ndarray, ys: np.ndarray, label: str, **kwargs: Any) -> None:
    """The mean over the rows of ``ys (S, P)`` against ``x (P,)``, and the band between the rows' min and max."""
    ys = np.atleast_2d(ys)
    c = kwargs.pop("color", color(label))
    line = ax.plot(x, ys.mean(axis=0), label=label, color=c, **kwargs)[0]
    if len(ys) > 1:
        ax.fill_between(x, ys.min(axis=0), ys.max(axis=0), color=line.get_color(), alpha=0.2, lw=0)


def yardsticks(ax: Any, levels: Mapping[str, float]) -> None:
    """Horizontal lines at the yardsticks' levels (e.g. Naive's and Expert's mean returns)."""
    for name, level in levels.items():
        ax.axhline(level, color=color(name.split()[0]) or "k", ls="--", lw=1, label=name)


def plot_mismatch(summary: Mapping[str, Any], out_file: Path) -> None:
    """Return, lateral RMSE, score and cost over the oracle's against tau per controller (mean and band over seeds; x:
    left the track); the cost ratio's axis is logarithmic, 1 being the physical limit."""
    plt = pyplot()
    taus = np.asarray(summary["taus"], dtype=float)
    fig, axes = plt.subplots(1, 4, figsize=(21, 4.6))
    metrics = (("return", "mean return over the set"), ("lateral_rmse", "lateral RMSE [m]"), ("score", "score"),
               ("oracle_cost_ratio", "cost / the oracle's (1: the physical limit)"))  # fmt: skip
    for name, c in summary["controllers"].items():
        per_tau = [c["per_tau"][str(t)] for t in summary["taus"]]
        for ax, (metric, _) in zip(axes, metrics, strict=True):
            band(ax, taus, np.array([p[metric] for p in per_tau]).T, name, marker="o", ms=3)  # (seeds, taus)
        off = [i for i, p in enumerate(per_tau) if p["off_track"] > 0]
        axes[0].plot(taus[off], [np.mean(per_tau[i]["return"]) for i in off], "x", color=color(name), ms=9, mew=2)
    for ax, (_, ylabel) in zip(axes, metrics, strict=True):
        ax.set(xlabel="plant turning lag tau [s]", ylabel=ylabel)
        ax.axvline(summary["train_tau"], color="k", lw=0.6, ls=":")
    axes[0].set_yscale("symlog", linthresh=1.0)
    axes[2].set_yscale("symlog", linthresh=1.0)
    axes[3].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.suptitle("Model mismatch (x: left the track; dotted: the training tau)")
    _save(fig, out_file)


def plot_training(summary: Mapping[str, Any], out_file: Path) -> None:
    """Each run's curve against env steps and against the training's wall clock (mean over seeds), with the
    yardsticks' returns on the same episodes."""
    plt = pyplot()
    runs = summary["runs"]
    fig, axes = plt.subplots(len(runs), 2, figsize=(13, 4 * len(runs)), squeeze=False)
    for row, s in zip(axes, runs.values(), strict=True):
        curve, label = s["curve"], s["controller"]
        returns = np.array(curve["returns"])  # (seeds, points)
        band(row[0], np.array(curve["steps"]), returns, label, marker="o", ms=3)
        band(row[1], np.mean(curve["train_s"], axis=0), returns, label, marker="o", ms=3)
        for ax, xlabel in zip(row, ("env steps", "training wall-clock [s]"), strict=True):
            yardsticks(ax, {f"{name} ({s['reward']})": level for name, level in s["yardsticks"].items()})
            ax.set(xlabel=xlabel, ylabel=f"mean return, {s['reward']} reward", title=f"{label}, {s['reward']} reward")
            ax.legend(fontsize=8)
    _save(fig, out_file)


def plot_paths_experiment(summary: Mapping[str, Any], out_file: Path) -> None:
    """Per path: the cumulative dense reward and the lateral error against the progress (every controller), and the
    lateral error of dense against sparse DMPC (the paper's Figures 4 and 5)."""
    plt = pyplot()
    paths, ctrl = summary["paths"], summary["controllers"]
    fig, axes = plt.subplots(3, len(paths), figsize=(5.5 * len(paths), 10), squeeze=False)
    pairs = {n: c for n, c in ctrl.items() if n in ("DMPC", "sparse DMPC")}
    rows = (("cumulative_reward", "cumulative dense reward", ctrl), ("y_e", "y_e [m]", ctrl), ("y_e", "y_e [m]", pairs))
    for r, (key, ylabel, which) in enumerate(rows):
        for ax, path in zip(axes[r], paths, strict=True):
            traces = {n: (np.asarray(c[path]["traces"]["progress"]), np.asarray(c[path]["traces"][key])) for n, c in
                      which.items()}  # fmt: skip
            along_progress(ax, traces, ylabel, path if r == 0 else "")
    for ax in axes[-1]:
        ax.set_xlabel("progress along the path [m]")
    axes[0, 0].legend(fontsize=8)
    axes[2, 0].legend(fontsize=8)
    fig.suptitle("Fixed starts at the training tau (seed 0); bottom: dense against sparse DMPC")
    _save(fig, out_file)


def plot_sample_efficiency(summary: Mapping[str, Any], out_file: Path) -> None:
    """Every learner's curve against env steps and against training wall-clock seconds, with the levels."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.8))
    linthresh = {"steps": min(s["eval_every"] for s in summary["learners"].values()), "wall": 1.0}
    for name, s in summary["learners"].items():
        returns = np.array(s["curve"]["returns"])  # (seeds, points)
        band(axes[0], np.array(s["curve"]["steps"]), returns, name, marker=".")
        band(axes[1], np.mean(s["curve"]["train_s"], axis=0), returns, name, marker=".")
    for ax, xlabel in zip(axes, ("env steps", "training wall-clock [s]"), strict=True):
        for label, level in summary["thresholds"].items():
            ax.axhline(level, color=color(label) or "tab:olive", ls="--", lw=1)
            ax.annotate(label, (1.0, level), xycoords=("axes fraction", "data"), fontsize=8, ha="right", va="bottom")
        ax.set_xscale("symlog", linthresh=linthresh["steps" if "steps" in xlabel else "wall"])
        ax.set_xlim(left=0.0)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set(xlabel=xlabel, ylabel="mean return on the evaluation set (dense)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Sample efficiency (dashed: Naive, half the Naive-to-Expert gap, Expert, the oracle)")
    _save(fig, out_file)


def plot_summary(header: Sequence[str], rows: Sequence[Sequence[str]], out_file: Path) -> None:
    """The headline table's scores at the training tau as bars (one per controller)."""
    plt = pyplot()
    names = [r[0] for r in rows]
    scores = [float(r[1]) for r in rows]
    fig, ax = plt.subplots(figsize=(1.3 * len(rows) + 2, 4))
    ax.bar(names, scores, color=[color(n) or "tab:gray" for n in names])
    ax.axhline(0.0, color="tab:red", lw=0.8, ls="--")
    ax.axhline(1.0, color="tab:green", lw=0.8, ls="--")
    ax.set(ylabel=header[1], title="Score (0: Naive, 1: Expert) on the evaluation set")
    _save(fig, out_file)
