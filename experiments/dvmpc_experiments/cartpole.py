"""Cart-pole swing-up, the second robot: how many env steps DVMPC and SAC need to swing the pole up and hold it.

``python -m dvmpc_experiments cartpole`` (also part of ``all``); ``python -m dvmpc_experiments.cartpole`` adds the
options of this experiment alone (``--learners``, ``--env-kwargs``, ``--no-train``).

Learners, each built by ``sb3_dvmpc.zoo.build_model`` from the packaged RL Zoo configs, i.e. exactly as ``dvmpc-zoo
train`` builds them (the CartPole entries of ``zoo_configs/dvmpc.yml`` and ``zoo_configs/sac.yml``):

* ``dvmpc_dense``: DVMPC (TDMPC roll-outs, N = 40, icnn value with its envelope) on ``CartPole/SwingUp-v0``, 5 seeds,
  the config's budget (10k steps), a curve point every 1k steps;
* ``dmpc_sparse``: DVMPC (DMPC roll-outs) on ``CartPole/SwingUpSparse-v0``, 5 seeds, the config's budget (40k), a
  point every 2k steps;
* ``sac_dense``: SAC on the dense id, 3 seeds, ``min(10 x dvmpc_dense's budget, 200k)`` = 100k steps, a point every
  10k; ``sac_sparse`` (the same on the sparse id) is optional and not in the default set.

Every curve point (step 0, the untrained value, included) evaluates the current agent, deterministically, on the same
fixed starts for every learner: the env's hanging starts of ``reset(seed=s)``, ``s`` in ``1000 ... 1009``, at the
training env's settings. An episode succeeds when it runs its full 10 s on the rail and ``cos theta > 0.95`` during
its whole last 5 s (``cartpole_envs.success.held_upright``). A DVMPC point evaluates a copy of the policy (its own
MPC, same settings, no warm start shared with training). Yardsticks on the same starts: Expert and Naive MPC with the
dense entry's solver settings (N = 40). Every episode is scored on both rewards (dense and sparse return).

The table gives per learner the final success (pooled over seeds, and per seed), the mean returns, and per seed the
env steps and the training wall time (evaluations excluded) to first reach 80% and 100% success, with SAC's steps
over DVMPC's. Each (learner, seed) run is one process (one torch thread) and stores its result in the run store
``OUT/cartpole/runs/`` (:class:`~dvmpc_experiments.store.RunStore`, keyed by :func:`signature`; a partial record while it
runs); a stored result with the same settings is reused, so that an interrupted run resumes, runs of separate learners
merge, and a changed setting is a new run beside the old. It writes
``OUT/cartpole/cartpole.json`` and ``cartpole.md``, and PNGs beside them: the success curves, the sparse value surface
V(theta, theta_dot) at x = x_dot = 0, and theta(t) of one evaluation episode per controller.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml

from cartpole_envs.rewards import REWARD_FUNCTIONS
from cartpole_envs.success import held_upright
from dvmpc_experiments import plotting, sample_efficiency
from dvmpc_experiments.config import Config
from dvmpc_experiments.hintless import without_goal
from dvmpc_experiments.report import save_figure, significant, table, write
from dvmpc_experiments.runs import STEP_COST, schedule_seconds
from dvmpc_experiments.scheduler import Scheduler, Task
from dvmpc_experiments.scheduler import add_arguments as add_scheduler_arguments
from dvmpc_experiments.scheduler import from_args as scheduler_from_args
from dvmpc_experiments.store import RunStore, package_defaults
from sb3_dvmpc.evaluation import CurveCallback, mpc_policy, run_episode
from sb3_dvmpc.zoo import build_model, config_path

NAME = "cartpole"
RUNS: tuple[str, ...] = ()
"""The UGV runs this experiment needs: none (its own runs are stored in ``OUT/cartpole/runs/``)."""
DEFAULT_LEARNERS: tuple[str, ...] = ("dvmpc_dense", "dmpc_sparse", "sac_dense")


DENSE_ID = "cartpole_envs:CartPole/SwingUp-v0"
SPARSE_ID = "cartpole_envs:CartPole/SwingUpSparse-v0"
EVAL_SEEDS: tuple[int, ...] = tuple(range(1000, 1010))
"""Reset seeds of the evaluation starts: far from the training seeds (0 ...), the same for every learner."""
THRESHOLDS: tuple[float, ...] = (0.8, 1.0)
"""Success rates whose first crossing the table reports."""
SAC_CAP = 200_000
"""SAC's budget is 10x DVMPC's dense budget, at most this."""


@dataclass(frozen=True)
class LearnerSpec:
    """One learner, trained once per seed: the algorithm and its packaged zoo entry's env, the budget in env steps, the
    curve's spacing, the default number of seeds, and hyperparameters replacing the entry's (a variant's, see
    :func:`entry_hyperparams`)."""

    algo: str
    env_id: str
    budget: int
    every: int
    seeds: int
    overrides: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The spec as the report writes it (overrides only where there are any)."""
        out = asdict(self)
        return out if self.overrides else {k: v for k, v in out.items() if k != "overrides"}


