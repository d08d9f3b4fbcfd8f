"""ecu.runtime.run_ecu over a scripted bus: what it sends, and when it gives up its CPU.

The frames are the plant's own (``PlantLoop.begin_tick``), the answers the real ``EcuCore``'s;
the bus is a list, so the order of sends and yields is exact, not timed.
"""

from __future__ import annotations

from typing import Any

import can
import pytest

import ecu.runtime as runtime
from rig.comm.codec import Codec
from rig.model.scenario import Scenario
from rig.run.loop import PlantLoop
from rig.run.sim import make_ecu_core


class ScriptedBus(can.BusABC):
    """Hands out ``frames`` one per ``recv``, then nothing; logs sends in ``log``."""

    def __init__(self, frames: list[can.Message], log: list[str], **kwargs: Any) -> None:
        super().__init__(channel="scripted", **kwargs)
        self._frames = list(frames)
        self.log = log

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._frames.pop(0) if self._frames else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.log.append(f"send {msg.arbitration_id:#x}")


@pytest.mark.parametrize("yields", [True, False])
def test_the_ecu_yields_its_cpu_once_per_answer_after_sending_it(
    yields: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    sc = Scenario(duration=0.02)
    codec = Codec()
    loop, core = PlantLoop(sc, codec), make_ecu_core(sc, Codec())
    handshake = loop.status_message(0, loop.states["init"])  # says lockstep: one frame a time
    frames = [handshake] + [m for k in range(sc.n_ticks) for m in loop.begin_tick(k).frames]
    frames += loop.end_messages()
    log: list[str] = []
    monkeypatch.setattr(runtime.os, "sched_yield", lambda: log.append("yield"))
    bus = ScriptedBus(frames, log)
    end = runtime.run_ecu(core, bus, stale_s=0.01, idle_exit_s=1.0, yield_after_answer=yields)
    bus.shutdown()
    assert end.reason == "done"
    actuator = f"send {codec['ECU_Actuator'].frame_id:#x}"
    assert log.count(actuator) == sc.n_ticks
    if not yields:
        assert "yield" not in log
        return
    # each answer's frames go first, then one yield, before the next answer
    assert log.count("yield") == sc.n_ticks
    answers = [i for i, entry in enumerate(log) if entry == actuator]
    for at, nxt in zip(answers, [*answers[1:], len(log)], strict=True):
        assert log[at:nxt].count("yield") == 1 and log[nxt - 1] == "yield"
