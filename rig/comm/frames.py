"""The built-in rig's frame names as constants, for code of the paper's own rig only.

They are read from the built-in rig map (``dbc/canrig.toml``, rig.comm.rignames) when this
module is imported, so the map stays the one place that names them. The plant loop, the ECU
and the checks of a run take a ``RigNames`` from the run's own map instead (a renamed copy
of the DBC and map runs the same rig); these constants serve the defaults and the tools of
the paper's rig (campaign variants, fault and health vocabulary, docs/architecture.md).
"""

from __future__ import annotations

from rig.comm.rignames import rig_names

_BUILTIN = rig_names()
#: Plant -> ECU, every tick: the measured state and the tick number.
SENSORS = _BUILTIN.sensors
#: ECU -> plant, every tick: the actuator forces and the tick they answer.
ACTUATOR = _BUILTIN.actuator
#: ECU -> plant, every 10 ms: controller state and estimates.
ECU_STATUS = _BUILTIN.ecu_status
#: Plant -> ECU, every 10 ms: run state (init/run/failsafe/done), mode, counters.
RIG_STATUS = _BUILTIN.rig_status
#: The sensor signals of the 8 measured states, in the order x1..x8 of eq 5
#: (docs/model.md): m, m/s, rad, rad/s, m, m/s, m, m/s.
STATE_SIGNALS: tuple[str, ...] = _BUILTIN.states
