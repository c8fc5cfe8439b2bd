"""Cart-pole horizon benchmark: what the MPC's horizon N leaves to the value, with and without gated actor updates.

Two tables, written to ``benchmarks/results/cartpole_horizons.json`` (and ``.md``):

* **Untrained** (no training): success on the 10 hanging evaluation starts of the cart-pole experiment for Naive,
  Expert, and the untrained TDMPC and DMPC (the zoo entries' value before any data) at N = 5, 10, 20, 40 (0.25 to
  2 s), with today's value prior (the pole's energy in the value input, the LQR cost-to-go in the dense entry's
  envelope) and with the five-entry value before it. Success is the same measure for both rewards
  (``cartpole_envs.success.held_upright``).
* **Learning** (from the cart-pole experiment's stored runs, 5 seeds each): dense TDMPC (10k steps) and sparse DMPC
  (40k) at each N, each with the package's default gate and ungated (``gate_every=0``): the final success pooled and per
  seed, each seed's lowest success after 5k steps and its worst drop below its best earlier point after 5k, and the
  gate's env steps (its evaluations, counted apart from the training steps).

Examples::

    python benchmarks/cartpole_horizons.py --train                # train the missing runs (stored ones reused), then tabulate
    python benchmarks/cartpole_horizons.py --horizons 10 40       # only some horizons (untrained and learning)
    python benchmarks/cartpole_horizons.py --runs DIR             # runs of a `python -m dvmpc_experiments.cartpole --out` DIR

The runs are those of ``python -m dvmpc_experiments.cartpole --learners ... --variant NAME:BASE:JSON`` (this script
prints the command); at its zoo entry's horizon a plain learner is the experiment's own (``dvmpc_dense`` at N = 5,
``dmpc_sparse`` at N = 10), every other run is ``<learner>_n<N>[_gate]``. The runs of the five-entry value are the
``*_noenergy`` learners of :data:`BEFORE`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from dvmpc_experiments import cartpole, scheduler
from dvmpc_experiments.report import jsonable, table
from dvmpc_experiments.sample_efficiency import worst_drop

RESULTS = Path(__file__).resolve().parent / "results"
RUNS = RESULTS / "experiments"
HORIZONS: tuple[int, ...] = (5, 10, 20, 40)
BASES: dict[str, str] = {"dense": "dvmpc_dense", "sparse": "dmpc_sparse"}
ENV_IDS: dict[str, str] = {"dense": cartpole.DENSE_ID, "sparse": cartpole.SPARSE_ID}
EXTRA: dict[str, str] = {
    "dense, N = 5, gated without the gate's episodes in the replay (4 seeds)": "dvmpc_dense_gate_noreplay",
    "dense, N = 5, DMPC": "dvmpc_dense_dmpc_gated",
    "dense, N = 5, without the goal hint": "dvmpc_dense_nohint_gated",
    "dense, N = 5, DMPC, without the goal hint": "dvmpc_dense_dmpc_nohint_gated",
    "dense, N = 5, gated without the confirmation": "dvmpc_dense_confirm0",
    "sparse, N = 10, gated without the confirmation": "dmpc_sparse_confirm0",
    "sparse, N = 40, gated without the confirmation": "dmpc_sparse_n40_gated_confirm0",
    "dense, N = 5, DMPC, gated without the confirmation": "dvmpc_dense_dmpc_gated_confirm0",
    "dense, N = 5, without the goal hint, gated without the confirmation": "dvmpc_dense_nohint_gated_confirm0",
    "dense, N = 5, DMPC, without the goal hint, gated without the confirmation": "dvmpc_dense_dmpc_nohint_gated_confirm0",
    "dense, N = 5, DMPC, ungated": "dvmpc_dense_dmpc",
    "dense, N = 5, without the goal hint, ungated": "dvmpc_dense_nohint",
    "dense, N = 5, DMPC, without the goal hint, ungated": "dvmpc_dense_dmpc_nohint",
    "dense, N = 5, without the LQR prior, ungated": "dvmpc_dense_nolqr",
}
"""Further stored runs tabulated when present: the gate without its episodes in the replay (``'dvmpc_dense_gate_noreplay:
dvmpc_dense:{"gate_to_replay": false}'``), the other actor and the goal-less model gated (``dvmpc_dense_dmpc_gated``,
``dvmpc_dense_nohint_gated``, ``dvmpc_dense_dmpc_nohint_gated``: the ungated runs' overrides without ``gate_every``);
the gate without its confirmation (``<learner>_confirm0``, the learner's overrides and ``"gate_confirm_episodes": 0``,
the default before);
and the other actor, the goal-less model and no LQR prior, each ungated (``python -m
dvmpc_experiments.cartpole --variant 'dvmpc_dense_dmpc:dvmpc_dense:{"policy_kwargs": {"mode": "dmpc"}, "gate_every":
0}'``, ``'dvmpc_dense_nohint:dvmpc_dense:{"goal_hint": false, "gate_every": 0}'``,
``dvmpc_dense_dmpc_nohint`` with both, ``'dvmpc_dense_nolqr:dvmpc_dense:{"policy_kwargs": {"value_lqr_weight": 0.0},
"gate_every": 0}'``)."""
BEFORE: dict[str, str] = {
    "dense, N = 5": "dvmpc_dense_n5_noenergy",
    "dense, N = 5, gated": "dvmpc_dense_n5_gate_noenergy",
    "dense, N = 5, DMPC": "dvmpc_dense_n5_dmpc_noenergy",
    "dense, N = 40": "dvmpc_dense_n40_noenergy",
    "dense, N = 40, DMPC": "dvmpc_dense_n40_dmpc_noenergy",
    "dense, N = 40, without the goal hint": "dvmpc_dense_n40_nohint_noenergy",
    "dense, N = 40, DMPC, without the goal hint": "dvmpc_dense_n40_dmpc_nohint_noenergy",
    "sparse, N = 10": "dmpc_sparse_n10_noenergy",
    "sparse, N = 10, gated": "dmpc_sparse_n10_gate_noenergy",
    "sparse, N = 40": "dmpc_sparse_n40_noenergy",
    "sparse, N = 40, gated": "dmpc_sparse_n40_gate_noenergy",
    "sparse, N = 40, gated with 10 starts every 4,000 steps": "dmpc_sparse_n40_gate10_noenergy",
}
"""The stored runs of the five-entry value ``[x, cos, sin, x_dot, theta_dot]`` without the LQR prior, the design
before: each is a variant of the dense or sparse learner with its horizon (and gate, mode or goal hint) and
:data:`FIVE_ENTRY` in its overrides, e.g. ``'dmpc_sparse_n40_noenergy:dmpc_sparse:{"policy_kwargs": {"horizon": 40,
"value_lqr_weight": 0.0}, "model": {"value_energy": false}, "gate_every": 0}'``. They were made before the gate was
on by default, so their overrides say what they ran with: ``gate_every=0``, or for the gated ones (3 or 10 starts at a
fixed interval) ``gate_first`` equal to ``gate_every``."""
FIVE_ENTRY: dict[str, Any] = {"model": {"value_energy": False}, "policy_kwargs": {"value_lqr_weight": 0.0}}
"""The overrides of the design before (the five-entry value input, no LQR prior)."""
AFTER = 5000
"""The curve points from this many env steps on are checked for drops (the issue's M5)."""


