"""The ``rig dump`` monitor: candump-compatible output, candump filters, per-ID statistics.

Split so the formatting (`rig.monitor.candump`) and the filters (`rig.monitor.filters`) are
pure functions of frames, testable byte for byte without a bus; `rig.monitor.stats` adds the
timing, E2E and bus-load view the rig needs beyond candump.
"""

from __future__ import annotations
