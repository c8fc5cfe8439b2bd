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
    casadi_value_oracle,
    flat_parameters,
    load_flat_parameters,
)

SPECS = [
    ValueSpec(5, (64, 64), "tanh", "nonpositive", input_scale=(0.5, 0.5, 1.0, 0.5, 1.0), output_scale=3.0),
    ValueSpec(5, (16,), "softplus", "nonpositive"),
    ValueSpec(3, (8, 8, 8), "tanh", "linear", output_scale=0.5),
    ValueSpec(4, (), "tanh", "linear"),
]


def _random_net(spec: ValueSpec, seed: int) -> ValueNet:
    torch.manual_seed(seed)
    net = ValueNet(spec).double()
    # Larger than default weights so that the activations leave their linear range.
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.8)
    return net


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: f"{s.net_arch}-{s.activation}-{s.output}")
def test_casadi_value_and_gradient_equal_torch(spec: ValueSpec) -> None:
    f = casadi_value(spec)
    s_sym, th_sym = ca.SX.sym("s", spec.n_in), ca.SX.sym("t", spec.n_params)
    grad_f = ca.Function("g", [s_sym, th_sym], [ca.gradient(f(s_sym, th_sym), s_sym)])
    rng = np.random.default_rng(1)
    for seed in range(3):
        net = _random_net(spec, seed)
        theta = flat_parameters(net)
        s = torch.tensor(rng.normal(0.0, 1.5, size=(20, spec.n_in)), dtype=torch.float64, requires_grad=True)
        v = net(s)
        (g,) = torch.autograd.grad(v.sum(), s)
        for i in range(s.shape[0]):
            si = s[i].detach().numpy()
            assert float(f(si, theta)) == pytest.approx(v[i].item(), abs=1e-6, rel=1e-9)
            np.testing.assert_allclose(np.array(grad_f(si, theta)).ravel(), g[i].numpy(), atol=1e-6, rtol=1e-9)


def test_nonpositive_output_is_never_positive() -> None:
    spec = SPECS[0]
    net = _random_net(spec, 7)
    s = torch.as_tensor(np.random.default_rng(0).normal(0.0, 5.0, size=(500, spec.n_in)))
    assert torch.all(net(s) <= 0)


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


@pytest.mark.parametrize("spec", SPECS[:3], ids=lambda s: f"{s.net_arch}-{s.activation}-{s.output}")
def test_batched_oracle_matches_casadi_ad(spec: ValueSpec) -> None:
    m = 7
    s_mx, q_mx, th_mx = ca.MX.sym("S", spec.n_in, m), ca.MX.sym("Q", spec.n_in, m), ca.MX.sym("t", spec.n_params)
    v, g, hq = casadi_value_oracle(spec, s_mx, th_mx, q_mx)
    oracle = ca.Function("o", [s_mx, q_mx, th_mx], [v, g, hq])
    v_ref = casadi_value_expr(spec, s_mx, th_mx)
    g_ref = ca.reshape(ca.gradient(ca.sum2(v_ref), s_mx), spec.n_in, m)
    reference = ca.Function("r", [s_mx, q_mx, th_mx], [v_ref, g_ref, ca.jtimes(g_ref, s_mx, q_mx)])
    rng = np.random.default_rng(5)
    theta = flat_parameters(_random_net(spec, 11))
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