def entry_horizon(reward: str) -> int:
    """The horizon of the zoo entry a learner is built from."""
    return int(cartpole.entry_hyperparams("dvmpc", ENV_IDS[reward], {"policy_kwargs": {}}, {})["policy_kwargs"]["horizon"])


def learner(reward: str, horizon: int, gated: bool) -> tuple[str, str | None]:
    """``(name, --variant text or None)`` of the run of one reward, horizon and gating. Gated is the package's
    default: at its entry's horizon that is the experiment's own learner, else ``<learner>_n<N>_gated``. Ungated
    (``gate_every=0``, the paper's algorithm) it is ``<learner>_ungated`` or ``<learner>_n<N>``."""
    base = BASES[reward]
    at_entry = horizon == entry_horizon(reward)
    if at_entry and gated:
        return base, None
    name = (base + "_ungated") if at_entry else (f"{base}_n{horizon}" + ("_gated" if gated else ""))
    overrides: dict[str, Any] = {} if at_entry else {"policy_kwargs": {"horizon": horizon}}
    if not gated:
        overrides["gate_every"] = 0
    return name, f"{name}:{base}:{json.dumps(overrides)}"


def untrained_row(horizon: int) -> dict[str, Any]:
    """Success and dense return of Naive, Expert, and the untrained TDMPC and DMPC of the dense entry (today's prior,
    then the five-entry value as ``tdmpc_before``/``dmpc_before``) at one horizon."""
    th.set_num_threads(1)
    out: dict[str, Any] = {}
    for suffix, overrides in (("", {}), ("_before", FIVE_ENTRY)):
        with tempfile.TemporaryDirectory() as logs:
            given = {**overrides, "policy_kwargs": {**overrides.get("policy_kwargs", {}), "horizon": horizon}}
            hyper = cartpole.entry_hyperparams("dvmpc", cartpole.DENSE_ID, given, {})
            model = cartpole.build_model("dvmpc", cartpole.DENSE_ID, logs, seed=0, hyperparams=hyper)
        for mode in ("naive", "expert", "tdmpc", "dmpc") if not suffix else ("tdmpc", "dmpc"):
            res = cartpole.evaluate(model.policy.clone(mode), cartpole.DENSE_ID, {}, cartpole.EVAL_SEEDS)
            out[mode + suffix] = {"success": res["success"], "dense_return": res["dense_return"]}
    return out


