"""The timed wire (rig.run.timed_link): lockstep == offline hil on it, deadlines, background
traffic, bus-off and recovery, and the fast bit counter the wire times every frame with."""

from __future__ import annotations

import json
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig.bus import arbitration, errors_model
from rig.bus.wire import FD_SIZES, Bitrates, Frame, encode, exact_bits
from rig.choices import CASES, CONTROLLERS, PAPER_ROADS
from rig.cli.main import main
from rig.comm.dbc import load_dbc
from rig.model.scenario import Scenario
from rig.run.faults import parse_faults
from rig.run.folder import RunFolder
from rig.run.launcher import LaunchOptions, launch
from rig.run.sim import run_offline_hil, simulate_offline_hil
from rig.run.spec import PlantSpec, WireSpec
from rig.run.traffic import parse, parse_all
from rig.run.wire_report import WireSeries, loop_wire

NS = 1_000_000_000
#: Two high-priority IDs (below RIG_Sensors' 0x100) taking 60 % of the bus: the actuator frame
#: (0x110) loses arbitration to them and to the sensor frame and misses its 0.8 ms deadline.
HEAVY = "load:60:0x050,0x051"


def _records_equal(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    return [k for k in a if not np.array_equal(a[k], b[k], equal_nan=True)]


# -- the fast exact bit counter -------------------------------------------------------------


def test_exact_bits_equals_the_bit_by_bit_encoder() -> None:
    """``exact_bits`` (what the wire times frames with) against ``encode`` (the readable
    sequence, itself checked against frames worked out by hand in test_wire.py)."""
    rnd = random.Random(14)
    for _ in range(3000):
        ext = rnd.random() < 0.5
        cid = rnd.randrange(0x20000000 if ext else 0x800)
        byte = lambda: rnd.choice([0x00, 0xFF, rnd.randrange(256)])  # noqa: E731 (runs)
        if rnd.random() < 0.6:
            n = rnd.choice(FD_SIZES)
            f = Frame(cid, bytes(byte() for _ in range(n)), extended=ext, fd=True,
                      brs=rnd.random() < 0.7, esi=rnd.random() < 0.3)  # fmt: skip
        elif rnd.random() < 0.1:
            f = Frame(cid, b"", extended=ext, remote=True, dlc=rnd.randrange(16))
        else:
            f = Frame(cid, bytes(byte() for _ in range(rnd.randrange(9))), extended=ext)
        w = encode(f)
        assert exact_bits(f) == (w.nominal_bits, w.data_bits), f


# -- the timed wire changes nothing where the answer makes its deadline ----------------------


def test_timed_wire_equals_ideal_on_the_paper_matrix() -> None:
    """With the DBC's own traffic at 500 k / 2 M the actuator frame always arrives before the
    deadline (tick start + 0.8 ms), so the timed wire must not change a single record value."""
    for road in PAPER_ROADS:
        for case in CASES:
            for controller in CONTROLLERS:
                sc = Scenario().replace(
                    impl="hil", road=road, case=case, controller=controller, duration=0.15
                )
                ideal = simulate_offline_hil(sc)
                plant, ecu, loop = run_offline_hil(sc, wire=WireSpec("timed"))
                assert not _records_equal(ideal[0], plant), (road, case, controller)
                assert not _records_equal(ideal[1], ecu), (road, case, controller)
                wire = loop_wire(loop)
                assert wire["kind"] == "timed" and wire["frames"] > 0
                assert wire["answer_us"]["max"] < wire["deadline_us"]


def test_a_slow_bus_makes_stale_ticks_and_they_are_held() -> None:
    """At 125 kbit/s the actuator frame cannot make 0.8 ms: the plant holds the last command
    (a late answer), exactly the ticks whose answer arrived after the deadline."""
    sc = Scenario().replace(impl="hil", duration=0.1)
    plant, _, loop = run_offline_hil(sc, wire=WireSpec("timed", nominal_bitrate=125_000))
    wire = loop_wire(loop)
    late = int(loop.evidence.count("wire:late:ECU_Actuator"))
    assert late > 0 and loop.health.stale_ticks == late
    assert int((plant["fresh"] == 0).sum()) == late
    # the slowest answer is past the deadline, and it was taken later as a late answer
    assert wire["answer_us"]["max"] > wire["deadline_us"]
    assert loop.health.late_answers > 0


# -- background traffic ---------------------------------------------------------------------


def test_load_traffic_takes_its_share_of_the_bus() -> None:
    """``load:PCT`` frames alone on the bus measure PCT % on the wire (exact stuffing)."""
    db = load_dbc()
    rates = Bitrates(500_000, 2_000_000)
    sources = parse_all(["load:30:0x050,0x7F0,0x1234567"], db, rates)
    bus = arbitration.Bus(rates)
    releases = []
    for s in sources:
        bus.add_node(s.node)
        releases += [arbitration.Release(at, s.node, f) for at, _, f in s.releases(NS // 10)]
    out = arbitration.simulate(bus, releases, NS // 10)
    assert arbitration.load(out.transmissions, 0, NS // 10) == pytest.approx(0.30, abs=0.005)


def test_restbus_and_replay_sources(tmp_path: Path) -> None:
    dbc = tmp_path / "other.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: BCM GW\n\n'
        "BO_ 1280 BCM_Lights: 2 BCM\n"
        ' SG_ Level : 0|8@1+ (1,0) [0|255] "" GW\n'
        ' SG_ Mode : 8|4@1+ (1,0) [0|15] "" GW\n\n'
        "BO_ 1296 GW_Info: 1 GW\n"
        ' SG_ X : 0|8@1+ (1,0) [0|255] "" BCM\n\n'
        'BA_DEF_ BO_  "GenMsgCycleTime" INT 0 65535;\n'
        'BA_DEF_ SG_  "GenSigStartValue" INT 0 65535;\n'
        'BA_DEF_DEF_  "GenMsgCycleTime" 0;\n'
        'BA_DEF_DEF_  "GenSigStartValue" 0;\n'
        'BA_ "GenMsgCycleTime" BO_ 1280 20;\n'
        'BA_ "GenSigStartValue" SG_ 1280 Level 200;\n'
        'BA_ "GenSigStartValue" SG_ 1280 Mode 3;\n'
    )
    db = load_dbc()
    rates = Bitrates()
    [bcm] = parse(f"restbus:BCM@{dbc}", db, rates)
    [p] = bcm.periodic
    assert (bcm.node, p.name, p.period_ns, p.frame.can_id) == (
        "BCM",
        "BCM_Lights",
        20_000_000,
        0x500,
    )
    assert p.frame.data == bytes([200, 3])  # the start values, as the DBC lays them out
    log = tmp_path / "cap.log"
    log.write_text(
        "(100.000000) vcan0 100#00\n"  # the rig's own ID: skipped
        "(100.250000) vcan0 123#0102\n(100.500000) vcan0 12345678#AA\n"
    )
    [rep] = parse(f"replay:{log}", db, rates)
    assert [(t, f.can_id, f.extended) for t, f in rep.replay] == [
        (0, 0x123, False), (250_000_000, 0x12345678, True)
    ]  # fmt: skip


@pytest.mark.parametrize(
    "argv",
    [
        ["traffic", "--list", "load:0:0x50"],
        ["traffic", "--list", "load:50:0x100"],  # RIG_Sensors' ID
        ["traffic", "--list", "restbus:ECU"],
        ["sim", "--impl", "hil", "--duration", "0.01", "--fault", "busoff:NOPE:0-1"],
        ["sim", "--impl", "zoh", "--duration", "0.01", "--traffic", HEAVY],
        ["sim", "--impl", "hil", "--duration", "0.01", "--bitrate", "300000"],
    ],
)
def test_bad_wire_input_is_one_line_and_exit_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rig {argv[0]}: error: ") and err.count("\n") == 1, err


# -- bus-off and recovery -------------------------------------------------------------------


def test_ecu_bus_off_drives_the_plant_to_fail_safe_and_back() -> None:
    sc = Scenario().replace(impl="hil", duration=0.2)
    faults = parse_faults(["busoff:ECU:0.05-0.06"])
    plant, _, loop = run_offline_hil(sc, faults=faults)
    wire = loop_wire(loop)
    changes = [(c["node"], c["from"], c["to"]) for c in wire["state_changes"]]
    assert changes[:3] == [
        ("ECU", "error-active", "error-passive"),
        ("ECU", "error-passive", "bus-off"),
        ("ECU", "bus-off", "error-active"),
    ]
    # ISO 11898-1: passive at TEC 128 = 16 failed attempts, bus-off at 256 = 32
    assert wire["error_frames"] >= 32
    # recovery needs at least 128 x 11 recessive bits at 500 kbit/s
    t_off, t_on = wire["state_changes"][1]["time_s"], wire["state_changes"][2]["time_s"]
    assert t_on - t_off >= 128 * 11 / 500_000
    assert loop.health.failsafe_events >= 1
    assert plant["fresh"][-20:].all()  # fresh frames are back after the window
    ecu_after = wire["counters"]["ECU"]
    assert ecu_after["state"] == "error-active" and ecu_after["max_tec"] >= 256
    # one line of the log per error frame, in the SocketCAN encoding
    kinds = {m.arbitration_id for _, node, m in loop.link.log if m.is_error_frame}  # type: ignore[union-attr]
    assert any(k & errors_model.CAN_ERR_BUSOFF for k in kinds)
    assert any(k & errors_model.CAN_ERR_RESTARTED for k in kinds)


def test_a_recovery_that_ends_on_a_frame_of_a_busy_bus() -> None:
    # Bit errors on every sensor frame for 0.1 s take the plant's node bus-off; with 40 % of
    # background traffic its 128 x 11 recessive bits are counted from the frames of others, and
    # the last of them ended the recovery inside the loop over the recovering nodes (a
    # RuntimeError that stopped the run).
    sc = Scenario().replace(impl="hil", duration=0.3)
    faults = parse_faults(["biterror:RIG_Sensors:0.2-0.3"])
    wire = WireSpec("timed", traffic=("load:40:0x050",))
    _, _, loop = run_offline_hil(sc, faults=faults, wire=wire)
    changes = [(c["node"], c["to"]) for c in loop_wire(loop)["state_changes"]]
    assert ("RIG", "bus-off") in changes
    assert changes[changes.index(("RIG", "bus-off")) + 1] == ("RIG", "error-active")


_WIRE_CASES = [
    ((), WireSpec("timed", traffic=("load:40:0x050",))),
    (("busoff:ECU:0.05-0.06",), WireSpec("timed", traffic=("load:30:0x050",))),
    (("biterror:RIG_Sensors:0.02-0.04", "biterror:RIG_Status:0.0-0.1"), WireSpec("timed")),
    ((), WireSpec("timed", traffic=("load:60:0x050",), txqueuelen=2)),
    ((), WireSpec("timed", nominal_bitrate=125_000)),
]


@pytest.mark.parametrize(("faults", "wire"), _WIRE_CASES)
def test_frames_timed_before_queueing_go_as_the_bus_would_time_them(
    faults: tuple[str, ...], wire: WireSpec, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The link times the plant's and the traffic's frames when it queues them (in lockstep
    # while the ECU answers); the bus asks its own timing only of the rest. A run where the
    # bus asks of every frame must be the same run, to the last log line and counter.
    sc = Scenario().replace(impl="hil", duration=0.12)

    def run() -> tuple[Any, ...]:
        plant, ecu, loop = run_offline_hil(sc, faults=parse_faults(list(faults)), wire=wire)
        link = loop.link
        assert link is not None
        st = link.stats
        log = [(t, n, m.arbitration_id, bytes(m.data), m.is_error_frame) for t, n, m in link.log]
        return (
            {k: v.tolist() for k, v in plant.items()}, {k: v.tolist() for k, v in ecu.items()},
            log, {k: list(v) for k, v in st.latency_ns.items()}, st.losses, st.busy_ns,
            st.frames, st.error_frames, st.lost, list(st.answer_ns), link.changes,
            loop.evidence.to_dict(),
        )  # fmt: skip

    given: list[bool] = []
    send = arbitration.Bus.send

    def counted(self: arbitration.Bus, node: str, frame: Frame, timing: Any = None) -> None:
        given.append(timing is not None)
        send(self, node, frame, timing)

    monkeypatch.setattr(arbitration.Bus, "send", counted)
    timed_first = run()
    assert any(given) and not all(given)  # both kinds of frame were on this wire
    monkeypatch.setattr(
        arbitration.Bus, "send", lambda self, node, frame, timing=None: send(self, node, frame)
    )
    assert run() == timed_first


def test_a_bit_error_is_retransmitted_and_counted() -> None:
    sc = Scenario().replace(impl="hil", duration=0.05)
    plant, _, loop = run_offline_hil(sc, faults=parse_faults(["biterror:ECU_Actuator:0.02-0.021"]))
    wire = loop_wire(loop)
    assert wire["error_frames"] == 1  # one attempt destroyed, the retransmission went through
    assert wire["counters"]["ECU"]["max_tec"] == 8  # + 8 for the error, - 1 per success after
    log = loop.link.log  # type: ignore[union-attr]
    t_error = next(t for t, _, m in log if m.is_error_frame)
    after = sum(1 for t, node, m in log if node == "ECU" and not m.is_error_frame and t > t_error)
    assert wire["counters"]["ECU"]["tec"] == max(0, 8 - after)
    assert wire["counters"]["RIG"]["max_rec"] == 1  # a receiver's error: REC + 1 (rule 1)
    assert loop.evidence.count("wire:error_frame:ECU_Actuator") == 1
    assert plant["fresh"].all()  # the retransmission still made the deadline


# -- lockstep over the bus == offline, on the timed wire ------------------------------------


def _launch(bus: str, folder: Path, **opts: Any) -> Any:
    sc = Scenario().replace(impl="hil", duration=opts.pop("duration", 0.3))
    return sc, launch(sc, folder, LaunchOptions(bus=bus, progress=False, rerun=False, **opts))


@pytest.fixture
def own_rigbus(tmp_path: Path) -> Any:
    """A private user-space bus: the timed wire is the user-space bus's (docs/bus.md; vcan0
    stays an ideal bus), so these tests run on one wherever the suite runs."""
    from rig.bus.spec import ensure_server

    handle = ensure_server(str(tmp_path / "bus.sock"))
    assert handle is not None
    yield f"rigbus:{tmp_path / 'bus.sock'}"
    handle.stop()


def test_lockstep_with_heavy_traffic_has_the_offline_stale_ticks(
    own_rigbus: str, tmp_path: Path
) -> None:
    sc, run = _launch(own_rigbus, tmp_path / "heavy", wire=WireSpec(traffic=(HEAVY,)), duration=0.2)
    spec = PlantSpec.load(RunFolder(run.folder).spec)
    assert spec.wire.kind == "timed" and run.summary["run"]["wire"] == "timed"
    plant, ecu, loop = run_offline_hil(sc, wire=spec.wire)
    got = RunFolder(run.folder).load_plant_record()
    assert not _records_equal(plant, got)
    assert int((got["fresh"] == 0).sum()) == loop.health.stale_ticks > 0
    timing = run.summary["timing"]
    assert timing["stale_ticks"] == loop.health.stale_ticks
    assert json.loads(json.dumps(loop_wire(loop))) == timing["wire"]
    kinds = {x["kind"] for x in run.summary["health"]["findings"]}
    assert "wire:late:ECU_Actuator" in kinds and not run.healthy
    assert RunFolder(run.folder).wire_log.stat().st_size > 0


def test_lockstep_bus_off_matches_offline_and_logs_error_frames(
    own_rigbus: str, tmp_path: Path
) -> None:
    faults = parse_faults(["busoff:ECU:0.1-0.11"])
    sc, run = _launch(own_rigbus, tmp_path / "busoff", faults=faults, duration=0.25)
    plant, _, loop = run_offline_hil(sc, faults=faults)
    assert not _records_equal(plant, RunFolder(run.folder).load_plant_record())
    assert run.summary["timing"]["wire"]["state_changes"] == loop_wire(loop)["state_changes"]
    findings = {x["kind"]: x for x in run.summary["health"]["findings"]}
    assert findings["wire:state:ECU:bus-off"]["severity"] == "error"
    assert findings["wire:state:ECU:error-active"]["first_time_s"] > 0.1
    lines = RunFolder(run.folder).wire_log.read_text().splitlines()
    busoff = [ln for ln in lines if " ECU " in ln and "#" in ln and _is_busoff(ln)]
    assert busoff, "no CAN_ERR_BUSOFF error frame of the ECU in wire.log"


def _is_busoff(line: str) -> bool:
    can_id = line.split()[2].split("#")[0]
    value = int(can_id, 16)
    return bool(value & errors_model.CAN_ERR_FLAG) and bool(value & errors_model.CAN_ERR_BUSOFF)


def test_ideal_wire_is_today_s_bus(canrig_bus: str, canrig_workdir: Path) -> None:
    _, run = _launch(canrig_bus, canrig_workdir / "ideal", wire=WireSpec("ideal"), duration=0.1)
    assert run.healthy, run.problems
    assert run.summary["timing"]["wire"] == {"kind": "ideal"}
    assert not RunFolder(run.folder).wire_log.exists()


def test_rerun_wire_series_measure_the_window() -> None:
    """The plant's rerun bus timeline (``bus/health/plant/wire/...``): the load of the window
    since the last sample, TEC/REC per node, the last actuator latency."""
    sc = Scenario().replace(impl="hil", duration=0.1)
    _, _, loop = run_offline_hil(sc, wire=WireSpec("timed", traffic=("load:20:0x050",)))
    series = WireSeries()(loop.link)  # type: ignore[arg-type]
    wire = loop_wire(loop)
    assert series["wire/load_percent"] == pytest.approx(wire["load_percent"], rel=0.01)
    assert {"wire/tec/ECU", "wire/rec/RIG", "wire/tec/LOAD_0x050"} <= set(series)
    assert series["wire/latency_us/ECU_Actuator"] <= wire["latency_us"]["ECU_Actuator"]["max"]


def test_rig_sim_auto_is_timed_only_when_asked(capsys: pytest.CaptureFixture[str]) -> None:
    """``rig sim --impl hil``: the compiled ideal wire unless a wire option asks for time."""
    assert main(["sim", "--impl", "hil", "--duration", "0.05", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["timing"] is None
    argv = ["sim", "--impl", "hil", "--duration", "0.05", "--json", "--bitrate", "250000"]
    assert main(argv) == 0
    wire = json.loads(capsys.readouterr().out)["timing"]["wire"]
    assert (wire["kind"], wire["nominal_bitrate"]) == ("timed", 250_000)


def test_a_spare_handshake_answer_takes_no_wire_time_in_tick_0() -> None:
    """An ECU that read three handshake frames at once answers all (ECU_Status, state init);
    the spare two reach the plant in tick 0. They belong to the handshake, which the model does
    not carry: tick 0 keeps the offline run's wire timing, so lockstep still equals ``rig sim``
    (carried, they pushed tick 0's actuator frame past its deadline: a stale tick)."""
    from rig.comm.codec import Codec
    from rig.run.loop import Offer, PlantLoop
    from rig.run.sim import make_ecu_core

    sc = Scenario(road="bump", case="II", controller="qlf", duration=0.05, impl="hil")
    wire = WireSpec(kind="timed").resolved(interface="rigbus")
    reference, _, offline = run_offline_hil(sc, wire=wire)
    db = load_dbc()
    loop = PlantLoop(sc, Codec(db), wire=wire)
    ecu = make_ecu_core(sc, Codec(db), loop.names)
    spares = [ecu.status_message() for _ in range(2)]  # answers to RIG_Status(init)
    for k in range(loop.n_ticks):
        plan = loop.begin_tick(k)
        if k == 0:
            assert [loop.offer(m, 0) for m in spares] == [Offer.IGNORED] * 2
        fresh = False
        for msg in plan.frames:
            for answer in ecu.on_message(msg):
                fresh = loop.offer(answer, k) is Offer.FRESH or fresh
        loop.finish_tick(k, fresh)
    assert loop.health.stale_ticks == 0
    assert loop.link is not None and offline.link is not None
    assert loop.link.stats.frames == offline.link.stats.frames
    assert list(loop.link.stats.answer_ns) == list(offline.link.stats.answer_ns)
    got = loop.record()
    for name, values in reference.items():
        np.testing.assert_array_equal(got[name], values, err_msg=name)
