"""What the robot packages share: the integrator, the angle wrap, the symmetry maps' sign helper, the lagged models'
warm-start shift and the off-screen renderer.

A robot package (``ugv_envs``, ``cartpole_envs``) may import this one; it imports neither them nor ``sb3_dvmpc``, so a
robot still knows nothing of the MPC, and the MPC nothing of any robot.
"""

from robot_common.angles import nearest_turns, wrap_angle
from robot_common.integrators import rk4_step
from robot_common.rendering import OffscreenRenderer
from robot_common.shift import with_measured_state
from robot_common.symmetry import apply_sign

__all__ = ["OffscreenRenderer", "apply_sign", "nearest_turns", "rk4_step", "with_measured_state", "wrap_angle"]
