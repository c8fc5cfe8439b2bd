"""Time-parameterised reference trajectories with continuous heading and curvature.

Every path is built the same way: a smooth curvature profile ``kappa(s)`` over arc length ``s`` is integrated on a
fine grid (``psi = psi_0 + int kappa ds``, ``x = int cos psi ds``, ``y = int sin psi ds``), so heading and curvature
are continuous by construction. Curvature changes follow raised-cosine blends, so even ``d kappa / ds`` is continuous.
The reference pose moves along the path at the constant reference speed :data:`V_REF` = 0.5 m/s: the pose at time
``t`` is the pose at arc length ``s = v_ref * t`` (linear interpolation between grid points).

Each path has a nominal ``duration`` (the episode ends there, truncated) and a tail past it of at least the
preview length, so the preview never runs off the end. Beyond the grid (and before ``s = 0``) the path is
continued as a straight line along its end (start) heading, so :meth:`ReferencePath.pose` never fails.

Named paths (all start at the origin heading along +x; lengths are the nominal part, at ``v_ref = 0.5`` m/s):

| name           | shape                                                                   | length   | duration |
|----------------|-------------------------------------------------------------------------|----------|----------|
| ``straight``   | straight line                                                           | 12.5 m   | 25 s     |
| ``curves``     | 2 m straight, S-curve (90 deg left then 90 deg right, radius 1.5 m), straight | 12.5 m   | 25 s     |
| ``tight_turn`` | 5 m straight, 180 deg left turn of radius 0.6 m, straight back          | 12.5 m   | 25 s     |
| ``figure_eight`` | one lap of a lemniscate of Bernoulli (a = 2.5 m, min radius 0.83 m)   | 13.11 m  | 26.2 s   |
| ``random``     | random smooth curvature profile, ``|kappa| <= 1.8`` 1/m (see below)     | 12.5 m   | 25 s     |
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

V_REF: float = 0.5
"""Reference speed in m/s: the reference pose advances along the path at this speed."""
DS: float = 0.005
"""Arc-length resolution of the path grids in m."""
KAPPA_BOUND: float = 2.0
"""Largest curvature magnitude (1/m) of any path the env accepts; it bounds the preview's heading entries."""
RANDOM_KAPPA_MAX: float = 1.8
"""Largest curvature magnitude of random paths (radius 0.56 m, so ``v_ref * kappa = 0.9`` rad/s < omega_max)."""
PATH_NAMES: tuple[str, ...] = ("random", "straight", "curves", "tight_turn", "figure_eight")
"""Names accepted by :func:`make_path`."""
NAMED_DURATION: float = 25.0
"""Nominal duration in s of ``straight``, ``curves``, ``tight_turn`` and the default of ``random``."""

CURVES_RADIUS: float = 1.5
TIGHT_TURN_RADIUS: float = 0.6
FIGURE_EIGHT_A: float = 2.5
_ARRAY_FIELDS: tuple[str, ...] = ("s", "x", "y", "psi", "kappa")


