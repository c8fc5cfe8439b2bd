"""Speed of the RTI-SQP MPC step, per mode, QP solver and horizon, against ipopt solving the same OCP to convergence.

Every row is a closed loop on the "curves" path at tau = 0 (an ideal turn response): 3 rounds of 100 control steps,
interleaved over all rows so that they share the machine's load (episodes are restarted if they end early: with a
random value the value modes may leave the track); qpOASES rows run one round. The value comes in two designs
(column "design", see ``DESIGNS``): ``mlp``, the paper's 2x64 tanh MLP with its rank-one curvature and
Lie-derivative DMPC stages (every row but one block), and ``icnn``, the package default (the input-convex value with
its exact curvature and difference stages, in a block of rows at N = 5, 10, 20, 40 beside the ``mlp`` rows of the
same horizons); each in two versions (column "value"):

* ``random``: fixed-seed random weights (the worst case for the QP: its gradient drives the tail of the plan into
  the velocity and acceleration bounds, so the interior point needs 5-7 iterations);
* ``fitted``: the same architecture fitted (MSE, Adam) to the discounted dense-reward return of Expert MPC from
  spread starts on random paths: a smooth value of the kind training produces, with its maximum near the
  reference (built in a few seconds at the start of the run, fixed seeds).

The time is that of the whole ``MpcSolver.step`` call, Python included (wall clock; the CPU time of the calling
thread is given too, since the machine may be shared and wall-clock p95 then measures preemption). Columns: QP
solver, mode, value, horizon N, SQP iterations per warm step, median and p95 step ms (wall), CPU median and p95 ms,
the p95 of the warm-started (RTI) steps alone and the share of cold starts (episode starts and inconsistent plans,
which run ``cold_start_iterations`` SQP iterations), mean SQP iterations, failures, tracking RMS (m).

"hpipm (u-reg 0.01)" rows add ``MpcSettings.input_weight = 0.01`` (a small curvature on every input; not a
default); "hpipm (damp 0.03)" rows set ``MpcSettings.input_damping = 0.03`` (Levenberg-Marquardt damping on the
inputs: the objective is unchanged, the RTI step is damped; not a default either, see its docstring).

Baseline: CasADi's ipopt on the same OCP (multiple shooting on the same ``model.discrete_dynamics()``, the bounds of
``MpcSolver.variable_bounds`` and the exact objective from ``CostBuilder.objective``), solved to convergence (tol
1e-8) at every step from the same kind of warm start (the previous solution shifted by one stage, primal and dual;
a cold start from ``MpcSolver.cold_plan``), in its own closed loop of 60 steps; exact Hessian except in dmpc
(limited-memory: its exact Hessian needs third derivatives of the network).

Run: ``python benchmarks/mpc_speed.py [--quick]``; writes ``benchmarks/results/mpc_speed.json``. ``--designs icnn
"icnn, lagged" --out benchmarks/results/mpc_speed_lagged.json`` times only those designs' rows (TDMPC and DMPC, both
value versions, N = 5 and 20), interleaved in one run, and writes their ratios to the first design.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import casadi as ca
import gymnasium as gym
import numpy as np
import torch

from sb3_dvmpc.evaluation import run_episode
from sb3_dvmpc.mpc import CostBuilder, MpcSettings, MpcSolver, ValueNet, ValueSpec
from sb3_dvmpc.mpc.interface import ModelView
from sb3_dvmpc.mpc.settings import MODES, VALUE_MODES
from ugv_envs.prediction import LaggedUGVPredictionModel, UGVPredictionModel

RESULTS = Path(__file__).resolve().parent / "results" / "mpc_speed.json"
DAMPING = 0.03
"""``MpcSettings.input_damping`` of the "damp" rows."""


_FITTED: dict[str, np.ndarray] = {}
_FIT_STATS: dict[str, dict[str, Any]] = {}


def value_label(mode: str, value: str) -> str:
    """A row's "value" column: the value's version in tdmpc and dmpc, "-" in the modes without a value."""
    return value if mode in VALUE_MODES else "-"


def values_of(mode: str) -> tuple[str, ...]:
    """The value versions a row family runs in ``mode`` (modes without a value run once)."""
    return ("random", "fitted") if mode in VALUE_MODES else ("random",)


DESIGNS: dict[str, dict[str, Any]] = {
    "mlp": {"spec": {}, "settings": {"value_stage": "lie"}},
    "icnn": {"spec": {"architecture": "icnn", "activation": "softplus", "envelope": 0.7, "goal_peak": True}, "settings": {}},
    "icnn, absolute rates": {"spec": {"architecture": "icnn", "activation": "softplus", "envelope": 0.7, "goal_peak": True},
                             "settings": {}, "model": {"value_rates": "absolute"}},
    "icnn, lagged": {"spec": {"architecture": "icnn", "activation": "softplus", "envelope": 0.7, "goal_peak": True},
                     "settings": {}, "lagged": 0.6},
}
"""The value designs timed: ``mlp``, the paper's (a 2x64 tanh MLP, rank-one Gauss-Newton curvature, Lie-derivative
DMPC stages; the design before the concave value), and ``icnn``, the package default (an input-convex 2x64 softplus
network with the envelope and its maximum at the goal, its exact curvature, exact-difference DMPC stages), and the
same with the UGV's value input in absolute rates (the design before the reference's rates: ``"model"`` holds the
prediction model's arguments that differ), and the default on the model with the turning lag in it
(``LaggedUGVPredictionModel``, one state more, its lag set to the identified value ``"lagged"``: what identification
costs a step)."""


def design_model(model: UGVPredictionModel, design: str) -> UGVPredictionModel:
    """The env's prediction model with the design's own arguments (``DESIGNS[design]["model"]``)."""
    changes = DESIGNS[design].get("model", {})
    lagged = "lagged" in DESIGNS[design]
    if not changes and not lagged:
        return model
    kwargs = {"params": model.params, "preview_steps": model.preview_steps, "reward": model.reward_type, **changes}
    return (LaggedUGVPredictionModel if lagged else UGVPredictionModel)(**kwargs)


def value_spec(model: UGVPredictionModel, design: str = "mlp") -> ValueSpec:
    offset = model.value_input_goal if DESIGNS[design]["spec"].get("goal_peak") else None
    spec = DESIGNS[design]["spec"]
    return ValueSpec(model.n_value, (64, 64), input_scale=model.value_input_scale, input_offset=offset, **spec)


def fitted_value(
    model: UGVPredictionModel, seed: int = 0, episodes: int = 40, steps: int = 120, design: str = "mlp"
) -> np.ndarray:
    """Weights fitted to Expert MPC's discounted dense-reward return from spread starts (cached per run)."""
    if design in _FITTED:
        return _FITTED[design]
    gamma = MpcSettings().gamma
    env = gym.make("ugv_envs:UGV/PathTracking-v0", path="random", turn_time_constant=0.0, preview_steps=20)
    expert = SolveAgent(solve_function(MpcSolver(env.unwrapped.prediction_model(), MpcSettings(mode="expert"))))
    inputs, targets = [], []
    for episode in range(episodes):
        run = run_episode(expert, env, seed=seed + episode, max_steps=steps)
        returns = np.zeros(run.length)
        acc = 0.0
        for k in range(run.length - 1, -1, -1):
            acc = run.rewards[k] + gamma * acc
            returns[k] = acc
        # Without a termination the last 50 returns miss more than gamma^50 = 36% of their tail: drop them.
        keep = run.length if run.terminated else max(run.length - 50, 0)
        inputs += list(model.value_input_from_obs(run.observations[:keep]))
        targets += returns[:keep].tolist()
    torch.manual_seed(seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny full-batch steps: on a shared 2-core machine two threads were 25x slower
    net = ValueNet(value_spec(model, design)).double()
    x = torch.as_tensor(np.array(inputs), dtype=torch.float64)
    y = torch.as_tensor(np.array(targets), dtype=torch.float64)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(1000):
        optimiser.zero_grad()
        loss = torch.mean((net(x) - y) ** 2)
        loss.backward()
        optimiser.step()
    torch.set_num_threads(threads)
    _FITTED[design] = net.mpc_parameters()
    _FIT_STATS[design] = {
        "samples": len(targets),
        "mse": float(loss.detach()),
        "target_mean": float(y.mean()),
        "target_min": float(y.min()),
    }
    return _FITTED[design]


def value_weights(
    model: UGVPredictionModel, value: str = "random", seed: int = 0, design: str = "mlp"
) -> tuple[ValueSpec, np.ndarray]:
    spec = value_spec(model, design)
    if value == "fitted":
        return spec, fitted_value(model, seed, design=design)
    torch.manual_seed(seed)
    return spec, ValueNet(spec).double().mpc_parameters()


def _env(n: int) -> gym.Env:
    return gym.make("ugv_envs:UGV/PathTracking-v0", path="curves", turn_time_constant=0.0, preview_steps=max(n, 20))


SAMPLE_KEYS: tuple[str, ...] = ("wall", "cpu", "iters", "errors", "failures", "warm")
"""What a row's closed loops collect per step."""


class SolveAgent:
    """A function ``solve(obs, episode_start) -> (action, iterations, success, warm_started)`` as an agent of the
    episode runner (SB3's ``predict``); with ``samples``, every call is timed (wall clock and the calling thread's CPU
    time) and its iterations, failure and warm start are appended to them."""

    def __init__(self, solve: Any, samples: dict[str, list] | None = None) -> None:
        self.solve, self.samples = solve, samples

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        start = episode_start is not None and bool(episode_start[0])
        t0, c0 = time.perf_counter(), time.thread_time()
        action, iterations, success, warm = self.solve(observation[0], start)
        if self.samples is not None:
            self.samples["cpu"].append(time.thread_time() - c0)
            self.samples["wall"].append(time.perf_counter() - t0)
            self.samples["iters"].append(iterations)
            self.samples["failures"].append(not success)
            self.samples["warm"].append(warm)
        return np.asarray(action)[None], state


def solve_function(solver: MpcSolver) -> Any:
    """An RTI solver's step as ``solve(obs, episode_start) -> (action, iterations, success, warm_started)``."""

    def solve(obs: np.ndarray, start: bool) -> tuple[np.ndarray, int, bool, bool]:
        r = solver.step(obs, episode_start=start)
        return r.action, r.iterations, r.success, r.warm_started

    return solve


def closed_loop(solve: Any, n: int, steps: int, samples: dict[str, list] | None = None) -> dict[str, list]:
    """Run ``solve(obs, episode_start) -> (action, iterations, success, warm_started)`` for ``steps`` steps from the
    same start (restarting episodes that end early); time every call and append the samples to ``samples`` (a new
    dict if None)."""
    samples = samples if samples is not None else {k: [] for k in SAMPLE_KEYS}
    env, agent = _env(n), SolveAgent(solve, samples)
    remaining, seed = steps, 0
    while remaining > 0:
        run = run_episode(agent, env, seed=seed, max_steps=remaining, info_keys=("tracking_error",))
        samples["errors"] += run.infos["tracking_error"].tolist()
        remaining, seed = remaining - run.length, None  # a restart continues the env's generator
    return samples


def summarise(samples: dict[str, list]) -> dict[str, Any]:
    wall, cpu, warm = np.array(samples["wall"]), np.array(samples["cpu"]), np.array(samples["warm"], dtype=bool)
    return {
        "median_ms": float(np.median(wall) * 1e3),
        "p95_ms": float(np.percentile(wall, 95) * 1e3),
        "cpu_median_ms": float(np.median(cpu) * 1e3),
        "cpu_p95_ms": float(np.percentile(cpu, 95) * 1e3),
        # Cold starts (episode starts, and steps after a plan became inconsistent) run cold_start_iterations SQP
        # iterations: the p95 of the warm (RTI) steps alone, and their share.
        "warm_p95_ms": float(np.percentile(wall[warm], 95) * 1e3) if warm.any() else float("nan"),
        "cold_share": float(1 - warm.mean()),
        "sqp_iterations": float(np.mean(samples["iters"])),
        "failures": int(np.sum(samples["failures"])),
        "tracking_rms": float(np.sqrt(np.mean(np.square(samples["errors"])))),
        "steps": len(wall),
    }


def rti_solver(
    mode: str,
    qp_solver: str,
    n: int,
    iterations: int,
    value: str = "random",
    input_weight: float = 0.0,
    input_damping: float = 0.0,
    design: str = "mlp",
) -> tuple[Any, dict[str, Any]]:
    """A built RTI solver as ``solve(obs, episode_start)`` and its row's labels."""
    model = design_model(_env(n).unwrapped.prediction_model(), design)
    spec, theta = value_weights(model, value, design=design)
    settings = MpcSettings(
        mode=mode,
        qp_solver=qp_solver,
        horizon=n,
        sqp_iterations=iterations,
        input_weight=input_weight,
        input_damping=input_damping,
        **DESIGNS[design]["settings"],
    )
    solver = MpcSolver(model, settings, spec)
    solver.set_value_parameters(theta)
    if "lagged" in DESIGNS[design]:
        solver.set_model_parameters(np.array([DESIGNS[design]["lagged"]]))
    solve = solve_function(solver)
    solve(_env(n).reset(seed=0)[0], True)  # build outside the timing
    label = f"{qp_solver} (u-reg {input_weight:g})" if input_weight > 0 else qp_solver
    label = f"{label} (damp {input_damping:g})" if input_damping > 0 else label
    labels = {"solver": label, "mode": mode, "value": value_label(mode, value), "N": n, "iterations_per_step": iterations}
    return solve, {**labels, "design": design if mode in VALUE_MODES else "-"}


class IpoptMpc:
    """The same OCP solved to convergence by ipopt, warm-started from the shifted previous solution."""

    def __init__(self, model: UGVPredictionModel, mode: str, n: int, spec: ValueSpec, theta: np.ndarray) -> None:
        self.model, self.n = ModelView(model), n  # the numpy forms of the model's CasADi maps
        self.shift = model.shift_function(n + 1)  # (nx, N + 1) states as columns
        settings = MpcSettings(mode=mode, horizon=n, **DESIGNS["mlp"]["settings"])
        solver = MpcSolver(model, settings, spec)
        f_d = model.discrete_dynamics()  # the RTI's own discretisation
        costs = CostBuilder(model, settings, spec)
        nx, nu, nr = model.nx, model.nu, model.nr
        nz = nx + nu
        w = ca.MX.sym("w", n * nz + nx)
        p = ca.MX.sym("p", nx + nr * (n + 1) + spec.n_params)
        x0, ref, th = p[:nx], ca.reshape(p[nx : nx + nr * (n + 1)], nr, n + 1), p[nx + nr * (n + 1) :]
        zz = ca.reshape(w[: n * nz], nz, n)
        xs = ca.horzcat(zz[:nx, :], w[n * nz :])
        us = zz[nx:, :]
        gaps = ca.vec(f_d.map(n)(xs[:, :n], us) - xs[:, 1:])
        objective = costs.objective(xs, us, ref, th)
        g = ca.vertcat(xs[:, 0] - x0, gaps)
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-8,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-4,
            "ipopt.max_iter": 200,
        }
        self.nlp = ca.nlpsol("ipopt_mpc", "ipopt", {"x": w, "p": p, "f": objective, "g": g}, opts)
        self.lbx, self.ubx = solver.variable_bounds()
        self.theta = ca.DM(theta)  # cached: converting 4,609 weights per call would dominate
        self.solver = solver
        self.prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def __call__(self, obs: np.ndarray, start: bool) -> tuple[np.ndarray, int, bool, bool]:
        m, n = self.model, self.n
        nx, nu = m.nx, m.nu
        x0, ref = m.split_observation(obs, n)
        if start or self.prev is None:
            xs, us = self.solver.cold_plan(x0)
            lam_g, lam_x = 0.0, 0.0
        else:
            x_prev, u_prev, obs_prev, lam = self.prev
            xs = np.array(self.shift(np.vstack([x_prev[1:], x_prev[-1:]]).T, obs_prev, obs)).T  # (N + 1, nx)
            us = np.vstack([u_prev[1:], u_prev[-1:]])
            lam_g, lam_x = lam
        w0 = np.concatenate([np.hstack([xs[:n], us]).ravel(), xs[n]])
        p = ca.vertcat(ca.DM(x0), ca.DM(ref.ravel()), self.theta)
        sol = self.nlp(x0=w0, p=p, lbx=self.lbx, ubx=self.ubx, lbg=0, ubg=0, lam_g0=lam_g, lam_x0=lam_x)
        stats = self.nlp.stats()
        wv = np.array(sol["x"]).ravel()
        zz = wv[: n * (nx + nu)].reshape(n, nx + nu)
        x_plan, u_plan = np.vstack([zz[:, :nx], wv[None, n * (nx + nu) :]]), zz[:, nx:]
        warm = not (start or self.prev is None)
        self.prev = (x_plan, u_plan, obs.copy(), (sol["lam_g"], sol["lam_x"]))
        return m.action_from_plan(x0, u_plan[0]), int(stats["iter_count"]), bool(stats["success"]), warm


