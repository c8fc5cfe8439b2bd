"""The CasADi mirror of the value net equals torch, and the batched oracle equals CasADi's AD."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import torch

from sb3_dvmpc.mpc.value import (
    ValueNet,
    ValueSpec,
    casadi_value,
    casadi_value_expr,
    casadi_value_hessian,
    casadi_value_oracle,
    flat_parameters,
    load_flat_parameters,
)

SPECS = [
    ValueSpec(5, (64, 64), "tanh", "nonpositive", input_scale=(0.5, 0.5, 1.0, 0.5, 1.0), output_scale=3.0),
    ValueSpec(5, (16,), "softplus", "nonpositive"),
    ValueSpec(3, (8, 8, 8), "tanh", "linear", output_scale=0.5),
    ValueSpec(4, (), "tanh", "linear"),
    ValueSpec(5, (16, 16), "tanh", "nonpositive", envelope=0.7),
    ValueSpec(5, (16, 16), "softplus", "nonpositive", (0.5, 0.5, 1.0, 0.5, 1.0), 2.0, "icnn", envelope=1.0),
    ValueSpec(5, (8, 8), "softplus", "nonpositive", (0.5, 0.5, 1.0, 0.5, 1.0), 1.5, "icnn", 0.2, (0.1, 0, 0, 0.5, -0.2)),
    ValueSpec(3, (8,), "tanh", "linear", input_offset=(1.0, -2.0, 0.5)),
    ValueSpec(5, (16, 16), "softplus", "nonpositive", (0.5, 0.5, 1.0, 0.5, 1.0), 2.0, "icnn", 0.1, (0, 0, 0, 0.5, 0), True),
    ValueSpec(3, (8, 8, 8), "softplus", "linear", None, 1.0, "icnn", 0.0, (0.25, 0.0, -0.5), True),
    ValueSpec(3, (8, 8, 8), "softplus", "linear", output_scale=0.5, architecture="icnn", envelope=0.3),
    ValueSpec(4, (), "softplus", "linear", architecture="icnn"),
    # A full envelope matrix (couplings, as the LQR prior gives): a random PSD one of rank 3 on 5 inputs.
    ValueSpec(5, (16, 16), "softplus", "nonpositive", (0.5, 0.5, 1.0, 0.5, 1.0), 2.0, "icnn", 0.3, (0, 1, 0, 0, 0), True,
              envelope_matrix=(lambda a: a @ a.T)(np.random.default_rng(3).normal(size=(5, 3)))),
    ValueSpec(3, (8,), "tanh", "linear", envelope=0.0, envelope_matrix=((2.0, 0.5, 0.0), (0.5, 1.0, 0.0), (0.0, 0.0, 0.0))),
]
CONCAVE = [s for s in SPECS if s.architecture == "icnn"]


def _name(spec: ValueSpec) -> str:
    peak = "-peak" if spec.goal_peak else ""
    matrix = "-matrix" if spec.envelope_matrix is not None else ""
    return f"{spec.architecture}-{spec.net_arch}-{spec.activation}-{spec.output}-env{spec.envelope}{peak}{matrix}"


def _random_net(spec: ValueSpec, seed: int) -> ValueNet:
    torch.manual_seed(seed)
    net = ValueNet(spec).double()
    # Larger than default weights so that the activations leave their linear range.
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.8)
    return net


@pytest.mark.parametrize("spec", SPECS, ids=_name)
def test_casadi_value_and_gradient_equal_torch(spec: ValueSpec) -> None:
    f = casadi_value(spec)
    s_sym, th_sym = ca.SX.sym("s", spec.n_in), ca.SX.sym("t", spec.n_params)
    grad_f = ca.Function("g", [s_sym, th_sym], [ca.gradient(f(s_sym, th_sym), s_sym)])
    rng = np.random.default_rng(1)
    for seed in range(3):
        net = _random_net(spec, seed)
        theta = net.mpc_parameters()
        s = torch.tensor(rng.normal(0.0, 1.5, size=(20, spec.n_in)), dtype=torch.float64, requires_grad=True)
        v = net(s)
        (g,) = torch.autograd.grad(v.sum(), s)
        for i in range(s.shape[0]):
            si = s[i].detach().numpy()
            assert float(f(si, theta)) == pytest.approx(v[i].item(), abs=1e-6, rel=1e-9)
            np.testing.assert_allclose(np.array(grad_f(si, theta)).ravel(), g[i].numpy(), atol=1e-6, rtol=1e-9)


@pytest.mark.parametrize("spec", [s for s in SPECS if s.output == "nonpositive"], ids=_name)
def test_nonpositive_output_is_never_positive(spec: ValueSpec) -> None:
    net = _random_net(spec, 7)
    s = torch.as_tensor(np.random.default_rng(0).normal(0.0, 5.0, size=(500, spec.n_in)))
    assert torch.all(net(s) <= 0)


@pytest.mark.parametrize("spec", CONCAVE, ids=_name)
def test_icnn_value_is_concave(spec: ValueSpec) -> None:
    """Midpoint concavity on random pairs, for any weights: ``V((a + b) / 2) >= (V(a) + V(b)) / 2``."""
    rng = np.random.default_rng(2)
    for seed in range(3):
        net = _random_net(spec, seed)
        a, b = (torch.as_tensor(rng.normal(0.0, 3.0, size=(2000, spec.n_in))) for _ in range(2))
        with torch.no_grad():
            gap = net((a + b) / 2) - (net(a) + net(b)) / 2
        assert gap.min().item() >= -1e-9 * max(1.0, net(a).abs().max().item())


def test_envelope_makes_the_value_fall_quadratically_far_away() -> None:
    """With the envelope, ``-V`` grows at least like ``output_scale * kappa / 2 * |s~|^2`` minus an affine bound, so a
    ray far enough out is lower than the origin whatever the weights."""
    spec = ValueSpec(5, (16, 16), "softplus", "nonpositive", (0.5, 0.5, 1.0, 0.5, 1.0), 2.0, "icnn", envelope=0.5)
    net = _random_net(spec, 3)
    directions = torch.as_tensor(np.random.default_rng(1).normal(size=(200, 5)))
    directions = directions / directions.norm(dim=1, keepdim=True)
    with torch.no_grad():
        v0 = net(torch.zeros(1, 5, dtype=torch.float64))
        far = net(1e3 * directions * torch.as_tensor(spec.scale))  # |s~| = 1000
    assert torch.all(far < v0)
    assert torch.all(-far >= spec.output_scale * 0.5 * spec.envelope * 1e6 * 0.5)


def test_icnn_mpc_parameters_hold_the_nonnegative_weights() -> None:
    spec = ValueSpec(3, (4, 5), "softplus", "nonpositive", architecture="icnn")
    net = _random_net(spec, 0)
    theta = net.mpc_parameters()
    assert theta.shape == (spec.n_params,) == (sum(p.numel() for p in net.parameters()),)
    # Layout: W0 (4, 3), b0 (4); W1 (5, 4), b1 (5), P1 (5, 3); W2 (1, 5), b2 (1), P2 (1, 3).
    offset = 4 * 3 + 4
    w1 = theta[offset : offset + 20].reshape(5, 4)
    np.testing.assert_allclose(w1, torch.nn.functional.softplus(net.raw_weights[0]).detach().numpy())
    assert np.all(w1 > 0)
    np.testing.assert_array_equal(theta[offset + 25 : offset + 40], net.passthrough[0].weight.detach().numpy().ravel())
    w_out = theta[offset + 40 : offset + 45]
    assert np.all(w_out > 0)
    # weight_norm is the squared norm of exactly these numbers.
    assert net.weight_norm().item() == pytest.approx(float(np.sum(theta**2)), rel=1e-12)


def test_mlp_mpc_parameters_are_the_flat_parameters() -> None:
    net = _random_net(SPECS[0], 1)
    np.testing.assert_array_equal(net.mpc_parameters(), flat_parameters(net))
    assert net.weight_norm().item() == pytest.approx(float(np.sum(flat_parameters(net) ** 2)), rel=1e-12)


def test_flat_parameter_order_and_round_trip() -> None:
    spec = SPECS[2]
    net = _random_net(spec, 3)
    theta = flat_parameters(net)
    assert theta.dtype == np.float64 and theta.shape == (spec.n_params,)
    np.testing.assert_array_equal(theta, torch.nn.utils.parameters_to_vector(net.parameters()).detach().numpy())
    # The documented layout: layer 0's weight (out, in) row-major comes first.
    first = net.mlp[0].weight.detach().numpy()
    np.testing.assert_array_equal(theta[: first.size], first.ravel())
    other = _random_net(spec, 4)
    load_flat_parameters(other, theta)
    np.testing.assert_array_equal(flat_parameters(other), theta)
    with pytest.raises(ValueError, match="parameters"):
        load_flat_parameters(other, theta[:-1])


@pytest.mark.parametrize("spec", SPECS, ids=_name)
def test_batched_oracle_matches_casadi_ad(spec: ValueSpec) -> None:
    m = 7
    s_mx, q_mx, th_mx = ca.MX.sym("S", spec.n_in, m), ca.MX.sym("Q", spec.n_in, m), ca.MX.sym("t", spec.n_params)
    v, g, hq = casadi_value_oracle(spec, s_mx, th_mx, q_mx)
    oracle = ca.Function("o", [s_mx, q_mx, th_mx], [v, g, hq])
    v_ref = casadi_value_expr(spec, s_mx, th_mx)
    g_ref = ca.reshape(ca.gradient(ca.sum2(v_ref), s_mx), spec.n_in, m)
    reference = ca.Function("r", [s_mx, q_mx, th_mx], [v_ref, g_ref, ca.jtimes(g_ref, s_mx, q_mx)])
    rng = np.random.default_rng(5)
    theta = _random_net(spec, 11).mpc_parameters()
    s, q = rng.normal(size=(spec.n_in, m)), rng.normal(size=(spec.n_in, m))
    for a, b in zip(oracle(s, q, theta), reference(s, q, theta), strict=True):
        np.testing.assert_allclose(np.array(a), np.array(b), atol=1e-10, rtol=1e-9)
    # The Hessian-vector product against central differences of the gradient.
    grad_fn = ca.Function("g", [s_mx, th_mx], [g_ref])
    eps = 1e-6
    fd = (np.array(grad_fn(s + eps * q, theta)) - np.array(grad_fn(s - eps * q, theta))) / (2 * eps)
    np.testing.assert_allclose(np.array(oracle(s, q, theta)[2]), fd, atol=1e-6, rtol=1e-5)


def test_spec_validation_names_allowed_values() -> None:
    with pytest.raises(ValueError, match="tanh"):
        ValueSpec(5, activation="relu")
    with pytest.raises(ValueError, match="nonpositive"):
        ValueSpec(5, output="positive")
    with pytest.raises(ValueError, match="input_scale"):
        ValueSpec(5, input_scale=(1.0, 2.0))
    with pytest.raises(ValueError, match="n_in"):
        ValueSpec(0)
    with pytest.raises(ValueError, match="'mlp', 'icnn'"):
        ValueSpec(5, architecture="resnet")
    with pytest.raises(ValueError, match="allowed: 'softplus'"):
        ValueSpec(5, activation="tanh", architecture="icnn")
    with pytest.raises(ValueError, match="envelope"):
        ValueSpec(5, envelope=-1.0)


@pytest.mark.parametrize("spec", SPECS, ids=_name)
def test_batched_hessian_matches_casadi_ad(spec: ValueSpec) -> None:
    """The forward-Jacobian form of the input Hessian (and its V, G) against CasADi's AD, point by point."""
    m, n = 4, spec.n_in
    s_mx, th_mx = ca.MX.sym("S", n, m), ca.MX.sym("t", spec.n_params)
    batched = ca.Function("h", [s_mx, th_mx], list(casadi_value_hessian(spec, s_mx, th_mx)))
    theta = _random_net(spec, 5).mpc_parameters()
    s1 = ca.SX.sym("s", n)
    v1 = casadi_value_expr(spec, s1, ca.DM(theta))
    single = ca.Function("r", [s1], [v1, ca.gradient(v1, s1), ca.hessian(v1, s1)[0]])
    s = np.random.default_rng(6).normal(0.0, 1.2, size=(n, m))
    v, g, hs = (np.array(a) for a in batched(s, theta))
    for j in range(m):
        v_ref, g_ref, h_ref = (np.array(a) for a in single(s[:, j]))
        assert v[0, j] == pytest.approx(v_ref.item(), abs=1e-10, rel=1e-10)
        np.testing.assert_allclose(g[:, j], g_ref.ravel(), atol=1e-10, rtol=1e-9)
        np.testing.assert_allclose(hs[:, j * n : (j + 1) * n], h_ref, atol=1e-9, rtol=1e-8)
        if spec.concave:
            assert np.linalg.eigvalsh(h_ref).max() <= 1e-10 * max(1.0, np.abs(h_ref).max())


