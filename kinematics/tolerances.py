"""Every numerical tolerance of the kinematics package, each with its reason."""

#: A point closer than this (relative to its distance from the base) to the z axis
#: is on the axis: phi is undefined there and the section is straight.
AXIS_REL = 1e-14

#: Absolute floor for "at the origin" tests [m]; positions are SI metres, so this
#: is far below any physical resolution yet above float64 round-off of unit sums.
ORIGIN_ABS = 1e-12

#: Slack allowed when a chosen r1 sits on an end of its interval (eq. 4): values that
#: miss the bound by this relative amount are snapped onto it (flat triangle).
BOUND_REL = 1e-9

#: A triangle height below this fraction of its side is treated as flat: the
#: dihedral angle is then undefined and reported as 0 (or the caller's hint).
FLAT_REL = 1e-12

#: Slack in limit checks (s_min <= s <= s_max, kappa <= kappa_max), relative to the
#: limit: a posture solved from a limit-exact request must not fail on round-off.
LIMIT_REL = 1e-9

#: A radius interval narrower than this [m] has collapsed (a stretched or folded chain): every
#: normalized value maps to the same radius, and the inverse map answers 0.5 (kinematics.bounds).
INTERVAL_ABS = 1e-12