def ipopt_row(mode: str, n: int, steps: int) -> dict[str, Any]:
    """ipopt in closed loop (fewer steps than the RTI rows: each solve costs milliseconds to seconds)."""
    model = _env(n).unwrapped.prediction_model()
    spec, theta = value_weights(model)
    mpc = IpoptMpc(model, mode, n, spec, theta)
    row = summarise(closed_loop(mpc, n, steps))
    labels = {"solver": "ipopt (converged)", "mode": mode, "value": value_label(mode, "random"), "N": n}
    labels["design"] = "mlp" if mode in VALUE_MODES else "-"
    return {**labels, "iterations_per_step": None, **row}


def machine_reference() -> float:
    """Microseconds of a fixed small CasADi call through the buffer API (to compare machines and loads)."""
    x = ca.SX.sym("x", 64)
    f = ca.Function("f", [x], [ca.tanh(ca.mtimes(np.ones((64, 64)) * 0.01, x))])
    buf, ev = f.buffer()
    a, r = np.ones(64), np.zeros(64)
    buf.set_arg(0, memoryview(a))
    buf.set_res(0, memoryview(r))
    t0 = time.perf_counter()
    for _ in range(2000):
        ev()
    return (time.perf_counter() - t0) / 2000 * 1e6


def row_specs(quick: bool) -> list[dict[str, Any]]:
    """The RTI rows' arguments of :func:`rti_solver`, in table order."""
    specs: list[dict[str, Any]] = []
    for mode in MODES:
        for qp_solver in ("hpipm", "qpoases"):
            for n in (10, 20, 40):
                if not (quick and qp_solver == "qpoases" and n == 40):
                    specs.append({"mode": mode, "qp_solver": qp_solver, "n": n, "iterations": 1})
        for iterations in (2, 5):
            specs.append({"mode": mode, "qp_solver": "hpipm", "n": 20, "iterations": iterations})
        if mode in VALUE_MODES:
            for n in (10, 20, 40):
                specs.append({"mode": mode, "qp_solver": "hpipm", "n": n, "iterations": 1, "value": "fitted"})
            specs.append({"mode": mode, "qp_solver": "hpipm", "n": 20, "iterations": 5, "value": "fitted"})
            # A small curvature on every input (MpcSettings.input_weight; 0 by default): fewer interior-point
            # iterations when the value drives the tail inputs into their bounds. Measured, not adopted (it changes
            # the objective the learning benchmark tuned).
            for value in ("random", "fitted"):
                reg = {"value": value, "input_weight": 0.01}
                specs.append({"mode": mode, "qp_solver": "hpipm", "n": 20, "iterations": 1, **reg})
        # Extra Levenberg-Marquardt damping on the inputs (MpcSettings.input_damping; 0 by default): the objective is
        # unchanged, the RTI step is damped, and the tail inputs stop jumping between their bounds.
        for value in values_of(mode):
            for n in (10, 20, 40) if value == "fitted" else (20,):
                damp = {"value": value, "input_damping": DAMPING}
                specs.append({"mode": mode, "qp_solver": "hpipm", "n": n, "iterations": 1, **damp})
    # The default value design next to the paper's (the rows above), at every horizon, the default 5 included.
    for mode in VALUE_MODES:
        for value in ("random", "fitted"):
            for n in (5, 10, 20, 40):
                specs.append({"mode": mode, "qp_solver": "hpipm", "n": n, "iterations": 1, "value": value, "design": "icnn"})
            for n in (5, 20):  # the design before the reference's rates, and the lagged model, in the same run
                for design in ("icnn, absolute rates", "icnn, lagged"):
                    specs.append({"mode": mode, "qp_solver": "hpipm", "n": n, "iterations": 1, "value": value,
                                  "design": design})  # fmt: skip
            specs.append({"mode": mode, "qp_solver": "hpipm", "n": 5, "iterations": 1, "value": value})
    specs += [{"mode": mode, "qp_solver": "hpipm", "n": 5, "iterations": 1} for mode in ("naive", "expert")]
    return specs


