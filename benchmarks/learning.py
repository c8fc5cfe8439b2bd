"""Learning benchmark: does DVMPC learn to track? (targets 1-4, over several seeds).

Trains DVMPC on ``path="random"`` for each seed, then evaluates the learned value in the requested actor modes on the
evaluation set of ``dvmpc_experiments.evaluation`` (three paths, fixed and seeded spread starts), next to Naive and
Expert MPC driven on the same episodes. Prints the score ``(R - R_naive) / (R_expert - R_naive)``, the return per
episode, terminations, wall time and env steps as mean and spread over the seeds, and merges the run into
``benchmarks/results/learning.json`` under its ``--tag``. Each seed is a run of the run store ``--store``
(:class:`~dvmpc_experiments.store.RunStore`, keyed by :func:`run_key`): a seed stored with the same settings is reused,
so that a stopped benchmark resumes and a tag re-made from the same settings trains nothing.

Examples (the presets set reward, tau, steps and modes; ``--algo``/``--policy``/``--eval`` override single knobs)::

    python benchmarks/learning.py target1                      # dense, tau 0.6, TDMPC, 3,000 steps, 5 seeds
    python benchmarks/learning.py target2                      # 10,000 steps of TDMPC roll-outs; eval TDMPC and DMPC
    python benchmarks/learning.py target3                      # the same, evaluated at tau 0.2 / 0.6 / 0.8
    python benchmarks/learning.py target4                      # sparse reward, DMPC roll-outs, 20,000 steps (dense defaults)
    python benchmarks/learning.py target1 --policy sqp_iterations=5 --algo gradient_steps=3 --tag t1_sqp5_g3
    python benchmarks/learning.py target2 --eval reward_weight=1.0 --tag t2_rw1
    python benchmarks/learning.py target4 --env init_lateral=0.2 --tag t4_narrow   # training starts only
    python benchmarks/learning.py target4 --algo action_noise_std=0.1 --tag t4_noise  # Gaussian exploration noise
    python benchmarks/learning.py target2 --no-goal-hint --tag t2_no_hint  # the model without value_input_goal
    python benchmarks/learning.py target2 --eval-paths figure_eight random --n-spread 4 --tag t2_unseen  # unseen paths
    python benchmarks/learning.py target1 --env model_turn_lag=True --tag ident/target1  # the lag identified online

Every table has the oracle beside Naive and Expert: both with the plant's true lag in their model, the physical limit.
Each controller's return (over the episodes) is given as a cost ratio to the better of the two (1: the oracle's).

Knob values are parsed as Python literals (``net_arch=[64,64]``, ``mode='dmpc'``).
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.noise import NormalActionNoise

from dvmpc_experiments import scheduler
from dvmpc_experiments.config import SPARSE_ENVELOPE
from dvmpc_experiments.evaluation import (
    ENV_IDS,
    EVAL_PATHS,
    baseline_policy,
    episode_scores,
    eval_episodes,
    evaluate,
    oracle_policy,
)
from dvmpc_experiments.hintless import without_goal
from dvmpc_experiments.report import write_tagged
from dvmpc_experiments.store import RunStore, package_defaults
from sb3_dvmpc import DVMPC
from sb3_dvmpc.evaluation import CurveCallback
from sb3_dvmpc.policies import DEFAULT_HORIZON
from ugv_envs.paths import PATH_NAMES

RESULTS = Path(__file__).resolve().parent / "results" / "learning.json"
STORE = Path(__file__).resolve().parent / "results" / "runs"
"""The default run store of the benchmarks (not committed: ``learning_runs.jsonl.gz`` keeps the records)."""
PRESENTATION: tuple[str, ...] = ("tag", "preset", "command", "seeds", "save_dir")
"""Configuration keys that change how a run is named or shown, not what it computes: not in its key."""

DMPC_R = {"name": "dmpc+reward", "mode": "dmpc", "reward_weight": 1.0}
DMPC_LIE = {"name": "dmpc (lie)", "mode": "dmpc", "value_stage": "lie"}
"""The paper's Lie-derivative stage term on the same value (the default DMPC uses the exact difference)."""
DMPC = {"name": "dmpc", "mode": "dmpc", "reward_weight": 0.0}
TDMPC = {"name": "tdmpc", "mode": "tdmpc"}
PRESETS: dict[str, dict[str, Any]] = {
    "target1": {"reward": "dense", "tau": 0.6, "steps": 3_000, "train_mode": "tdmpc", "eval_taus": [0.6],
                "controllers": [TDMPC, DMPC, DMPC_R]},
    "target2": {"reward": "dense", "tau": 0.6, "steps": 10_000, "train_mode": "tdmpc", "eval_taus": [0.6],
                "controllers": [TDMPC, DMPC, DMPC_LIE, DMPC_R]},
    "target3": {"reward": "dense", "tau": 0.6, "steps": 10_000, "train_mode": "tdmpc", "eval_taus": [0.2, 0.6, 0.8],
                "controllers": [TDMPC, DMPC, DMPC_R]},
    "target4": {"reward": "sparse", "tau": 0.6, "steps": 20_000, "train_mode": "dmpc", "eval_taus": [0.6],
                "controllers": [DMPC], "algo": {}, "policy": {"value_envelope": SPARSE_ENVELOPE}},
}  # fmt: skip
MIRROR = {"mirror_obs": "ugv_envs.symmetry:mirror_obs", "mirror_action": "ugv_envs.symmetry:mirror_action"}
ALGO_DEFAULTS: dict[str, Any] = {"replay_buffer_kwargs": MIRROR}
"""DVMPC arguments of every run unless ``--algo`` overrides them: the paper's mirror augmentation with the UGV maps
(``--algo mirror=False replay_buffer_kwargs={}`` switches it off)."""
SOLVER_KEYS: tuple[str, ...] = (
    "horizon", "qp_solver", "qp_options", "sqp_iterations", "cold_start_iterations", "mu",
    "warm_start_tolerance", "input_weight", "input_damping",
)  # fmt: skip
"""MPC settings that are not the value's: the same-solver Naive control runs with the learned controller's. Besides
the solver's own, ``input_weight`` (a regulariser every mode adds): Naive with ``input_weight=0.01`` alone scores
0.83, as much as TDMPC trained with it (``t1_iw0.01`` in learning.json); and ``input_damping``, which changes no
objective but the RTI step (Naive with 0.03 returned -25 instead of -60 over the four paths at tau = 0.6)."""