def config_entry(algo: str, env_id: str) -> dict[str, Any]:
    """The packaged config's entry of an env id (``module:`` prefix allowed)."""
    entries = yaml.safe_load(Path(config_path(algo) or "").read_text())
    return entries[env_id.split(":")[-1]]


def config_budget(algo: str, env_id: str) -> int:
    """``n_timesteps`` of the packaged config entry."""
    return int(config_entry(algo, env_id)["n_timesteps"])


def entry_hyperparams(algo: str, env_id: str, overrides: dict[str, Any], env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The hyperparameters that replace the config entry's for a variant: ``overrides`` as they are, except that a
    ``policy_kwargs`` dict is merged into the entry's own (RL Zoo replaces an entry's ``policy_kwargs`` whole), and
    ``"goal_hint": false`` gives the policy the env's prediction model without ``value_input_goal``, and ``"model":
    {...}`` the env's model rebuilt with those keyword arguments (e.g. ``{"value_energy": true}``)."""
    out = dict(overrides)
    goal_hint, model_kwargs = out.pop("goal_hint", True), out.pop("model", None)
    if not goal_hint or model_kwargs:
        model = gym.make(env_id, **env_kwargs).unwrapped.prediction_model()
        if model_kwargs:
            model = type(model)(model.params, model.reward_type, **model_kwargs)
        model = model if goal_hint else without_goal(model)
        out["policy_kwargs"] = {**out.get("policy_kwargs", {}), "prediction_model": model}
    if "policy_kwargs" in out:
        given = config_entry(algo, env_id).get("policy_kwargs", "dict()")
        base = eval(given, {"dict": dict}) if isinstance(given, str) else dict(given)  # noqa: S307 (our own config)
        out["policy_kwargs"] = {**base, **out["policy_kwargs"]}
    return out


def add_variant(specs: dict[str, LearnerSpec], text: str) -> str:
    """Add a learner ``NAME`` from ``"NAME:BASE:JSON"``: learner ``BASE`` with the JSON's hyperparameters replacing its
    config entry's (``"budget"`` and ``"every"`` set the run's own; ``"policy_kwargs"`` is merged, see
    :func:`entry_hyperparams`). Returns the name."""
    name, base, raw = (text.split(":", 2) + ["", ""])[:3]
    if base not in specs or not name or name in specs:
        raise SystemExit(f"--variant {text!r}: NAME:BASE:JSON with a new NAME and BASE one of {sorted(specs)}")
    overrides = json.loads(raw or "{}")
    sizes = {k: overrides.pop(k) for k in ("budget", "every", "seeds") if k in overrides}
    specs[name] = replace(specs[base], **sizes, overrides=overrides)
    return name


def learner_specs(quick: bool) -> dict[str, LearnerSpec]:
    """Every learner's algorithm, env, budget, curve spacing and default seeds (``quick``: a smoke-test size)."""
    dense_budget = config_budget("dvmpc", DENSE_ID)
    sac_budget = min(10 * dense_budget, SAC_CAP)
    specs = {
        "dvmpc_dense": LearnerSpec("dvmpc", DENSE_ID, dense_budget, 1000, 5),
        "dmpc_sparse": LearnerSpec("dvmpc", SPARSE_ID, config_budget("dvmpc", SPARSE_ID), 2000, 5),
        "sac_dense": LearnerSpec("sac", DENSE_ID, sac_budget, 10_000, 3),
        "sac_sparse": LearnerSpec("sac", SPARSE_ID, sac_budget, 10_000, 3),
    }
    if quick:  # a few hundred steps, two curve points; SAC collects in chunks of train_freq = 8, so multiples of 8
        specs = {name: replace(spec, budget=320, every=160, seeds=1) if spec.algo == "sac" else
                 replace(spec, budget=400, every=200, seeds=1) for name, spec in specs.items()}  # fmt: skip
    return specs


# ---- evaluation ------------------------------------------------------------------------------------------------------


def episode_outcome(record: Any) -> dict[str, Any]:
    """Success and both returns of one episode (the env's reward is a function of the state after each step, plus the
    termination penalty, so either reward can be scored on any run)."""
    states = record.trace("state")
    penalty = float(record.trace("termination_penalty").sum())
    x, x_dot, theta, theta_dot = states.T
    returns = {
        f"{kind}_return": float(np.sum(REWARD_FUNCTIONS[kind](x, np.cos(theta), np.sin(theta), x_dot, theta_dot)) + penalty)
        for kind in ("dense", "sparse")
    }
    return {
        "success": held_upright(record.trace("theta"), record.length, record.terminated),
        "return": record.episode_return,
        **returns,
        "length": record.length,
        "terminated": record.terminated,
    }


