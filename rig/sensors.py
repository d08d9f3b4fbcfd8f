"""Sensor model: per-signal quantisation of the measured state (pure, no I/O).

In ``--impl hil`` the DBC codec quantises instead; this model lets ``zoh`` runs and tests
study a resolution on its own (paper.md: 1e-5 m costs QLF about 10 % in Case II).
"""

from __future__ import annotations

from collections.abc import Sequence

from rig.actuators import quantize
from rig.typechecking import StateTuple


class SensorModel:
    """Quantise each of the 8 states to its resolution (None: exact)."""

    def __init__(self, resolutions: Sequence[float | None] | None = None) -> None:
        res = list(resolutions) if resolutions is not None else [None] * 8
        if len(res) != 8:
            raise ValueError("SensorModel needs 8 resolutions (one per state), None = exact")
        self.resolutions = tuple(res)

    def measure(self, x: StateTuple) -> StateTuple:
        """The state as the ECU sees it."""
        r = self.resolutions
        return (
            quantize(x[0], r[0]),
            quantize(x[1], r[1]),
            quantize(x[2], r[2]),
            quantize(x[3], r[3]),
            quantize(x[4], r[4]),
            quantize(x[5], r[5]),
            quantize(x[6], r[6]),
            quantize(x[7], r[7]),
        )