def parse_knobs(items: list[str] | None) -> dict[str, Any]:
    """``["a=1", "b='x'"]`` -> ``{"a": 1, "b": "x"}`` (values as Python literals, bare words as strings)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep:
            raise SystemExit(f"knob {item!r} must be key=value")
        try:
            out[key] = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            out[key] = raw
    return out


def curve_callback(cfg: dict[str, Any], seed: int = 0) -> CurveCallback:
    """Scores the current value every ``curve_every`` env steps with the first controller on the fixed starts (its
    time is not counted as training time), and saves the model there when the run has a ``save_dir``."""

    def point(model: DVMPC) -> dict[str, Any]:
        policy = eval_copy(model, cfg["controllers"][0], cfg["eval"])
        res = evaluate(policy, eval_episodes(0, cfg["eval_paths"]), cfg["reward"], cfg["tau"])
        if cfg.get("save_dir"):  # the model at every curve point too, for benchmarks/diagnose.py --compare
            model.save(Path(cfg["save_dir"]) / f"{cfg['tag']}_seed{seed}_{model.num_timesteps}.zip")
        return {"returns": [r["return"] for r in res]}

    return CurveCallback(cfg["curve_every"], point)


def controller_settings(controller: dict[str, Any], overrides: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``(mode, MPC setting overrides)`` of an evaluation controller entry."""
    settings = {k: v for k, v in controller.items() if k not in ("name", "mode")}
    return controller["mode"], {**settings, **overrides}


