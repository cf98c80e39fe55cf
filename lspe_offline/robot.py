"""The robot every stage assumes: a Go2-like base commanded in body velocity (vx m/s, wz rad/s).

The simulator clips its commands to these limits and the policy squashes its actions into them.
"""

VX_LIMITS = (-0.5, 1.0)
"""Forward velocity command range (m/s)."""
WZ_LIMITS = (-1.5, 1.5)
"""Yaw-rate command range (rad/s)."""
