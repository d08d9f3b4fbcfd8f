"""canrig ECU: the device under test (passive, BLF and QLF adaptive backstepping controllers).

It may use the DBC and the shared codec/bus layer (``rig.dbc``, ``rig.codec``, ``rig.bus``),
never the plant's internals (``rig.plant``, ``rig.roads``, ``rig.sim``): a test enforces this.
"""

from __future__ import annotations