def evaluate(agent: Any, env_id: str, env_kwargs: dict[str, Any], seeds: tuple[int, ...], trace: bool = False) -> dict:
    """Success rate and mean returns of ``agent`` on the evaluation starts; ``trace`` keeps theta(t) of the first."""
    env = gym.make(env_id, **env_kwargs)
    episodes, theta = [], None
    for seed in seeds:
        record = run_episode(agent, env, seed=seed, info_keys=("theta", "state", "termination_penalty"))
        episodes.append(episode_outcome(record))
        if theta is None:
            theta = record.trace("theta").tolist()
    env.close()
    out: dict[str, Any] = {"success": float(np.mean([e["success"] for e in episodes]))}
    for key in ("return", "dense_return", "sparse_return"):
        out[key] = float(np.mean([e[key] for e in episodes]))
    out["episodes"] = [{k: e[k] for k in ("success", "return", "length", "terminated")} for e in episodes]
    if trace:
        out["theta"] = theta
    return out


def eval_agent(model: Any) -> Any:
    """What a curve point evaluates: a copy of an MPC policy (its own solver and warm start), else the model."""
    policy = mpc_policy(model)
    return policy.clone() if policy is not None else model


def value_surface(policy: Any, n_theta: int = 37, n_rate: int = 21, rate_max: float = 10.0) -> dict[str, Any]:
    """``V`` over ``(theta, theta_dot)`` with the cart at rest at the centre (and zero force), to three significant
    digits: it is only plotted, and at full precision it would be most of a stored run."""
    theta = np.linspace(-math.pi, math.pi, n_theta)
    rate = np.linspace(-rate_max, rate_max, n_rate)
    tt, rr = np.meshgrid(theta, rate)  # (n_rate, n_theta)
    zeros = np.zeros_like(tt)
    obs = np.stack([zeros, np.cos(tt), np.sin(tt), zeros, rr, zeros, zeros], axis=-1)
    with th.no_grad():
        values = policy.predict_value(obs).cpu().numpy()
    return significant({"theta": theta, "theta_dot": rate, "V": values.tolist()})


# ---- one training run ------------------------------------------------------------------------------------------------


def run_store(runs_dir: Path) -> RunStore:
    """The store of this experiment's runs (and the DMC benchmark's), keyed by :func:`signature`."""
    return RunStore(runs_dir, key_field="signature")


def signature(learner: str, spec: LearnerSpec, env_kwargs: dict[str, Any], eval_seeds: tuple[int, ...]) -> dict:
    """What a stored run must match to be reused: the learner, its budget, curve, env and evaluation starts, the
    config entry it was built from (so that a changed config reruns it) and, for DVMPC, the prediction model it plans
    with and the package's defaults (so that a changed model or package default, such as the value input or the
    gate, reruns it too)."""
    entry = config_entry(spec.algo, spec.env_id)
    sig = {"learner": learner, "budget": spec.budget, "every": spec.every, "env_kwargs": env_kwargs,
           "eval_seeds": list(eval_seeds), "config_entry": entry}  # fmt: skip
    if spec.algo == "dvmpc":
        model = entry_hyperparams(spec.algo, spec.env_id, spec.overrides, env_kwargs).get(
            "policy_kwargs", {}).get("prediction_model") or gym.make(spec.env_id, **env_kwargs).unwrapped.prediction_model()
        sig["prediction_model"] = repr(model)
        sig["defaults"] = package_defaults()
    return {**sig, "overrides": spec.overrides} if spec.overrides else sig


def train_seed(learner: str, spec: LearnerSpec, seed: int, env_kwargs: dict[str, Any], runs_dir: str,
               eval_seeds: tuple[int, ...]) -> dict:  # fmt: skip
    """Train one seed with a success curve on the starts of ``eval_seeds``, store the result in ``runs_dir`` and return
    it."""
    th.set_num_threads(1)  # one process per seed on a shared machine
    sig = signature(learner, spec, env_kwargs, eval_seeds)
    store = run_store(Path(runs_dir))
    with tempfile.TemporaryDirectory() as log_folder:  # RL Zoo's monitor files and config copy: not results
        hyperparams = entry_hyperparams(spec.algo, spec.env_id, spec.overrides, env_kwargs)
        model = build_model(spec.algo, spec.env_id, log_folder, seed=seed, env_kwargs=env_kwargs or None,
                            hyperparams=hyperparams or None)  # fmt: skip
        policy = mpc_policy(model)
        untrained = value_surface(policy) if policy is not None else None

        def point(m: Any) -> dict[str, Any]:
            entry = evaluate(eval_agent(m), spec.env_id, env_kwargs, eval_seeds, trace=True)
            done = [{k: v for k, v in p.items() if k != "theta"} for p in curve.points]
            store.put(learner, sig, seed, {"seed": seed, "complete": False,
                                           "curve": [*done, {"steps": m.num_timesteps, **entry}]}, partial=True)  # fmt: skip
            return entry

        curve = CurveCallback(spec.every, point, at_start=True, timed=True)
        t0 = time.perf_counter()
        model.learn(spec.budget, callback=curve)
        wall = time.perf_counter() - t0
        if curve.points[-1]["steps"] != model.num_timesteps:  # the budget is not a multiple of the spacing
            curve.points.append({"steps": model.num_timesteps, **point(model), "train_s": wall - curve.eval_time})
    result = finish_run(sig, seed, model, curve, wall, untrained)
    store.put(learner, sig, seed, result)  # and the partial record goes
    return result


