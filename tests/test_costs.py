"""The mode objectives: PSD curvature, the DMPC Lie-derivative stage term, consistency with the exact objective."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from sb3_dvmpc.mpc import CostBuilder, MpcSettings, MpcSolver, ValueNet, ValueSpec, flat_parameters
from sb3_dvmpc.mpc.value import casadi_value_expr, casadi_value_oracle
from ugv_envs.prediction import UGVPredictionModel

MODEL = UGVPredictionModel()
NO_PARAMS = np.zeros(0)  # the model parameters input of a model that declares none
SPEC = ValueSpec(5, (32, 32), input_scale=MODEL.value_input_scale, output_scale=2.0)
CONCAVE = ValueSpec(5, (16, 16), "softplus", "nonpositive", MODEL.value_input_scale, 2.0, "icnn", envelope=1.0)


def _theta(seed: int = 0) -> np.ndarray:
    torch.manual_seed(seed)
    net = ValueNet(SPEC).double()
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(3.0)
    return flat_parameters(net)


def _concave_theta(seed: int) -> np.ndarray:
    torch.manual_seed(seed)
    net = ValueNet(CONCAVE).double()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.5 * torch.randn_like(p))
    return net.mpc_parameters()


def _ugv_refs(n: int) -> np.ndarray:
    """References ``(5, n + 1)`` of a gentle left curve: poses 0.05 m and 0.02 rad apart, speed 0.5 m/s, 0.2 rad/s."""
    poses = np.cumsum(np.tile([[0.05], [0.0], [0.02]], (1, n + 1)), axis=1)
    return np.vstack([poses, np.full((1, n + 1), 0.5), np.full((1, n + 1), 0.2)])


def _random_stage(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    x = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), rng.normal(0, 0.5), rng.uniform(-0.5, 1.0), rng.uniform(-1.5, 1.5)])
    u = rng.normal(0, 1.0, 2)
    # Pose and the reference's (speed, turn rate), as the UGV's split_observation gives them.
    ref = np.array([rng.normal(0, 0.5), rng.normal(0, 0.5), rng.normal(0, 0.5), 0.5, rng.normal(0, 0.5)])
    ref_next = ref + np.array([0.05 * np.cos(ref[2]), 0.05 * np.sin(ref[2]), rng.normal(0, 0.05), 0.0, rng.normal(0, 0.1)])
    return x, u, ref, ref_next


_S, _Q, _T = ca.MX.sym("s", 5), ca.MX.sym("q", 5), ca.MX.sym("t", SPEC.n_params)
_ORACLE = ca.Function("o", [_S, _Q, _T], list(casadi_value_oracle(SPEC, _S, _T, _Q)))


def _oracle(theta: np.ndarray, s: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return tuple(np.array(v).ravel() for v in _ORACLE(s, q, theta))


@pytest.mark.parametrize(
    ("mode", "curvature"),
    [
        ("naive", "gauss_newton"),
        ("expert", "gauss_newton"),
        ("tdmpc", "gauss_newton"),
        ("tdmpc", "outer_product"),
        ("dmpc", "gauss_newton"),
    ],
)
def test_hessians_are_psd(mode: str, curvature: str) -> None:
    settings = MpcSettings(mode=mode, value_curvature=curvature, reward_weight=1.0, input_weight=0.1)
    cb = CostBuilder(MODEL, settings, SPEC)
    theta = _theta(1)
    rng = np.random.default_rng(0)
    stage, term = cb.stage_function(), cb.terminal_function()
    if mode in ("tdmpc", "dmpc"):
        points, value_term, value_stage = cb.value_points_function(), cb.value_terminal_function(), cb.value_stage_function()
    for _ in range(15):
        x, u, ref, ref_next = _random_stage(rng)
        blocks = [np.array(stage(x, u, ref, ref_next, 0.9)[2]), np.array(term(x, ref, ref_next, 0.9)[2])]
        if mode in ("tdmpc", "dmpc"):
            s, q = (np.array(a).ravel() for a in points(x, u, ref, ref_next))
            v, g, hq = _oracle(theta, s, q)
            blocks.append(np.array(value_term(x, ref, 0.7, v, g, np.zeros((5, 5)))[2]))
            if mode == "dmpc":
                blocks.append(np.array(value_stage(x, u, ref, ref_next, 0.9, g, hq)[2]))
        for h in blocks:
            np.testing.assert_allclose(h, h.T, atol=1e-12)
            assert np.linalg.eigvalsh(h).min() >= -1e-10 * max(1.0, np.abs(h).max())


def test_dmpc_stage_term_equals_finite_difference_lie_derivative() -> None:
    """``dt dV/dt`` along the model and the moving reference, symbolic vs central differences of V."""
    cb = CostBuilder(MODEL, MpcSettings(mode="dmpc"), SPEC)
    theta = _theta(2)
    value = ca.Function("V", [cb.x, cb.ref, cb.theta], [cb.value(cb.x, cb.ref)])
    rate = cb.value_rate_function()
    stage_value = cb.value_stage_function()
    points = cb.value_points_function()
    f = MODEL.dynamics()
    dt, h = MODEL.dt, 1e-6
    z_sym = ca.vertcat(cb.x, cb.u)
    exact = ca.Function(
        "c",
        [cb.x, cb.u, cb.ref, cb.ref_next, cb.theta],
        [ca.gradient(-0.95 * dt * cb.value_rate(cb.x, cb.u, cb.ref, cb.ref_next), z_sym)],
    )
    rng = np.random.default_rng(3)
    for _ in range(10):
        x, u, ref, ref_next = _random_stage(rng)
        x_dot = np.array(f(x, u)).ravel()
        r_dot = (ref_next - ref) / dt
        fd = (float(value(x + h * x_dot, ref + h * r_dot, theta)) - float(value(x - h * x_dot, ref - h * r_dot, theta))) / (
            2 * h
        )
        symbolic = float(rate(x, u, ref, ref_next, theta))
        assert dt * symbolic == pytest.approx(dt * fd, abs=1e-8, rel=1e-6)
        # The QP's stage term from the batched oracle: the same value and the gradient of that cost.
        s, q = (np.array(a).ravel() for a in points(x, u, ref, ref_next))
        _, g, hq = _oracle(theta, s, q)
        c, grad, _ = stage_value(x, u, ref, ref_next, 0.95, g, hq)
        assert float(c) == pytest.approx(-0.95 * dt * symbolic, abs=1e-10, rel=1e-8)
        np.testing.assert_allclose(
            np.array(grad).ravel(), np.array(exact(x, u, ref, ref_next, theta)).ravel(), atol=1e-9, rtol=1e-7
        )


def test_dense_reward_is_least_squares_with_exact_gauss_newton() -> None:
    """Naive: stage cost is ``-gamma^(k-1) r`` and its curvature is ``2 J^T J`` of the residuals (x_e, y_e)."""
    cb = CostBuilder(MODEL, MpcSettings(mode="naive"), None)
    stage = cb.stage_function()
    rng = np.random.default_rng(4)
    reward = ca.Function("r", [cb.x, cb.u, cb.ref], [MODEL.reward(cb.x, cb.u, cb.ref)])
    rho = ca.Function(
        "rho", [cb.x, cb.u, cb.ref], [ca.jacobian(MODEL.reward_residuals(cb.x, cb.u, cb.ref), ca.vertcat(cb.x, cb.u))]
    )
    for _ in range(10):
        x, u, ref, ref_next = _random_stage(rng)
        c, _, hess = stage(x, u, ref, ref_next, 0.9)
        assert float(c) == pytest.approx(-0.9 * float(reward(x, u, ref)), rel=1e-12)
        jac = np.array(rho(x, u, ref))
        np.testing.assert_allclose(np.array(hess), 2 * 0.9 * jac.T @ jac, atol=1e-12)


def test_modes_needing_the_reward_refuse_a_sparse_model() -> None:
    sparse = UGVPredictionModel(reward="sparse")
    for mode in ("naive", "tdmpc"):
        with pytest.raises(ValueError, match="not differentiable"):
            CostBuilder(sparse, MpcSettings(mode=mode), SPEC)
    with pytest.raises(ValueError, match="not differentiable"):
        CostBuilder(sparse, MpcSettings(mode="dmpc", reward_weight=1.0), SPEC)
    CostBuilder(sparse, MpcSettings(mode="dmpc"), SPEC)  # the paper's DMPC needs no reward
    CostBuilder(sparse, MpcSettings(mode="expert"), None)
    with pytest.raises(ValueError, match="value_spec"):
        CostBuilder(MODEL, MpcSettings(mode="tdmpc"), None)


QP_CASES = [
    ("naive", {}, SPEC),
    ("expert", {}, SPEC),
    ("tdmpc", {}, SPEC),
    ("dmpc", {}, SPEC),
    ("tdmpc", {"value_curvature": "hessian"}, CONCAVE),
    ("dmpc", {"value_stage": "difference"}, SPEC),
    ("dmpc", {"value_stage": "difference", "value_curvature": "hessian"}, CONCAVE),
    ("dmpc", {"value_curvature": "hessian"}, CONCAVE),
]


@pytest.mark.parametrize(("mode", "extra", "spec"), QP_CASES, ids=lambda c: str(c) if not isinstance(c, ValueSpec) else "")
def test_qp_gradient_and_cost_are_those_of_the_exact_objective(mode: str, extra: dict, spec: ValueSpec) -> None:
    """The assembled QP (value oracle, chain rules, reward timing, discounts) has the exact objective's cost and
    gradient; only its Hessian is approximated (and PSD)."""
    n = 6
    model = UGVPredictionModel(preview_steps=n)
    settings = MpcSettings(mode=mode, horizon=n, reward_weight=0.5, input_weight=0.01, gamma=0.9, **extra)
    solver = MpcSolver(model, settings, spec)
    data = solver.build_qp_data_function()
    builder = CostBuilder(model, settings, spec)
    nz = model.nx + model.nu
    w = ca.MX.sym("w", n * nz + model.nx)
    ref, theta = ca.MX.sym("r", model.nr, n + 1), ca.MX.sym("t", spec.n_params)
    zz = ca.reshape(w[: n * nz], nz, n)
    objective = builder.objective(ca.horzcat(zz[: model.nx, :], w[n * nz :]), zz[model.nx :, :], ref, theta)
    exact = ca.Function("J", [w, ref, theta], [objective, ca.gradient(objective, w)])
    rng = np.random.default_rng(6)
    th = _theta(4) if spec is SPEC else _concave_theta(4)
    for _ in range(3):
        w0 = rng.normal(0, 0.3, n * nz + model.nx)
        poses = np.cumsum(np.tile([[0.05], [0.0], [0.02]], (1, n + 1)), axis=1) + rng.normal(0, 0.02, (3, n + 1))
        refs = np.vstack([poses, 0.5 + rng.normal(0, 0.02, (1, n + 1)), 0.2 + rng.normal(0, 0.02, (1, n + 1))])
        out = data(w0, w0[:5], refs, th, NO_PARAMS)
        cost, grad = exact(w0, refs, th)
        assert float(out[6]) == pytest.approx(float(cost), rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(np.array(out[1]).ravel(), np.array(grad).ravel(), rtol=1e-7, atol=1e-10)
        hess = np.array(out[0])
        assert np.linalg.eigvalsh(hess).min() >= settings.mu * (1 - 1e-9)


def test_difference_stage_node_weights_are_the_telescoped_sum() -> None:
    """``sum_k -gamma^k (V_(k+1) - V_k) - gamma^N V_N`` puts ``-omega_k V_k`` on node k (hand-computed, N = 3)."""
    g = 0.9
    cb = CostBuilder(MODEL, MpcSettings(mode="dmpc", value_stage="difference", gamma=g), SPEC)
    np.testing.assert_allclose(cb.node_value_weights(3), [-1.0, 1 - g, (1 - g) * g, g**2 + g**3], rtol=1e-14)
    lie = CostBuilder(MODEL, MpcSettings(mode="dmpc", value_stage="lie", gamma=g), SPEC)
    np.testing.assert_allclose(lie.node_value_weights(3), [0.0, 0.0, 0.0, g**3], rtol=1e-14)
    # gamma = 1: the sum telescopes to V_N - V_0 exactly.
    one = CostBuilder(MODEL, MpcSettings(mode="dmpc", value_stage="difference", gamma=1.0), SPEC)
    np.testing.assert_allclose(one.node_value_weights(4), [-1.0, 0.0, 0.0, 0.0, 2.0])


def test_hessian_curvature_is_the_generalised_gauss_newton_of_the_value() -> None:
    """``omega J_s^T (-d^2V/ds^2) J_s`` at the terminal node, against CasADi's AD Hessian of the value."""
    n = 4
    model = UGVPredictionModel(preview_steps=n)
    theta = _concave_theta(1)
    with_value = MpcSolver(model, MpcSettings(mode="tdmpc", horizon=n, value_curvature="hessian"), CONCAVE)
    without = MpcSolver(model, MpcSettings(mode="naive", horizon=n), CONCAVE)
    rng = np.random.default_rng(2)
    w = rng.normal(0, 0.3, n * 7 + 5)
    ref = _ugv_refs(n)
    block = (np.array(with_value.build_qp_data_function()(w, w[:5], ref, theta, NO_PARAMS)[0]) -
             np.array(without.build_qp_data_function()(w, w[:5], ref, theta, NO_PARAMS)[0]))[n * 7 :, n * 7 :]  # fmt: skip
    x, s = ca.SX.sym("x", 5), ca.SX.sym("s", 5)
    jac = ca.Function("J", [x], [ca.jacobian(model.value_input(x, ca.DM(ref[:, n])), x)])
    hess = ca.Function("H", [s], [ca.hessian(casadi_value_expr(CONCAVE, s, ca.DM(theta)), s)[0]])
    x_n = w[n * 7 :]
    j = np.array(jac(x_n))
    expected = 0.98**n * j.T @ -np.array(hess(np.array(model.value_input(ca.DM(x_n), ca.DM(ref[:, n]))).ravel())) @ j
    np.testing.assert_allclose(block, expected, atol=1e-10, rtol=1e-9)
    assert np.linalg.eigvalsh(expected).min() >= -1e-12


