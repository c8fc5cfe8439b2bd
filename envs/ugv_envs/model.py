"""The differential-drive UGV's dynamics, written once for numpy and CasADi.

This is the single source of truth for the robot model (as gymnasium's ``phys2d`` and acados' ``export_*_model``):

* :func:`unicycle_ode` is the paper's nominal unicycle (Section 4.1), used by the MPC as its prediction model.
* :func:`plant_ode` is the simulated robot. It is the same unicycle, except that the turning rate follows a
  first-order lag ``d omega/dt = (omega_cmd - omega) / tau`` (the paper's model mismatch, Appendix "Model mismatch
  experiment"). With ``tau = 0`` the plant and the nominal model agree exactly.
* :func:`lag_deficit` (and :func:`lagged_turn_rate`) is that lag's exact solution over a control period, and
  :func:`lagged_unicycle_step` the MPC's model of the lagged robot, with ``tau`` an input (identified online,
  ``ugv_envs.prediction``); at ``tau = 0`` it is :func:`unicycle_step`.

Every function but the plant's step of one control period (:func:`command_rates`, :func:`plant_step`: numpy only)
takes numpy arrays or CasADi symbols (``SX``/``MX``/``DM``) and returns the same kind.

Nominal model

| index | state   | unit  |     | index | input | unit   |
|-------|---------|-------|-----|-------|-------|--------|
| 0     | x       | m     |     | 0     | a     | m/s^2  |
| 1     | y       | m     |     | 1     | alpha | rad/s^2|
| 2     | psi     | rad   |     |       |       |        |
| 3     | v       | m/s   |     |       |       |        |
| 4     | omega   | rad/s |     |       |       |        |
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from robot_common.integrators import rk4_step

STATE_NAMES: tuple[str, ...] = ("x", "y", "psi", "v", "omega")
INPUT_NAMES: tuple[str, ...] = ("a", "alpha")
NX: int = 5
NU: int = 2


@dataclass(frozen=True)
class UnicycleParams:
    """Physical parameters of the UGV, shared by the env and its MPC."""

    dt: float = 0.1
    """Control period in seconds."""
    v_min: float = -0.5
    """Lowest linear velocity (command and state) in m/s; negative values allow reversing."""
    v_max: float = 1.0
    """Highest linear velocity in m/s."""
    omega_max: float = 1.5
    """Largest turning rate magnitude in rad/s; the bound is symmetric."""
    a_max: float = 1.0
    """Largest linear acceleration magnitude in m/s^2."""
    alpha_max: float = 3.0
    """Largest angular acceleration magnitude in rad/s^2."""
    l: float = 0.2  # noqa: E741 (the paper names it l)
    """Distance of the control point P ahead of the axle centre, in m (paper Appendix "Error Coordinates")."""

    def __post_init__(self) -> None:
        checks = {
            "dt": self.dt > 0,
            "v_max": self.v_max > 0,
            "v_min": self.v_min < self.v_max,
            "omega_max": self.omega_max > 0,
            "a_max": self.a_max > 0,
            "alpha_max": self.alpha_max > 0,
            "l": self.l >= 0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (ok and np.isfinite(value)):
                raise ValueError(
                    f"UnicycleParams.{name}={value!r} is invalid: dt, v_max, omega_max, a_max, alpha_max must be "
                    "finite and > 0, l >= 0, and v_min < v_max."
                )

    @property
    def x_lb(self) -> np.ndarray:
        """Lower state bounds ``(5,)``; the pose is unbounded (a large finite number, see ``BOUND_INF``)."""
        return np.array([-BOUND_INF, -BOUND_INF, -BOUND_INF, self.v_min, -self.omega_max])

    @property
    def x_ub(self) -> np.ndarray:
        """Upper state bounds ``(5,)``."""
        return np.array([BOUND_INF, BOUND_INF, BOUND_INF, self.v_max, self.omega_max])

    @property
    def u_lb(self) -> np.ndarray:
        """Lower input bounds ``(2,)``."""
        return np.array([-self.a_max, -self.alpha_max])

    @property
    def u_ub(self) -> np.ndarray:
        """Upper input bounds ``(2,)``."""
        return np.array([self.a_max, self.alpha_max])


# QP solvers such as HPIPM misbehave with infinite bounds (CasADi maps them to 1e8); a large finite bound is safe.
BOUND_INF: float = 1e4


def _is_casadi(*args: Any) -> bool:
    return any(isinstance(a, (ca.SX, ca.MX, ca.DM)) for a in args)


def unicycle_ode(x: Any, u: Any) -> Any:
    """Nominal unicycle ``x_dot = f(x, u)`` of the paper (Section 4.1).

    :param x: state ``[x, y, psi, v, omega]`` (numpy ``(5,)`` or ``(B, 5)``, or a CasADi column)
    :param u: input ``[a, alpha]`` (numpy ``(2,)`` or ``(B, 2)``, or a CasADi column)
    :return: ``[v cos psi, v sin psi, omega, a, alpha]`` of the same kind and shape as ``x``
    """
    if _is_casadi(x, u):
        return ca.vertcat(x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]), x[4], u[0], u[1])
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    psi, v, omega = x[..., 2], x[..., 3], x[..., 4]
    return np.stack([v * np.cos(psi), v * np.sin(psi), omega, u[..., 0], u[..., 1]], axis=-1)


def _unicycle_rhs(x: Any, u: Any, t: float) -> Any:
    # The nominal model in the form rk4_step integrates; it does not depend on time.
    del t
    return unicycle_ode(x, u)


def unicycle_step(x: Any, u: Any, params: UnicycleParams, substeps: int = 1) -> Any:
    """Discrete nominal model: integrate :func:`unicycle_ode` over one control period ``params.dt`` with RK4."""
    h = params.dt / substeps
    for _ in range(substeps):
        x = rk4_step(lambda s, t: _unicycle_rhs(s, u, t), x, h)
    return x


def control_point(x: Any, params: UnicycleParams) -> tuple[Any, Any]:
    """Position of the control point P, a distance ``l`` ahead of the axle centre along the heading."""
    if _is_casadi(x):
        return x[0] + params.l * ca.cos(x[2]), x[1] + params.l * ca.sin(x[2])
    x = np.asarray(x, dtype=float)
    return x[..., 0] + params.l * np.cos(x[..., 2]), x[..., 1] + params.l * np.sin(x[..., 2])


def plant_ode(z: Any, cmd_rate: Any, omega_target: Any, tau: float) -> Any:
    """The simulated robot: the nominal unicycle with a first-order turning lag.

    The plant state is the nominal state ``z = [x, y, psi, v, omega]``, where ``v`` and ``omega`` are the measured
    body velocities. Within a control period the low-level controller ramps the linear velocity at the rate
    ``cmd_rate[0]`` (acceleration-limited, as on the paper's robot), and the turning rate lags ``omega_target`` (the
    ramped turning command) with time constant ``tau``:

    ``z_dot = unicycle_ode(z, [a, (omega_target - omega) / tau])``

    Only the lag separates it from :func:`unicycle_ode`. ``tau = 0`` (an ideal turn response) is handled by
    :func:`plant_step`, which then sets ``omega = omega_target``.

    :param z: plant state ``(5,)``
    :param cmd_rate: ``[a, alpha_cmd]``: the ramp rates of the velocity commands over this period
    :param omega_target: the ramped turning-rate command at this instant
    :param tau: turning time constant in seconds, > 0
    """
    alpha = (omega_target - z[4]) / tau
    if _is_casadi(z, cmd_rate, omega_target):
        return unicycle_ode(z, ca.vertcat(cmd_rate[0], alpha))
    return unicycle_ode(z, np.array([cmd_rate[0], alpha]))


def command_rates(v: float, omega_cmd_prev: float, v_cmd: float, omega_cmd: float, params: UnicycleParams) -> np.ndarray:
    """Accelerations that ramp the velocities to the new command within one control period, within the limits.

    The MPC's action is ``v_cmd = v0 + a0 * dt``, so when the limits are not active the ramp reproduces the nominal
    model's constant-acceleration input exactly.
    """
    a = np.clip((v_cmd - v) / params.dt, -params.a_max, params.a_max)
    alpha = np.clip((omega_cmd - omega_cmd_prev) / params.dt, -params.alpha_max, params.alpha_max)
    return np.array([a, alpha])


def plant_step(
    z: np.ndarray, omega_ramp: float, v_cmd: float, omega_cmd: float, params: UnicycleParams, tau: float, substeps: int = 10
) -> tuple[np.ndarray, float]:
    """Advance the simulated robot by one control period with ``substeps`` RK4 sub-steps.

    :param z: plant state ``[x, y, psi, v, omega]`` (measured velocities)
    :param omega_ramp: the low-level turning command reached at the end of the previous period
    :param v_cmd: new linear velocity command in m/s, inside ``[v_min, v_max]``
    :param omega_cmd: new turning-rate command in rad/s, inside ``[-omega_max, omega_max]``
    :param tau: turning time constant in seconds, >= 0 (0: the ideal turn response of the nominal model)
    :return: the next plant state and the new ``omega_ramp``
    """
    a, alpha = command_rates(z[3], omega_ramp, v_cmd, omega_cmd, params)
    period = _plant_period_function(float(params.dt), int(substeps), tau > 0.0)
    z_next = np.asarray(period(np.asarray(z, dtype=float), np.array([a, alpha, omega_ramp, max(tau, 0.0)]))).reshape(-1)
    omega_ramp = omega_ramp + alpha * params.dt
    # Clipping guards against round-off pushing a velocity past its limit.
    z_next[3] = float(np.clip(z_next[3], params.v_min, params.v_max))
    return z_next, float(np.clip(omega_ramp, -params.omega_max, params.omega_max))


@functools.lru_cache(maxsize=32)
def _plant_period_function(dt: float, substeps: int, lagged: bool) -> ca.Function:
    # One control period of the plant, unrolled symbolically from plant_ode / unicycle_ode and evaluated as one
    # CasADi call, which is much faster than stepping RK4 in numpy per sub-step. Cached per module, so that envs hold
    # no CasADi object and stay picklable.
    z0 = ca.SX.sym("z", NX)
    a, alpha, w_start, tau = ca.SX.sym("a"), ca.SX.sym("alpha"), ca.SX.sym("omega_ramp"), ca.SX.sym("tau")
    rates = ca.vertcat(a, alpha)
    h = dt / substeps
    z = z0
    for i in range(substeps):
        if not lagged:
            z = rk4_step(lambda s, t, rates=rates: _unicycle_rhs(s, rates, t), z, h)
            continue
        w0 = w_start + alpha * h * i

        # The turning target ramps linearly within the sub-step: w(t) = w0 + alpha * t.
        def f(s: ca.SX, u: ca.SX, t: float, w0: ca.SX = w0) -> ca.SX:
            return plant_ode(s, u, w0 + alpha * t, tau)

        z = rk4_step(lambda s, t, rates=rates: f(s, rates, t), z, h)
    return ca.Function("plant_period", [z0, ca.vertcat(a, alpha, w_start, tau)], [z])


def lag_deficit(t: Any, d0: Any, alpha: Any, tau: Any) -> Any:
    """How far the turning rate lags its command ``t`` seconds into a control period, ``omega - (w_cmd + alpha t)``,
    from ``d0`` at its start, while the command ramps at ``alpha`` and the rate follows it through :func:`plant_ode`'s
    lag: the exact solution ``(d0 + alpha tau) exp(-t / tau) - alpha tau``, and 0 at ``tau = 0`` (the ideal response),
    so that the model is continuous in ``tau`` down to the nominal one. Numpy scalars or CasADi expressions."""
    if _is_casadi(t, d0, alpha, tau):
        safe = ca.fmax(tau, 1e-12)  # the branch not taken must stay finite for CasADi's if_else
        return ca.if_else(tau > 0, (d0 + alpha * tau) * ca.exp(-t / safe) - alpha * tau, 0.0)
    if tau <= 0:
        return 0.0 * d0
    return (d0 + alpha * tau) * np.exp(-t / tau) - alpha * tau


def lagged_turn_rate(t: Any, w_cmd: Any, w_meas: Any, alpha: Any, tau: Any) -> Any:
    """The turning rate ``t`` seconds into a control period that starts at the command ``w_cmd`` and the measured rate
    ``w_meas``, the command ramping at ``alpha``: ``w_cmd + alpha t + lag_deficit(t, w_meas - w_cmd, alpha, tau)``."""
    return w_cmd + alpha * t + lag_deficit(t, w_meas - w_cmd, alpha, tau)


def lagged_unicycle_step(x: ca.SX, u: ca.SX, tau: ca.SX, params: UnicycleParams) -> ca.SX:
    """One control period of the unicycle whose turning rate lags its command: the MPC's model of the plant.

    The state is ``[x, y, psi, v, omega_cmd, d]``: the nominal five, whose ``omega_cmd`` the input ``alpha`` ramps,
    and the lag ``d = omega - omega_cmd`` of the measured rate behind the command. RK4 integrates the nominal states as
    :func:`unicycle_step` does, except that the heading turns at the command plus :func:`lag_deficit` at each stage's
    time; ``d`` at the end is that deficit's exact value. At ``tau = 0`` the deficit is 0 throughout: the step equals
    :func:`unicycle_step` and ``d`` is 0 whatever it was, so the extra state is decoupled from the rest (it changes
    no plan, and no QP step of the other variables).
    """
    w_cmd, d0, alpha = x[4], x[5], u[1]

    def rhs(s: ca.SX, t: float) -> ca.SX:
        rate = w_cmd + alpha * t + lag_deficit(t, d0, alpha, tau)
        return ca.vertcat(s[3] * ca.cos(s[2]), s[3] * ca.sin(s[2]), rate, u[0], u[1])

    s = rk4_step(rhs, x[:NX], params.dt)
    return ca.vertcat(s, lag_deficit(params.dt, d0, alpha, tau))


def casadi_dynamics(params: UnicycleParams | None = None) -> ca.Function:
    """The nominal model as a CasADi ``Function('f', [x, u], [x_dot])``, for the MPC."""
    del params  # the continuous nominal model has no parameters; kept for a uniform signature
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    return ca.Function("f", [x, u], [unicycle_ode(x, u)], ["x", "u"], ["x_dot"])


def casadi_discrete_dynamics(params: UnicycleParams) -> ca.Function:
    """The nominal model over one control period, ``Function('F', [x, u], [x_next])`` (:func:`unicycle_step`)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    return ca.Function("F", [x, u], [unicycle_step(x, u, params)], ["x", "u"], ["x_next"])