def eval_copy(model: DVMPC, controller: dict[str, Any], overrides: dict[str, Any]) -> Any:
    """A copy of the model's policy as an evaluation controller, sharing nothing with the training actor."""
    mode, settings = controller_settings(controller, overrides)
    return model.policy.clone(mode, **settings)


def run_key(cfg: dict[str, Any]) -> dict[str, Any]:
    """What a seed's result depends on: the configuration without its :data:`PRESENTATION`, and the package's
    defaults (a changed default is a new run)."""
    return {**{k: v for k, v in cfg.items() if k not in PRESENTATION}, "defaults": package_defaults()}


def train_and_evaluate(cfg: dict[str, Any], seed: int) -> dict[str, Any]:
    """One seed: train on random paths, then evaluate every (controller, tau)."""
    th.set_num_threads(1)
    env = gym.make(ENV_IDS[cfg["reward"]], **{**cfg.get("env", {}), "path": "random", "turn_time_constant": cfg["tau"]})
    policy_kwargs = {**cfg["policy"], "mode": cfg["train_mode"]}
    if not cfg.get("goal_hint", True):  # the env's own model without value_input_goal: the goal comes from the reward
        policy_kwargs["prediction_model"] = without_goal(env.unwrapped.prediction_model())
    algo = dict(cfg["algo"])
    noise_std = algo.pop("action_noise_std", 0.0)
    if noise_std > 0:  # Gaussian exploration noise on the normalised action (SB3's NormalActionNoise)
        n_act = env.action_space.shape[0]
        algo["action_noise"] = NormalActionNoise(np.zeros(n_act), noise_std * np.ones(n_act))
    model = DVMPC("MpcPolicy", env, seed=seed, policy_kwargs=policy_kwargs, **algo)
    curve = curve_callback(cfg, seed)
    episodes = eval_episodes(cfg["n_spread"], cfg["eval_paths"])
    untrained = {}
    if cfg["untrained"]:
        # The control for what learning adds: the same controllers on the initial (untrained) value, at the first
        # evaluation tau. Numpy's global generator (the replay buffer's) is restored, so training is unchanged.
        np_state = np.random.get_state()
        for controller in cfg["controllers"]:
            policy = eval_copy(model, controller, cfg["eval"])
            untrained[controller["name"]] = evaluate(policy, episodes, cfg["reward"], cfg["eval_taus"][0])
        np.random.set_state(np_state)
    t0 = time.perf_counter()
    model.learn(cfg["steps"], callback=curve)
    wall = time.perf_counter() - t0 - curve.eval_time
    if cfg.get("save_dir"):
        model.save(Path(cfg["save_dir"]) / f"{cfg['tag']}_seed{seed}.zip")
    evals: dict[str, Any] = {}
    for tau in cfg["eval_taus"]:
        for controller in cfg["controllers"]:
            policy = eval_copy(model, controller, cfg["eval"])
            evals[f"{controller['name']}@{tau}"] = evaluate(policy, episodes, cfg["reward"], tau)
    return {
        "seed": seed,
        "wall_s": wall,
        "env_steps": model.num_timesteps,
        "updates": model.n_updates,
        "train_failures": int(model.policy.solver.n_failures),
        "gate": None if model.gate is None else {  # the gated actor's decisions and its evaluations' env steps
            "env_steps": model.gate.env_steps, "decisions": [vars(d) for d in model.gate.history]},
        "model_parameters": model.policy.model_parameters.cpu().numpy().tolist(),  # the identified ones, if any
        "curve": curve.points,
        "evals": evals,
        "untrained": untrained,
    }


def solver_of(cfg: dict[str, Any], controller: dict[str, Any]) -> dict[str, Any]:
    """The solver settings a controller runs with (the policy's default horizon, the training policy kwargs, then its
    own, then ``--eval``)."""
    _, settings = controller_settings(controller, cfg["eval"])
    merged = {"horizon": DEFAULT_HORIZON, **cfg["policy"], **settings}
    return {k: merged[k] for k in SOLVER_KEYS if k in merged}