def finish_run(sig: dict, seed: int, model: Any, curve: CurveCallback, wall: float, untrained: dict | None) -> dict:
    """A run's stored result: the curve (theta(t) kept for the last point only, to three significant digits, for its
    plot), times, and the value surfaces."""
    final_theta = significant(curve.points[-1].get("theta"))
    points = [{k: v for k, v in p.items() if k != "theta"} for p in curve.points]
    policy = mpc_policy(model)
    result: dict[str, Any] = {
        "signature": sig,
        "seed": seed,
        "complete": True,
        "env_steps": int(model.num_timesteps),
        "train_wall_s": wall - curve.eval_time,
        "eval_wall_s": curve.eval_time,
        "curve": points,
        "final": points[-1],
        "final_theta": final_theta,
    }
    if policy is not None:
        result["value_surface"] = {"untrained": untrained, "final": value_surface(policy)}
        result["train_mpc_failures"] = int(policy.solver.n_failures)
        if policy.model_parameters.numel():  # the identified model parameters, and how the fits ended
            result["model_parameters"] = policy.model_parameters.cpu().numpy().tolist()
            result["identification_counts"] = dict(model.identification_counts)
    gate = getattr(model, "gate", None)
    if gate is not None:  # the gated actor's decisions, and the env steps its evaluations took
        result["gate"] = {"env_steps": gate.env_steps, "decisions": [vars(d) for d in gate.history]}
    return result


def yardsticks(env_kwargs: dict[str, Any], eval_seeds: tuple[int, ...], runs_dir: str) -> dict[str, Any]:
    """Expert and Naive MPC on the evaluation starts, with the dense entry's solver settings (an untrained model's
    policy in another mode: the same horizon, QP solver, SQP iterations and warm start)."""
    th.set_num_threads(1)
    with tempfile.TemporaryDirectory() as log_folder:
        model = build_model("dvmpc", DENSE_ID, log_folder, seed=0, env_kwargs=env_kwargs or None)
    out = {}
    for mode in ("expert", "naive"):
        t0 = time.perf_counter()
        out[mode] = evaluate(model.policy.clone(mode), DENSE_ID, env_kwargs, eval_seeds, trace=True)
        out[mode]["eval_wall_s"] = time.perf_counter() - t0
    out["solver"] = {k: model.policy._get_constructor_parameters().get(k) for k in ("horizon", "qp_solver", "sqp_iterations")}
    sig = yard_signature(env_kwargs, eval_seeds)
    run_store(Path(runs_dir)).put(YARDSTICKS, sig, None, out)
    return {**out, "signature": sig}


# ---- summary ---------------------------------------------------------------------------------------------------------


def first_reach(curve: list[dict[str, Any]], threshold: float, key: str, score: str = "success") -> float | None:
    """``key`` (steps or train_s) of the first curve point whose ``score`` is >= threshold (``None``: never)."""
    steps, seconds = [p["steps"] for p in curve], [p.get("train_s") for p in curve]
    hit = sample_efficiency.first_reach(steps, seconds, [p[score] for p in curve], threshold - 1e-9)  # type: ignore[arg-type]
    return None if hit is None else hit[key]


