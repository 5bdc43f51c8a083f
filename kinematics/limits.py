"""Limit checks of postures against a robot: which section, which field, by how much (numpy only).

A section is within its limits when ``s_min <= s <= s_max`` and ``0 <= kappa <= kappa_max``,
each bound widened by the relative slack LIMIT_REL (a posture solved from a limit-exact
request must not fail on round-off). :meth:`SectionLimits.contains` is the scalar form,
:func:`check_sections` the one that explains itself, :func:`within_limits_many` the batch form
over leading axes; tests check that all three agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .checks import check_array
from .robot import Robot
from .section import Section, SectionLimits
from .tolerances import LIMIT_REL


class LimitArrays(NamedTuple):
    """Limits of n sections as arrays with the slack applied, shape (n,) each: a section is
    within them when ``s_lo <= s <= s_hi`` and ``0 <= kappa <= kappa_hi`` (for compiled loops)."""

    s_lo: np.ndarray
    s_hi: np.ndarray
    kappa_hi: np.ndarray


def _as_limits(limits) -> tuple[SectionLimits, ...]:
    if isinstance(limits, Robot):
        return limits.limits
    out = []
    for i, lim in enumerate(limits):
        if isinstance(lim, SectionLimits):
            out.append(lim)
        else:
            row = check_array(lim, f"limits[{i}]", (3,))
            out.append(SectionLimits(*row.tolist()))
    return tuple(out)


def limit_arrays(limits) -> LimitArrays:
    """The limits of a Robot (or n SectionLimits / rows [s_min, s_max, kappa_max]) with their slack."""
    lims = _as_limits(limits)
    s_min = np.array([x.s_min for x in lims], dtype=float)
    s_max = np.array([x.s_max for x in lims], dtype=float)
    k_max = np.array([x.kappa_max for x in lims], dtype=float)
    tol_s = LIMIT_REL * np.maximum(1.0, s_max)
    return LimitArrays(s_min - tol_s, s_max + tol_s, k_max + LIMIT_REL * np.maximum(1.0, k_max))


def within_limits_many(limits, s, kappa) -> np.ndarray:
    """Per-section limit flags of postures: s, kappa of shape B + (n,) -> bool B + (n,).

    limits : a Robot, n SectionLimits or rows [s_min, s_max, kappa_max]. NaN entries are outside.
    Take ``.all(axis=-1)`` for whole postures.
    """
    lim = limit_arrays(limits)
    s, kappa = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(kappa, dtype=float))
    if s.ndim < 1 or s.shape[-1] != len(lim.s_lo):
        raise ValueError(f"s, kappa: expected shape (..., {len(lim.s_lo)}), got shape {s.shape}")
    with np.errstate(invalid="ignore"):
        return (s >= lim.s_lo) & (s <= lim.s_hi) & (kappa >= 0.0) & (kappa <= lim.kappa_hi)


@dataclass(frozen=True)
class SectionViolation:
    """One field of one section outside its limits.

    section : int — 0-based index;  name : str — the section's name
    field : ``"s"`` or ``"kappa"``;  value : float — the posture's value
    low, high : float — the allowed interval (without slack) [m or 1/m]
    """

    section: int
    name: str
    field: str
    value: float
    low: float
    high: float

    def __str__(self) -> str:
        unit = "m" if self.field == "s" else "1/m"
        return (
            f"section {self.section + 1} ({self.name}): {self.field} = {self.value:.4g} {unit} is outside "
            f"[{self.low:.4g}, {self.high:.4g}] {unit}"
        )


@dataclass(frozen=True)
class SectionCheck:
    """Result of :func:`check_sections`: per-section flags and every violation, base first."""

    within_limits: tuple[bool, ...]
    violations: tuple[SectionViolation, ...]

    @property
    def ok(self) -> bool:
        return not self.violations

    def __str__(self) -> str:
        return "within limits" if self.ok else "; ".join(map(str, self.violations))


def _rows(sections, n: int) -> list[tuple[float, float]]:
    if isinstance(sections, np.ndarray):
        arr = check_array(sections, "sections", min_ndim=2)
        if arr.ndim != 2 or arr.shape[1] < 2:
            raise ValueError(f"sections: expected shape ({n}, 3), got shape {arr.shape}")
        rows = [(float(r[0]), float(r[1])) for r in arr]
    else:
        rows = []
        for i, sec in enumerate(sections):
            if isinstance(sec, Section):
                rows.append((float(sec.s), float(sec.kappa)))
            elif isinstance(sec, dict):
                try:
                    rows.append((float(sec["s"]), float(sec["kappa"])))
                except KeyError as exc:
                    raise ValueError(f"sections[{i}]: missing {exc.args[0]!r}") from None
            else:
                vals = check_array(sec, f"sections[{i}]", min_ndim=1)
                if vals.ndim != 1 or len(vals) < 2:
                    raise ValueError(f"sections[{i}]: expected (s, kappa, phi), got {sec!r}")
                rows.append((float(vals[0]), float(vals[1])))
    if len(rows) != n:
        raise ValueError(f"sections: the robot has {n} sections, got {len(rows)}")
    return rows


def check_sections(robot: Robot, sections: Sequence) -> SectionCheck:
    """Limit check of one posture against ``robot``: within limits, and which section and field violate.

    sections : n Section, (s, kappa, phi) triples, mappings with ``s`` and ``kappa``, or an (n, 3) array.
    Raises ``ValueError`` naming ``sections`` for a wrong count or non-numbers.
    """
    rows = _rows(sections, robot.n)
    flags, bad = [], []
    for i, ((s, kappa), spec) in enumerate(zip(rows, robot.sections, strict=True)):
        lim = spec.limits
        s_ok = lim._lo <= s <= lim._hi
        k_ok = 0.0 <= kappa <= lim._kmax
        if not s_ok:
            bad.append(SectionViolation(i, spec.name, "s", s, spec.s_min, spec.s_max))
        if not k_ok:
            bad.append(SectionViolation(i, spec.name, "kappa", kappa, 0.0, spec.kappa_max))
        flags.append(s_ok and k_ok)
    return SectionCheck(tuple(flags), tuple(bad))
