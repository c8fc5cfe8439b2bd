"""The value-exploitation probe: does a value that is *accurate on its data* make the MPC better?

It separates the value's formulation from its learning. For each seed:

1. Expert MPC (default settings; ``--collector naive``: Naive) drives ``--episodes`` episodes of ``path="random"`` on
   the plant (tau 0.6, spread starts); with ``--model-lag``, the collector and the designs' MPCs have the plant's true
   lag in their model. Every state whose discounted Monte-Carlo return is not cut short by the episode's end (the remainder
   weight ``gamma^(T - t)`` below ``--cut``, or the episode terminated) is kept with that return, and mirrored with
   the model's symmetry map, as the replay buffer would.
2. Each value design (``--designs``: the paper's MLP, the package defaults and ablations) is regressed on those
   returns (Adam, MSE plus the package's weight decay, no bootstrapping, no RL noise), 80% of the episodes for
   fitting and 20% held out for the fit error.
3. The fitted value goes into the MPC as TDMPC and DMPC at every horizon in ``--horizons``, next to Naive and Expert
   at the same horizon, on the evaluation set of ``dvmpc_experiments.evaluation`` (three paths, fixed and seeded spread
   starts, tau 0.6).

Scores are ``(R - R_naive) / (R_expert - R_naive)``: against the default Naive and Expert (N = 20), and against
Naive at the controller's own horizon ("same-settings Naive"). The table gives means over seeds with the spread;
the JSON (``benchmarks/results/oracle_value.json``, merged under ``--tag``) every episode. Each seed is a run of the
run store ``--store`` (:class:`~dvmpc_experiments.store.RunStore`, keyed by the configuration and the package's
defaults): a seed stored with the same settings is reused.

    python benchmarks/oracle_value.py                                  # every design, 5 seeds
    python benchmarks/oracle_value.py --designs mlp icnn --seeds 2 --tag quick
    python benchmarks/oracle_value.py --designs default --model-lag --tag lagged   # the true lag in the model
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from dvmpc_experiments import scheduler
from dvmpc_experiments.evaluation import ENV_IDS, baseline_policy, episode_scores, eval_episodes, evaluate, oracle_policy
from dvmpc_experiments.report import write_tagged
from dvmpc_experiments.store import RunStore, package_defaults
from sb3_dvmpc import DVMPC, MpcPolicy
from sb3_dvmpc.evaluation import run_episode

RESULTS = Path(__file__).resolve().parent / "results" / "oracle_value.json"
STORE = Path(__file__).resolve().parent / "results" / "runs"
"""The default run store of the benchmarks (not committed: ``oracle_value_runs.jsonl.gz`` keeps the records)."""

PAPER: dict[str, Any] = {
    "value_architecture": "mlp",
    "value_envelope": 0.0,
    "value_stage": "lie",
    "value_input_offset": [0.0] * 5,
}
"""The paper's design (the package's before the concave value): an MLP on the uncentred input, its rank-one
Gauss-Newton curvature and the Lie-derivative DMPC stage term."""
DESIGNS: dict[str, dict[str, Any]] = {
    "paper (mlp)": PAPER,
    "mlp, difference": {**PAPER, "value_stage": "difference"},
    "icnn, free peak": {"value_goal_peak": False},
    "icnn, no envelope": {"value_envelope": 0.0},
    "icnn, rank-1 GN": {"value_curvature": "gauss_newton"},
    "icnn, lie": {"value_stage": "lie"},
    "default": {},
}
"""Value designs as ``policy_kwargs`` over the package defaults (``--design name=JSON`` adds one): the paper's, the
defaults (the input-convex value with its envelope and its maximum at the goal, the value's exact curvature,
difference stages), and the defaults with one part taken back."""
CONTROLLERS: dict[str, dict[str, Any]] = {"tdmpc": {"mode": "tdmpc"}, "dmpc": {"mode": "dmpc"}}
"""The value's actors (``--controllers`` picks them, ``--controller name=JSON`` adds one): MPC settings that differ
from the design's defaults."""