def baseline_key(mode: str, tau: float, solver: dict[str, Any] | None = None) -> str:
    return f"{mode}{json.dumps(solver, sort_keys=True) if solver else ''}@{tau}"


def baselines(cfg: dict[str, Any]) -> dict[str, Any]:
    """Naive and Expert MPC at their default settings on the evaluation episodes at every evaluation tau, and Naive
    with each evaluated controller's solver settings (the control for gains that come from the solver, not the value).
    The sparse reward is not differentiable: there the baselines plan with the dense reward and are judged on the
    sparse one."""
    th.set_num_threads(1)
    episodes = eval_episodes(cfg["n_spread"], cfg["eval_paths"])
    out: dict[str, Any] = {}
    for tau in cfg["eval_taus"]:
        runs = [("naive", {}), ("expert", {})] + [("naive", solver_of(cfg, c)) for c in cfg["controllers"]]
        for mode, solver in runs:
            key = baseline_key(mode, tau, solver)
            if key not in out:
                out[key] = evaluate(baseline_policy(mode, "dense", tau, **solver), episodes, cfg["reward"], tau)
        for mode in ("naive", "expert"):
            oracle = oracle_policy(mode, "dense", tau)
            out[baseline_key(f"{mode}_oracle", tau)] = evaluate(oracle, episodes, cfg["reward"], tau)
    return out


def oracle_return(base: dict[str, Any], tau: float) -> float | None:
    """The oracle's mean return over the episodes at ``tau``: the better of Naive's and Expert's with the true lag
    (``None`` for a run stored before the oracle was measured)."""
    keys = [k for m in ("naive", "expert") if (k := baseline_key(f"{m}_oracle", tau)) in base]
    means = [np.mean([e["return"] for e in base[k]]) for k in keys]
    return float(max(means)) if means else None


def summarise(cfg: dict[str, Any], runs: list[dict[str, Any]], base: dict[str, Any]) -> dict[str, Any]:
    """Scores and returns as mean / std / per seed."""
    summary: dict[str, Any] = {"controllers": {}}
    episodes = [e.name for e in eval_episodes(cfg["n_spread"], cfg["eval_paths"])]
    n_fixed = sum(e.seed is None for e in eval_episodes(cfg["n_spread"], cfg["eval_paths"]))  # they come first
    for controller in cfg["controllers"]:
        for tau in cfg["eval_taus"]:
            key = f"{controller['name']}@{tau}"
            naive, expert = base[baseline_key("naive", tau)], base[baseline_key("expert", tau)]
            per_seed = np.array([episode_scores(r["evals"][key], naive, expert) for r in runs])  # (seeds, episodes)
            seed_scores = per_seed.mean(axis=1)
            returns = np.array([[e["return"] for e in r["evals"][key]] for r in runs])
            inside = np.array([[e["inside_box"] for e in r["evals"][key]] for r in runs])
            entry = {
                "score_mean": float(seed_scores.mean()),
                "score_std": float(seed_scores.std()),
                "score_per_seed": seed_scores.tolist(),
                "score_fixed_starts_mean": float(per_seed[:, :n_fixed].mean()),
                "terminations": int(sum(e["terminated"] for r in runs for e in r["evals"][key])),
                "episodes": len(runs) * len(episodes),
                "return_mean": dict(zip(episodes, returns.mean(axis=0).tolist(), strict=True)),
                "return_std": dict(zip(episodes, returns.std(axis=0).tolist(), strict=True)),
                "inside_box_mean": dict(zip(episodes, inside.mean(axis=0).tolist(), strict=True)),
            }
            if runs[0]["untrained"] and tau == cfg["eval_taus"][0]:
                before = [episode_scores(r["untrained"][controller["name"]], naive, expert).mean() for r in runs]
                entry["untrained_score_mean"] = float(np.mean(before))
                entry["untrained_score_per_seed"] = [float(b) for b in before]
                entry["untrained_terminations"] = int(
                    sum(e["terminated"] for r in runs for e in r["untrained"][controller["name"]])
                )
            oracle = oracle_return(base, tau)
            if oracle is not None:  # each seed's mean return as a cost ratio to the oracle's
                entry["oracle_return"] = oracle
                entry["oracle_cost_ratio_per_seed"] = (returns.mean(axis=1) / oracle).tolist()
                entry["oracle_cost_ratio_mean"] = float(np.mean(entry["oracle_cost_ratio_per_seed"]))
            solver = solver_of(cfg, controller)
            if solver:
                same = base[baseline_key("naive", tau, solver)]
                entry["same_solver_naive_score"] = float(episode_scores(same, naive, expert).mean())
                entry["score_vs_same_solver_naive"] = float(
                    np.mean([episode_scores(r["evals"][key], same, expert).mean() for r in runs])
                )
            summary["controllers"][key] = entry
    summary["wall_s_mean"] = float(np.mean([r["wall_s"] for r in runs]))
    summary["wall_s_std"] = float(np.std([r["wall_s"] for r in runs]))
    summary["env_steps"] = int(runs[0]["env_steps"])
    summary["updates"] = int(runs[0]["updates"])
    summary["train_failures"] = int(sum(r["train_failures"] for r in runs))
    return summary


