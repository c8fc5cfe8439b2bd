"""The one scheduler of every experiment and benchmark: local processes by default, Ray tasks for a cluster.

Every run here is a pure function of its arguments (a seed, a spec, an output folder): it sets its own seeds and
torch's threads, and writes only its own files. So a scheduler only has to call ``fn(*task)`` somewhere and hand the
result back, and the backend cannot change a result:

* ``"local"`` (the default, nothing to set up): a pool of ``workers`` processes of this machine
  (:class:`concurrent.futures.ProcessPoolExecutor`), or the calling process itself with ``workers <= 1``;
* ``"ray"`` (the ``[cluster]`` extra): each task a Ray task of one CPU. Without an ``address``, ``ray.init`` starts a
  local Ray with ``workers`` CPUs; with one (``"auto"``, or ``"ray://<head>:10001"``) it joins that cluster, whose
  nodes need this package installed as here (``pip install -e ".[cluster]"``), and whose output folder must be one
  shared path (the runs write their records there).

Ray is started once per process and kept, since an experiment schedules several batches (its runs, then its
evaluations) and a start costs seconds.

Example::

    with Scheduler("ray", workers=2) as pool:
        futures = [pool.submit(train_seed, name, seed) for seed in range(5)]
        records = [f.result() for f in futures]
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

BACKENDS: tuple[str, ...] = ("local", "ray")


def default_workers() -> int:
    """Two processes, or the cores if fewer: the machines here have two."""
    return min(2, os.cpu_count() or 1)


def _call(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``: the one Ray task, so that any callable (a builtin too) runs as one, pickled with its arguments."""
    return fn(*args)


class Done:
    """A value already at hand (a call made here, or a stored result), with the :class:`~concurrent.futures.Future`
    method the callers use."""

    def __init__(self, value: Any) -> None:
        self._value = value

    def result(self) -> Any:
        return self._value


class _RayFuture:
    """A Ray task's object ref behind the :class:`~concurrent.futures.Future` method the callers use."""

    def __init__(self, ref: Any) -> None:
        self._ref = ref

    def result(self) -> Any:
        import ray

        return ray.get(self._ref)


@dataclass(frozen=True)
class Task:
    """One call to schedule, ``fn(*args)``, with a rough cost (any unit: only the order counts), so that a batch can
    start its longest calls first and keep every worker busy to the end."""

    cost: float
    fn: Callable[..., Any]
    args: tuple[Any, ...]


class Scheduler:
    """Runs ``fn(*args)`` calls on the chosen backend (see the module); a context manager.

    :param backend: ``"local"`` or ``"ray"`` (:data:`BACKENDS`)
    :param workers: processes at once: the local pool's size (``<= 1``: in this process), or the CPUs of a local Ray
        (ignored when joining a cluster, whose CPUs are its own); ``None``: :func:`default_workers`
    :param address: the Ray cluster to join (``ray.init(address=...)``); ``None``: a local Ray. Only with ``"ray"``.
    """

    def __init__(self, backend: str = "local", workers: int | None = None, address: str | None = None) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r} is not allowed; allowed: {BACKENDS}.")
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)):
            raise ValueError(f"workers={workers!r} must be an int or None.")
        if address is not None and backend != "ray":
            raise ValueError(f"address={address!r} needs backend='ray' (got {backend!r}).")
        if backend == "ray":
            try:
                import ray  # noqa: F401
            except ImportError as err:
                raise ImportError("backend='ray' needs Ray: pip install -e '.[cluster]'") from err
        self.backend, self.address = backend, address
        self.workers = default_workers() if workers is None else workers
        self._pool: ProcessPoolExecutor | None = None
        self._remote: Any = None  # the Ray task of _call, made once Ray is up

    def __repr__(self) -> str:
        return f"Scheduler(backend={self.backend!r}, workers={self.workers}, address={self.address!r})"

    def __enter__(self) -> Scheduler:
        if self.backend == "local" and self.workers > 1:
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        elif self.backend == "ray":
            self._start_ray()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _start_ray(self) -> None:
        import ray

        if ray.is_initialized():
            return
        if self.address is None:
            # Ray runs its workers at niceness 15 by default, below every other process of the machine; a run here
            # is the machine's main work, and gets the same share of a core as a local pool's process.
            ray.init(num_cpus=max(self.workers, 1), include_dashboard=False, log_to_driver=True, logging_level="ERROR",
                     _system_config={"worker_niceness": 0})  # fmt: skip
        else:
            ray.init(address=self.address, log_to_driver=True, logging_level="ERROR")

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future | Done | _RayFuture:
        """Start ``fn(*args)``; the returned object's ``result()`` waits for its value (and raises its error). Inside
        ``with``; outside it (or with one local worker) the call runs here and now."""
        if self.backend == "ray":
            self._start_ray()
            import ray

            if self._remote is None:  # one CPU per task: one seed per core, as the local pool runs them
                self._remote = ray.remote(num_cpus=1, max_retries=0)(_call)
            return _RayFuture(self._remote.remote(fn, *args))
        if self._pool is None:
            return Done(fn(*args))
        return self._pool.submit(fn, *args)

    def map(self, fn: Callable[..., Any], tasks: Sequence[tuple[Any, ...]]) -> list[Any]:
        """``[fn(*task) for task in tasks]``, run on the backend, in the order of the tasks."""
        futures = [self.submit(fn, *task) for task in tasks]
        return [f.result() for f in futures]

    def run(self, tasks: Sequence[Task]) -> list[Any]:
        """Every task's result, in the order of the tasks; started longest first (the largest ``cost``), which both
        backends keep: the local pool starts its calls in submission order, and Ray its queued tasks."""
        order = sorted(range(len(tasks)), key=lambda i: -tasks[i].cost)
        futures = {i: self.submit(tasks[i].fn, *tasks[i].args) for i in order}
        return [futures[i].result() for i in range(len(tasks))]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scheduler's command-line options, the same in every experiment and benchmark: ``--workers``,
    ``--backend`` and ``--address``."""
    workers = "processes at once, or a local Ray's CPUs (default: 2, or the cores if fewer)"
    parser.add_argument("--workers", type=int, default=default_workers(), help=workers)
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes, or Ray tasks ([cluster])")
    address = "with --backend ray: the cluster to join (ray.init's address, e.g. auto); default: a local Ray"
    parser.add_argument("--address", default=None, help=address)


def from_args(args: argparse.Namespace) -> Scheduler:
    """The :class:`Scheduler` of parsed :func:`add_arguments` options."""
    return Scheduler(args.backend, args.workers, args.address)
