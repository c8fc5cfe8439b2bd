"""gymnasium's Pendulum-v1 with the README's bring-your-own-robot model: DVMPC against RL Zoo's SAC, over seeds.

A robot no one here wrote, and one the package's defaults were never chosen on. The prediction model is the README's
own: the definitions of its "Bring your own robot" block are run (everything before its ``gym.register`` line), so
what the README shows is what is measured. Each DVMPC run is the README's: the package's defaults with N = 10
(0.5 s), 3,000 env steps. Its return is scored on the README's 10 starts (``reset(seed=1)``, then the env's
generator, as SB3's ``evaluate_policy`` goes on) at the start and every 1,000 steps, with the actor's TDMPC and a
DMPC copy; the start also scores Naive (the same MPC with the reward as its only cost). Variants drop the goal hint
(``value_input_goal``) or the reward's residuals (``reward_residuals``). SAC runs RL Zoo's own tuned Pendulum-v1
entry (``rl_zoo3/hyperparams/sac.yml``: 20,000 steps, learning rate 1e-3), scored on the same starts.

Writes ``benchmarks/results/pendulum.json`` and ``.md``; prints the table. One process per run, ``--workers`` at once;
each run is a record of the run store ``--store`` (:class:`~dvmpc_experiments.store.RunStore`, keyed by the README's
model as run, the budget and the package's defaults), reused when stored with the same settings::

    python benchmarks/pendulum.py                 # 5 seeds of each DVMPC variant, 3 of SAC
    python benchmarks/pendulum.py --seeds 1 --sac-seeds 0 --steps 1000     # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from stable_baselines3.common.evaluation import evaluate_policy

from dvmpc_experiments import scheduler
from dvmpc_experiments.report import jsonable, table
from dvmpc_experiments.sample_efficiency import worst_drop
from dvmpc_experiments.store import RunStore, package_defaults
from sb3_dvmpc import DVMPC
from sb3_dvmpc.evaluation import CurveCallback
from sb3_dvmpc.zoo import build_model

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
ENV_ID = "MpcPendulum-v0"
HORIZON = 10
EVAL_SEED, EVAL_EPISODES = 1, 10
VARIANTS: tuple[str, ...] = ("default", "no_goal_hint", "no_residuals")
"""``default`` is the README's model; the others drop one optional member."""


def readme_code(variant: str = "default") -> str:
    """The README block's definitions (its model and env classes), with ``variant``'s member removed."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Bring your own robot", 1)[1]
    code = section.split("```python\n", 1)[1].split("```\n", 1)[0]
    code = code[: code.index("gym.register")]
    if variant == "no_goal_hint":
        code = code.replace("    value_input_goal = ", "    _unused_goal = ")
    elif variant == "no_residuals":  # the reward keeps its value; the model stops offering the least-squares form
        code = code.replace("def reward_residuals(", "def _rho(").replace("self.reward_residuals(", "self._rho(")
    return code


def readme_definitions(variant: str = "default") -> dict[str, Any]:
    """:func:`readme_code` run, as a namespace."""
    namespace: dict[str, Any] = {}
    exec(compile(readme_code(variant), "README.md (Bring your own robot)", "exec"), namespace)  # noqa: S102 (our README)
    return namespace


def register(variant: str = "default") -> None:
    """Register :data:`ENV_ID` as the README does, with the variant's model (replacing an earlier run's)."""
    gym.registry.pop(ENV_ID, None)
    gym.register(ENV_ID, entry_point=readme_definitions(variant)["Pendulum"], max_episode_steps=200)


def score(agent: Any) -> float:
    """Mean return from the README's 10 starts."""
    env = gym.make(ENV_ID)
    env.reset(seed=EVAL_SEED)
    mean, _ = evaluate_policy(agent, env, n_eval_episodes=EVAL_EPISODES, warn=False)
    env.close()
    return float(mean)


def dvmpc_key(variant: str, steps: int) -> dict[str, Any]:
    """What a DVMPC run depends on: the README's model as the variant runs it, the budget, the package's defaults."""
    return {"variant": variant, "steps": steps, "horizon": HORIZON, "model": readme_code(variant),
            "defaults": package_defaults()}  # fmt: skip


def run_dvmpc(variant: str, steps: int, seed: int) -> dict[str, Any]:
    """One DVMPC run: the README's settings, scored every 1,000 steps (TDMPC, and DMPC as a copy)."""
    th.set_num_threads(1)
    register(variant)
    model = DVMPC("MpcPolicy", gym.make(ENV_ID), policy_kwargs={"horizon": HORIZON}, seed=seed)
    naive = score(model.policy.clone("naive"))
    curve = CurveCallback(1000, lambda m: {"tdmpc": score(m), "dmpc": score(m.policy.clone("dmpc"))}, at_start=True)
    t0 = time.perf_counter()
    model.learn(steps, callback=curve)
    gate = model.gate
    return {"learner": variant, "seed": seed, "naive": naive, "curve": curve.points,
            "train_wall_s": time.perf_counter() - t0 - curve.eval_time, "gate_env_steps": gate.env_steps if gate else 0,
            "gate": [vars(d) for d in gate.history] if gate else []}  # fmt: skip


def sac_conf() -> Path:
    """RL Zoo's own SAC hyperparameter file."""
    import rl_zoo3

    return Path(rl_zoo3.__file__).parent / "hyperparams" / "sac.yml"