def gate_settings(run: dict[str, Any]) -> dict[str, int]:
    """The gate's interval and confirmation starts a stored run was made with (its overrides, else the package defaults
    it was signed with; a run signed before the confirmation existed ran without one)."""
    sig = run["signature"]
    defaults, overrides = sig.get("defaults", {}).get("DVMPC", {}), sig.get("overrides", {})
    pick = lambda key, old: int(overrides.get(key, defaults.get(key, old)))  # noqa: E731
    return {"gate_every": pick("gate_every", 0), "gate_confirm_episodes": pick("gate_confirm_episodes", 0)}


def curve_stats(run: dict[str, Any]) -> dict[str, float]:
    """A run's final success, its lowest success after ``AFTER`` steps and its worst drop below its best earlier point."""
    steps, success = [p["steps"] for p in run["curve"]], [p["success"] for p in run["curve"]]
    late = worst_drop(steps, success, AFTER)
    return {"final": float(success[-1]), "min_after": late["lowest"], "worst_drop": late["worst_drop"]}


def learning_row(runs_dir: Path, name: str) -> dict[str, Any] | None:
    """The stored runs of one learner, summarised (``None`` if none is stored)."""
    runs = cartpole.run_store(runs_dir).records(name)
    if not runs:
        return None
    stats = [curve_stats(r) for r in runs]
    pooled = [e["success"] for r in runs for e in r["curve"][-1]["episodes"]]
    return {
        "seeds": [r["seed"] for r in runs],
        "steps": runs[0]["curve"][-1]["steps"],
        "final_pooled": float(np.mean(pooled)),
        **{key: [s[key] for s in stats] for key in ("final", "min_after", "worst_drop")},
        "gate_env_steps": [r["gate"]["env_steps"] for r in runs if "gate" in r],
        "gate_acceptances": [sum(d["accepted"] for d in r["gate"]["decisions"]) for r in runs if "gate" in r],
        "gate_confirm_episodes": sorted({g["gate_confirm_episodes"] for g in map(gate_settings, runs) if g["gate_every"]}),
    }


