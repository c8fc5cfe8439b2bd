"""The cart-pole's dynamics, written once for numpy and CasADi.

This is the single source of truth for the robot model, shared by the env and its MPC (as in ``ugv_envs.model``):

* :func:`cartpole_ode` is the classic frictionless cart-pole of Barto, Sutton & Anderson (1983) with the corrected
  equations of Florian (2007), exactly those of gymnasium's ``CartPole``: a cart on a rail pushed by a horizontal
  force, and a uniform pole of half-length ``l`` hinged on it. The MPC uses it as its prediction model.
* :func:`nominal_step` integrates it over one control period with classical RK4 (:func:`rk4_step`), the force held
  constant: the MPC's discrete dynamics (:func:`casadi_discrete_dynamics`) and the env's plant with an ideal actuator.
* :func:`plant_step` is the simulated robot. Its actuator force follows the command through a first-order lag
  ``dF/dt = (F_cmd - F) / tau`` (the model mismatch, ``tau = force_time_constant``), solved exactly; the
  cart-pole is integrated with that force by RK4 on finer sub-steps. With ``tau = 0`` it *is* :func:`nominal_step`.
* :func:`lagged_step` is the MPC's model of the lagged plant, with ``tau`` an input (identified online,
  ``cartpole_envs.prediction``): :func:`nominal_step` with the lag's force at RK4's stage times; at ``tau = 0`` it is
  :func:`nominal_step`.

The model's maps (:func:`cartpole_ode`, :func:`energy`, :func:`nominal_step`) take numpy arrays or CasADi symbols
(``SX``/``MX``/``DM``) and return the same kind; the plant (:func:`plant_step`, :func:`lagged_force`) runs on numpy
arrays and floats.

Angles: ``theta = 0`` is the pole upright, positive ``theta`` leans the pole's top toward ``+x``, and ``theta = pi``
hangs it down. The state is gymnasium's order.

| index | state       | unit  |     | index | input   | unit |
|-------|-------------|-------|-----|-------|---------|------|
| 0     | x           | m     |     | 0     | F       | N    |
| 1     | x_dot       | m/s   |     |       |         |      |
| 2     | theta       | rad   |     |       |         |      |
| 3     | theta_dot   | rad/s |     |       |         |      |
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from robot_common.integrators import rk4_step

STATE_NAMES: tuple[str, ...] = ("x", "x_dot", "theta", "theta_dot")
INPUT_NAMES: tuple[str, ...] = ("F",)
NX: int = 4
NU: int = 1

# QP solvers such as HPIPM misbehave with infinite bounds (CasADi maps them to 1e8); a large finite bound is safe.
BOUND_INF: float = 1e4


@dataclass(frozen=True)
class CartPoleParams:
    """Physical parameters of the cart-pole, shared by the env and its MPC (gymnasium's ``CartPole`` values)."""

    dt: float = 0.05
    """Control period in seconds. 20 Hz resolves the pole's swing (its small-angle period is 1.6 s and it turns at
    most about 10 rad/s, 0.5 rad per period) while a 2-3 s MPC horizon is only 40-60 stages."""
    cart_mass: float = 1.0
    """Cart mass in kg."""
    pole_mass: float = 0.1
    """Pole mass in kg (a uniform rod)."""
    pole_half_length: float = 0.5
    """Half the pole's length in m: the distance from the hinge to the pole's centre of mass."""
    gravity: float = 9.81
    """Gravitational acceleration in m/s^2."""
    force_max: float = 10.0
    """Largest force magnitude in N; the bound is symmetric. 10 N (gymnasium's ``force_mag``) accelerates the cart at
    up to 9 m/s^2, which tilts the pole's apparent gravity by at most 42 degrees: one push cannot swing it up, a few
    pumps can, but pumps that long run the cart into the rails, so a swing-up has to pump and turn within them."""
    x_max: float = 2.4
    """Half-length of the rail in m: the episode ends when ``|x| > x_max`` (gymnasium's threshold)."""
    substeps: int = 1
    """RK4 steps per control period (the MPC's and the plant's alike)."""

    def __post_init__(self) -> None:
        checks = {
            "dt": self.dt > 0,
            "cart_mass": self.cart_mass > 0,
            "pole_mass": self.pole_mass > 0,
            "pole_half_length": self.pole_half_length > 0,
            "gravity": self.gravity > 0,
            "force_max": self.force_max > 0,
            "x_max": self.x_max > 0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and ok):
                raise ValueError(f"CartPoleParams.{name}={value!r} is invalid: it must be a finite number > 0.")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"CartPoleParams.substeps={self.substeps!r} is invalid: it must be an int >= 1.")

    @property
    def total_mass(self) -> float:
        """Cart plus pole, in kg."""
        return self.cart_mass + self.pole_mass

    @property
    def x_lb(self) -> np.ndarray:
        """Lower state bounds ``(4,)`` of the MPC: the rail; the rest unbounded (``BOUND_INF``)."""
        return np.array([-self.x_max, -BOUND_INF, -BOUND_INF, -BOUND_INF])

    @property
    def x_ub(self) -> np.ndarray:
        """Upper state bounds ``(4,)``."""
        return np.array([self.x_max, BOUND_INF, BOUND_INF, BOUND_INF])

    @property
    def u_lb(self) -> np.ndarray:
        """Lower input bound ``(1,)``."""
        return np.array([-self.force_max])

    @property
    def u_ub(self) -> np.ndarray:
        """Upper input bound ``(1,)``."""
        return np.array([self.force_max])


