"""Reference paths: smooth, time-parameterised at v_ref, long enough, mirrored correctly."""

from __future__ import annotations

import numpy as np
import pytest

from ugv_envs.paths import (
    KAPPA_BOUND,
    PATH_NAMES,
    RANDOM_KAPPA_MAX,
    V_REF,
    ReferencePath,
    curvature_profile,
    make_path,
)

NAMED = [n for n in PATH_NAMES if n != "random"]
TAIL = 3.0


def _path(name: str, seed: int = 0) -> ReferencePath:
    return make_path(name, rng=np.random.default_rng(seed), tail=TAIL)


@pytest.mark.parametrize("name", PATH_NAMES)
def test_heading_and_curvature_are_continuous(name: str) -> None:
    path = _path(name)
    ds = np.diff(path.s)
    # Heading is the integral of the curvature, so it changes by at most max|kappa| ds per cell.
    assert np.max(np.abs(np.diff(path.psi))) <= KAPPA_BOUND * np.max(ds)
    # Raised-cosine blends bound d kappa / ds (at most pi/2 * 3.6 / 0.5 = 11.3 1/m^2 on random paths); a step in
    # the curvature would show as a jump of 0.5 / ds = 100 1/m^2 or more.
    assert np.max(np.abs(np.diff(path.kappa)) / ds) < 12.0
    # Positions follow the heading: each grid step is a chord of at most ds along psi.
    step = np.hypot(np.diff(path.x), np.diff(path.y))
    assert np.all(step <= ds + 1e-12) and np.all(step > 0.999 * ds)
    assert path.max_curvature <= KAPPA_BOUND


