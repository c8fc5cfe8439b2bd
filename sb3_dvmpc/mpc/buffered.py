"""CasADi functions bound to numpy arrays through their buffer API, as the control step calls them.

A call through ``Function.buffer()`` reads its inputs from, and writes its outputs into, arrays bound once: no
argument conversion per call, which would cost more than the small functions of an RTI step themselves. Every array
here is bound for the object's lifetime, so it is written in place (``np.copyto``, slices), never reassigned.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np


def bind(fn: ca.Function, args: Sequence[np.ndarray], results: Sequence[np.ndarray]) -> tuple[Any, Callable[[], None]]:
    """``fn``'s buffer with ``args[i]`` bound to input ``i`` and ``results[j]`` to output ``j``, and its evaluator."""
    buffer, evaluate = fn.buffer()
    for i, a in enumerate(args):
        buffer.set_arg(i, memoryview(a))
    for j, r in enumerate(results):
        buffer.set_res(j, memoryview(r))
    return buffer, evaluate


class BufferedFunction:
    """A CasADi function with numpy arrays bound to its buffer: ``args[i]`` in, ``outs[j]`` out (flat, ``nnz`` long)."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.buffer, self._eval = bind(fn, self.args, self.outs)

    def __call__(self) -> int:
        """Evaluate; returns CasADi's return code (0 on success)."""
        self._eval()
        return self.buffer.ret()


@dataclass
class WarmStart:
    """One env's previous plan, kept to start the next step from."""

    z: np.ndarray  # (N+1, nx+nu) the plan in StepFunction.z's layout
    x_tail: np.ndarray  # (nx,) F(x_N, u_{N-1}): the shifted plan's appended state
    obs: np.ndarray  # (obs_dim,) the observation the plan was made for


class StepFunction:
    """The fused SQP iteration of one mode, with numpy arrays bound to its buffer.

    The plan lives in a padded ``(N+1, nx+nu)`` array ``z`` (row k is ``[x_k u_k]``, row N's input part unused): its
    first ``nw`` entries are the contiguous ``w`` the function reads, and ``xs``/``us`` are views of its states and
    inputs, so the warm start is shifted and the result read without reshuffling.

    The ``prepare`` function (:func:`~sb3_dvmpc.mpc.transcription.build_prepare_function`) has its results bound to
    this object's ``z``, ``x0`` and ``ref``: one call splits the observation, shifts the warm start, checks it and
    writes the initial guess in place. The step function's ``action`` output is the plan's env action.
    """

    FEAS_TOL: float = 1e-5
    """Largest constraint violation of a QP step that counts as solved (scaled as in the step function's output)."""

    def __init__(self, fn: ca.Function, n: int, nx: int, nu: int, prepare: ca.Function) -> None:
        self.fn = fn
        self.z = np.zeros((n + 1, nx + nu))
        self.w = self.z.reshape(-1)[: n * (nx + nu) + nx]  # a view: z is C-contiguous
        self.xs = self.z[:, :nx]  # (N+1, nx) view
        self.us = self.z[:n, nx:]  # (N, nu) view
        self.x0, self.ref, self.theta = (np.zeros(fn.nnz_in(i)) for i in range(1, 4))
        self.params = np.zeros(fn.nnz_in(4))  # the model's parameters, read by the step and the prepare functions
        self.outs = {name: np.zeros(fn.nnz_out(name)) for name in fn.name_out()}
        self._buf, self._eval = bind(fn, (self.w, self.x0, self.ref, self.theta, self.params), list(self.outs.values()))
        self._called = False
        self.w_next, self.cost, self.violation = self.outs["w_next"], self.outs["cost"], self.outs["violation"]
        self.x_tail, self.finite = self.outs["x_tail"], self.outs["finite"]
        self.action = self.outs["action"]
        self.prepare_fn = prepare
        # Inputs: the observation, the warm start (previous observation, plan, appended state, a 0/1 flag), and the
        # model's parameters (the step's own array).
        self.p_obs, self.p_obs_prev, self.p_z, self.p_tail, self.p_has = (np.zeros(prepare.nnz_in(i)) for i in range(5))
        self.p_warm = np.zeros(1)
        p_args = (self.p_obs, self.p_obs_prev, self.p_z, self.p_tail, self.p_has, self.params)
        self._pbuf, self._peval = bind(prepare, p_args, (self.z.reshape(-1), self.x0, self.ref, self.p_warm))

    def prepare(self, obs: np.ndarray, warm: WarmStart | None) -> bool:
        """Write the initial guess for ``obs`` (the shifted warm start if consistent, else the cold guess), ``x0``
        and ``ref`` in one CasADi call; returns True if the warm start was used."""
        np.copyto(self.p_obs, obs)
        if warm is None:
            self.p_has[0] = 0.0
        else:
            np.copyto(self.p_obs_prev, warm.obs)
            np.copyto(self.p_z, warm.z.reshape(-1))
            np.copyto(self.p_tail, warm.x_tail)
            self.p_has[0] = 1.0
        self._peval()
        return self.p_warm[0] > 0.5

    def iterate(self) -> str:
        """One SQP iteration in place (``w <- w + dw``); returns ``"solved"`` or the failure."""
        try:
            if self._called:
                self._eval()
            else:
                # qpOASES prints its licence banner (through CasADi's stream, i.e. Python's stdout) when the first
                # call creates its solver, whatever its printLevel; every rebuilt controller would repeat it.
                self._called = True
                with contextlib.redirect_stdout(io.StringIO()):
                    self._eval()
        except RuntimeError:
            return "qp_failed"  # error_on_fail: the plugin reported a failure (e.g. infeasible)
        if self._buf.ret() != 0:
            return "qp_failed"
        # "finite" sums the cost and the squares of the outputs: finite iff all of them are (up to an overflow).
        if not math.isfinite(self.finite[0]) and not self._exactly_finite():
            return "non_finite"
        # A plugin may report success while failing: check the step's feasibility ourselves.
        if self.violation[0] > self.FEAS_TOL:
            return "qp_inaccurate"
        self.w[:] = self.w_next
        return "solved"

    def _exactly_finite(self) -> bool:
        arrays = (self.cost, self.w_next, self.x_tail, self.action)
        return all(bool(np.isfinite(a).all()) for a in arrays)