def _is_casadi(*args: Any) -> bool:
    return any(isinstance(a, (ca.SX, ca.MX, ca.DM)) for a in args)


def cartpole_ode(x: Any, force: Any, params: CartPoleParams) -> Any:
    """The frictionless cart-pole ``x_dot = f(x, F)`` (Florian 2007, eq. 23-24; gymnasium's ``CartPole``).

    ``theta_ddot = (g sin - cos temp) / (l (4/3 - m_p cos^2 / M))``, ``temp = (F + m_p l theta_dot^2 sin) / M``,
    ``x_ddot = temp - m_p l theta_ddot cos / M``, with ``M`` the total mass.

    :param x: state ``[x, x_dot, theta, theta_dot]`` (numpy ``(4,)`` or ``(B, 4)``, or a CasADi column)
    :param force: the force on the cart in N (numpy scalar, ``(1,)`` or ``(B, 1)``, or a CasADi scalar or column)
    :return: ``[x_dot, x_ddot, theta_dot, theta_ddot]`` of the same kind and shape as ``x``
    """
    p = params
    m_l, total = p.pole_mass * p.pole_half_length, p.total_mass
    if _is_casadi(x, force):
        f = force[0] if isinstance(force, (ca.SX, ca.MX, ca.DM)) else force
        sin, cos, theta_dot = ca.sin(x[2]), ca.cos(x[2]), x[3]
    else:
        x = np.asarray(x, dtype=float)
        f = np.asarray(force, dtype=float)
        f = f[..., 0] if f.ndim > 0 and f.shape[-1] == 1 else f
        sin, cos, theta_dot = np.sin(x[..., 2]), np.cos(x[..., 2]), x[..., 3]
    temp = (f + m_l * theta_dot**2 * sin) / total
    theta_acc = (p.gravity * sin - cos * temp) / (p.pole_half_length * (4.0 / 3.0 - p.pole_mass * cos**2 / total))
    x_acc = temp - m_l * theta_acc * cos / total
    if _is_casadi(x, force):
        return ca.vertcat(x[1], x_acc, theta_dot, theta_acc)
    return np.stack(np.broadcast_arrays(x[..., 1], x_acc, theta_dot, theta_acc), axis=-1)