def action_to_command(action: Any, params: UnicycleParams) -> Any:
    """Map a normalised action in ``[-1, 1]^2`` to the velocity command ``[v_cmd, omega_cmd]`` in physical units.

    ``v_cmd`` is affine in ``action[0]`` over ``[v_min, v_max]``; ``omega_cmd = action[1] * omega_max`` (odd, so the
    mirror symmetry negates it). Works on numpy ``(..., 2)`` arrays and CasADi columns.
    """
    v_mid, v_half = 0.5 * (params.v_max + params.v_min), 0.5 * (params.v_max - params.v_min)
    if _is_casadi(action):
        return ca.vertcat(v_mid + v_half * action[0], params.omega_max * action[1])
    action = np.asarray(action, dtype=float)
    return np.stack([v_mid + v_half * action[..., 0], params.omega_max * action[..., 1]], axis=-1)


def command_to_action(command: Any, params: UnicycleParams) -> Any:
    """Inverse of :func:`action_to_command`."""
    v_mid, v_half = 0.5 * (params.v_max + params.v_min), 0.5 * (params.v_max - params.v_min)
    if _is_casadi(command):
        return ca.vertcat((command[0] - v_mid) / v_half, command[1] / params.omega_max)
    command = np.asarray(command, dtype=float)
    return np.stack([(command[..., 0] - v_mid) / v_half, command[..., 1] / params.omega_max], axis=-1)