def collect(seed: int, episodes: int, gamma: float, cut: float, tau: float, lagged: bool = False,
            collector: str = "expert") -> dict[str, np.ndarray]:  # fmt: skip
    """The ``collector`` MPC's states and discounted Monte-Carlo returns on random paths (see the module docstring);
    ``lagged``: the collector with the plant's true lag in its model (an oracle: Naive's returns are the limit's)."""
    env = gym.make(ENV_IDS["dense"], path="random", turn_time_constant=tau)
    expert = oracle_policy(collector, "dense", tau) if lagged else baseline_policy(collector, "dense", tau)
    keep_last = math.ceil(math.log(cut) / math.log(gamma)) if gamma < 1 else 0
    obs_all, ret_all, ep_all = [], [], []
    for ep in range(episodes):
        run = run_episode(expert, env, seed=100_000 * (seed + 1) + ep)
        observations, rewards, terminated = run.observations, run.rewards, run.terminated
        returns = np.zeros(len(rewards))
        acc = 0.0
        for t in range(len(rewards) - 1, -1, -1):
            acc = rewards[t] + gamma * acc
            returns[t] = acc
        n_keep = len(rewards) if terminated else max(len(rewards) - keep_last, 0)
        obs_all.append(np.asarray(observations[:n_keep]))
        ret_all.append(returns[:n_keep])
        ep_all.append(np.full(n_keep, ep))
    return {"obs": np.concatenate(obs_all), "returns": np.concatenate(ret_all), "episode": np.concatenate(ep_all)}


def fit(policy: MpcPolicy, data: dict[str, np.ndarray], epochs: int, seed: int, weight_decay: float) -> dict[str, float]:
    """Regress the policy's value on the returns (mirrored), in place; the fit and held-out errors."""
    gen = th.Generator().manual_seed(seed)
    model = policy.prediction_model
    held_out = data["episode"] % 5 == 4
    obs = np.concatenate([data["obs"][~held_out], model.mirror_obs(data["obs"][~held_out])])
    s = policy.value_input(th.as_tensor(obs, dtype=th.float32))
    y = th.as_tensor(np.concatenate([data["returns"][~held_out]] * 2), dtype=th.float32)
    net = policy.value_net
    optimizer = th.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(epochs):
        for idx in th.randperm(len(y), generator=gen).split(256):
            loss = th.mean((net(s[idx]) - y[idx]) ** 2) + weight_decay * net.weight_norm()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    policy.value_target.load_state_dict(net.state_dict())
    policy.sync_mpc()
    with th.no_grad():
        s_test = policy.value_input(th.as_tensor(data["obs"][held_out], dtype=th.float32))
        y_test = th.as_tensor(data["returns"][held_out], dtype=th.float32)
        return {
            "fit_mse": float(th.mean((net(s) - y) ** 2)),
            "held_out_mse": float(th.mean((net(s_test) - y_test) ** 2)),
            "return_var": float(th.var(y_test)),
        }


def run_key(cfg: dict[str, Any]) -> dict[str, Any]:
    """What a seed's result depends on: the configuration without its command line and seed count, and the package's
    defaults."""
    return {**{k: v for k, v in cfg.items() if k not in ("command", "seeds")}, "defaults": package_defaults()}