def test_input_offset_shifts_the_value_and_the_untrained_icnn_has_no_passthrough() -> None:
    """``V_offset(s + offset) == V(s)`` for the same weights, and the input-convex net starts with ``P_i = 0``."""
    offset = (0.1, -0.2, 0.0, 0.5, 0.3)
    plain = ValueSpec(5, (8, 8), "softplus", "nonpositive", None, 2.0, "icnn", 0.3)
    shifted = ValueSpec(5, (8, 8), "softplus", "nonpositive", None, 2.0, "icnn", 0.3, offset)
    torch.manual_seed(0)
    net = ValueNet(shifted).double()
    assert all(torch.count_nonzero(p.weight) == 0 for p in net.passthrough)
    other = ValueNet(plain).double()
    other.load_state_dict({k: v for k, v in net.state_dict().items() if k != "input_offset"}, strict=False)
    s = torch.as_tensor(np.random.default_rng(0).normal(size=(50, 5)))
    with torch.no_grad():
        torch.testing.assert_close(net(s + net.input_offset), other(s), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="input_offset"):
        ValueSpec(5, input_offset=(0.0, 1.0))


@pytest.mark.parametrize("spec", [s for s in SPECS if s.goal_peak], ids=_name)
def test_goal_peak_puts_the_global_maximum_at_the_offset(spec: ValueSpec) -> None:
    """For any weights: ``V(offset) >= V(s)`` everywhere, ``dV/ds (offset) = 0``, and the level is the output bias."""
    offset = torch.as_tensor(spec.offset)[None]
    for seed in range(3):
        net = _random_net(spec, seed)
        s = offset + torch.as_tensor(np.random.default_rng(seed).normal(0.0, 2.0, size=(4000, spec.n_in)))
        with torch.no_grad():
            assert torch.all(net(s) <= net(offset) + 1e-12)
        at = offset.clone().requires_grad_(True)
        (grad,) = torch.autograd.grad(net(at).sum(), at)
        assert grad.abs().max().item() < 1e-10
        with torch.no_grad():
            assert net.inner(offset).item() == pytest.approx(net.layers()[-1][1].item(), abs=1e-12)