@pytest.mark.parametrize("name", PATH_NAMES)
def test_reference_moves_at_v_ref(name: str) -> None:
    path = _path(name)
    t, poses = path.sample(0.1)
    assert t[-1] == pytest.approx(path.duration, abs=0.1)
    chord = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    # The chord of 0.05 m of arc at curvature kappa is shorter by about kappa^2 d^3 / 24 (tiny).
    np.testing.assert_allclose(chord, V_REF * 0.1, rtol=2e-3)
    np.testing.assert_allclose(path.pose(0.0), [0.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("name", PATH_NAMES)
def test_path_extends_past_the_end_by_the_tail(name: str) -> None:
    path = _path(name)
    assert path.length >= V_REF * (path.duration + TAIL) - 1e-9


def test_named_path_geometry() -> None:
    straight, curves, tight, eight = (_path(n) for n in ("straight", "curves", "tight_turn", "figure_eight"))
    np.testing.assert_allclose(straight.pose(10.0), [5.0, 0.0, 0.0], atol=1e-12)
    assert straight.duration == 25.0 and curves.duration == 25.0 and tight.duration == 25.0
    # S-curve: +90 deg then back to 0, radius 1.5 m.
    assert np.max(curves.psi) == pytest.approx(np.pi / 2, abs=1e-3)
    assert curves.pose(curves.duration)[2] == pytest.approx(0.0, abs=1e-3)
    assert 1 / np.max(np.abs(curves.kappa)) == pytest.approx(1.5)
    # Tight turn: 180 deg at a radius within 0.5-0.7 m, so v_ref * kappa stays inside omega_max = 1.5 rad/s.
    radius = 1 / np.max(tight.kappa)
    assert 0.5 <= radius <= 0.7 and V_REF / radius < 1.5
    assert tight.pose(tight.duration)[2] == pytest.approx(np.pi, abs=1e-3)
    # Figure eight: one lap returns to the start pose with the heading unchanged, crossing itself at the start.
    np.testing.assert_allclose(eight.pose(eight.duration), [0.0, 0.0, 0.0], atol=1e-3)
    assert eight.kappa[0] == pytest.approx(0.0, abs=1e-3) and eight.kappa[100] > 0  # first lobe turns left
    assert np.min(eight.kappa) < 0  # and the second right


def test_random_paths_are_reproducible_and_varied() -> None:
    a, b, c = _path("random", 1), _path("random", 1), _path("random", 2)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.allclose(a.x[: c.x.size], c.x[: a.x.size])
    kappas = np.concatenate([_path("random", s).kappa for s in range(20)])
    assert np.max(np.abs(kappas)) <= RANDOM_KAPPA_MAX + 1e-12
    # Both turning directions and tight turns (up to the tight_turn path's curvature) appear in training.
    assert np.max(kappas) > 1.6 and np.min(kappas) < -1.6


def test_mirrored_negates_curvature_and_reflects() -> None:
    path = _path("curves")
    m = path.mirrored()
    np.testing.assert_array_equal(m.kappa, -path.kappa)
    np.testing.assert_allclose(m.y, -path.y, atol=1e-15)
    np.testing.assert_allclose(m.psi, -path.psi, atol=1e-15)
    np.testing.assert_allclose(m.mirrored().y, path.y, atol=1e-12)
    # A path starting elsewhere is mirrored about its own start line: the start pose is kept.
    rotated = ReferencePath.from_curvature(path.kappa, path.duration, start_pose=(1.0, 2.0, 0.7))
    rm = rotated.mirrored()
    np.testing.assert_allclose(rm.pose(0.0), [1.0, 2.0, 0.7], atol=1e-12)
    np.testing.assert_allclose(rm.kappa, -rotated.kappa)
    np.testing.assert_allclose(
        rm.pose(8.0), ReferencePath.from_curvature(-path.kappa, path.duration, start_pose=(1.0, 2.0, 0.7)).pose(8.0), atol=1e-9
    )


def test_pose_continues_straight_outside_the_grid() -> None:
    path = _path("tight_turn")
    end = path.pose_at(path.length)
    beyond = path.pose_at(path.length + 1.0)
    np.testing.assert_allclose(beyond, end + [np.cos(end[2]), np.sin(end[2]), 0.0], atol=1e-12)
    np.testing.assert_allclose(path.pose_at(-0.5), [-0.5, 0.0, 0.0], atol=1e-12)


def test_projection_on_straight_and_at_a_crossing() -> None:
    straight = _path("straight")
    assert straight.project(np.array([3.21, 0.4]), 3.0, 1.0) == pytest.approx(3.21, abs=1e-9)
    eight = _path("figure_eight")
    # The crossing point is at s = 0 and s = lap; the search window picks the right branch.
    assert eight.project(np.array([0.0, 0.0]), 0.2, 1.0) == pytest.approx(0.0, abs=0.01)
    assert eight.project(np.array([0.0, 0.0]), eight.nominal_length - 0.2, 1.0) == pytest.approx(
        eight.nominal_length, abs=0.01
    )


def test_curvature_profile_blends() -> None:
    k = curvature_profile([(1.0, 1.0), (1.0, 1.0)], total_length=3.0, ds=0.01)
    assert k[0] == 0.0 and k[50] == pytest.approx(0.5) and k[100] == pytest.approx(1.0) and k[250] == 1.0
    # The heading change of a blend is its mean curvature times its length.
    p = ReferencePath.from_curvature(k, duration=2.0, ds=0.01)
    assert p.psi[100] == pytest.approx(0.5, abs=1e-4)


def test_bad_path_arguments() -> None:
    with pytest.raises(ValueError, match="allowed: random, straight, curves, tight_turn, figure_eight"):
        make_path("circle")
    with pytest.raises(ValueError, match="rng"):
        make_path("random")
    with pytest.raises(ValueError, match="duration"):
        ReferencePath.from_curvature(np.zeros(11), duration=10.0, ds=0.1)  # 1 m of path, 5 m needed
    with pytest.raises(ValueError, match="non-finite"):
        ReferencePath.from_curvature(np.array([0.0, np.nan, 0.0]), duration=0.1)