def run_seed(cfg: dict[str, Any], seed: int) -> dict[str, Any]:
    """Collect, fit every design and evaluate it at every horizon."""
    th.set_num_threads(1)
    th.manual_seed(seed)
    lagged = cfg.get("model_lag", False)
    data = collect(seed, cfg["episodes"], cfg["gamma"], cfg["cut"], cfg["tau"], lagged, cfg.get("collector", "expert"))
    episodes = eval_episodes(cfg["n_spread"])
    env = gym.make(ENV_IDS["dense"], path="random", turn_time_constant=cfg["tau"], model_turn_lag=lagged)
    out: dict[str, Any] = {"seed": seed, "n_states": len(data["returns"]), "designs": {}}
    for name in cfg["designs"]:
        t0 = time.perf_counter()
        model = DVMPC("MpcPolicy", env, gamma=cfg["gamma"], seed=seed, policy_kwargs=dict(cfg["design_kwargs"][name]))
        if lagged:  # the plant's lag, as identification finds it
            model.policy.set_model_parameters(np.array([cfg["tau"]]))
        stats = fit(model.policy, data, cfg["epochs"], seed, model.weight_decay)
        evals = {}
        for n in cfg["horizons"]:
            for cname in cfg["controllers"]:
                policy = model.policy.clone(**{**cfg["controller_settings"][cname], "horizon": n})
                evals[f"{cname}@N{n}"] = evaluate(policy, episodes, "dense", cfg["tau"])
        out["designs"][name] = {**stats, "evals": evals, "wall_s": time.perf_counter() - t0}
    return out


def baselines(cfg: dict[str, Any]) -> dict[str, Any]:
    """Naive and Expert at every horizon on the evaluation episodes."""
    th.set_num_threads(1)
    episodes = eval_episodes(cfg["n_spread"])
    return {
        f"{mode}@N{n}": evaluate(baseline_policy(mode, "dense", cfg["tau"], horizon=n), episodes, "dense", cfg["tau"])
        for n in cfg["horizons"]
        for mode in ("naive", "expert")
    }


def summarise(cfg: dict[str, Any], runs: list[dict[str, Any]], base: dict[str, Any]) -> dict[str, Any]:
    """Per design and controller: scores against the default and the same-horizon Naive, terminations, fit errors."""
    naive, expert = base["naive@N20"], base["expert@N20"]
    out: dict[str, Any] = {}
    for name in cfg["designs"]:
        rows: dict[str, Any] = {}
        fits = [r["designs"][name] for r in runs]
        for key in fits[0]["evals"]:
            n = key.split("@N")[1]
            same = base[f"naive@N{n}"]
            per_seed = [float(episode_scores(f["evals"][key], naive, expert).mean()) for f in fits]
            per_seed_same = [float(episode_scores(f["evals"][key], same, expert).mean()) for f in fits]
            rows[key] = {
                "score_mean": float(np.mean(per_seed)),
                "score_std": float(np.std(per_seed)),
                "score_per_seed": per_seed,
                "score_vs_same_naive_mean": float(np.mean(per_seed_same)),
                "score_vs_same_naive_std": float(np.std(per_seed_same)),
                "terminations": int(sum(e["terminated"] for f in fits for e in f["evals"][key])),
                "episodes": int(sum(len(f["evals"][key]) for f in fits)),
            }
        out[name] = {
            "held_out_mse_mean": float(np.mean([f["held_out_mse"] for f in fits])),
            "fit_mse_mean": float(np.mean([f["fit_mse"] for f in fits])),
            "return_var_mean": float(np.mean([f["return_var"] for f in fits])),
            "controllers": rows,
        }
    out["baseline_scores"] = {k: float(episode_scores(v, naive, expert).mean()) for k, v in base.items()}
    out["baseline_terminations"] = {k: int(sum(e["terminated"] for e in v)) for k, v in base.items()}
    return out


def print_table(cfg: dict[str, Any], summary: dict[str, Any]) -> None:
    print(f"\n== oracle value probe: {cfg['seeds']} seeds, {cfg['episodes']} Expert episodes each, tau {cfg['tau']}, "
          f"gamma {cfg['gamma']}")  # fmt: skip
    print("baselines (score vs the default Naive/Expert at N = 20; terminations): " + ", ".join(
        f"{k} {v:.2f} ({summary['baseline_terminations'][k]})" for k, v in summary["baseline_scores"].items()))  # fmt: skip
    keys = list(next(iter(summary[d] for d in cfg["designs"]))["controllers"])
    print(f"{'design':<20}{'held-out MSE':>13}" + "".join(f"{k:>24}" for k in keys))
    for name in cfg["designs"]:
        row = summary[name]
        cells = "".join(
            f"{c['score_mean']:>8.2f}+-{c['score_std']:<4.2f}({c['score_vs_same_naive_mean']:>5.2f}) {c['terminations']:>2}"
            for c in row["controllers"].values()
        )
        print(f"{name:<20}{row['held_out_mse_mean']:>13.3f}{cells}")
    print("cells: score vs default Naive/Expert +- seed spread (score vs Naive at the same N) terminations")


