"""Reproduce the paper's experiments on the UGV, and the protocol on the second robot (cart-pole swing-up):
``python -m dvmpc_experiments <experiment> [--seeds K] [--quick] [--out DIR]``.

Experiments (each writes ``DIR/<experiment>/<experiment>.json``, its PNGs and ``<experiment>.md``):

* ``mismatch``: return and lateral RMSE against tau (the paper's Figure 2), :mod:`dvmpc_experiments.mismatch`;
* ``training``: return against env steps and wall-clock seconds, dense and sparse, with the value surfaces (Figure
  3), :mod:`dvmpc_experiments.training`;
* ``paths``: cumulative reward and lateral error along the paths (Figures 4 and 5), :mod:`dvmpc_experiments.paths`;
* ``sample-efficiency``: DVMPC against SAC, TD3 and PPO in env steps and wall time,
  :mod:`dvmpc_experiments.sample_efficiency`;
* ``cartpole``: DVMPC (dense TDMPC, sparse DMPC) against SAC on the cart-pole swing-up, in success rate against env
  steps, :mod:`dvmpc_experiments.cartpole` (its runs are its own, in ``DIR/cartpole/runs/``);
* ``all``: every one of them, then ``DIR/summary.md``, ``summary.json`` and ``summary.png``.

The training runs they need come first, the UGV's and the cart-pole's in one batch, longest first, one process per seed
on ``--workers`` cores (``--backend ray``: as Ray tasks, on a local Ray or with ``--address`` on a cluster;
:mod:`dvmpc_experiments.scheduler`), and are stored in ``DIR/runs/`` (the cart-pole's in ``DIR/cartpole/runs/``)
(reused by the next command with the same settings, so that an interrupted reproduction resumes). ``--quick`` runs
the same protocol at a tiny budget (one seed, a few hundred steps, 5 s episodes), a smoke test of the whole pipeline.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from dvmpc_experiments import cartpole, mismatch, paths, plotting, sample_efficiency, scheduler, training
from dvmpc_experiments.config import Config, make_config
from dvmpc_experiments.report import jsonable, table
from dvmpc_experiments.runs import schedule_seconds, train_runs

EXPERIMENTS: dict[str, Any] = {
    "mismatch": mismatch,
    "training": training,
    "paths": paths,
    "sample-efficiency": sample_efficiency,
    "cartpole": cartpole,
}
"""Every experiment module: ``NAME``, ``RUNS`` (the training runs it needs), ``run(out, cfg)`` and ``markdown``."""


def _steps_to(reach: list[dict[str, float] | None] | None) -> str:
    """The median env steps of the seeds that reached a level ("-": not a learner)."""
    if reach is None:
        return "-"
    hits = [r["steps"] for r in reach if r is not None]
    return f"{np.median(hits):,.0f}" if hits else "not reached"


def summary_rows(results: dict[str, dict[str, Any]], train_tau: float) -> list[list[str]]:
    """One row per controller: score and lateral RMSE at the training tau, where it first failed under mismatch, and
    the env steps it needed to reach Expert's return and the oracle's."""
    ctrl = results["mismatch"]["controllers"]
    learners = results["sample-efficiency"]["learners"]
    rows = []
    for name, c in ctrl.items():
        at = c["per_tau"][str(train_tau)]
        failed = [c["first_off_track_tau"], c["first_loop_tau"]]
        first = min((t for t in failed if t is not None), default=None)
        reach = [_steps_to(learners.get(name, {}).get("reach", {}).get(level)) for level in ("Expert", "oracle")]
        rows.append([name, f"{np.mean(at['score']):.2f}", f"{np.mean(at['lateral_rmse']):.3f}",
                     "never" if first is None else f"{first:g}", *reach])  # fmt: skip
    return rows


def write_summary(out: Path, cfg: Config, results: dict[str, dict[str, Any]], walls: dict[str, float],
                  cost: dict[str, float]) -> str:  # fmt: skip
    """``summary.md`` (the headline table, then every experiment's tables), ``summary.json`` and ``summary.png``."""
    header = [
        "controller",
        f"score at tau = {cfg.train_tau}",
        f"lateral RMSE at tau = {cfg.train_tau} [m]",
        "first leaves the track or loops at tau",
        "env steps to Expert's return (median)",
        "env steps to the oracle's return (median)",
    ]
    rows = summary_rows(results, cfg.train_tau)
    parts = [f"# Experiments{' (quick)' if cfg.quick else ''}", "", "## The UGV (the paper's robot)", "",
             table(header, rows), ""]
    parts += [f"wall time of this command: {', '.join(f'{k} {v:.0f} s' for k, v in walls.items())}", ""]
    parts += [f"the UGV training runs as measured when trained: {cost['process_s']:.0f} process seconds, "
              f"{cost['schedule_s']:.0f} s on {cfg.workers} workers (longest first)", ""]  # fmt: skip
    cart = results["cartpole"]
    cart_rows = cartpole.headline_rows(cart)
    parts += ["## The second robot: cart-pole swing-up", "", table(cartpole.HEADLINE_HEADER, cart_rows),
              "", f"its training runs as measured when trained: {cart['training_runs']['process_s']:.0f} process seconds, "
              f"{cart['training_runs']['schedule_s']:.0f} s on {cfg.workers} workers", ""]  # fmt: skip
    for name, module in EXPERIMENTS.items():
        parts += [f"## {name}", "", module.markdown(results[name]), ""]
    text = "\n".join(parts)
    (out / "summary.md").write_text(text)
    record = {"header": header, "rows": rows, "wall_s": walls, "training_runs": cost,
              "cartpole": {"header": cartpole.HEADLINE_HEADER, "rows": cart_rows,
                           "training_runs": cart["training_runs"]}}  # fmt: skip
    (out / "summary.json").write_text(json.dumps(jsonable(record), indent=1))
    plotting.plot_summary(header, rows, out / "summary.png")
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m dvmpc_experiments", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("experiment", choices=[*EXPERIMENTS, "all"])
    parser.add_argument("--seeds", type=int, default=None, help="seeds of every run (default: 5 DVMPC, 3 model-free)")
    parser.add_argument("--quick", action="store_true", help="a tiny budget: one seed, a few hundred steps")
    parser.add_argument("--out", type=Path, default=Path("experiments_out"), help="output folder")
    scheduler.add_arguments(parser)
    args = parser.parse_args(argv)
    cfg = make_config(args.quick, args.seeds, args.workers, args.backend, args.address)
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    args.out.mkdir(parents=True, exist_ok=True)

    walls: dict[str, float] = {}
    t0 = time.perf_counter()
    runs = list(dict.fromkeys(run for name in names for run in EXPERIMENTS[name].RUNS))
    # The cart-pole's runs are its own (stored in its folder), but independent of the UGV's: one batch keeps every
    # worker busy until the last run, rather than two batches that each end on one long SAC run.
    others = cartpole.tasks(args.out, cfg) if "cartpole" in names else []
    records = train_runs(args.out, cfg, runs, others)
    walls["training runs"] = time.perf_counter() - t0
    print(f"training runs {', '.join(runs)}: {walls['training runs']:.0f} s", flush=True)
    results = {}
    for name in names:
        t1 = time.perf_counter()
        results[name] = EXPERIMENTS[name].run(args.out, cfg)
        walls[name] = time.perf_counter() - t1
        print(f"\n## {name} ({walls[name]:.0f} s)\n\n{EXPERIMENTS[name].markdown(results[name])}", flush=True)
    if args.experiment == "all":
        write_summary(args.out, cfg, results, walls, schedule_seconds(records, cfg.workers))
        print(f"\nsummary in {args.out / 'summary.md'}; total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
