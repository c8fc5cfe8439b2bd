"""The shared dynamics (ugv_envs.model): numpy and CasADi agree, and the plant behaves as documented."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from robot_common import rk4_step
from ugv_envs import model
from ugv_envs.model import UnicycleParams

PARAMS = UnicycleParams()
RNG = np.random.default_rng(0)
STATES = np.column_stack(
    [RNG.normal(size=(8, 2)), RNG.uniform(-4, 4, 8), RNG.uniform(-0.5, 1.0, 8), RNG.uniform(-1.5, 1.5, 8)]
)
INPUTS = np.column_stack([RNG.uniform(-1, 1, 8), RNG.uniform(-3, 3, 8)])


def _casadi_eval(fn, *args: np.ndarray) -> np.ndarray:
    """Evaluate ``fn`` on SX symbols, wrap it in a Function and call it on numeric args."""
    syms = [ca.SX.sym(f"a{i}", np.size(a)) for i, a in enumerate(args)]
    out = fn(*syms)
    out = ca.vertcat(*out) if isinstance(out, tuple) else out
    f = ca.Function("f", syms, [out])
    return np.array(f(*[ca.DM(np.atleast_1d(a)) for a in args])).ravel()


@pytest.mark.parametrize("i", range(len(STATES)))
def test_unicycle_ode_numpy_matches_casadi(i: int) -> None:
    x, u = STATES[i], INPUTS[i]
    np.testing.assert_allclose(_casadi_eval(model.unicycle_ode, x, u), model.unicycle_ode(x, u), rtol=1e-12, atol=1e-12)
    # and the hand-written formula
    expected = [x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), x[4], u[0], u[1]]
    np.testing.assert_allclose(model.unicycle_ode(x, u), expected, rtol=1e-15)


def test_unicycle_ode_batches() -> None:
    batch = model.unicycle_ode(STATES, INPUTS)
    assert batch.shape == STATES.shape
    for i in range(len(STATES)):
        np.testing.assert_allclose(batch[i], model.unicycle_ode(STATES[i], INPUTS[i]))


def test_casadi_dynamics_function_matches_numpy() -> None:
    f = model.casadi_dynamics(PARAMS)
    for x, u in zip(STATES, INPUTS, strict=True):
        np.testing.assert_allclose(np.array(f(x, u)).ravel(), model.unicycle_ode(x, u), atol=1e-12)


@pytest.mark.parametrize("substeps", [1, 4])
def test_unicycle_step_numpy_matches_casadi(substeps: int) -> None:
    for x, u in zip(STATES, INPUTS, strict=True):
        num = model.unicycle_step(x, u, PARAMS, substeps)
        sym = _casadi_eval(lambda xs, us: model.unicycle_step(xs, us, PARAMS, substeps), x, u)
        np.testing.assert_allclose(sym, num, atol=1e-12)


def test_rk4_step_is_exact_for_constant_accelerations_on_a_straight() -> None:
    # psi = 0, omega = 0: x(t) = x0 + v0 t + a t^2 / 2 is a polynomial that RK4 integrates exactly.
    x0 = np.array([1.0, 2.0, 0.0, 0.3, 0.0])
    x1 = rk4_step(lambda x, t: model.unicycle_ode(x, np.array([0.5, 0.0])), x0, 0.1)
    np.testing.assert_allclose(x1, [1.0 + 0.03 + 0.0025, 2.0, 0.0, 0.35, 0.0], atol=1e-14)


def test_rk4_step_passes_the_time_within_the_step() -> None:
    # x_dot = u + 4 t^3 integrates to u h + h^4: exactly, if the stages see t = 0, h/2, h/2, h (on a right-hand side
    # of t alone RK4 is Simpson's rule, exact for cubics). The same formula on CasADi symbols gives the same numbers.
    def f(x, u, t):
        return u + 4 * t**3 + 0 * x

    x0, u, h = np.array([0.3]), np.array([0.7]), 0.2
    x1 = rk4_step(lambda x, t: f(x, u, t), x0, h)
    np.testing.assert_allclose(x1, x0 + u * h + h**4, atol=1e-15)
    np.testing.assert_allclose(_casadi_eval(lambda xs, us: rk4_step(lambda x, t: f(x, us, t), xs, h), x0, u), x1, atol=1e-15)


def test_lagged_plant_step_matches_rk4_in_numpy() -> None:
    # plant_step (one CasADi call a period) against the same RK4 sub-steps on plant_ode in numpy, with the turning
    # target ramping within each sub-step.
    tau, substeps = 0.6, 10
    z, ramp = np.array([0.3, -0.2, 0.4, 0.5, 0.2]), 0.1
    v_cmd, omega_cmd = 0.55, 0.35
    rates = model.command_rates(z[3], ramp, v_cmd, omega_cmd, PARAMS)
    h = PARAMS.dt / substeps
    expected = z.copy()
    for i in range(substeps):
        w0 = ramp + rates[1] * h * i
        expected = rk4_step(lambda s, t, w0=w0: model.plant_ode(s, rates, w0 + rates[1] * t, tau), expected, h)
    z1, _ = model.plant_step(z, ramp, v_cmd, omega_cmd, PARAMS, tau, substeps)
    np.testing.assert_allclose(z1, expected, atol=1e-13)


def test_control_point_numpy_matches_casadi_and_geometry() -> None:
    for x in STATES:
        num = np.array(model.control_point(x, PARAMS))
        np.testing.assert_allclose(_casadi_eval(lambda s: model.control_point(s, PARAMS), x), num, atol=1e-14)
        np.testing.assert_allclose(np.hypot(num[0] - x[0], num[1] - x[1]), PARAMS.l, rtol=1e-12)
    np.testing.assert_allclose(model.control_point(np.array([0, 0, np.pi / 2, 0, 0]), PARAMS), [0.0, PARAMS.l], atol=1e-15)


def test_plant_ode_numpy_matches_casadi() -> None:
    for x, u in zip(STATES, INPUTS, strict=True):
        num = model.plant_ode(x, u, 0.7, 0.6)
        sym = _casadi_eval(lambda zs, us, w: model.plant_ode(zs, us, w, 0.6), x, u, np.array([0.7]))
        np.testing.assert_allclose(sym, num, atol=1e-12)
        assert num[4] == pytest.approx((0.7 - x[4]) / 0.6)


def test_action_command_maps_numpy_casadi_and_inverse() -> None:
    actions = RNG.uniform(-1, 1, (8, 2))
    for a in actions:
        cmd = model.action_to_command(a, PARAMS)
        np.testing.assert_allclose(_casadi_eval(lambda s: model.action_to_command(s, PARAMS), a), cmd, atol=1e-14)
        np.testing.assert_allclose(_casadi_eval(lambda s: model.command_to_action(s, PARAMS), cmd), a, atol=1e-14)
        np.testing.assert_allclose(model.command_to_action(cmd, PARAMS), a, atol=1e-14)
    # The corners map to the documented limits.
    np.testing.assert_allclose(model.action_to_command(np.array([-1.0, -1.0]), PARAMS), [PARAMS.v_min, -PARAMS.omega_max])
    np.testing.assert_allclose(model.action_to_command(np.array([1.0, 1.0]), PARAMS), [PARAMS.v_max, PARAMS.omega_max])


def test_plant_without_lag_matches_the_nominal_model() -> None:
    # Commands reachable within one period: the ramp equals the nominal constant-acceleration input.
    z = np.array([0.3, -0.2, 0.4, 0.5, 0.2])
    a, alpha = 0.6, -1.5
    z1, ramp = model.plant_step(z, 0.2, 0.5 + a * 0.1, 0.2 + alpha * 0.1, PARAMS, tau=0.0)
    nominal = model.unicycle_step(z, np.array([a, alpha]), PARAMS, substeps=10)
    np.testing.assert_allclose(z1, nominal, atol=1e-12)
    assert ramp == pytest.approx(0.2 + alpha * 0.1)


def test_plant_lag_and_acceleration_limit() -> None:
    # A constant turning command: omega approaches it like 1 - exp(-t / tau) (after the 0.5 s ramp at alpha_max).
    tau = 0.6
    z, ramp = np.zeros(5), 0.0
    omegas = []
    for _ in range(60):
        z, ramp = model.plant_step(z, ramp, 0.0, 1.5, PARAMS, tau)
        omegas.append(z[4])
    assert ramp == pytest.approx(1.5)
    assert np.all(np.diff(omegas) > 0) and omegas[-1] < 1.5
    # After the ramp has ended (t = 0.5 s), the gap to the command decays by exp(-dt / tau) per period.
    gaps = 1.5 - np.array(omegas[10:])
    np.testing.assert_allclose(gaps[1:] / gaps[:-1], np.exp(-0.1 / tau), rtol=1e-6)
    # The linear velocity ramps at a_max: from 0 to 1 m/s takes 10 periods.
    z, ramp = np.zeros(5), 0.0
    vs = []
    for _ in range(12):
        z, ramp = model.plant_step(z, ramp, 1.0, 0.0, PARAMS, tau)
        vs.append(z[3])
    np.testing.assert_allclose(vs[:10], 0.1 * np.arange(1, 11), atol=1e-12)
    assert vs[-1] == pytest.approx(1.0)


def test_params_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="dt"):
        UnicycleParams(dt=0.0)
    with pytest.raises(ValueError, match="v_min"):
        UnicycleParams(v_min=2.0)