@dataclass(frozen=True, eq=False)
class ReferencePath:
    """A reference trajectory: poses on a uniform arc-length grid, traversed at ``v_ref``.

    :param s: arc length grid ``(n,)`` in m, starting at 0, strictly increasing
    :param x: x positions ``(n,)`` in m
    :param y: y positions ``(n,)`` in m
    :param psi: heading ``(n,)`` in rad, continuous (unwrapped)
    :param kappa: curvature ``(n,)`` in 1/m (positive: turning left)
    :param duration: nominal duration in s; the episode is truncated there. ``v_ref * duration <= s[-1]``.
    :param v_ref: reference speed in m/s
    :param name: a label
    """

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    kappa: np.ndarray
    duration: float
    v_ref: float = V_REF
    name: str = "custom"

    def __post_init__(self) -> None:
        arrays = {k: np.array(getattr(self, k), dtype=float) for k in _ARRAY_FIELDS}
        n = arrays["s"].shape
        if len(n) != 1 or n[0] < 2:
            raise ValueError(f"ReferencePath needs 1-D arrays of at least 2 points, got s of shape {n}")
        for k, a in arrays.items():
            if a.shape != n:
                raise ValueError(f"ReferencePath.{k} has shape {a.shape}, expected {n} like s")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"ReferencePath.{k} contains non-finite values")
            a.setflags(write=False)
            object.__setattr__(self, k, a)
        if arrays["s"][0] != 0.0 or np.any(np.diff(arrays["s"]) <= 0):
            raise ValueError("ReferencePath.s must start at 0 and increase strictly")
        if not (np.isfinite(self.v_ref) and self.v_ref > 0):
            raise ValueError(f"ReferencePath.v_ref={self.v_ref!r} must be finite and > 0")
        if not (np.isfinite(self.duration) and 0 < self.duration * self.v_ref <= self.s[-1] + 1e-9):
            raise ValueError(
                f"ReferencePath.duration={self.duration!r} must be > 0 with v_ref * duration <= path length {self.s[-1]:.3f} m"
            )

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_curvature(
        cls,
        kappa: np.ndarray,
        duration: float,
        ds: float = DS,
        start_pose: Sequence[float] = (0.0, 0.0, 0.0),
        v_ref: float = V_REF,
        name: str = "custom",
    ) -> ReferencePath:
        """Integrate a curvature profile sampled every ``ds`` metres (trapezoidal rule) into a path.

        The trapezoidal position step is the mean of two unit vectors times ``ds``, so grid points are never
        further apart than ``ds``: the path between two times is never longer than ``v_ref`` times their difference.
        """
        kappa = np.asarray(kappa, dtype=float)
        s = ds * np.arange(kappa.size)
        psi = start_pose[2] + np.concatenate([[0.0], np.cumsum(0.5 * ds * (kappa[1:] + kappa[:-1]))])
        c, sn = np.cos(psi), np.sin(psi)
        x = start_pose[0] + np.concatenate([[0.0], np.cumsum(0.5 * ds * (c[1:] + c[:-1]))])
        y = start_pose[1] + np.concatenate([[0.0], np.cumsum(0.5 * ds * (sn[1:] + sn[:-1]))])
        return cls(s=s, x=x, y=y, psi=psi, kappa=kappa, duration=duration, v_ref=v_ref, name=name)

    # ---------------------------------------------------------------- queries
    @property
    def length(self) -> float:
        """Length of the stored grid in m (the nominal part plus the tail)."""
        return float(self.s[-1])

    @property
    def nominal_length(self) -> float:
        """Arc length covered by the reference within ``duration``, in m."""
        return self.v_ref * self.duration

    @property
    def max_curvature(self) -> float:
        """Largest curvature magnitude of the interpolated path, ``max |d psi / ds|`` over grid cells, in 1/m."""
        return float(max(np.max(np.abs(self.kappa)), np.max(np.abs(np.diff(self.psi) / np.diff(self.s)))))

    def pose_at(self, s: float | np.ndarray) -> np.ndarray:
        """Poses ``(..., 3)`` at arc lengths ``s``; straight continuation outside ``[0, length]``."""
        s = np.asarray(s, dtype=float)
        x = np.interp(s, self.s, self.x)
        y = np.interp(s, self.s, self.y)
        psi = np.interp(s, self.s, self.psi)
        for mask, idx, ds in ((s > self.s[-1], -1, s - self.s[-1]), (s < 0.0, 0, s)):
            x = np.where(mask, self.x[idx] + ds * np.cos(self.psi[idx]), x)
            y = np.where(mask, self.y[idx] + ds * np.sin(self.psi[idx]), y)
        return np.stack([x, y, psi], axis=-1)

    def pose(self, t: float | np.ndarray) -> np.ndarray:
        """Reference poses ``(..., 3)`` = ``(x_ref, y_ref, psi_ref)`` at times ``t`` in s (``s = v_ref * t``)."""
        return self.pose_at(self.v_ref * np.asarray(t, dtype=float))

    def curvature(self, t: float | np.ndarray) -> np.ndarray:
        """Reference curvature at times ``t`` (0 on the straight continuations)."""
        s = self.v_ref * np.asarray(t, dtype=float)
        return np.where((s < 0) | (s > self.s[-1]), 0.0, np.interp(s, self.s, self.kappa))

    def sample(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Times ``(K,)`` from 0 to ``duration`` every ``dt`` and their poses ``(K, 3)``."""
        t = dt * np.arange(int(np.floor(self.duration / dt + 1e-9)) + 1)
        return t, self.pose(t)

    def project(self, point: np.ndarray, s_guess: float, window: float) -> float:
        """Arc length of the point of the path nearest to ``point`` ``(2,)``, searched within ``s_guess +- window``.

        The window keeps the projection on the right branch where a path crosses itself (figure eight, loops).
        Before the start and after the end, the straight continuations are used (the result may be < 0).
        """
        lo, hi = np.searchsorted(self.s, [s_guess - window, s_guess + window])
        lo, hi = max(int(lo) - 1, 0), min(int(hi) + 1, self.s.size)
        d2 = (self.x[lo:hi] - point[0]) ** 2 + (self.y[lo:hi] - point[1]) ** 2
        i = lo + int(np.argmin(d2))
        along = (point[0] - self.x[i]) * np.cos(self.psi[i]) + (point[1] - self.y[i]) * np.sin(self.psi[i])
        s = self.s[i] + along
        if 0 < i < self.s.size - 1:
            s = float(np.clip(s, self.s[i - 1], self.s[i + 1]))
        return float(s)

    def mirrored(self) -> ReferencePath:
        """The mirror image about the line through the start pose along the start heading (curvature negated)."""
        x0, y0, psi0 = self.x[0], self.y[0], self.psi[0]
        c2, s2 = np.cos(2 * psi0), np.sin(2 * psi0)
        dx, dy = self.x - x0, self.y - y0
        return ReferencePath(
            s=self.s,
            x=x0 + c2 * dx + s2 * dy,
            y=y0 + s2 * dx - c2 * dy,
            psi=2 * psi0 - self.psi,
            kappa=-self.kappa,
            duration=self.duration,
            v_ref=self.v_ref,
            name=f"{self.name}_mirrored",
        )


# -------------------------------------------------------------------- curvature profiles
def curvature_profile(segments: Sequence[tuple[float, float]], total_length: float, kappa0: float = 0.0, ds: float = DS):
    """Sample a curvature profile made of raised-cosine blends.

    :param segments: ``(length, kappa_end)`` pairs: over ``length`` metres the curvature blends from its current value
        to ``kappa_end`` (equal values make a constant-curvature hold)
    :param total_length: length to sample in m; after the last segment the curvature stays at its last value
    :param kappa0: curvature at ``s = 0``
    :return: curvature samples ``(n,)`` every ``ds``, ``n = ceil(total_length / ds) + 1``
    """
    s = ds * np.arange(int(np.ceil(total_length / ds)) + 1)
    kappa = np.full_like(s, kappa0)
    start, k_prev = 0.0, kappa0
    for length, k_end in segments:
        u = np.clip((s - start) / length, 0.0, 1.0)
        blend = 0.5 * (1.0 - np.cos(np.pi * u))
        kappa = np.where(s >= start, k_prev + (k_end - k_prev) * blend, kappa)
        start, k_prev = start + length, k_end
    return kappa


def _turn_segments(kappa: float, angle: float, ramp: float) -> list[tuple[float, float]]:
    # Ramp in, hold, ramp out: the heading change is kappa * (ramp + hold), so the hold gives exactly `angle`.
    hold = abs(angle / kappa) - ramp
    if hold < 0:
        raise ValueError("ramp too long for the turn")
    return [(ramp, kappa), (hold, kappa), (ramp, 0.0)]


@lru_cache(maxsize=16)  # paths are immutable (read-only arrays), so sharing them is safe
def straight_path(tail: float) -> ReferencePath:
    """Straight line along +x; 25 s nominal."""
    n = int(np.ceil(V_REF * (NAMED_DURATION + tail) / DS)) + 1
    return ReferencePath.from_curvature(np.zeros(n), NAMED_DURATION, name="straight")


@lru_cache(maxsize=16)  # paths are immutable (read-only arrays), so sharing them is safe
def curves_path(tail: float) -> ReferencePath:
    """2 m straight, then a 90 deg left and a 90 deg right turn of radius 1.5 m (0.5 m clothoid-like ramps), straight."""
    k = 1.0 / CURVES_RADIUS
    segs = [(2.0, 0.0), *_turn_segments(k, np.pi / 2, 0.5), *_turn_segments(-k, np.pi / 2, 0.5)]
    kappa = curvature_profile(segs, V_REF * (NAMED_DURATION + tail))
    return ReferencePath.from_curvature(kappa, NAMED_DURATION, name="curves")


@lru_cache(maxsize=16)  # paths are immutable (read-only arrays), so sharing them is safe
def tight_turn_path(tail: float) -> ReferencePath:
    """5 m straight, a 180 deg left turn of radius 0.6 m (0.3 m ramps), straight back."""
    segs = [(5.0, 0.0), *_turn_segments(1.0 / TIGHT_TURN_RADIUS, np.pi, 0.3)]
    kappa = curvature_profile(segs, V_REF * (NAMED_DURATION + tail))
    return ReferencePath.from_curvature(kappa, NAMED_DURATION, name="tight_turn")


@lru_cache(maxsize=16)  # paths are immutable (read-only arrays), so sharing them is safe
def figure_eight_path(tail: float) -> ReferencePath:
    """One lap of the lemniscate of Bernoulli ``r^2 = a^2 cos(2 theta)``, a = 2.5 m, from the crossing point.

    Its curvature ``3 r / a^2`` is continuous (zero at the crossing, where it changes sign) with a maximum of
    ``3 / a = 1.2`` 1/m. The curvature is computed as a function of arc length and integrated like every other path,
    so the first lobe turns left and the lap closes (to integration accuracy).
    """
    a = FIGURE_EIGHT_A
    tt = np.linspace(0.0, 2 * np.pi, 400_001)
    # Parametrisation x = a cos t / (1 + sin^2 t), y = a sin t cos t / (1 + sin^2 t), shifted to start at the crossing.
    t = tt + np.pi / 2
    d = 1 + np.sin(t) ** 2
    x, y = a * np.cos(t) / d, a * np.sin(t) * np.cos(t) / d
    dx, dy = np.gradient(x, tt), np.gradient(y, tt)
    ddx, ddy = np.gradient(dx, tt), np.gradient(dy, tt)
    speed = np.hypot(dx, dy)
    k_t = (dx * ddy - dy * ddx) / speed**3
    s_t = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(tt))])
    lap = s_t[-1]
    sign = 1.0 if k_t[1000] > 0 else -1.0  # the first lobe turns left
    total = max(lap, V_REF * tail) + V_REF * tail
    s = DS * np.arange(int(np.ceil(total / DS)) + 1)
    kappa = sign * np.interp(np.mod(s, lap), s_t, k_t)
    return ReferencePath.from_curvature(kappa, lap / V_REF, name="figure_eight")


def random_path(rng: np.random.Generator, duration: float, tail: float) -> ReferencePath:
    """A new smooth random path: a random sequence of curvature blends and holds.

    Starting from a curvature drawn uniformly in ``[-1.8, 1.8]`` 1/m, segments alternate a blend (length uniform in
    [0.5, 1.5] m) to a new curvature and a hold (length uniform in [0.5, 2.5] m, shortened so that a hold turns by
    at most 180 deg). A new curvature is 0 (a straight) with probability 0.25, else uniform in ``[-1.8, 1.8]``.
    """
    total = V_REF * (duration + tail)

    def draw_kappa() -> float:
        return 0.0 if rng.random() < 0.25 else float(rng.uniform(-RANDOM_KAPPA_MAX, RANDOM_KAPPA_MAX))

    kappa0 = float(rng.uniform(-RANDOM_KAPPA_MAX, RANDOM_KAPPA_MAX))
    segs: list[tuple[float, float]] = []
    covered, k = 0.0, kappa0
    while covered < total:
        hold = float(rng.uniform(0.5, 2.5))
        if abs(k) > 1e-9:
            hold = min(hold, np.pi / abs(k))
        k_new = draw_kappa()
        blend = float(rng.uniform(0.5, 1.5))
        segs += [(hold, k), (blend, k_new)]
        covered += hold + blend
        k = k_new
    kappa = curvature_profile(segs, total, kappa0=kappa0)
    return ReferencePath.from_curvature(kappa, duration, name="random")


def make_path(
    name: str, rng: np.random.Generator | None = None, tail: float = 3.0, duration: float = NAMED_DURATION
) -> ReferencePath:
    """Build the named path with at least ``tail`` seconds of reference after its nominal end.

    :param name: one of :data:`PATH_NAMES`
    :param rng: random generator, required for ``"random"``
    :param tail: seconds of path past the nominal end (at least the preview length)
    :param duration: the nominal duration of a ``"random"`` path (the named paths have their own)
    """
    if name == "random":
        if rng is None:
            raise ValueError("make_path('random') needs a numpy Generator rng")
        return random_path(rng, duration, tail)
    builders = {"straight": straight_path, "curves": curves_path, "tight_turn": tight_turn_path,
                "figure_eight": figure_eight_path}  # fmt: skip
    if name not in builders:
        raise ValueError(f"unknown path {name!r}; allowed: {', '.join(PATH_NAMES)} (or a ReferencePath)")
    return builders[name](tail)