def run_rows(specs: list[dict[str, Any]], rounds: int, steps: int) -> list[dict[str, Any]]:
    """Build every row's solver, then run ``rounds`` closed loops of ``steps`` steps per row, the rounds interleaved
    over all rows so that every row sees the same load (qpOASES rows, a slow baseline, run one round)."""
    built = [rti_solver(**spec) for spec in specs]
    samples: list[dict[str, list] | None] = [None] * len(specs)
    for r in range(rounds):
        for i, (spec, (solve, _)) in enumerate(zip(specs, built, strict=True)):
            if r == 0 or spec["qp_solver"] == "hpipm":
                samples[i] = closed_loop(solve, spec["n"], steps, samples[i])
    rows = []
    for (_, labels), sample in zip(built, samples, strict=True):
        assert sample is not None
        rows.append({**labels, **summarise(sample)})
    return rows


HEADER = (
    f"{'solver':18s} {'mode':7s} {'design':6s} {'value':7s} {'N':>3s} {'it':>3s} {'median':>8s} {'p95':>8s} {'cpu':>8s} "
    f"{'cpu p95':>8s} {'warm p95':>8s} {'cold%':>5s} {'SQP it':>6s} {'fail':>4s} {'RMS m':>7s}"
)


def format_row(row: dict[str, Any]) -> str:
    """One table line under :data:`HEADER`."""
    it = "-" if row["iterations_per_step"] is None else str(row["iterations_per_step"])
    return (
        f"{row['solver']:18s} {row['mode']:7s} {row['design']:6s} {row['value']:7s} {row['N']:3d} {it:>3s} "
        f"{row['median_ms']:8.3f} "
        f"{row['p95_ms']:8.3f} {row['cpu_median_ms']:8.3f} {row['cpu_p95_ms']:8.3f} {row['warm_p95_ms']:8.3f} "
        f"{100 * row['cold_share']:5.1f} {row['sqp_iterations']:6.2f} "
        f"{row['failures']:4d} {row['tracking_rms']:7.4f}"
    )