def test_goal_peak_needs_an_input_convex_net() -> None:
    with pytest.raises(ValueError, match="goal_peak=True needs architecture='icnn'"):
        ValueSpec(5, goal_peak=True)


def test_envelope_matrix_adds_to_the_diagonal_envelope_and_is_validated() -> None:
    plain = ValueSpec(4, (8,), "softplus", "nonpositive", architecture="icnn", envelope=0.7)
    zero = ValueSpec(4, (8,), "softplus", "nonpositive", architecture="icnn", envelope=0.7, envelope_matrix=np.zeros((4, 4)))
    diag = ValueSpec(4, (8,), "softplus", "nonpositive", architecture="icnn", envelope=0.0, envelope_matrix=0.7 * np.eye(4))
    nets = [_random_net(spec, 5) for spec in (plain, zero, diag)]
    s = torch.randn(7, 4, dtype=torch.float64)
    with torch.no_grad():
        values = [net(s) for net in nets]
    torch.testing.assert_close(values[1], values[0])  # M = 0 is the diagonal envelope
    torch.testing.assert_close(values[2], values[0])  # kappa I given as M is the same envelope
    for bad in (np.ones((4, 3)), np.array([[1.0, 2.0], [0.0, 1.0]]), -np.eye(4), np.full((4, 4), np.nan)):
        with pytest.raises(ValueError, match="envelope_matrix must be a finite symmetric PSD"):
            ValueSpec(4, envelope_matrix=bad)
