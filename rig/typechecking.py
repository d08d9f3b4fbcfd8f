"""Typed aliases shared across the rig and the ECU (cantools' ``typechecking`` style)."""

from __future__ import annotations

from collections.abc import Mapping
from os import PathLike
from typing import Union

StringPathLike = Union[str, "PathLike[str]"]
#: Decoded signal values of one frame, physical units, keyed by DBC signal name.
SignalDict = dict[str, float]
SignalMapping = Mapping[str, float]
#: Plant state x1..x8 of the paper: zc, zc_dot, phi, phi_dot, zuf, zuf_dot, zur, zur_dot (SI).
StateTuple = tuple[float, float, float, float, float, float, float, float]