def find(
    rows: list[dict[str, Any]], mode: str, solver: str, n: int, it: int | None = 1, value: str = "random", design: str = "mlp"
) -> dict[str, Any]:
    """The row of these labels."""
    value, design = value_label(mode, value), (design if mode in VALUE_MODES else "-")
    return next(
        r
        for r in rows
        if r["mode"] == mode
        and r["solver"] == solver
        and r["N"] == n
        and r["iterations_per_step"] == it
        and r["value"] == value
        and r["design"] == design
    )


def mode_summary(rows: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    """The headline ratios of one mode at the default random value: N = 20, against ipopt, N, iterations, qpOASES."""
    rti = find(rows, mode, "hpipm", 20)
    return {
        "hpipm_N20_median_ms": rti["median_ms"],
        "hpipm_N20_p95_over_median": rti["p95_ms"] / rti["median_ms"],
        "hpipm_N20_cpu_p95_over_median": rti["cpu_p95_ms"] / rti["cpu_median_ms"],
        "hpipm_N20_warm_p95_over_median": rti["warm_p95_ms"] / rti["median_ms"],
        "hpipm_N20_cold_share": rti["cold_share"],
        "ipopt_over_rti": find(rows, mode, "ipopt (converged)", 20, None)["median_ms"] / rti["median_ms"],
        "hpipm_N40_over_N10": find(rows, mode, "hpipm", 40)["median_ms"] / find(rows, mode, "hpipm", 10)["median_ms"],
        "ms_per_extra_iteration": (find(rows, mode, "hpipm", 20, 5)["median_ms"] - rti["median_ms"]) / 4,
        "qpoases_over_hpipm_N20": find(rows, mode, "qpoases", 20)["median_ms"] / rti["median_ms"],
    }


def fitted_summary(rows: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    """The headline figures of a value mode with the fitted value."""
    fit = find(rows, mode, "hpipm", 20, value="fitted")
    n40, n10 = (find(rows, mode, "hpipm", n, value="fitted")["median_ms"] for n in (40, 10))
    return {
        "hpipm_N20_median_ms": fit["median_ms"],
        "hpipm_N20_p95_over_median": fit["p95_ms"] / fit["median_ms"],
        "hpipm_N20_cpu_p95_over_median": fit["cpu_p95_ms"] / fit["cpu_median_ms"],
        "hpipm_N40_over_N10": n40 / n10,
        "ms_per_extra_iteration": (find(rows, mode, "hpipm", 20, 5, value="fitted")["median_ms"] - fit["median_ms"]) / 4,
        "tracking_rms": fit["tracking_rms"],
    }


def damping_summary(rows: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    """The "damp" rows of one mode, per value version."""
    damped = f"hpipm (damp {DAMPING:g})"
    out: dict[str, Any] = {"input_damping": DAMPING}
    for value in values_of(mode):
        row = find(rows, mode, damped, 20, value=value)
        entry = {
            "hpipm_N20_median_ms": row["median_ms"],
            "hpipm_N20_p95_over_median": row["p95_ms"] / row["median_ms"],
            "hpipm_N20_warm_p95_over_median": row["warm_p95_ms"] / row["median_ms"],
            "tracking_rms": row["tracking_rms"],
        }
        if value == "fitted":
            n40, n10 = (find(rows, mode, damped, n, value=value)["median_ms"] for n in (40, 10))
            entry["hpipm_N40_over_N10"] = n40 / n10
        out[value_label(mode, value)] = entry
    return out


def icnn_summary(rows: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    """The default design against the paper's, same run, same value version and horizon."""
    out = {}
    for value in ("random", "fitted"):
        for n in (5, 20):
            icnn = find(rows, mode, "hpipm", n, value=value, design="icnn")
            mlp = find(rows, mode, "hpipm", n, value=value)
            before = find(rows, mode, "hpipm", n, value=value, design="icnn, absolute rates")
            lagged = find(rows, mode, "hpipm", n, value=value, design="icnn, lagged")
            out[f"{value}_N{n}"] = {
                "median_ms": icnn["median_ms"],
                "over_mlp": icnn["median_ms"] / mlp["median_ms"],
                "over_absolute_rates": icnn["median_ms"] / before["median_ms"],
                "tracking_rms": icnn["tracking_rms"],
                "lagged_over_icnn": lagged["median_ms"] / icnn["median_ms"],
            }
    return out


def summary_of(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The summary of the JSON file: per mode, the ratios that the README quotes."""
    summary: dict[str, Any] = {}
    for mode in MODES:
        summary[mode] = mode_summary(rows, mode)
        if mode in VALUE_MODES:
            summary[mode]["fitted_value"] = fitted_summary(rows, mode)
        summary[mode]["input_damping"] = damping_summary(rows, mode)
        if mode in VALUE_MODES:
            summary[mode]["icnn_design"] = icnn_summary(rows, mode)
    return summary


def design_specs(designs: list[str]) -> list[dict[str, Any]]:
    """The rows of ``--designs``: each design in the value modes, both value versions, at N = 5 and 20."""
    unknown = sorted(set(designs) - set(DESIGNS))
    if unknown:
        raise ValueError(f"unknown design(s) {unknown}; allowed: {sorted(DESIGNS)}")
    return [{"mode": mode, "qp_solver": "hpipm", "n": n, "iterations": 1, "value": value, "design": design}
            for mode in VALUE_MODES for value in ("random", "fitted") for n in (5, 20) for design in designs]  # fmt: skip


def design_summary(rows: list[dict[str, Any]], designs: list[str]) -> dict[str, Any]:
    """Each design's median step against the first's, per mode, value version and horizon (same run)."""
    out: dict[str, Any] = {}
    for mode in VALUE_MODES:
        for value in ("random", "fitted"):
            for n in (5, 20):
                base = find(rows, mode, "hpipm", n, value=value, design=designs[0])
                out[f"{mode}/{value}_N{n}"] = {
                    d: find(rows, mode, "hpipm", n, value=value, design=d)["median_ms"] / base["median_ms"]
                    for d in designs[1:]
                } | {"median_ms": base["median_ms"]}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and no qpoases at N=40 (a smoke run)")
    parser.add_argument("--designs", nargs="+", default=None, help="time only these value designs (see DESIGNS)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="the JSON file written")
    args = parser.parse_args()
    if args.designs:
        return main_designs(args)
    # The machine is shared: every RTI row runs `rounds` closed loops of `steps` steps, the rounds interleaved over
    # all rows, so that every row sees the same load; its figures pool all its steps. qpOASES and ipopt (slow
    # baselines, 10x or more) run one round.
    rounds, steps = (1, 60) if args.quick else (3, 100)
    info = {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "loadavg_start": os.getloadavg(),
        "reference_call_us": machine_reference(),
        "casadi": ca.__version__,
    }
    print(HEADER)
    rows = run_rows(row_specs(args.quick), rounds, steps)
    for row in rows:
        print(format_row(row), flush=True)
    for mode in MODES:
        rows.append(ipopt_row(mode, 20, 60))
        print(format_row(rows[-1]), flush=True)
    summary = summary_of(rows)
    info["fitted_value"] = dict(_FIT_STATS)
    info["loadavg_end"] = os.getloadavg()
    print(json.dumps(summary, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": info, "rows": rows, "summary": summary}, indent=1))
    print(f"wrote {args.out}")


def main_designs(args: argparse.Namespace) -> None:
    """``--designs``: their rows alone, interleaved over 3 rounds, and their ratios to the first design."""
    rounds, steps = (1, 60) if args.quick else (3, 100)
    info = {"platform": platform.platform(), "cpu_count": os.cpu_count(), "loadavg_start": os.getloadavg(),
            "casadi": ca.__version__}  # fmt: skip
    print(HEADER)
    rows = run_rows(design_specs(args.designs), rounds, steps)
    for row in rows:
        print(format_row(row), flush=True)
    summary = design_summary(rows, args.designs)
    info["loadavg_end"] = os.getloadavg()
    print(json.dumps(summary, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": info, "designs": args.designs, "rows": rows, "summary": summary}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
