"""DeepMind Control's MuJoCo cart-pole (dmc_envs): DVMPC against TD-MPC's published curves, in DMC steps.

Two parts, written to ``benchmarks/results/dmc_cartpole.json`` (and ``.md``, and the learning curves' ``.png``);
every return is DMC's own (the sum of ``info["dmc_reward"]``, at most 1000 per episode of 1000 DMC steps), whatever
the training reward's shift:

* **untrained**: Naive, Expert, and the untrained TDMPC and DMPC (the zoo entries' value before any data) at
  N = 10, 20, 40 on both tasks, 5 fixed episodes (``reset(seed=s)``, ``s`` in ``EVAL_SEEDS``). The sparse reward cannot
  be a cost, so Naive and TDMPC on ``swingup_sparse`` plan with DMC's dense reward; DMPC and Expert use no reward.
* **learning**: DVMPC built from the zoo entries (``zoo_configs/dvmpc.yml``, as ``dvmpc-zoo train`` builds them),
  ``--steps`` DMC steps (action repeat counted, as TD-MPC counts them) per seed, the DMC return of the same 5 fixed
  episodes every ``--every`` DMC steps and at the start. One process per (task, seed) on ``--workers`` processes; each
  run is stored in the run store ``--runs`` (``<task>_seed<k>.<digest>.json.gz``, a partial record while it runs;
  :class:`~dvmpc_experiments.store.RunStore`) and a stored run with the same settings is reused. The table puts
  TD-MPC's per-seed range beside (:data:`TDMPC_PUBLISHED`).
* **sac** (``learning --algo sac``): SAC from its zoo entry (``zoo_configs/sac.yml``), the same budget, curve and
  episodes, 3 seeds by default: the same-run model-free baseline (named ``sac_<task>`` in ``--runs``).

Examples::

    python benchmarks/dmc_cartpole.py untrained                           # the untrained table
    python benchmarks/dmc_cartpole.py learning --tasks swingup_sparse     # train 5 seeds of 100k DMC steps, tabulate
    python benchmarks/dmc_cartpole.py learning --no-train                 # tabulate the stored runs (partial ones too)
    python benchmarks/dmc_cartpole.py learning --algo sac                 # SAC's 3 seeds, tabulated beside DVMPC's
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from dmc_envs.prediction import DMCCartPolePredictionModel
from dvmpc_experiments import plotting, scheduler
from dvmpc_experiments.cartpole import config_entry, entry_hyperparams, eval_agent, run_store
from dvmpc_experiments.report import jsonable, save_figure, table
from dvmpc_experiments.store import package_defaults
from sb3_dvmpc.evaluation import CurveCallback, run_episode
from sb3_dvmpc.zoo import build_model

RESULTS = Path(__file__).resolve().parent / "results"
ENV_IDS: dict[str, str] = {"swingup": "dmc_envs:DMC/CartPoleSwingUp-v0",
                           "swingup_sparse": "dmc_envs:DMC/CartPoleSwingUpSparse-v0"}
HORIZONS: tuple[int, ...] = (10, 20, 40)
MODES: tuple[str, ...] = ("naive", "expert", "tdmpc", "dmpc")
EVAL_SEEDS: tuple[int, ...] = tuple(range(1000, 1005))
"""Reset seeds of the 5 evaluation episodes, far from the training seeds (0 ...)."""
ACTION_REPEAT = 5
"""The env's default: DMC steps per env step."""
TDMPC_PUBLISHED: dict[str, dict[int, tuple[float, float]]] = {
    "swingup": {60_000: (786, 860), 80_000: (849, 861), 100_000: (852, 868), 500_000: (867, 882)},
    "swingup_sparse": {60_000: (158, 732), 80_000: (681, 769), 100_000: (749, 788), 500_000: (844, 848)},
}
"""TD-MPC's returns, lowest and highest of 5 seeds, at DMC steps (action repeat counted): Hansen, Wang, Su, "Temporal
Difference Learning for Model Predictive Control", ICML 2022, the repository's ``results/*.csv``
(``cartpole-swingup``, ``cartpole-swingup-sparse``)."""
TDMPC_CITATION = "Hansen, Wang, Su, ICML 2022 (TD-MPC), repository results/*.csv, 5 seeds"