def summarise(spec: LearnerSpec, runs: list[dict[str, Any]], expert_return: float | None) -> dict[str, Any]:
    """Final success pooled and per seed, mean returns, and per seed the first crossings of each threshold and of
    Expert MPC's dense return (a target that the untrained DVMPC does not meet, unlike the success rates)."""
    finals = [r["curve"][-1] for r in runs]
    pooled = [e["success"] for f in finals for e in f["episodes"]]
    out: dict[str, Any] = {
        "seeds": [r["seed"] for r in runs],
        "complete": [r.get("complete", False) for r in runs],
        "budget": spec.budget,
        "final_steps": [f["steps"] for f in finals],
        "final_success": float(np.mean(pooled)) if pooled else float("nan"),
        "final_success_per_seed": [f["success"] for f in finals],
        "mean_return": float(np.mean([f["return"] for f in finals])),
        "mean_dense_return": float(np.mean([f["dense_return"] for f in finals])),
        "mean_sparse_return": float(np.mean([f["sparse_return"] for f in finals])),
        "untrained_success": float(np.mean([r["curve"][0]["success"] for r in runs])),
        "train_wall_s": [r.get("train_wall_s") for r in runs],
    }
    for thr in THRESHOLDS:
        pct = int(round(100 * thr))
        out[f"steps_to_{pct}"] = [first_reach(r["curve"], thr, "steps") for r in runs]
        out[f"train_s_to_{pct}"] = [first_reach(r["curve"], thr, "train_s") for r in runs]
    if expert_return is not None:
        out["expert_dense_return"] = expert_return
        out["steps_to_expert_return"] = [first_reach(r["curve"], expert_return, "steps", "dense_return") for r in runs]
    return out


def step_ratio(sac: dict[str, Any] | None, dvmpc: dict[str, Any] | None, target: str) -> dict[str, Any] | None:
    """SAC's mean steps to a target (``"80"``, ``"100"`` % success, ``"expert_return"``) over DVMPC's, when every
    seed of both reached it (no ratio, but a note, when DVMPC needed no training at all: it is there at step 0)."""
    if sac is None or dvmpc is None or f"steps_to_{target}" not in sac:
        return None
    s, d = sac[f"steps_to_{target}"], dvmpc[f"steps_to_{target}"]
    if not s or not d or None in s or None in d:
        return {"sac_steps": s, "dvmpc_steps": d, "ratio": None, "note": "not reached by every seed of both"}
    sm, dm = float(np.mean(s)), float(np.mean(d))
    if dm == 0:
        return {"sac_steps": s, "dvmpc_steps": d, "ratio": None, "note": "DVMPC is there at step 0: infinite"}
    return {"sac_steps": s, "dvmpc_steps": d, "ratio": sm / dm}


def _fmt_reach(values: list[Any], budget: int, unit: str = "") -> str:
    return ", ".join(f"> {budget:,}" if v is None else f"{v:,.0f}{unit}" for v in values)


def markdown(summary: dict[str, Any]) -> str:
    """The tables: per learner the final success and returns, per seed the first crossings, the yardsticks, the ratios."""
    learners, yard, ratios = summary["learners"], summary["yardsticks"], summary["ratios"]
    intro = (f"Cart-pole swing-up: success = the full 10 s on the rails and cos theta > 0.95 over the last 5 s, on "
             f"{len(summary['config']['eval_seeds'])} fixed hanging starts.")  # fmt: skip
    header = ["learner", "seeds", "budget", "final success (pooled)", "per seed", "return", "dense return",
              "sparse return", "untrained success"]  # fmt: skip
    rows = [[name, len(s["seeds"]), f"{s['budget']:,}" + ("" if all(s["complete"]) else "*"), f"{s['final_success']:.0%}",
             " ".join(f"{v:.1f}" for v in s["final_success_per_seed"]), f"{s['mean_return']:.1f}",
             f"{s['mean_dense_return']:.1f}", f"{s['mean_sparse_return']:.1f}", f"{s['untrained_success']:.0%}"]
            for name, s in learners.items()]  # fmt: skip
    reach_header = ["learner", *(f"env steps to {round(100 * t)}%" for t in THRESHOLDS), "env steps to Expert's dense return"]
    reach_rows = [[name, *(_fmt_reach(s[f"steps_to_{round(100 * t)}"], s["budget"]) for t in THRESHOLDS),
                   _fmt_reach(s.get("steps_to_expert_return", []), s["budget"])] for name, s in learners.items()]  # fmt: skip
    parts = [intro, "", table(header, rows), "", "Per seed:", "", table(reach_header, reach_rows)]
    if yard:
        parts += ["", table(["yardstick", "N", "success", "dense return", "sparse return"],
                            [[m, yard["solver"]["horizon"], f"{yard[m]['success']:.0%}", f"{yard[m]['dense_return']:.1f}",
                              f"{yard[m]['sparse_return']:.1f}"] for m in ("expert", "naive")])]  # fmt: skip
    ratio_lines = []
    for key, r in ratios.items():
        if r is not None:
            ratio = r.get("note", "n/a") if r["ratio"] is None else f"{r['ratio']:.1f}x"
            ratio_lines.append(f"- {key}: SAC / DVMPC env steps = {ratio} (SAC {r['sac_steps']}, DVMPC {r['dvmpc_steps']})")
    parts += ["", *ratio_lines] if ratio_lines else []
    if any(not all(s["complete"]) for s in learners.values()):
        parts += ["", "\\* some runs are partial: their last curve point stands for the final one"]
    return "\n".join(parts)


