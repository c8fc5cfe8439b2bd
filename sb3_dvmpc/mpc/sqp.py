"""A real-time-iteration SQP for any :class:`~sb3_dvmpc.mpc.interface.PredictionModel`: the runtime.

One control step:

1. split the observation into the initial state ``x0`` and the stage references (``model.observation_function``);
2. take the initial guess: the previous plan of this ``env_index`` shifted by one stage into the new frame
   (``model.shift_function``), if its state 1 lies within ``warm_start_tolerance`` of ``x0``; otherwise a cold guess
   (``x0`` rolled out with zero input) and ``cold_start_iterations`` instead of ``sqp_iterations``;
3. per SQP iteration, one call of a single fused CasADi function through its buffer API
   (:func:`~sb3_dvmpc.mpc.transcription.build_step_function`): it evaluates the value network once for every stage
   that needs it, linearises the model's discrete dynamics and the costs into the Gauss-Newton QP, solves it with the
   chosen ``conic`` plugin and returns ``w + dw`` and the state appended to the next warm start (the transcription
   itself is :mod:`sb3_dvmpc.mpc.transcription`), and the plan's env action (``model.action_function``);
4. check the return code, the finiteness (one summed number) and the constraint violation of the step (a plugin may
   report success while failing), and fall back to a safe action on any failure: the shifted previous plan's input
   if there was a consistent one, else ``model.safe_action`` (braking). Failures are counted in ``n_failures`` and
   drop the warm start.

Steps 1-2 are one CasADi call too: the "prepare" call writes the guess, ``x0`` and ``ref`` into the step function's
buffers, so that no numpy map runs between the calls. The model is read through
:class:`~sb3_dvmpc.mpc.interface.ModelView`, which supplies the optional members' defaults.

The value weights enter every function as one parameter vector, held in a numpy array that the buffers point at:
:meth:`MpcSolver.set_value_parameters` only copies new numbers into it.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import casadi as ca
import numpy as np

from . import transcription
from .buffered import BufferedFunction, StepFunction, WarmStart
from .costs import check_mode
from .interface import ModelView, PredictionModel, check_prediction_model
from .result import MpcResult
from .settings import MpcSettings
from .value import ValueSpec, limit_blas_threads

__all__ = ["MpcResult", "MpcSolver"]


def _all_finite(a: np.ndarray) -> bool:
    # A dot product is finite only if every entry is (NaN and inf propagate; overflow falls back to the exact test):
    # cheaper than np.isfinite(a).all() on these small arrays, and it runs every step.
    return math.isfinite(a.dot(a)) or bool(np.isfinite(a).all())


class MpcSolver:
    """RTI-SQP MPC over a prediction model, in the mode that ``settings.mode`` names.

    :param model: the robot's prediction model (see :class:`~sb3_dvmpc.mpc.interface.PredictionModel`)
    :param settings: the options (see :class:`~sb3_dvmpc.mpc.settings.MpcSettings`)
    :param value_spec: the value architecture; required in the modes ``tdmpc`` and ``dmpc``. Until
        :meth:`set_value_parameters` is called the weights are zero (a constant value).

    The CasADi functions are built lazily, once per mode, and never pickled: pickling keeps ``(model, settings,
    value_spec, value_parameters, model_parameters)`` and the unpickled solver rebuilds what it needs (warm starts are
    not kept).
    """

    def __init__(
        self, model: PredictionModel, settings: MpcSettings | None = None, value_spec: ValueSpec | None = None
    ) -> None:
        settings = settings if settings is not None else MpcSettings()
        if not isinstance(model, ModelView):  # a policy's view was checked when the policy was built
            check_prediction_model(model)
        model = ModelView(model)
        if not isinstance(settings, MpcSettings):
            raise TypeError(f"settings must be an MpcSettings, got {type(settings).__name__}.")
        if settings.horizon > model.max_horizon:
            raise ValueError(
                f"MpcSettings.horizon={settings.horizon} is outside the allowed range 1..{model.max_horizon} "
                "(the model's max_horizon, e.g. the env's preview length)."
            )
        check_mode(model, settings, value_spec)
        self._model = model
        self._settings = settings
        self._value_spec = value_spec
        self._theta = np.zeros(value_spec.n_params if value_spec is not None else 0)
        self._params = model.parameter_priors
        self.n_failures = 0
        """Total failed control steps (each one gave a safe action)."""
        self._init_runtime()

    def _init_runtime(self) -> None:
        limit_blas_threads(self._settings.blas_threads)  # before the value's first product loads CasADi's OpenBLAS
        self._steps: dict[str, StepFunction] = {}
        self._warm: dict[int, WarmStart] = {}
        self._rollout: BufferedFunction | None = None

    # ---- pickling: keep what rebuilds the solver, never CasADi objects -----------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        return {
            "model": self._model,
            "settings": self._settings,
            "value_spec": self._value_spec,
            "theta": self._theta.copy(),
            "params": self._params.copy(),
            "n_failures": self.n_failures,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._model = ModelView(state["model"])
        self._settings = state["settings"]
        self._value_spec = state["value_spec"]
        self._theta = np.asarray(state["theta"], dtype=float).copy()
        # Solvers pickled before model parameters existed plan at the priors.
        self._params = np.asarray(state.get("params", self._model.parameter_priors), dtype=float).copy()
        self.n_failures = state["n_failures"]
        self._init_runtime()

    # ---- properties ------------------------------------------------------------------------------------------------

    @property
    def model(self) -> ModelView:
        """The prediction model, as the view the solver reads it through."""
        return self._model

    @property
    def settings(self) -> MpcSettings:
        """The settings (the current mode included)."""
        return self._settings

    @property
    def value_spec(self) -> ValueSpec | None:
        """The value architecture, or None."""
        return self._value_spec

    @property
    def horizon(self) -> int:
        """The horizon N."""
        return self._settings.horizon

    @property
    def mode(self) -> str:
        """The objective; assigning another mode validates it (its functions are built on first use, then cached)."""
        return self._settings.mode

    @mode.setter
    def mode(self, mode: str) -> None:
        # MpcSettings validates the mode's name; check_mode whether the model and the value allow it.
        settings = replace(self._settings, mode=mode)
        check_mode(self._model, settings, self._value_spec)
        self._settings = settings
        # A plan of another objective is a poor warm start; start each env fresh.
        self._warm.clear()

    @property
    def value_parameters(self) -> np.ndarray:
        """The current flat value weights (a copy)."""
        return self._theta.copy()

    def set_value_parameters(self, theta: np.ndarray) -> None:
        """Load new value weights (float64 flat, the order of :func:`~sb3_dvmpc.mpc.value.flat_parameters`).

        Nothing is rebuilt: the numbers are copied into the array that every step function reads.
        """
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != self._theta.shape:
            raise ValueError(f"theta has shape {theta.shape}; the value has {self._theta.shape[0]} parameters.")
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta contains non-finite values; refusing to load them into the MPC.")
        np.copyto(self._theta, theta)
        for fn in self._steps.values():
            np.copyto(fn.theta, theta)

    @property
    def model_parameters(self) -> np.ndarray:
        """The model parameters the MPC plans with ``(n_p,)``, in the order of ``model.model_parameters`` (a copy)."""
        return self._params.copy()

    def set_model_parameters(self, params: np.ndarray) -> None:
        """Plan with new model parameters (e.g. identified ones); nothing is rebuilt, as for the value's weights.

        :raises ValueError: if ``params`` is not finite, has the wrong length, or lies outside the declared bounds
        """
        params = np.asarray(params, dtype=np.float64).reshape(-1)
        declared = self._model.model_parameters
        if params.shape != self._params.shape:
            raise ValueError(f"params has shape {params.shape}; the model declares {len(declared)} parameters.")
        for value, spec in zip(params, declared, strict=True):
            if not (np.isfinite(value) and spec.lower <= value <= spec.upper):
                raise ValueError(f"model parameter {spec.name}={value!r} is outside [{spec.lower}, {spec.upper}] or not "
                                 "finite; refusing to plan with it.")  # fmt: skip
        np.copyto(self._params, params)
        for fn in self._steps.values():
            np.copyto(fn.params, params)

    def reset(self, env_index: int | None = None) -> None:
        """Drop the warm start of one env (or of all envs if ``env_index`` is None)."""
        if env_index is None:
            self._warm.clear()
        else:
            self._warm.pop(env_index, None)

    # ---- building: the transcription's functions for this solver's model, settings and value --------------------

    def _settings_of(self, mode: str | None) -> MpcSettings:
        return self._settings if mode is None else replace(self._settings, mode=mode)

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds ``(lb, ub)``, each ``(nw,)``, on the interleaved plan ``w = [x0 u0 x1 u1 ... xN]``: the model's
        bounds on every stage (see :func:`~sb3_dvmpc.mpc.transcription.variable_bounds`), e.g. to pose this OCP to
        another solver."""
        return transcription.variable_bounds(self._model, self.horizon)

    def build_qp_data_function(self, mode: str | None = None) -> ca.Function:
        """The Gauss-Newton QP of ``mode`` (default: the current one) at a linearisation point.

        ``Function([w, x0, ref, theta], [h, g, a, gap, lbx, ubx, cost])``: the QP in the step ``dw`` is
        ``min 1/2 dw' h dw + g' dw`` s.t. ``a dw = -gap`` and ``lbx <= dw <= ubx``; ``cost`` is the objective at ``w``
        (see :func:`~sb3_dvmpc.mpc.transcription.build_qp_data_function`).
        """
        return transcription.build_qp_data_function(self._model, self._settings_of(mode), self._value_spec)

    def build_step_function(self, mode: str | None = None) -> ca.Function:
        """The fused SQP iteration of ``mode`` (default: the current one), as
        :func:`~sb3_dvmpc.mpc.transcription.build_step_function` describes it."""
        return transcription.build_step_function(self._model, self._settings_of(mode), self._value_spec)

    def build_prepare_function(self) -> ca.Function:
        """The start of a control step as one function, as
        :func:`~sb3_dvmpc.mpc.transcription.build_prepare_function` describes it."""
        return transcription.build_prepare_function(self._model, self._settings)

    def _step_function(self) -> StepFunction:
        mode = self._settings.mode
        fn = self._steps.get(mode)
        if fn is None:
            prepare = self.build_prepare_function()
            fn = StepFunction(self.build_step_function(mode), self.horizon, self._model.nx, self._model.nu, prepare)
            np.copyto(fn.theta, self._theta)
            np.copyto(fn.params, self._params)
            self._steps[mode] = fn
        return fn

    # ---- stepping -------------------------------------------------------------------------------------------------

    def cold_plan(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The guess a step starts from without a warm start: the states ``(N+1, nx)`` of ``x0 (nx,)`` rolled out
        with zero input through the model's dynamics at its current parameters, and those zero inputs ``(N, nu)`` (new
        arrays)."""
        m, n = self._model, self.horizon
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (m.nx,):
            raise ValueError(f"x0 has shape {x0.shape}; the model has nx={m.nx} states.")
        if self._rollout is None:
            self._rollout = BufferedFunction(transcription.build_rollout_function(m, n))
        roll = self._rollout
        roll.args[0][:] = x0
        roll.args[1][:] = 0.0
        roll.args[2][:] = self._params
        roll()
        return roll.outs[0].reshape(n + 1, m.nx).copy(), np.zeros((n, m.nu))

    def _prepare(self, fn: StepFunction, obs: np.ndarray, warm: WarmStart | None) -> bool:
        """Write the initial guess, ``x0`` and ``ref`` into ``fn``; True if the warm start was used."""
        if obs.shape != fn.p_obs.shape:
            raise ValueError(f"observation has shape {obs.shape}; the model reads ({fn.p_obs.shape[0]},).")
        return fn.prepare(obs, warm)

    def step(self, obs: np.ndarray, env_index: int = 0, episode_start: bool = False) -> MpcResult:
        """Plan from one observation ``(obs_dim,)`` and return the action and the plan.

        :param obs: the env observation
        :param env_index: which env's warm start to use and update (one per env of a VecEnv)
        :param episode_start: True on the first step of an episode (the warm start is dropped)
        :raises ValueError: if the observation is not finite (or not of the model's length)
        """
        t_start = time.perf_counter()
        obs = np.asarray(obs, dtype=float)
        if not _all_finite(obs):
            raise ValueError(f"observation contains non-finite values: {obs}")
        fn = self._step_function()
        if episode_start:
            self._warm.pop(env_index, None)
        warm = self._warm.get(env_index)
        warm_started = self._prepare(fn, obs, warm)

        status, iterations = "solved", 0
        for _ in range(self._settings.sqp_iterations if warm_started else self._settings.cold_start_iterations):
            iterations += 1
            status = fn.iterate()
            if status != "solved":
                break
        if status == "solved":
            if warm is None:
                self._warm[env_index] = WarmStart(fn.z.copy(), fn.x_tail.copy(), obs.copy())
            else:  # reuse this env's arrays: the plan just consumed is not needed any more
                np.copyto(warm.z, fn.z)
                np.copyto(warm.x_tail, fn.x_tail)
                np.copyto(warm.obs, obs)
            action = fn.action.copy()  # checked finite by iterate()
            cost = float(fn.cost[0])
            return MpcResult(action, status, True, time.perf_counter() - t_start, iterations, fn.xs.copy(), fn.us.copy(),
                             cost, warm_started)  # fmt: skip
        return self._fail(fn, obs, env_index, warm, warm_started, status, iterations, t_start)

    def _fail(
        self,
        fn: StepFunction,
        obs: np.ndarray,
        env_index: int,
        warm: WarmStart | None,
        warm_started: bool,
        status: str,
        iterations: int,
        t_start: float,
    ) -> MpcResult:
        """Count the failure, forget the warm start, and act safely: the shifted previous plan if it was consistent,
        else the model's safe action."""
        m, n = self._model, self.horizon
        self.n_failures += 1
        action = None
        x0 = fn.x0.copy()
        if warm_started:
            self._prepare(fn, obs, warm)  # the shifted plan again (the iterations overwrote it)
            xs, us = fn.xs.copy(), fn.us.copy()
            action = np.asarray(m.action_from_plan(x0, us[0]), dtype=float)
        self._warm.pop(env_index, None)
        if action is None or not np.all(np.isfinite(action)):
            action = np.asarray(m.safe_action(x0), dtype=float)
            xs, us = self.cold_plan(x0)
            if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(us))):
                # Even the model's rollout is not finite: report a plan that holds the initial state.
                xs, us = np.tile(x0, (n + 1, 1)), np.zeros((n, m.nu))
        return MpcResult(action, status, False, time.perf_counter() - t_start, iterations, xs, us, math.nan, warm_started)
