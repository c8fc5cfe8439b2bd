"""The one scheduler (``dvmpc_experiments.scheduler``): its results are the calls' own, in order, on every backend, and
a bad setting is named before any run."""

from __future__ import annotations

import argparse
import os

import pytest

from dvmpc_experiments.config import make_config
from dvmpc_experiments.scheduler import BACKENDS, Scheduler, Task, add_arguments, from_args


def _work(seed: int, scale: float) -> tuple[int, float, int]:
    # What a run returns: a function of its arguments only (and the process it ran in, to tell the backends apart).
    return seed, seed * scale + 0.5, os.getpid()


TASKS = [(seed, 1.5) for seed in range(5)]
EXPECTED = [(seed, seed * 1.5 + 0.5) for seed in range(5)]


def test_one_local_worker_runs_in_this_process_in_order() -> None:
    with Scheduler("local", workers=1) as pool:
        out = pool.map(_work, TASKS)
    assert [o[:2] for o in out] == EXPECTED
    assert {o[2] for o in out} == {os.getpid()}


def test_local_workers_run_in_other_processes_and_keep_the_order() -> None:
    with Scheduler("local", workers=2) as pool:
        future = pool.submit(_work, 7, 2.0)
        out = pool.map(_work, TASKS)
        assert future.result()[:2] == (7, 14.5)
    assert [o[:2] for o in out] == EXPECTED
    assert os.getpid() not in {o[2] for o in out}


def test_a_batch_starts_its_longest_tasks_first_and_returns_in_task_order() -> None:
    started: list[str] = []

    def call(name: str) -> str:
        started.append(name)
        return name.upper()

    tasks = [Task(1.0, call, ("short",)), Task(30.0, call, ("long",)), Task(5.0, call, ("middle",))]
    with Scheduler("local", workers=1) as pool:  # in this process, so the start order is observable
        assert pool.run(tasks) == ["SHORT", "LONG", "MIDDLE"]
    assert started == ["long", "middle", "short"]


def test_the_cluster_projection_is_the_longest_first_schedule() -> None:
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "cluster_cost.py"
    spec = importlib.util.spec_from_file_location("cluster_cost", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    # Runs of 5, 4, 3 and 3 s (one with 1 s of evaluations): on 2 workers 6 | 4 + 3 | + 3 -> 9; on 4 the longest, 6.
    costs = {"a": [{"train_s": 5.0, "eval_s": 1.0}, {"train_s": 4.0, "eval_s": 0.0}],
             "b": [{"train_s": 3.0, "eval_s": 0.0}, {"train_s": 3.0, "eval_s": 0.0}]}  # fmt: skip
    rows = module.project(costs, [1, 2], cores=2, after_s=0.5)
    assert [(r["workers"], r["wall_s"], r["process_s"], r["longest_run_s"]) for r in rows] == [(2, 9.5, 16.0, 6.0),
                                                                                               (4, 6.5, 16.0, 6.0)]


def test_an_error_in_a_task_reaches_the_caller() -> None:
    with Scheduler("local", workers=2) as pool, pytest.raises(TypeError, match="concatenate"):
        pool.map(_work, [(1, "x")])  # 1 * "x" + 0.5


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"backend": "dask"}, "backend='dask' is not allowed; allowed: ('local', 'ray')"),
        ({"backend": "local", "address": "auto"}, "address='auto' needs backend='ray'"),
        ({"backend": "local", "workers": 1.5}, "workers=1.5 must be an int or None"),
        ({"backend": "local", "workers": True}, "workers=True must be an int or None"),
    ],
)
def test_a_bad_setting_is_named(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Scheduler(**kwargs)


def test_the_experiments_config_checks_its_scheduler_before_any_run_and_keys_runs_without_it() -> None:
    with pytest.raises(ValueError, match="backend='slurm' is not allowed"):
        make_config(quick=True, backend="slurm")
    local, other = make_config(quick=True, workers=1), make_config(quick=True, workers=2)
    assert all(local.key(run) == other.key(run) for run in local.runs)  # a stored run is reused on any scheduler
    assert repr(local.scheduler()) == "Scheduler(backend='local', workers=1, address=None)"


def test_the_command_line_options() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    sched = from_args(parser.parse_args(["--workers", "3", "--backend", "local"]))
    assert (sched.backend, sched.workers, sched.address) == ("local", 3, None)
    assert parser.parse_args([]).backend == "local" and BACKENDS == ("local", "ray")
    with pytest.raises(SystemExit):
        parser.parse_args(["--backend", "dask"])


def test_ray_runs_the_same_calls_to_the_same_results() -> None:
    pytest.importorskip("ray")
    # Ray's workers import a task's function by its module, which a test module is not: builtins stand in for runs.
    with Scheduler("ray", workers=2) as pool:
        out = pool.map(pow, [(seed, 2, 7) for seed in range(5)])
        pids = pool.map(os.getpid, [()] * 4)
        with pytest.raises(TypeError, match="unsupported operand"):
            pool.submit(pow, "x", 2).result()
    assert out == [pow(seed, 2, 7) for seed in range(5)]
    assert os.getpid() not in pids