def _learning_rows(rows: dict[str, Any]) -> list[list[str]]:
    out = []
    for key, row in rows.items():
        if row is None:
            continue
        fmt = lambda xs: " ".join(f"{x:.1f}" for x in xs)  # noqa: E731
        gate = f"{np.mean(row['gate_env_steps']):,.0f}" if row["gate_env_steps"] else "-"
        confirm = " ".join(map(str, row.get("gate_confirm_episodes", []))) or "-"
        out.append([key, f"{row['steps']:,}", f"{row['final_pooled']:.0%}", fmt(row["final"]), fmt(row["min_after"]),
                    fmt(row["worst_drop"]), gate, confirm])  # fmt: skip
    return out


def markdown(result: dict[str, Any]) -> str:
    untrained = result["untrained"]
    modes = ("naive", "expert", "tdmpc", "dmpc", "tdmpc_before", "dmpc_before")
    rows = [[n, *(f"{untrained[str(n)][m]['success']:.0%}" for m in modes)] for n in result["horizons"]]
    head = ["learner", "env steps", "final (pooled)", "final per seed", "lowest after 5k", "worst drop",
            "gate env steps (mean)", "confirmation starts"]  # fmt: skip
    parts = ["Untrained (10 hanging starts, success; the dense entry's value, today's prior and the five-entry value "
             "before it):", "",
             table(["N", "naive", "expert", "tdmpc (untrained)", "dmpc (untrained)", "tdmpc, five-entry value",
                    "dmpc, five-entry value"], rows), "",
             "Learning, today's value prior (5 seeds; per seed: final, lowest after 5k, worst drop after 5k):", "",
             table(head, _learning_rows(result["learning"])), "",
             "Learning, the five-entry value before it:", "",
             table(head, _learning_rows(result["learning_before"]))]  # fmt: skip
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--horizons", type=int, nargs="+", default=list(HORIZONS))
    parser.add_argument("--runs", type=Path, default=RUNS, help="the cart-pole experiment's --out folder")
    parser.add_argument("--train", action="store_true", help="train the learning runs that are not stored yet")
    scheduler.add_arguments(parser)
    parser.add_argument("--out", type=Path, default=RESULTS / "cartpole_horizons.json")
    args = parser.parse_args(argv)
    names = {f"{r}, N = {n}{'' if g else ', ungated'}": learner(r, n, g) for r in BASES for n in args.horizons for g in (1, 0)}
    variants = [v for _, v in names.values() if v is not None]
    command = "python -m dvmpc_experiments.cartpole --learners dvmpc_dense dmpc_sparse " + " ".join(
        f"--variant '{v}'" for v in variants)  # fmt: skip
    runs_arg = os.path.relpath(args.runs)  # as typed from the checkout, no machine's own path in the results
    command += f" --out {runs_arg}"
    print(f"learning runs: {command}")
    if args.train:
        cartpole.experiment(args.runs, scheduler=scheduler.from_args(args), learners=list(BASES.values()), variants=variants)
    with scheduler.from_args(args) as pool:
        untrained = dict(zip(map(str, args.horizons), pool.map(untrained_row, [(n,) for n in args.horizons]), strict=True))
    runs_dir = args.runs / cartpole.NAME / "runs"
    invocation = "python benchmarks/cartpole_horizons.py " + " ".join(argv if argv is not None else sys.argv[1:])
    result = {"horizons": args.horizons, "untrained": untrained,
              "learning": {key: learning_row(runs_dir, name) for key, name in
                           {**{k: n for k, (n, _) in names.items()}, **EXTRA}.items()},
              "learning_before": {key: learning_row(runs_dir, name) for key, name in BEFORE.items()},
              "learning_command": command,
              "command": invocation}  # fmt: skip
    text = markdown(result)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(jsonable(result), indent=1))
    args.out.with_suffix(".md").write_text(text + "\n")


if __name__ == "__main__":
    main()
