"""MuJoCo's cart-pole (``dm_control/suite/cartpole.xml``) as the package's cart-pole model (``cartpole_envs.model``).

The numbers below are read from the model XML of dm-control 1.0.50; ``tests/test_dmc_envs.py`` checks each against the
compiled ``MjModel``, so that a changed XML fails a test rather than drifting silently.

| XML element                                                           | value                        | here          |
|-----------------------------------------------------------------------|------------------------------|---------------|
| ``<option timestep="0.01" integrator="RK4">``                          | 0.01 s, RK4                  | ``TIMESTEP``  |
| ``<geom name="cart" type="box" mass="1">``                             | 1 kg                         | ``CART_MASS`` |
| ``<geom type="capsule" fromto="0 0 0 0 0 1" size="0.045" mass=".1">`` | 0.1 kg, 1 m long, r 0.045 m  | ``POLE_*``    |
| ``<joint name="slider" range="-1.8 1.8" solreflimit=".08 1">``         | soft rail of +-1.8 m         | ``RAIL``      |
| ``<joint name="slider" damping="5e-4">``                               | 5e-4 N s/m                   | ``SLIDER_DAMPING`` |
| ``<joint type="hinge" damping="2e-6">`` (the pole's class)             | 2e-6 N m s/rad               | ``HINGE_DAMPING``  |
| ``<motor gear="10" ctrlrange="-1 1">``                                 | at most 10 N                 | ``GEAR``      |

**The equations allow MuJoCo's pole exactly.** The cart-pole's Lagrangian depends on the pole only through the total
mass ``M``, the pole's first moment ``m l`` (mass times the hinge-to-centre distance) and its inertia about the hinge
``I = I_c + m l^2``. ``cartpole_ode`` writes the pole as a uniform rod (``I = 4/3 m l^2``), so a rod with the capsule's
``m l`` and ``I`` and a cart carrying the rest of ``M`` has the capsule's equations of motion: :func:`equivalent_rod`.
The capsule's own ``I_c`` (a cylinder and two hemispheres of one density, MuJoCo's rule) is :func:`capsule_inertia`.

**What MuJoCo has that the model lacks:**

* joint damping (5e-4 N s/m on the slider, 2e-6 N m s/rad on the hinge): ``cartpole_ode`` is frictionless;
* the rail's soft limits: MuJoCo lets the cart pass ``|x| = 1.8`` m and pushes it back by a critically damped
  constraint (time constant 0.08 s); the model has the rail as a hard state bound of the MPC, and no force at it.

The integrator is the same: ``substeps = action_repeat`` RK4 steps of 0.01 s per control period, the force held.
"""

from __future__ import annotations

import math

from cartpole_envs.model import CartPoleParams

TIMESTEP: float = 0.01
"""MuJoCo's physics step in s (one DMC step)."""
CART_MASS: float = 1.0
"""The cart's mass in kg."""
POLE_MASS: float = 0.1
"""The pole's mass in kg."""
POLE_LENGTH: float = 1.0
"""The capsule's segment, hinge to tip centre, in m (``fromto="0 0 0 0 0 1"``)."""
POLE_RADIUS: float = 0.045
"""The capsule's radius in m."""
GRAVITY: float = 9.81
"""MuJoCo's default gravity in m/s^2."""
GEAR: float = 10.0
"""The motor's gear: force in N per unit of control, ``ctrlrange = [-1, 1]``."""
RAIL: float = 1.8
"""The slider's range ``[-RAIL, RAIL]`` in m (a soft limit)."""
SLIDER_DAMPING: float = 5e-4
"""The slider's damping in N s/m (not in the model)."""
HINGE_DAMPING: float = 2e-6
"""The hinge's damping in N m s/rad (not in the model)."""
EPISODE_STEPS: int = 1000
"""DMC steps of an episode (the suite's 10 s time limit)."""


def capsule_inertia(mass: float = POLE_MASS, length: float = POLE_LENGTH, radius: float = POLE_RADIUS) -> float:
    """The capsule's moment of inertia in kg m^2 about a transverse axis through its centre, as MuJoCo computes it: a
    cylinder of ``length`` and two hemispheres of ``radius``, one density, the hemispheres' centres of mass
    ``3 r / 8`` beyond the cylinder's ends."""
    v_cyl, v_sph = math.pi * radius**2 * length, 4.0 / 3.0 * math.pi * radius**3
    m_cyl, m_sph = mass * v_cyl / (v_cyl + v_sph), mass * v_sph / (v_cyl + v_sph)
    cylinder = m_cyl * (3 * radius**2 + length**2) / 12
    spheres = m_sph * (2 * radius**2 / 5 + length**2 / 4 + 3 * length * radius / 8)
    return cylinder + spheres


def equivalent_rod(cart_mass: float = CART_MASS, pole_mass: float = POLE_MASS) -> tuple[float, float, float]:
    """``(cart_mass, pole_mass, pole_half_length)`` of the uniform-rod cart-pole with MuJoCo's total mass, first moment
    ``m l`` and hinge inertia ``I`` (see the module docstring): ``l' = 3 I / (4 m l)``, ``m' = m l / l'``."""
    first_moment = pole_mass * POLE_LENGTH / 2
    hinge_inertia = capsule_inertia(pole_mass) + pole_mass * (POLE_LENGTH / 2) ** 2
    half_length = 3 * hinge_inertia / (4 * first_moment)
    rod_mass = first_moment / half_length
    return cart_mass + pole_mass - rod_mass, rod_mass, half_length


def dmc_cartpole_params(action_repeat: int = 5) -> CartPoleParams:
    """The package's cart-pole with MuJoCo's parameters, one control period being ``action_repeat`` DMC steps, each
    one RK4 step (MuJoCo's integrator at its timestep)."""
    cart, pole, half_length = equivalent_rod()
    return CartPoleParams(dt=TIMESTEP * action_repeat, cart_mass=cart, pole_mass=pole, pole_half_length=half_length,
                          gravity=GRAVITY, force_max=GEAR, x_max=RAIL, substeps=action_repeat)  # fmt: skip