def sac_budget() -> int:
    """``n_timesteps`` of RL Zoo's Pendulum-v1 SAC entry."""
    return int(float(yaml.safe_load(sac_conf().read_text())["Pendulum-v1"]["n_timesteps"]))


def sac_key(every: int) -> dict[str, Any]:
    """What a SAC run depends on: RL Zoo's entry, the README's env (its reward), the curve's spacing."""
    entry = yaml.safe_load(sac_conf().read_text())["Pendulum-v1"]
    return {"entry": entry, "budget": sac_budget(), "every": every, "env": readme_code()}


def run_sac(every: int, seed: int) -> dict[str, Any]:
    """RL Zoo's SAC entry for Pendulum-v1 (built by RL Zoo itself), scored every ``every`` steps."""
    th.set_num_threads(1)
    register()
    with tempfile.TemporaryDirectory() as folder:
        model = build_model("sac", "Pendulum-v1", folder, seed=seed, conf_file=sac_conf())
        curve = CurveCallback(every, lambda m: {"sac": score(m)}, at_start=True)
        t0 = time.perf_counter()
        model.learn(sac_budget(), callback=curve)
    return {"learner": "sac", "seed": seed, "curve": curve.points, "train_wall_s": time.perf_counter() - t0 - curve.eval_time}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per learner and controller: the mean return at each curve point, each seed's, and each seed's worst drop below
    its best earlier point after the first 1,000 steps."""
    out: dict[str, Any] = {}
    for learner in dict.fromkeys(r["learner"] for r in runs):
        mine = [r for r in runs if r["learner"] == learner]
        steps = [p["steps"] for p in mine[0]["curve"]]
        entry: dict[str, Any] = {"seeds": [r["seed"] for r in mine], "steps": steps}
        for key in [k for k in mine[0]["curve"][0] if k not in ("steps", "train_s")]:
            per_seed = np.array([[p[key] for p in r["curve"]] for r in mine])  # (seeds, points)
            drops = [worst_drop(steps, row.tolist(), after=1000) for row in per_seed]
            entry[key] = {"mean": per_seed.mean(axis=0).tolist(), "per_seed": per_seed.tolist(), "worst_drop_after_1k": drops}
        if "naive" in mine[0]:
            entry["naive"] = {"mean": float(np.mean([r["naive"] for r in mine])), "per_seed": [r["naive"] for r in mine]}
            entry["gate_env_steps"] = [r["gate_env_steps"] for r in mine]
        entry["train_wall_s"] = [r["train_wall_s"] for r in mine]
        out[learner] = entry
    return out


def markdown(summary: dict[str, Any]) -> str:
    rows = []
    for learner, entry in summary.items():
        for key in [k for k in entry if isinstance(entry[k], dict) and "per_seed" in entry[k] and k != "naive"]:
            values = entry[key]
            per_seed = ", ".join(f"{row[-1]:.0f}" for row in values["per_seed"])
            points = " / ".join(f"{v:.0f}" for v in values["mean"])
            drops = ", ".join(f"{d['worst_drop']:.0f}" for d in values["worst_drop_after_1k"])
            rows.append([learner, key, "/".join(str(n) for n in entry["steps"]), points, per_seed, drops])
        if "naive" in entry:
            rows.append([learner, "naive (N = 10)", "0", f"{entry['naive']['mean']:.0f}",
                         ", ".join(f"{v:.0f}" for v in entry["naive"]["per_seed"]), ""])  # fmt: skip
            rows.append([learner, "the gate's env steps, on top", "", f"{np.mean(entry['gate_env_steps']):.0f}", "", ""])
    head = ["learner", "controller", "steps", "mean return at those steps", "last point per seed",
            "worst drop after 1k per seed"]  # fmt: skip
    return table(head, rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=5, help="DVMPC seeds per variant")
    parser.add_argument("--sac-seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=3000, help="DVMPC env steps (the README's 3,000)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    scheduler.add_arguments(parser)
    parser.add_argument("--out", type=Path, default=RESULTS / "pendulum.json")
    parser.add_argument("--store", type=Path, default=RESULTS / "runs", help="the run store (stored seeds are reused)")
    args = parser.parse_args(argv)
    t0, load = time.perf_counter(), os.getloadavg()[0]
    store = RunStore(args.store)
    with scheduler.from_args(args) as pool:  # SAC first: the longest runs
        jobs = [store.submit(pool, "pendulum_sac", sac_key(2000), seed, run_sac, 2000) for seed in range(args.sac_seeds)]
        jobs += [store.submit(pool, f"pendulum_{v}", dvmpc_key(v, args.steps), seed, run_dvmpc, v, args.steps)
                 for v in args.variants for seed in range(args.seeds)]  # fmt: skip
        runs = [job.result() for job in jobs]
    summary = summarise(runs)
    text = markdown(summary)
    print(text)
    command = "python benchmarks/pendulum.py" + ("" if argv is None else " " + " ".join(argv))
    note = f"{command}; {time.perf_counter() - t0:.0f} s wall with {args.workers} workers, load {load:.1f} at the start"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(jsonable({"command": command, "note": note, "summary": summary, "runs": runs}), indent=1))
    args.out.with_suffix(".md").write_text(f"# Pendulum-v1: the README's robot\n\n{note}\n\n{text}\n")


if __name__ == "__main__":
    main()
