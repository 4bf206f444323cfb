"""Scheduled laser faults (failure injection, as PX4 SITL's ``failure`` injection but config-driven).

A fault is a window of simulated time in which a group of beams returns nothing: the UTM-30LX
reports no return, which REP 117 codes as ``+inf`` (the same code as the laser's own dropouts).
Groups: ``down`` (the down-mirror beams: the floor), ``up`` (the up-mirror beams: the ceiling),
``mirror`` (both mirrors), ``horizontal`` (the scan plane) and ``all``.

Configured in ``sensors.laser.faults``, e.g. on the command line::

    floorhop sim --set 'sensors.laser.faults=[{start_s: 20, duration_s: 6, beams: mirror}]'

A beam is lost when *its own* measurement time (``stamp + i * time_increment``) is inside
``[start_s, start_s + duration_s)``, so a window may cut a scan in the middle, as a real fault does.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from floorhop.config import Section, param
from floorhop.laser_head import LaserHead

BeamGroup = Literal["down", "up", "mirror", "horizontal", "all"]


class LaserFault(Section):
    """One scheduled fault: ``beams`` return nothing during ``[start_s, start_s + duration_s)``."""

    start_s: float = param(..., "simulated time the fault starts", "s", ge=0.0)
    duration_s: float = param(..., "how long it lasts", "s", ge=0.0)
    beams: BeamGroup = param("down", "beams that return nothing: down / up (mirror beams), mirror (both), horizontal, all")


def beam_mask(head: LaserHead, group: str) -> np.ndarray:
    """(beams,) bool: the beams of ``group`` (see the module docstring)."""
    m = np.zeros(head.beams, dtype=bool)
    if group in ("down", "mirror"):
        m[head.down_slice] = True
    if group in ("up", "mirror"):
        m[head.up_slice] = True
    if group == "horizontal":
        m[head.horizontal_slice] = True
    if group == "all":
        m[:] = True
    if group not in ("down", "up", "mirror", "horizontal", "all"):
        raise ValueError(f"laser fault beams {group!r}: expected down, up, mirror, horizontal or all")
    return m


class LaserFaults:
    """The faults of one laser: :meth:`lost` says which beams return nothing at their times."""

    def __init__(self, head: LaserHead, faults: list[LaserFault]):
        self.faults = list(faults)
        self._masks = [beam_mask(head, f.beams) for f in self.faults]

    def __bool__(self) -> bool:
        return bool(self.faults)

    def lost(self, beam_times_s: np.ndarray) -> np.ndarray:
        """(beams,) bool: beams whose measurement time falls in a fault window on their group."""
        t = np.asarray(beam_times_s, dtype=float)
        out = np.zeros(t.shape[0], dtype=bool)
        for f, m in zip(self.faults, self._masks):
            out |= m & (t >= f.start_s) & (t < f.start_s + f.duration_s)
        return out