def with_extras(named: dict[str, dict[str, Any]], extras: list[str], chosen: list[str]) -> dict[str, dict[str, Any]]:
    """``named`` plus the ``name=JSON`` items of ``extras``; each extra's name is appended to ``chosen``."""
    out = dict(named)
    for item in extras:
        name, _, raw = item.partition("=")
        out[name] = json.loads(raw)
        if name not in chosen:
            chosen.append(name)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--designs", nargs="*", default=list(DESIGNS), help=f"named designs ({', '.join(DESIGNS)})")
    parser.add_argument("--design", nargs="*", default=[], help="extra designs, name=JSON of policy_kwargs")
    parser.add_argument("--controllers", nargs="*", default=list(CONTROLLERS), help=f"actors ({', '.join(CONTROLLERS)})")
    parser.add_argument("--controller", nargs="*", default=[], help="extra actors, name=JSON of MPC settings")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--epochs", type=int, default=300)
    parser.add_argument("--horizons", type=int, nargs="*", default=[5, 10, 20])
    parser.add_argument("--gamma", type=float, default=0.98, help="discount of the returns and of the MPC (DVMPC's default)")
    parser.add_argument("--cut", type=float, default=0.05, help="drop states whose cut-off remainder weighs more")
    parser.add_argument("--tau", type=float, default=0.6)
    parser.add_argument("--n-spread", type=int, default=2)
    parser.add_argument("--model-lag", action="store_true",
                        help="the designs plan with the plant's true lag, fitted to an oracle's returns")
    parser.add_argument("--collector", choices=("expert", "naive"), default="expert",
                        help="the MPC whose returns the values are fitted to (with --model-lag, the oracle's)")
    scheduler.add_arguments(parser)
    parser.add_argument("--tag", default="default")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--store", type=Path, default=STORE, help="the run store (a stored seed of these settings is reused)")
    args = parser.parse_args(argv)

    design_kwargs = with_extras(DESIGNS, args.design, args.designs)
    controller_settings = with_extras(CONTROLLERS, args.controller, args.controllers)
    cfg: dict[str, Any] = {
        "controllers": args.controllers,
        "controller_settings": {c: controller_settings[c] for c in args.controllers},
        "designs": args.designs,
        "design_kwargs": {d: design_kwargs[d] for d in args.designs},
        **{k: getattr(args, k) for k in ("seeds", "episodes", "epochs", "horizons", "gamma", "cut", "tau", "n_spread")},
        **({"model_lag": True} if args.model_lag else {}),  # absent at the defaults: the stored runs' keys stay
        **({"collector": args.collector} if args.collector != "expert" else {}),
        "command": " ".join(["python benchmarks/oracle_value.py", *(argv if argv is not None else sys.argv[1:])]),
    }
    if 20 not in cfg["horizons"]:
        cfg["horizons"] = [*cfg["horizons"], 20]  # the default Naive and Expert of the score
    t0 = time.perf_counter()
    with scheduler.from_args(args) as pool:
        base_future = pool.submit(baselines, cfg)
        runs = RunStore(args.store).run(pool, "oracle_value", run_key(cfg), range(args.seeds), run_seed, cfg)
        base = base_future.result()
    summary = summarise(cfg, runs, base)
    print_table(cfg, summary)
    total = time.perf_counter() - t0
    print(f"   wall {total:.0f} s with {args.workers} workers, load average {os.getloadavg()[0]:.1f}")
    write_tagged(args.out, args.tag, {"config": cfg, "summary": summary, "baselines": base, "runs": runs, "wall_s": total})


if __name__ == "__main__":
    main()