def headline_rows(summary: dict[str, Any]) -> list[list[str]]:
    """One row per learner for the summary of ``all``: its final success, untrained success and steps to 80%."""
    rows = []
    for name, s in summary["learners"].items():
        hits = [v for v in s["steps_to_80"] if v is not None]
        to_80 = f"{np.median(hits):,.0f} ({len(hits)}/{len(s['seeds'])} seeds)" if hits else f"not within {s['budget']:,}"
        rows.append([name, f"{s['final_success']:.0%}", f"{s['untrained_success']:.0%}", to_80, f"{s['budget']:,}"])
    return rows


HEADLINE_HEADER = ["cart-pole learner", "final success (pooled)", "untrained success", "env steps to 80% (median)",
                   "budget"]  # fmt: skip


# ---- figures ---------------------------------------------------------------------------------------------------------


def plot_curves(all_runs: dict[str, list[dict[str, Any]]], folder: Path) -> None:
    plt = plotting.pyplot()

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (name, runs) in enumerate(all_runs.items()):
        color = f"C{i}"
        for r in runs:
            ax.plot([p["steps"] for p in r["curve"]], [p["success"] for p in r["curve"]], color=color, alpha=0.3, lw=0.8)
        n = min(len(r["curve"]) for r in runs)
        mean = np.mean([[p["success"] for p in r["curve"][:n]] for r in runs], axis=0)
        ax.plot([p["steps"] for p in runs[0]["curve"][:n]], mean, color=color, lw=2, marker="o", ms=3, label=name)
    ax.set_xscale("symlog", linthresh=1000)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (10 hanging starts)")
    ax.set_ylim(-0.05, 1.05)
    ax.axhline(0.8, color="gray", ls=":", lw=1)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, folder / "success_curves.png", 120)
    plt.close(fig)