def dmc_returns(agent: Any, env_id: str, seeds: tuple[int, ...] = EVAL_SEEDS) -> list[float]:
    """DMC's return of ``agent`` on one episode per reset seed."""
    env = gym.make(env_id)
    out = [float(run_episode(agent, env, seed=s, info_keys=("dmc_reward",)).trace("dmc_reward").sum()) for s in seeds]
    env.close()
    return out


# ---- untrained -------------------------------------------------------------------------------------------------------


def untrained_cell(job: tuple[str, int]) -> dict[str, list[float]]:
    """DMC returns of every mode at one task and horizon, from the task's zoo entry (the dense model's reward for the
    modes that need one on the sparse task)."""
    th.set_num_threads(1)
    task, horizon = job
    dense_model = DMCCartPolePredictionModel("dense")
    out = {}
    with tempfile.TemporaryDirectory() as logs:
        for mode in MODES:
            kwargs: dict[str, Any] = {"horizon": horizon, "mode": mode}
            if mode in ("naive", "tdmpc"):
                kwargs["prediction_model"] = dense_model
            hyper = entry_hyperparams("dvmpc", ENV_IDS[task], {"policy_kwargs": kwargs}, {})
            model = build_model("dvmpc", ENV_IDS[task], logs, seed=0, hyperparams=hyper)
            out[mode] = dmc_returns(model.policy, ENV_IDS[task])
    return out


def untrained(tasks: list[str], pool: scheduler.Scheduler) -> dict[str, dict[str, dict[str, list[float]]]]:
    jobs = [(task, n) for task in tasks for n in HORIZONS]
    with pool:
        cells = pool.map(untrained_cell, [(job,) for job in jobs])
    out: dict[str, dict[str, Any]] = {task: {} for task in tasks}
    for (task, n), cell in zip(jobs, cells, strict=True):
        out[task][str(n)] = cell
    return out


# ---- learning --------------------------------------------------------------------------------------------------------


def hyperparams(task: str, variant: dict[str, Any], algo: str = "dvmpc") -> dict[str, Any]:
    """The zoo entry's hyperparameters with a variant's: ``"policy_kwargs"`` merged into the entry's, ``"model"`` the
    keyword arguments of the task's prediction model (e.g. ``{"value_energy": true}``), any other key a DVMPC
    argument (e.g. ``{"gate_every": 0}``); for SAC, the variant's keys replace the entry's (``policy_kwargs`` merged)."""
    if algo != "dvmpc":
        return entry_hyperparams(algo, ENV_IDS[task], variant, {})
    kwargs = dict(variant.get("policy_kwargs", {}))
    if variant.get("model"):
        reward = "sparse" if task == "swingup_sparse" else "dense"
        kwargs["prediction_model"] = DMCCartPolePredictionModel(reward, **variant["model"])
    algo = {k: v for k, v in variant.items() if k not in ("policy_kwargs", "model")}
    return entry_hyperparams("dvmpc", ENV_IDS[task], {**algo, "policy_kwargs": kwargs}, {})


def signature(task: str, steps: int, every: int, variant: dict[str, Any] | None = None, algo: str = "dvmpc") -> dict:
    """What a stored run must match to be reused: the zoo entry, the variant's changes to it and the package's defaults,
    so that a changed entry or default reruns it (for SAC, its zoo entry and the variant)."""
    if algo != "dvmpc":
        sig = {"algo": algo, "task": task, "dmc_steps": steps, "every": every, "eval_seeds": list(EVAL_SEEDS),
               "config_entry": config_entry(algo, ENV_IDS[task])}  # fmt: skip
        return {**sig, "variant": variant} if variant else sig
    entry = hyperparams(task, variant or {})
    sig = {"task": task, "dmc_steps": steps, "every": every, "eval_seeds": list(EVAL_SEEDS), "policy_kwargs": repr(entry),
           "config_entry": config_entry(algo, ENV_IDS[task]), "defaults": jsonable(package_defaults())}  # fmt: skip
    return {**sig, "variant": variant} if variant else sig