def energy(x: Any, params: CartPoleParams) -> Any:
    """Total mechanical energy in J, zero with everything at rest and the pole hanging down.

    ``T = 1/2 M x_dot^2 + m_p l cos(theta) x_dot theta_dot + 2/3 m_p l^2 theta_dot^2`` (the rod's inertia about the
    hinge is ``4/3 m_p l^2``) plus ``V = m_p g l (1 + cos theta)``. The frictionless model conserves it when
    ``F = 0``; otherwise ``dE/dt = F x_dot``.
    """
    p = params
    m_l = p.pole_mass * p.pole_half_length
    if _is_casadi(x):
        cos, x_dot, theta_dot = ca.cos(x[2]), x[1], x[3]
    else:
        x = np.asarray(x, dtype=float)
        cos, x_dot, theta_dot = np.cos(x[..., 2]), x[..., 1], x[..., 3]
    inertia = 4.0 / 3.0 * m_l * p.pole_half_length  # the rod's about the hinge
    kinetic = 0.5 * p.total_mass * x_dot**2 + m_l * cos * x_dot * theta_dot + 0.5 * inertia * theta_dot**2
    return kinetic + p.gravity * m_l * (1.0 + cos)


def nominal_step(x: Any, force: Any, params: CartPoleParams) -> Any:
    """Discrete nominal model: :func:`cartpole_ode` over one control period, ``params.substeps`` RK4 steps, ``F``
    held constant (a zero-order hold)."""
    h = params.dt / params.substeps
    for _ in range(params.substeps):
        x = rk4_step(lambda s, t: cartpole_ode(s, force, params), x, h)
    return x


def lagged_force(force: Any, force_cmd: Any, tau: Any, t: Any) -> Any:
    """The actuator's force ``t`` seconds after the command ``force_cmd`` replaced its target, starting from ``force``:
    the exact solution ``F_cmd + (F - F_cmd) exp(-t / tau)`` of the lag (``F_cmd`` at once if ``tau = 0``). Floats,
    or CasADi expressions (the MPC's lagged model, with ``tau`` a parameter)."""
    if _is_casadi(force, force_cmd, tau, t):
        safe = ca.fmax(tau, 1e-12)  # the branch not taken must stay finite for CasADi's if_else
        return ca.if_else(tau > 0, force_cmd + (force - force_cmd) * ca.exp(-t / safe), force_cmd)
    if tau == 0.0:
        return force_cmd
    return force_cmd + (force - force_cmd) * math.exp(-t / tau)


def lagged_step(x: ca.SX, u: ca.SX, tau: ca.SX, params: CartPoleParams) -> ca.SX:
    """One control period of the cart-pole whose actuator lags its command: the MPC's model of the plant.

    The state is ``[x, x_dot, theta, theta_dot, F]``, ``F`` the actuator's force; the input is the command. The
    cart-pole is integrated as :func:`nominal_step` does, with the force the lag gives at each RK4 stage's time
    (:func:`lagged_force`), and ``F`` at the end is the lag's exact value. At ``tau = 0`` the force is the command
    throughout, so the step equals :func:`nominal_step`, and ``F`` is unused: it is then held at 0, so that the extra
    state is decoupled from the rest (it changes no plan, and no QP step of the other variables).
    """
    force, cmd = x[4], u[0]
    h = params.dt / params.substeps
    s = x[:NX]
    for i in range(params.substeps):
        s = rk4_step(lambda z, t, t0=i * h: cartpole_ode(z, lagged_force(force, cmd, tau, t0 + t), params), s, h)
    return ca.vertcat(s, ca.if_else(tau > 0, lagged_force(force, cmd, tau, params.dt), 0.0))


LAG_SUBSTEPS: int = 10
"""RK4 sub-steps of the lagged plant per nominal RK4 step: RK4 samples the force at the stages only, and resolves the
exponential lag to 1e-3 of its impulse only if a sub-step is at most ``tau`` long (so ``tau >= dt / 10``)."""