def plot_value_surface(run: dict[str, Any], name: str, folder: Path) -> None:
    plt = plotting.pyplot()

    surfaces = run["value_surface"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, (label, s) in zip(axes, [("untrained", surfaces["untrained"]), ("final", surfaces["final"])], strict=True):
        image = ax.contourf(s["theta"], s["theta_dot"], np.array(s["V"]), levels=30, cmap="viridis")
        fig.colorbar(image, ax=ax, label="V")
        ax.set_xlabel("theta (rad, 0 upright)")
        ax.set_ylabel("theta_dot (rad/s)")
        ax.set_title(f"{name} seed {run['seed']}: {label} V at x = x_dot = 0")
    fig.tight_layout()
    save_figure(fig, folder / f"value_surface_{name}.png", 120)
    plt.close(fig)


def plot_traces(traces: dict[str, list[float]], folder: Path) -> None:
    plt = plotting.pyplot()

    fig, ax = plt.subplots(figsize=(8, 4))
    for name, theta in traces.items():
        t = 0.05 * np.arange(1, len(theta) + 1)
        ax.plot(t, np.cos(theta), label=name, lw=1.2)
    ax.axhline(0.95, color="gray", ls=":", lw=1)
    ax.axvspan(5, 10, color="gray", alpha=0.1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("cos theta (1 upright)")
    ax.set_title(f"evaluation start reset(seed={EVAL_SEEDS[0]}), final agents of seed 0")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, folder / "theta_traces.png", 120)
    plt.close(fig)


def plot_all(all_runs: dict[str, list[dict[str, Any]]], yard: dict[str, Any] | None, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    plot_curves(all_runs, folder)
    for name, runs in all_runs.items():
        if runs and "value_surface" in runs[0]:
            plot_value_surface(runs[0], name, folder)
    traces = {m: yard[m]["theta"] for m in ("expert", "naive")} if yard else {}
    traces |= {name: runs[0]["final_theta"] for name, runs in all_runs.items() if runs[0].get("final_theta")}
    plot_traces(traces, folder)


# ---- main ------------------------------------------------------------------------------------------------------------


YARDSTICKS = "yardsticks"
"""The yardsticks' run name in the store (one record, no seed)."""
Pending = tuple[dict[str, dict[int, dict]], dict[tuple[str, int], Task], Task | None]
"""What :func:`pending` returns: the stored results, the missing seeds' tasks, the yardsticks' task."""


def yard_signature(env_kwargs: dict[str, Any], eval_seeds: tuple[int, ...]) -> dict[str, Any]:
    """What the stored yardsticks depend on."""
    return {"env_kwargs": env_kwargs, "eval_seeds": list(eval_seeds)}


def pending(specs: dict[str, LearnerSpec], learners: list[str], eval_seeds: tuple[int, ...], runs_dir: Path,
            env_kwargs: dict[str, Any], no_train: bool = False) -> Pending:  # fmt: skip
    """The stored results of every (learner, seed) as ``learner -> seed -> result`` (``no_train``: partial ones too),
    and the calls that make the missing ones: a :class:`~dvmpc_experiments.scheduler.Task` of :func:`train_seed` per
    missing seed, costed by its env steps as the UGV's runs are (``runs.STEP_COST``), and of :func:`yardsticks` if
    they are not stored (``None`` otherwise, and with ``no_train``)."""
    store = run_store(runs_dir)
    results: dict[str, dict[int, dict]] = {name: {} for name in learners}
    tasks: dict[tuple[str, int], Task] = {}
    for name in learners:
        sig = signature(name, specs[name], env_kwargs, eval_seeds)
        for seed in range(specs[name].seeds):
            done = store.get(name, sig, seed)
            if done is None and no_train:
                done = store.get(name, sig, seed, partial=True)
            if done is not None:
                results[name][seed] = done
            elif not no_train:
                cost = specs[name].budget * STEP_COST[specs[name].algo]
                tasks[(name, seed)] = Task(cost, train_seed, (name, specs[name], seed, env_kwargs, str(runs_dir), eval_seeds))
    yard = store.get(YARDSTICKS, yard_signature(env_kwargs, eval_seeds))
    yard_task = None if (yard is not None or no_train) else Task(0.0, yardsticks, (env_kwargs, eval_seeds, str(runs_dir)))
    return results, tasks, yard_task


def run_learners(specs: dict[str, LearnerSpec], learners: list[str], eval_seeds: tuple[int, ...], runs_dir: Path,
                 env_kwargs: dict[str, Any], scheduler: Scheduler, no_train: bool = False) -> tuple[dict, dict | None]:
    """Every (learner, seed) not stored yet, and the yardsticks, on the scheduler, the longest first (SAC); ``no_train``:
    only the stored runs, partial ones included."""
    results, tasks, yard_task = pending(specs, learners, eval_seeds, runs_dir, env_kwargs, no_train)
    with scheduler as pool:
        made = pool.run([*tasks.values(), *([yard_task] if yard_task else [])])
    for (name, seed), result in zip(tasks, made, strict=False):
        results[name][seed] = result
        print(f"  cartpole {name} seed {seed}: final success {result['final']['success']:.0%}", flush=True)
    yard = made[-1] if yard_task else run_store(runs_dir).get(YARDSTICKS, yard_signature(env_kwargs, eval_seeds))
    return {name: [r[s] for s in sorted(r)] for name, r in results.items() if r}, yard


def experiment_specs(quick: bool = False, seeds: int | None = None, learners: list[str] | None = None,
                     variants: list[str] | None = None) -> tuple[dict[str, LearnerSpec], list[str], tuple[int, ...]]:
    """The learners' specs, the learners to run and the evaluation starts' seeds, as :func:`experiment` takes them."""
    learners = list(DEFAULT_LEARNERS) if learners is None else learners
    specs = learner_specs(quick)
    learners = [*learners, *(add_variant(specs, v) for v in variants or [])]
    specs = {name: replace(spec, seeds=seeds or spec.seeds) for name, spec in specs.items()}
    return specs, learners, EVAL_SEEDS[:2] if quick else EVAL_SEEDS


def tasks(out: Path, cfg: Config) -> list[Task]:
    """The calls :func:`run` would make to train its missing runs and yardsticks (their results are stored, and
    :func:`run` then reuses them): ``python -m dvmpc_experiments all`` schedules them in one batch with the UGV's."""
    specs, learners, eval_seeds = experiment_specs(cfg.quick, cfg.seeds)
    runs_dir = out / NAME / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    _, missing, yard_task = pending(specs, learners, eval_seeds, runs_dir, {})
    return [*missing.values(), *([yard_task] if yard_task else [])]


def experiment(out: Path, quick: bool = False, seeds: int | None = None, scheduler: Scheduler | None = None,
               learners: list[str] | None = None, env_kwargs: dict[str, Any] | None = None,
               no_train: bool = False, variants: list[str] | None = None) -> dict[str, Any]:  # fmt: skip
    """Train (or reuse) the learners' runs, then write ``OUT/cartpole/cartpole.json``, ``cartpole.md`` and the PNGs.

    :param out: the experiments' output folder
    :param quick: a smoke test: one seed, a few hundred steps, 2 evaluation starts
    :param seeds: seeds of every learner (default: 5 DVMPC, 3 SAC)
    :param scheduler: where the runs go (default: :class:`~dvmpc_experiments.scheduler.Scheduler`'s, local processes)
    :param learners: keys of :func:`learner_specs` (default: all but ``sac_sparse``; ``[]`` with ``variants``: only
        those)
    :param env_kwargs: arguments of every training and evaluation env (e.g. ``force_time_constant``)
    :param no_train: only the stored runs
    :param variants: extra learners, ``"NAME:BASE:JSON"`` (see :func:`add_variant`), trained besides ``learners``
    """
    env_kwargs = env_kwargs or {}
    scheduler = scheduler if scheduler is not None else Scheduler()
    specs, learners, eval_seeds = experiment_specs(quick, seeds, learners, variants)
    folder = out / NAME
    runs_dir = folder / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    all_runs, yard = run_learners(specs, learners, eval_seeds, runs_dir, env_kwargs, scheduler, no_train)
    expert_return = yard["expert"]["dense_return"] if yard else None
    summaries = {name: summarise(specs[name], runs, expert_return) for name, runs in all_runs.items()}
    ratios = {f"{kind} to {target}": step_ratio(summaries.get(f"sac_{kind}"), summaries.get(dv), target)
              for kind, dv in (("dense", "dvmpc_dense"), ("sparse", "dmpc_sparse"))
              for target in [f"{round(100 * t)}" for t in THRESHOLDS] + ["expert_return"]}  # fmt: skip
    config = {"eval_seeds": list(eval_seeds), "env_kwargs": env_kwargs, "learners": {n: specs[n].as_dict() for n in all_runs},
              "thresholds": list(THRESHOLDS), "quick": quick}  # fmt: skip
    # The per-seed records (curves, value surfaces) stay in their own files; the JSON names them rather than copy them.
    store = run_store(runs_dir)
    run_names = {name: [_stored_path(store, name, r).relative_to(folder).as_posix() for r in runs]
                 for name, runs in all_runs.items()}  # fmt: skip
    summary = {"config": config, "learners": summaries, "ratios": ratios, "yardsticks": yard, "runs": run_names,
               "training_runs": run_cost(all_runs, scheduler.workers)}  # fmt: skip
    write(out, NAME, summary, markdown(summary))
    if all_runs:
        plot_all(all_runs, yard, folder)
    return summary


def _stored_path(store: RunStore, name: str, record: dict[str, Any]) -> Path:
    """The file a run's record was read from (its complete record, else its partial one)."""
    sig, seed = record["signature"], record["seed"]
    path = store.locate(name, sig, seed) or store.locate(name, sig, seed, partial=True)
    if path is None:
        raise FileNotFoundError(f"run {name!r} seed {seed} is not in the store {store.root}")
    return path


def run_cost(all_runs: dict[str, list[dict[str, Any]]], workers: int) -> dict[str, float]:
    """What the stored runs cost when trained (training and curve evaluations), as :func:`runs.schedule_seconds`."""
    records = {name: [{"train_s": r.get("train_wall_s") or 0.0, "eval_s": r.get("eval_wall_s") or 0.0} for r in runs]
               for name, runs in all_runs.items()}  # fmt: skip
    return schedule_seconds(records, workers)


def run(out: Path, cfg: Config) -> dict[str, Any]:
    """The experiment as ``python -m dvmpc_experiments cartpole`` runs it: the default learners, ``cfg``'s seeds,
    quick mode and scheduler."""
    return experiment(out, cfg.quick, cfg.seeds, cfg.scheduler())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dvmpc_experiments.cartpole", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--learners", nargs="*", default=list(DEFAULT_LEARNERS),
                        choices=["dvmpc_dense", "dmpc_sparse", "sac_dense", "sac_sparse"])  # fmt: skip
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:BASE:JSON",
                        help='an extra learner: BASE with hyperparameters replaced, e.g. '
                             '\'dmpc_sparse_n10:dmpc_sparse:{"policy_kwargs": {"horizon": 10}}\'')  # fmt: skip
    parser.add_argument("--seeds", type=int, default=None, help="seeds per learner (default: 5 DVMPC, 3 SAC)")
    parser.add_argument("--quick", action="store_true", help="smoke test: 1 seed, a few hundred steps, 2 starts")
    parser.add_argument("--no-train", action="store_true", help="only the stored runs (partial ones included)")
    add_scheduler_arguments(parser)
    parser.add_argument("--env-kwargs", default="{}", help="JSON env arguments, e.g. '{\"force_time_constant\": 0.1}'")
    parser.add_argument("--out", type=Path, default=Path("experiments_out"), help="output folder (OUT/cartpole/ is written)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    summary = experiment(args.out, args.quick, args.seeds, scheduler_from_args(args), args.learners,
                         json.loads(args.env_kwargs), args.no_train, args.variant)  # fmt: skip
    print(markdown(summary))
    print(f"\n{time.perf_counter() - t0:.0f} s on {args.workers} workers (stored runs reused)")


if __name__ == "__main__":
    main()