def run_name(task: str, algo: str = "dvmpc") -> str:
    """A learning run's name in the store: the task, prefixed by the algorithm unless DVMPC."""
    return task if algo == "dvmpc" else f"{algo}_{task}"


def train_seed(task: str, seed: int, steps: int, every: int, runs: str, variant: dict[str, Any] | None = None,
               algo: str = "dvmpc") -> dict:  # fmt: skip
    """Train one seed of ``algo`` from its zoo entry (and a variant's changes) with a DMC-return curve; store it in
    ``runs`` and return it."""
    th.set_num_threads(1)
    sig, store, name = signature(task, steps, every, variant, algo), run_store(Path(runs)), run_name(task, algo)

    def point(m: Any) -> dict[str, Any]:
        returns = dmc_returns(eval_agent(m), ENV_IDS[task])
        done = [*curve.points, {"steps": m.num_timesteps, "returns": returns}]
        store.put(name, sig, seed, {"seed": seed, "complete": False, "curve": _in_dmc_steps(done)}, partial=True)
        return {"returns": returns}

    with tempfile.TemporaryDirectory() as logs:
        model = build_model(algo, ENV_IDS[task], logs, seed=seed, hyperparams=hyperparams(task, variant or {}, algo) or None)
        curve = CurveCallback(every // ACTION_REPEAT, point, at_start=True, timed=True)
        t0 = time.perf_counter()
        model.learn(steps // ACTION_REPEAT, callback=curve)
        wall = time.perf_counter() - t0
    result = {"signature": sig, "seed": seed, "complete": True, "curve": _in_dmc_steps(curve.points),
              "train_wall_s": wall - curve.eval_time, "eval_wall_s": curve.eval_time}  # fmt: skip
    store.put(name, sig, seed, result)  # and the partial record goes
    return result


def _in_dmc_steps(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{**p, "dmc_steps": p["steps"] * ACTION_REPEAT} for p in points]


def learning(tasks: list[str], seeds: int, steps: int, every: int, runs: Path, pool: scheduler.Scheduler,
             no_train: bool, variant: dict[str, Any] | None = None, algo: str = "dvmpc") -> dict:  # fmt: skip
    """Every (task, seed) of ``algo`` not stored yet on the scheduler, then each task's runs (``no_train``:
    stored only, partial ones included); ``variant`` changes the zoo entries (see :func:`hyperparams`)."""
    runs.mkdir(parents=True, exist_ok=True)
    store = run_store(runs)
    results: dict[str, dict[int, dict]] = {task: {} for task in tasks}
    with pool:
        futures = {}
        for task in tasks:
            sig = signature(task, steps, every, variant, algo)
            for seed in range(seeds):
                done = store.get(run_name(task, algo), sig, seed)
                done = done or (store.get(run_name(task, algo), sig, seed, partial=True) if no_train else None)
                if done is not None:
                    results[task][seed] = done
                elif not no_train:
                    futures[(task, seed)] = pool.submit(train_seed, task, seed, steps, every, str(runs), variant, algo)
        for (task, seed), future in futures.items():
            results[task][seed] = future.result()
            print(f"  {task} seed {seed}: {results[task][seed]['curve'][-1]['returns']}", flush=True)
    return {task: summarise(task, [r[s] for s in sorted(r)]) for task, r in results.items() if r}


def summarise(task: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per curve point the seeds' mean returns; per seed the worst fall below its running best after 25k DMC steps."""
    n = min(len(r["curve"]) for r in runs)
    steps = [p["dmc_steps"] for p in runs[0]["curve"][:n]]
    per_seed = [[float(np.mean(p["returns"])) for p in r["curve"][:n]] for r in runs]
    return {"seeds": [r["seed"] for r in runs], "complete": [r["complete"] for r in runs], "dmc_steps": steps,
            "mean_return_per_seed": per_seed, "worst_fall_after_25k": [worst_fall(steps, s, 25_000) for s in per_seed],
            "train_wall_s": [r.get("train_wall_s") for r in runs], "tdmpc": TDMPC_PUBLISHED[task]}  # fmt: skip


def worst_fall(steps: list[int], scores: list[float], after: int) -> float | None:
    """The largest fraction by which a point at ``after`` DMC steps or later falls below the best earlier point."""
    best = np.maximum.accumulate(scores)
    falls = [(best[i - 1] - scores[i]) / best[i - 1] for i in range(1, len(scores)) if steps[i] >= after and best[i - 1] > 0]
    return max([0.0, *falls]) if falls else None


# ---- report ----------------------------------------------------------------------------------------------------------


def _returns(values: list[float]) -> str:
    return f"{np.mean(values):.0f} ({', '.join(f'{v:.0f}' for v in values)})"


def untrained_markdown(result: dict[str, Any]) -> str:
    rows = [[task, n, *(_returns(cells[m]) for m in MODES)] for task, by_n in result.items() for n, cells in by_n.items()]
    header = ["task", "N", "naive", "expert", "tdmpc (untrained)", "dmpc (untrained)"]
    return (f"Untrained, DMC return: mean (the {len(EVAL_SEEDS)} episodes, reset seeds {EVAL_SEEDS[0]}-{EVAL_SEEDS[-1]}); "
            "Naive and TDMPC on swingup_sparse plan with DMC's dense reward.\n\n" + table(header, rows))  # fmt: skip


def learning_markdown(result: dict[str, Any], learner: str = "DVMPC (the zoo entries)") -> str:
    parts = [f"Learning, {learner}: DMC return (mean of {len(EVAL_SEEDS)} fixed episodes) against DMC steps; TD-MPC: "
             f"lowest-highest seed ({TDMPC_CITATION})."]  # fmt: skip
    for task, s in result.items():
        curves = np.array(s["mean_return_per_seed"])
        rows = [[f"{step:,}", f"{curves[:, i].mean():.0f}", " ".join(f"{v:.0f}" for v in curves[:, i]),
                 "-" if step not in s["tdmpc"] else "{:.0f}-{:.0f}".format(*s["tdmpc"][step])]
                for i, step in enumerate(s["dmc_steps"])]  # fmt: skip
        falls = ", ".join("-" if f is None else f"{f:.0%}" for f in s["worst_fall_after_25k"])
        done = "" if all(s["complete"]) else " (some runs partial)"
        parts += ["", f"{task}, seeds {s['seeds']}{done}; worst fall below the running best after 25k: {falls}", "",
                  table(["DMC steps", "mean", "per seed", "TD-MPC"], rows)]  # fmt: skip
    return "\n".join(parts)


def plot(result: dict[str, Any], path: Path, sac: dict[str, Any] | None = None) -> None:
    """DMC return against DMC steps: every seed, their mean, SAC's mean (if run) and TD-MPC's published per-seed range,
    per task."""
    plt = plotting.pyplot()
    fig, axes = plt.subplots(1, len(result), figsize=(5.5 * len(result), 4), squeeze=False)
    for ax, (task, s) in zip(axes[0], result.items(), strict=True):
        curves = np.array(s["mean_return_per_seed"])
        ax.plot(s["dmc_steps"], curves.T, color="C0", alpha=0.35, lw=0.8)
        ax.plot(s["dmc_steps"], curves.mean(axis=0), color="C0", lw=2, marker="o", label=f"DVMPC ({len(curves)} seeds)")
        if sac and task in sac:
            other = np.array(sac[task]["mean_return_per_seed"])
            label = f"SAC ({len(other)} seeds)"
            ax.plot(sac[task]["dmc_steps"], other.mean(axis=0), color="C2", lw=2, marker="s", label=label)
        steps = sorted(k for k in s["tdmpc"] if k <= max(s["dmc_steps"]))
        low, high = (np.array([s["tdmpc"][k][i] for k in steps]) for i in (0, 1))
        ax.fill_between(steps, low, high, color="C1", alpha=0.3, label="TD-MPC, lowest-highest seed")
        ax.set(title=task, xlabel="DMC steps", ylabel="DMC return (5 episodes)", ylim=(0, 1000))
        ax.legend(fontsize=8, loc="lower right")
        ax.grid(alpha=0.3)
    fig.text(0.01, 0.01, f"TD-MPC: {TDMPC_CITATION}", fontsize=7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    save_figure(fig, path, 120)
    plt.close(fig)


def write(out: Path, part: str, data: dict[str, Any], command: str) -> str:
    """Merge ``part`` into the results JSON (the other part kept) and rewrite the Markdown from both."""
    result = json.loads(out.read_text()) if out.exists() else {}
    result[part] = {"data": data, "command": command}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(jsonable(result), indent=1))
    texts = []
    if "untrained" in result:
        texts.append(untrained_markdown(result["untrained"]["data"]))
    sac = _int_keys(result["sac"]["data"]) if "sac" in result else None
    if "learning" in result:
        texts.append(learning_markdown(_int_keys(result["learning"]["data"])))
        plot(_int_keys(result["learning"]["data"]), out.with_suffix(".png"), sac)
    if sac:
        texts.append(learning_markdown(sac, "SAC (its zoo entry, the same-run model-free baseline)"))
    text = "\n\n".join(texts)
    out.with_suffix(".md").write_text(text + "\n")
    return text


def _int_keys(data: dict[str, Any]) -> dict[str, Any]:
    # JSON turns the published table's step keys into strings.
    return {task: {**s, "tdmpc": {int(k): v for k, v in s["tdmpc"].items()}} for task, s in data.items()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=["untrained", "learning"])
    parser.add_argument("--tasks", nargs="+", choices=list(ENV_IDS), default=list(ENV_IDS))
    parser.add_argument("--steps", type=int, default=100_000, help="DMC steps per learning run (5 per env step)")
    parser.add_argument("--every", type=int, default=25_000, help="DMC steps between curve points")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per task (default: 5 DVMPC, 3 SAC)")
    parser.add_argument("--algo", choices=["dvmpc", "sac"], default="dvmpc", help="the learner of the learning part")
    parser.add_argument("--runs", type=Path, default=RESULTS / "dmc_runs", help="folder of the stored learning runs")
    parser.add_argument("--no-train", action="store_true", help="tabulate the stored runs only (partial ones too)")
    scheduler.add_arguments(parser)
    parser.add_argument("--out", type=Path, default=RESULTS / "dmc_cartpole.json")
    parser.add_argument("--variant", type=json.loads, default=None, metavar="JSON",
                        help='changes to the zoo entries, e.g. '
                             '\'{"policy_kwargs": {"mode": "dmpc"}, "model": {"value_energy": true}}\'')  # fmt: skip
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    if args.part == "untrained":
        data = untrained(args.tasks, scheduler.from_args(args))
    else:
        seeds = args.seeds or (5 if args.algo == "dvmpc" else 3)
        data = learning(args.tasks, seeds, args.steps, args.every, args.runs, scheduler.from_args(args), args.no_train,
                        args.variant, args.algo)  # fmt: skip
    command = "python benchmarks/dmc_cartpole.py " + " ".join(argv if argv is not None else sys.argv[1:])
    print(write(args.out, "sac" if args.part == "learning" and args.algo == "sac" else args.part, data, command))
    print(f"\n{time.perf_counter() - t0:.0f} s on {args.workers} workers")


if __name__ == "__main__":
    main()