def print_table(tag: str, cfg: dict[str, Any], summary: dict[str, Any], base: dict[str, Any]) -> None:
    episodes = [e.name.replace("tight_turn", "tight").replace("straight", "str").replace("/spread", "/s") for e in
                eval_episodes(cfg["n_spread"], cfg["eval_paths"])]  # fmt: skip
    print(f"\n== {tag}: reward={cfg['reward']} tau={cfg['tau']} steps={cfg['steps']} train_mode={cfg['train_mode']} "
          f"seeds={cfg['seeds']}")  # fmt: skip
    print(f"   algo={cfg['algo']} policy={cfg['policy']} eval={cfg['eval']} train env={cfg.get('env', {})}")
    print(f"   train wall {summary['wall_s_mean']:.1f} +- {summary['wall_s_std']:.1f} s, {summary['env_steps']} env steps, "
          f"{summary['updates']} updates, {summary['train_failures']} MPC failures in training")  # fmt: skip
    print(f"{'controller':<22}{'score':>14}" + "".join(f"{e:>13}" for e in episodes) + f"{'term':>6}")
    for key, row in base.items():
        rets = "".join(f"{e['return']:>13.2f}" for e in row)
        print(f"{key[:22]:<22}{'':>14}{rets}{sum(e['terminated'] for e in row):>6}")
    for key, s in summary["controllers"].items():
        rets = "".join(f"{s['return_mean'][e]:>8.2f}+-{s['return_std'][e]:<3.1f}" for e in s["return_mean"])
        print(f"{key[:22]:<22}{s['score_mean']:>7.2f} +- {s['score_std']:<4.2f}{rets}{s['terminations']:>6}")
        line = f"{'':<22}per seed: {', '.join(f'{x:.2f}' for x in s['score_per_seed'])}; fixed starts: " \
               f"{s['score_fixed_starts_mean']:.2f}"  # fmt: skip
        if "untrained_score_mean" in s:
            line += f"; untrained {s['untrained_score_mean']:.2f} ({s['untrained_terminations']} off the track)"
        if "same_solver_naive_score" in s:
            line += (f"; naive with this solver scores {s['same_solver_naive_score']:.2f}, score vs it "
                     f"{s['score_vs_same_solver_naive']:.2f}")  # fmt: skip
        if "oracle_cost_ratio_mean" in s:
            line += (f"; cost {s['oracle_cost_ratio_mean']:.2f}x the oracle's ({s['oracle_return']:.3f}; per seed "
                     f"{', '.join(f'{x:.2f}' for x in s['oracle_cost_ratio_per_seed'])})")  # fmt: skip
        print(line)
        if cfg["reward"] == "sparse":
            print(f"{'':<22}inside box: " + ", ".join(f"{e}={v:.2f}" for e, v in s["inside_box_mean"].items()))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("preset", choices=sorted(PRESETS))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=None, help="env steps of training (preset's if omitted)")
    parser.add_argument("--tau", type=float, default=None, help="training tau (preset's if omitted)")
    parser.add_argument("--eval-taus", type=float, nargs="+", default=None, help="evaluation taus (preset's if omitted)")
    parser.add_argument("--train-mode", default=None, help="actor of the training roll-outs (preset's if omitted)")
    parser.add_argument("--algo", nargs="*", help="DVMPC constructor knobs, key=value")
    parser.add_argument("--policy", nargs="*", help="policy_kwargs (MPC settings, value net), key=value")
    parser.add_argument("--env", nargs="*", help="training env arguments, key=value (e.g. init_lateral=0.2)")
    parser.add_argument("--eval", nargs="*", help="MPC settings for every evaluation controller, key=value")
    parser.add_argument("--controllers", default=None, help='JSON list, e.g. \'[{"name": "t", "mode": "tdmpc"}]\'')
    parser.add_argument("--n-spread", type=int, default=2, help="seeded spread starts per evaluation path")
    parser.add_argument("--eval-paths", nargs="+", default=list(EVAL_PATHS), choices=PATH_NAMES,
                        help="evaluation paths (default: the evaluation set's); 'random' adds paths training never drew")
    parser.add_argument("--curve-every", type=int, default=0, help="curve point every this many steps (0: none)")
    scheduler.add_arguments(parser)
    parser.add_argument("--tag", default=None, help="name of this run in learning.json (default: the preset)")
    parser.add_argument("--save-dir", default=None, help="save each seed's model here (for benchmarks/diagnose.py)")
    parser.add_argument("--no-untrained", action="store_true", help="skip scoring the untrained value (the control)")
    parser.add_argument("--no-goal-hint", action="store_true",
                        help="train with the env's prediction model without value_input_goal (dvmpc_experiments.hintless)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="the JSON file the run is merged into")
    parser.add_argument("--store", type=Path, default=STORE, help="the run store (a stored seed of these settings is reused)")
    args = parser.parse_args(argv)

    cfg: dict[str, Any] = dict(PRESETS[args.preset])
    cfg.update(
        steps=args.steps or cfg["steps"],
        tau=args.tau if args.tau is not None else cfg["tau"],
        eval_taus=args.eval_taus or cfg["eval_taus"],
        seeds=args.seeds,
        algo={**ALGO_DEFAULTS, **cfg.get("algo", {}), **parse_knobs(args.algo)},
        policy={**cfg.get("policy", {}), **parse_knobs(args.policy)},
        eval=parse_knobs(args.eval),
        env=parse_knobs(args.env),
        n_spread=args.n_spread,
        eval_paths=args.eval_paths,
        curve_every=args.curve_every,
        save_dir=args.save_dir,
        untrained=not args.no_untrained,
        goal_hint=not args.no_goal_hint,
        tag=args.tag or args.preset,
        preset=args.preset,
        command=" ".join(["python benchmarks/learning.py", *(argv if argv is not None else sys.argv[1:])]),
    )
    if args.train_mode:
        cfg["train_mode"] = args.train_mode
    if args.controllers:
        cfg["controllers"] = json.loads(args.controllers)
    tag = args.tag or args.preset

    t0 = time.perf_counter()
    with scheduler.from_args(args) as pool:
        base_future = pool.submit(baselines, cfg)
        # With --save-dir every seed trains: the models are what it is for.
        runs = RunStore(args.store).run(pool, "learning", run_key(cfg), range(args.seeds), train_and_evaluate, cfg,
                                        fresh=bool(args.save_dir))  # fmt: skip
        base = base_future.result()
    total = time.perf_counter() - t0
    summary = summarise(cfg, runs, base)
    print_table(tag, cfg, summary, base)
    print(f"   benchmark wall {total:.0f} s with {args.workers} workers")

    write_tagged(args.out, tag, {"config": cfg, "summary": summary, "baselines": base, "runs": runs,
                                 "benchmark_wall_s": total})  # fmt: skip


if __name__ == "__main__":
    main()