def test_hessian_curvature_refuses_a_value_that_is_not_concave() -> None:
    with pytest.raises(ValueError, match="architecture='icnn'"):
        CostBuilder(MODEL, MpcSettings(mode="tdmpc", value_curvature="hessian"), SPEC)


def test_difference_stages_reuse_the_last_nodes_hessian_through_each_nodes_input_map() -> None:
    """Node k's block is ``omega_k J_s(x_k)^T (-d^2V/ds^2 at x_N) J_s(x_k)`` (plus the damping mu)."""
    n, mu, g = 3, 1e-3, 0.9
    model = UGVPredictionModel(preview_steps=n)
    theta = _concave_theta(2)
    settings = MpcSettings(mode="dmpc", horizon=n, gamma=g, mu=mu, value_curvature="hessian")
    solver = MpcSolver(model, settings, CONCAVE)
    rng = np.random.default_rng(5)
    w = rng.normal(0, 0.3, n * 7 + 5)
    ref = _ugv_refs(n)
    hess = np.array(solver.build_qp_data_function()(w, w[:5], ref, theta, NO_PARAMS)[0])
    x, s = ca.SX.sym("x", 5), ca.SX.sym("s", 5)
    hess_v = ca.Function("H", [s], [ca.hessian(casadi_value_expr(CONCAVE, s, ca.DM(theta)), s)[0]])
    x_n = w[n * 7 :]
    h_last = -np.array(hess_v(np.array(model.value_input(ca.DM(x_n), ca.DM(ref[:, n]))).ravel()))
    omega = CostBuilder(model, settings, CONCAVE).node_value_weights(n)
    for k in range(1, n + 1):
        jac = np.array(ca.Function("J", [x], [ca.jacobian(model.value_input(x, ca.DM(ref[:, k])), x)])(w[k * 7 : k * 7 + 5]))
        block = hess[k * 7 : k * 7 + 5, k * 7 : k * 7 + 5] - mu * np.eye(5)
        np.testing.assert_allclose(block, omega[k] * jac.T @ h_last @ jac, atol=1e-10, rtol=1e-9)
