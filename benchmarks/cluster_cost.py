"""What ``python -m dvmpc_experiments all`` costs from nothing on N machines, projected from its runs' measured costs.

Every training run is one task of one core on the scheduler (:mod:`dvmpc_experiments.scheduler`), and the runs are
independent, so N machines of C cores run the longest-first schedule on N x C workers
(:func:`dvmpc_experiments.runs.schedule_seconds`). The costs are those measured when the committed results were made,
on this project's 2-core machines:

* the cart-pole's runs: each stored record's training and curve-evaluation seconds
  (``benchmarks/results/experiments/cartpole/runs/``, the experiment's default learners);
* the UGV's runs (their records are not in git): each seed's training seconds
  from the committed ``sample-efficiency`` and ``training`` results, scaled by the summary's measured process seconds
  over their sum, i.e. each run given the same share of curve evaluations.

The experiments' own evaluations after the runs (``summary.json``'s ``wall_s``) are added once: they
run on the driver's scheduler after the last run. Writes ``benchmarks/results/cluster_cost.json`` and prints the
table::

    python benchmarks/cluster_cost.py --machines 1 2 4 8 --cores 2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dvmpc_experiments.cartpole import DEFAULT_LEARNERS, run_store
from dvmpc_experiments.report import table
from dvmpc_experiments.runs import schedule_seconds

RESULTS = Path(__file__).resolve().parent / "results"
EXPERIMENTS = RESULTS / "experiments"


def cartpole_costs(runs_dir: Path) -> dict[str, list[dict[str, float]]]:
    """The default learners' stored runs, as ``learner -> [{"train_s", "eval_s"} per seed]``."""
    out: dict[str, list[dict[str, float]]] = {}
    for name in DEFAULT_LEARNERS:
        records = run_store(runs_dir).records(name)
        out[f"cartpole/{name}"] = [{"train_s": r["train_wall_s"], "eval_s": r["eval_wall_s"]} for r in records]
    return out


def ugv_costs(experiments: Path) -> dict[str, list[dict[str, float]]]:
    """Each UGV run's seeds' training seconds, scaled to the summary's measured process seconds (see the module)."""
    efficiency = json.loads((experiments / "sample-efficiency" / "sample-efficiency.json").read_text())["learners"]
    training = json.loads((experiments / "training" / "training.json").read_text())["runs"]
    train: dict[str, list[float]] = {"dvmpc_sparse": list(training["dvmpc_sparse"]["train_s"])}
    for learner in efficiency.values():
        train.setdefault(learner["run"], [float(seeds[-1]) for seeds in learner["curve"]["train_s"]])
    measured = json.loads((experiments / "summary.json").read_text())["training_runs"]["process_s"]
    scale = measured / sum(sum(seconds) for seconds in train.values())
    return {f"ugv/{run}": [{"train_s": s * scale, "eval_s": 0.0} for s in seconds] for run, seconds in train.items()}


def project(costs: dict[str, list[dict[str, float]]], machines: list[int], cores: int, after_s: float) -> list[dict]:
    """The wall time on each number of machines: the one longest-first batch of every run (``all`` schedules the UGV's
    and the cart-pole's runs together), then the experiments' evaluations; no schedule beats its longest run."""
    longest = max(r["train_s"] + r["eval_s"] for seeds in costs.values() for r in seeds)
    rows = []
    for n in machines:
        sched = schedule_seconds(costs, n * cores)
        rows.append({"machines": n, "workers": n * cores, "process_s": sched["process_s"],
                     "wall_s": sched["schedule_s"] + after_s, "longest_run_s": longest})  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--machines", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--cores", type=int, default=2, help="cores per machine (one run per core)")
    parser.add_argument("--out", type=Path, default=RESULTS / "cluster_cost.json")
    args = parser.parse_args(argv)
    summary = json.loads((EXPERIMENTS / "summary.json").read_text())
    after_s = sum(v for k, v in summary["wall_s"].items() if k != "training runs")
    costs = {**ugv_costs(EXPERIMENTS), **cartpole_costs(EXPERIMENTS / "cartpole" / "runs")}
    rows = project(costs, args.machines, args.cores, after_s)
    hours = lambda s: f"{s / 3600:.2f}"  # noqa: E731
    print(table(["machines", "workers", "process hours", "wall hours", "longest run (h)"],
                [[r["machines"], r["workers"], hours(r["process_s"]), hours(r["wall_s"]), hours(r["longest_run_s"])]
                 for r in rows]))  # fmt: skip
    command = "python benchmarks/cluster_cost.py " + " ".join(argv or [])
    per_run = {name: [r["train_s"] + r["eval_s"] for r in seeds] for name, seeds in costs.items()}
    args.out.write_text(json.dumps({"command": command.strip(), "cores": args.cores, "rows": rows, "per_run_s": per_run,
                                    "after_runs_s": after_s}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
