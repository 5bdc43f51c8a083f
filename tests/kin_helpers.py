"""Shared generators for kinematics tests."""

import numpy as np
from trunkplan.kinematics import Section

TWO_PI = 2 * np.pi


def random_sections(rng, n, theta_max=TWO_PI - 0.3, s_range=(0.1, 1.0)):
    """n random sections with bending angles in [0, theta_max]."""
    out = []
    for _ in range(n):
        s = rng.uniform(*s_range)
        theta = rng.uniform(0.0, theta_max)
        out.append(Section(s, theta / s, rng.uniform(-np.pi, np.pi)))
    return out


def same_section(a, b, atol=1e-8):
    """Equal as configurations: φ compared on the circle, and ignored when straight."""
    if abs(a.s - b.s) > atol * max(1, a.s) or abs(a.kappa - b.kappa) > atol * max(1, a.kappa):
        return False
    if a.theta < 1e-9:
        return True
    return abs(np.angle(np.exp(1j * (a.phi - b.phi)))) < atol * 10
