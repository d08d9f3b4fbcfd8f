"""rig.run.runner.run_plant: what a lockstep tick does before, and what after, its frames go.

The bus is in-process: every frame sent is answered at once by the real ``EcuCore``, so the
order of the plant's calls is exact, not timed. What must not delay the frames (the timed
wire's bookkeeping, the last tick's record chunk) comes after the sends; the result is still
the offline ``rig sim --impl hil`` bit for bit.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import can
import numpy as np

from rig.comm.codec import Codec
from rig.model.scenario import Scenario
from rig.run.loop import PlantLoop
from rig.run.runner import run_plant
from rig.run.sim import make_ecu_core, run_offline_hil
from rig.run.spec import WireSpec


class EcuBus(can.BusABC):
    """Answers every frame sent with the ECU core's replies; logs sends in ``log``."""

    def __init__(self, core: Any, log: list[tuple[str, int]], **kwargs: Any) -> None:
        super().__init__(channel="ecu-in-process", **kwargs)
        self.core, self.log = core, log
        self._replies: deque[can.Message] = deque()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.log.append(("send", msg.arbitration_id))
        self._replies.extend(self.core.on_message(msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.log.append(("recv", -1))
        return (self._replies.popleft() if self._replies else None), False


def test_the_wire_and_the_record_chunks_wait_until_the_frames_are_sent() -> None:
    sc = Scenario(road="random", duration=0.05, impl="hil")
    wire = WireSpec("timed")
    loop = PlantLoop(sc, Codec(), wire=wire)
    assert loop.link is not None
    log: list[tuple[str, int]] = []
    link_frames = loop.link.plant_frames

    def plant_frames(k: int, frames: list[can.Message]) -> None:
        log.append(("wire", k))
        link_frames(k, frames)

    loop.link.plant_frames = plant_frames  # type: ignore[method-assign]
    bus = EcuBus(make_ecu_core(sc, Codec()), log)
    run_plant(loop, bus, on_tick=lambda k: log.append(("on_tick", k)),
              off_path=lambda k: log.append(("off_path", k)))  # fmt: skip
    bus.shutdown()

    sensors = loop.codec["RIG_Sensors"].frame_id
    sent_at = [i for i, (what, fid) in enumerate(log) if what == "send" and fid == sensors]
    assert len(sent_at) == sc.n_ticks
    for k, at in enumerate(sent_at):
        nxt = sent_at[k + 1] if k + 1 < len(sent_at) else len(log)
        tick = log[at:nxt]
        # the link gets the frames after they went out, before the plant looks for an answer
        assert 0 < tick.index(("wire", k)) < tick.index(("recv", -1))
        # the tick's own hook at its end; the last tick's record chunk after these sends
        assert tick.index(("on_tick", k)) > tick.index(("recv", -1))
        if k > 0:
            assert tick.index(("off_path", k - 1)) < tick.index(("recv", -1))
    assert log[-1] == ("off_path", sc.n_ticks - 1)
    assert [k for what, k in log if what == "off_path"] == list(range(sc.n_ticks))

    plant, _, _ = run_offline_hil(sc, wire=wire)
    record = loop.record()
    for name in plant:
        assert np.array_equal(record[name], plant[name], equal_nan=True), name