def plant_step(x: np.ndarray, force: float, force_cmd: float, params: CartPoleParams, tau: float) -> tuple[np.ndarray, float]:
    """Advance the simulated robot by one control period.

    The actuator force follows the command through ``dF/dt = (F_cmd - F) / tau``, which is linear and so solved
    exactly (:func:`lagged_force`, read at RK4's stage times); the cart-pole is integrated with it by
    ``LAG_SUBSTEPS`` RK4 sub-steps per step of :func:`nominal_step`. The force stays between its start and the
    command, hence within the limits. With ``tau = 0`` this is :func:`nominal_step` itself.

    :param x: plant state ``[x, x_dot, theta, theta_dot]``
    :param force: the actuator's force at the start of the period, in N
    :param force_cmd: the force command of this period, in N, inside ``[-force_max, force_max]``
    :param tau: the actuator's time constant in s: 0 (the ideal actuator of the nominal model) or at least one
        sub-step, ``dt / (substeps * LAG_SUBSTEPS)``
    :return: the next plant state and the actuator's force at the end of the period
    """
    x = np.asarray(x, dtype=float)
    if tau == 0.0:
        # Exactly the nominal model: the same function, the same arithmetic.
        return nominal_step(x, force_cmd, params), float(force_cmd)
    n = params.substeps * LAG_SUBSTEPS
    h = params.dt / n
    if not tau >= h * (1 - 1e-12):
        raise ValueError(f"tau={tau!r} must be 0 or >= dt / {n} = {h:g} s (the plant's sub-step)")
    for i in range(n):
        f0 = lagged_force(force, force_cmd, tau, i * h)
        x = rk4_step(lambda s, t, f0=f0: cartpole_ode(s, lagged_force(f0, force_cmd, tau, t), params), x, h)
    return x, lagged_force(force, force_cmd, tau, params.dt)


def casadi_dynamics(params: CartPoleParams) -> ca.Function:
    """The nominal model as a CasADi ``Function('f', [x (4), u (1)], [x_dot (4)])``, for the MPC."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    return ca.Function("f", [x, u], [cartpole_ode(x, u, params)], ["x", "u"], ["x_dot"])


def casadi_discrete_dynamics(params: CartPoleParams) -> ca.Function:
    """The nominal model over one control period, ``Function('F', [x, u], [x_next])`` (:func:`nominal_step`)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    return ca.Function("F", [x, u], [nominal_step(x, u, params)], ["x", "u"], ["x_next"])


def action_to_force(action: Any, params: CartPoleParams) -> Any:
    """The force command in N of a normalised action in ``[-1, 1]``: ``F_cmd = force_max * action`` (odd, so the
    mirror symmetry negates it)."""
    return params.force_max * action


def kinetic_inverse_bounds(params: CartPoleParams) -> tuple[float, float]:
    """``(k_x, k_theta)``: the largest diagonal entries over ``theta`` of the inverse kinetic-energy matrix, so that
    ``x_dot^2 <= 2 k_x T`` and ``theta_dot^2 <= 2 k_theta T`` (``T`` the kinetic energy)."""
    p = params
    m_l, inertia = p.pole_mass * p.pole_half_length, 4.0 / 3.0 * p.pole_mass * p.pole_half_length**2
    det = p.total_mass * inertia - m_l**2  # smallest at cos(theta) = +-1
    return inertia / det, p.total_mass / det


def speed_bounds(params: CartPoleParams, energy_start: float, duration: float) -> tuple[float, float]:
    """Bounds ``(|x_dot|, |theta_dot|)`` on a run of ``duration`` seconds from an energy ``energy_start``, for any force
    within the limits.

    ``dE/dt = F x_dot <= force_max sqrt(2 k_x E)``, so ``sqrt(E)`` grows at most at ``force_max sqrt(k_x / 2)``
    (:func:`kinetic_inverse_bounds`, :func:`energy`, which is >= the kinetic energy).
    """
    k_x, k_theta = kinetic_inverse_bounds(params)
    e_max = (math.sqrt(energy_start) + params.force_max * math.sqrt(k_x / 2.0) * duration) ** 2
    return math.sqrt(2.0 * k_x * e_max), math.sqrt(2.0 * k_theta * e_max)
