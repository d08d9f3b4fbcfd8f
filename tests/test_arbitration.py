"""rig.bus.arbitration: arbitration order from the bits, SocketCAN-like queues, frame times, and
the simulated worst-case response times against the schedulability analysis of Davis, Burns,
Bril and Lukkien (2007) in tools/can_rta.py, which knows nothing of bits or queues. Then
rig.bus.errors_model: the fault-confinement rules of ISO 11898-1:2015 §12.1.4 counted by hand,
bus-off recovery on idle and busy buses, and SocketCAN error frames against linux/can/error.h.

No timing assertions: the model's time is simulated integer ns, not the machine's clock.
"""

from __future__ import annotations

import errno
import random
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from rig.bus.arbitration import (
    Bus,
    Release,
    Transmission,
    TxQueueFull,
    arbitrate,
    load,
    periodic,
    simulate,
)
from rig.bus.errors_model import (
    CAN_ERR_PROT_BIT,
    FaultConfinement,
    State,
    aborted_frame_ns,
    ack_error_frame,
    bus_error_frame,
    error_frame_bits,
    location,
    recovery_time_ns,
    retransmit,
    state_error_frame,
)
from rig.bus.load import bus_load
from rig.bus.wire import (
    Bitrates,
    Frame,
    FrameTiming,
    arbitration_field,
    encode,
    worst_case_timing,
)
from rig.comm.codec import Codec
from rig.comm.dbc import load_dbc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import can_rta  # noqa: E402
from can_rta import Message, analyse  # noqa: E402

MS = 1_000_000  # ns
FD_RATES = Bitrates(500_000, 2_000_000)  # the project DBC's Baudrate / BaudrateCANFD


def order_of(frames: Sequence[Frame]) -> list[Frame]:
    """Send every frame from its own node at the same instant; the order they go out."""
    bus = Bus(FD_RATES)
    for i, f in enumerate(frames):
        bus.add_node(f"n{i}")
        bus.send(f"n{i}", f)
    return [tx.frame for tx in bus.advance(10 * MS)]


# --- arbitration order ------------------------------------------------------------------------


def test_lower_id_wins_and_losses_are_counted() -> None:
    frames = [Frame(0x101), Frame(0x0FF), Frame(0x100)]
    bus = Bus(FD_RATES)
    for i, f in enumerate(frames):
        bus.add_node(f"n{i}")
        bus.send(f"n{i}", f)
    txs = bus.advance(10 * MS)
    assert [tx.frame.can_id for tx in txs] == [0x0FF, 0x100, 0x101]
    assert [tx.arbitration_losses for tx in txs] == [0, 1, 2]


def test_standard_before_extended_on_the_same_base_id() -> None:
    # Base 0x123: the base frame sends RTR 0, IDE 0 where the extended one sends SRR 1, IDE 1:
    # it wins at its RTR bit (data) or at IDE (remote: RTR 1 = SRR 1, then IDE 0 < IDE 1).
    std, ext = Frame(0x123), Frame(0x123 << 18 | 0x3FFFF, extended=True)
    ext0 = Frame(0x123 << 18, extended=True)
    std_remote = Frame(0x123, remote=True)
    assert order_of([ext, std]) == [std, ext]
    assert order_of([ext0, std_remote]) == [std_remote, ext0]
    # ... but a lower base ID wins whatever the format: 0x122 < 0x123 at the last ID bit
    low_ext = Frame(0x122 << 18 | 0x3FFFF, extended=True)
    assert order_of([std, low_ext]) == [low_ext, std]


def test_data_before_remote_and_extended_order() -> None:
    data, remote = Frame(0x123, b"\x01"), Frame(0x123, remote=True)
    assert order_of([remote, data]) == [data, remote]
    e_data, e_remote = Frame(0xABCDE, extended=True), Frame(0xABCDE, extended=True, remote=True)
    assert order_of([e_remote, e_data]) == [e_data, e_remote]
    # extended frames with the same base ID: the 18-bit extension decides
    a, b = Frame(0x55 << 18 | 0x00001, extended=True), Frame(0x55 << 18 | 0x00002, extended=True)
    assert order_of([b, a]) == [a, b]
    # FD and classic frames arbitrate alike: an FD 0x010 beats a classic 0x011
    fd, classic = Frame(0x010, bytes(12), fd=True, brs=True), Frame(0x011, bytes(8))
    assert order_of([classic, fd]) == [fd, classic]


def test_wired_and_by_hand() -> None:
    # 0x123 = 001 0010 0011, 0x12B = 001 0010 1011: they differ at ID bit 3 (8th bit sent);
    # 0x123 sends dominant there and wins. Identical fields: the first contender wins.
    assert arbitrate([arbitration_field(Frame(0x12B)), arbitration_field(Frame(0x123))]) == 1
    assert arbitrate([[0, 1, 1], [0, 1, 0], [0, 0, 1]]) == 2
    assert arbitrate([[1, 0], [1, 0]]) == 0
    with pytest.raises(ValueError):
        arbitrate([])


# --- times on the wire ------------------------------------------------------------------------


def test_frame_times_on_an_idle_bus() -> None:
    # Classic ID 0x000 DLC 0 is 53 bits (worked out in tests/test_wire.py), 2 us each at
    # 500 kbit/s: SOF at the send, EOF ends 50 bits later, the bus is idle after 3 more.
    bus = Bus(Bitrates(500_000, 2_000_000))
    bus.add_node("a")
    bus.add_node("b")
    bus.advance(1000)
    bus.send("a", Frame(0x000))
    bus.send("a", Frame(0x000))
    (first,) = bus.advance(1000 + 50 * 2000)
    assert (first.start_ns, first.eof_ns, first.free_ns) == (1000, 101_000, 107_000)
    assert first.latency_ns == 100_000 and first.response_ns == 106_000
    # the second frame of the FIFO starts when the bus is idle, exactly
    (second,) = bus.advance(400_000)
    assert second.start_ns == 107_000 and second.seq == 1 and second.queued_ns == 1000


def test_a_frame_sent_when_the_bus_goes_idle_takes_part_in_that_arbitration() -> None:
    bus = Bus(FD_RATES)
    for n in ("a", "b", "c"):
        bus.add_node(n)
    bus.send("a", Frame(0x000))  # 53 bits: bus idle at 106 us
    txs = bus.advance(10_000)
    bus.send("c", Frame(0x300))  # waits
    txs += bus.advance(106_000)  # up to the idle instant, not past it
    bus.send("b", Frame(0x200))  # sent right at the idle instant: still contends, and wins
    txs += bus.advance(1 * MS)
    assert [tx.frame.can_id for tx in txs] == [0x000, 0x200, 0x300]
    assert txs[1].start_ns == 106_000 and txs[2].arbitration_losses == 1


def test_brs_frame_time_splits_into_nominal_and_data_phase() -> None:
    # 8-byte FD frame with BRS: exact bits from the wire model, nominal at 2 us, data at 0.5 us
    frame = Frame(0x110, bytes(range(8)), fd=True, brs=True)
    bus = Bus(FD_RATES)
    bus.add_node("ecu")
    bus.send("ecu", frame)
    (tx,) = bus.advance(1 * MS)
    w = encode(frame)
    assert tx.free_ns - tx.start_ns == w.nominal_bits * 2000 + w.data_bits * 500
    assert tx.free_ns - tx.eof_ns == 3 * 2000  # intermission, nominal rate


# --- transmit queues --------------------------------------------------------------------------


def test_full_queue_is_enobufs_and_frees_on_tx_confirmation() -> None:
    bus = Bus(FD_RATES)
    bus.add_node("a", txqueuelen=2)
    for _ in range(3):  # the mailbox and 2 queued
        bus.send("a", Frame(0x10))
    with pytest.raises(TxQueueFull) as err:
        bus.send("a", Frame(0x10))
    assert err.value.errno == errno.ENOBUFS and isinstance(err.value, OSError)
    assert bus.backlog("a") == 3
    (tx,) = bus.advance(110_000)  # the first frame confirmed (53 bits of 2 us end of EOF)
    assert tx.eof_ns <= 110_000 and bus.backlog("a") == 2
    bus.send("a", Frame(0x10))


def test_a_burst_is_paced_at_the_bit_rate() -> None:
    bus = Bus(FD_RATES)
    bus.add_node("burst", txqueuelen=10)
    frame = Frame(0x000)  # 53 bits = 106 us
    result = simulate(bus, [Release(0, "burst", frame)] * 100, 10 * MS)
    assert len(result.transmissions) == 11 and len(result.dropped) == 89
    starts = [tx.start_ns for tx in result.transmissions]
    assert starts == [i * 106_000 for i in range(11)]
    assert [tx.seq for tx in result.transmissions] == list(range(11))


def test_fifo_priority_inversion_inside_a_node() -> None:
    # Node a queues 0x300 then 0x100; node b has 0x200. a presents only its head (0x300), which
    # loses to 0x200; a's 0x100, the highest priority on the bus, goes last.
    bus = Bus(FD_RATES)
    bus.add_node("a")
    bus.add_node("b")
    bus.send("a", Frame(0x300))
    bus.send("a", Frame(0x100))
    bus.send("b", Frame(0x200))
    txs = bus.advance(10 * MS)
    assert [tx.frame.can_id for tx in txs] == [0x200, 0x300, 0x100]
    assert txs[2].arbitration_losses == 0  # it never even contended before a's 0x300 left


def test_time_only_goes_forward_and_nodes_are_unique() -> None:
    bus = Bus()
    bus.add_node("a")
    with pytest.raises(ValueError):
        bus.add_node("a")
    bus.advance(5)
    with pytest.raises(ValueError):
        bus.advance(4)
    with pytest.raises(ValueError):
        bus.step(4)


def _stepped(bus: Bus, releases: list[Release], until: int) -> list[Transmission]:
    """``simulate`` with ``Bus.step`` in place of ``advance``: one call per completion."""
    out: list[Transmission] = []
    for r in [*releases, Release(until, "", Frame(0))]:
        while (tx := bus.step(r.at_ns)) is not None:
            assert bus.now_ns == tx.eof_ns <= r.at_ns
            out.append(tx)
        assert bus.now_ns == r.at_ns
        if r.node:
            try:
                bus.send(r.node, r.frame)
            except TxQueueFull:
                pass
    return out


@pytest.mark.parametrize("seed", range(4))
def test_step_completes_what_advance_does_at_the_same_instants(seed: int) -> None:
    # Contention (sends at equal instants and at the end of an intermission), queues that fill,
    # and an error hook that destroys some attempts: frame for frame the same transmissions.
    rng = random.Random(seed)
    nodes = ["a", "b", "c"]
    releases = sorted(
        (
            Release(rng.choice([0, 53_000, 106_000]) + rng.randrange(0, 40) * 26_500,
                    rng.choice(nodes), Frame(rng.randrange(0x800), bytes(rng.randrange(9))))
            for _ in range(200)
        ),
        key=lambda r: r.at_ns,
    )  # fmt: skip

    def make() -> Bus:
        attempts = iter(range(10**6))

        def corrupt(node: str, frame: Frame, start_ns: int) -> int | None:
            return 20_000 if next(attempts) % 5 == 4 else None  # every fifth attempt

        bus = Bus(FD_RATES, corrupt=corrupt)
        for n in nodes:
            bus.add_node(n, txqueuelen=3)
        return bus

    expected = simulate(make(), releases, 2_000 * MS).transmissions
    assert any(tx.error for tx in expected) and any(tx.arbitration_losses for tx in expected)
    assert _stepped(make(), releases, 2_000 * MS) == expected


def test_a_timing_given_at_send_stands_for_the_buses_own() -> None:
    # The timed link times the plant's frames before it queues them: the bus must then use that
    # timing and never ask its own, with the result the same as when it asks.
    rng = random.Random(7)
    releases = [
        Release(rng.randrange(0, 40) * 26_500, rng.choice("ab"), Frame(rng.randrange(0x800),
                bytes(rng.randrange(9))))
        for _ in range(120)
    ]  # fmt: skip
    releases.sort(key=lambda r: r.at_ns)
    asked: list[Frame] = []

    def counting(frame: Frame) -> FrameTiming:
        asked.append(frame)
        return worst_case_timing(frame, FD_RATES)

    def run(bus: Bus, given: bool) -> list[Transmission]:
        for n in "ab":
            bus.add_node(n, txqueuelen=100)
        out: list[Transmission] = []
        for r in releases:
            out += bus.advance(r.at_ns)
            bus.send(r.node, r.frame, worst_case_timing(r.frame, FD_RATES) if given else None)
        return out + bus.advance(100 * MS)

    expected = run(Bus(FD_RATES, timing=lambda f: worst_case_timing(f, FD_RATES)), given=False)
    assert run(Bus(FD_RATES, timing=counting), given=True) == expected
    assert asked == []
    # and it is what decides: the exact timing differs from the worst case the frames were given
    assert run(Bus(FD_RATES), given=False) != expected


# --- the oracle: revised CAN schedulability analysis ------------------------------------------


def test_rta_on_the_counterexample_of_davis_et_al_by_hand() -> None:
    # Section 3 of the paper: A, B, C in priority order, C = 1 ms each (125 bits at 125 kbit/s),
    # T = 2.5, 3.5, 3.5 ms, tau_bit = 8 us. For C (lowest, B = 0): busy period 3 -> 4 -> 6 -> 7
    # ms (A 3x, B 2x, C 2x), so Q = ceil(7 / 3.5) = 2. w(0) = 2 ms, R(0) = 3 ms (the 1994
    # analysis stops here). w(1) = 1 + A + B = 3 -> A 2x: 4 -> B 2x: 5 -> A 3x (5 + tau > 5):
    # 6 ms, R(1) = 6 - 3.5 + 1 = 3.5 ms. B: blocking 1 ms (C), w = 1 + 1 = 2, R = 3 ms.
    # A: blocking 1 ms, R = 2 ms.
    msgs = [Message("A", 1, MS, 2_500_000), Message("B", 2, MS, 3_500_000)]
    msgs.append(Message("C", 3, MS, 3_500_000))
    r = analyse(msgs, 8000)
    assert r["C"].busy_period == 7 * MS and r["C"].instances == 2
    assert r["C"].queueing == (2 * MS, 6 * MS)
    assert r["C"].responses == (3 * MS, 3_500_000) and r["C"].worst_instance == 1
    assert (r["B"].blocking, r["B"].worst) == (MS, 3 * MS)
    assert (r["A"].blocking, r["A"].worst) == (MS, 2 * MS)


def test_rta_with_queueing_jitter_by_hand() -> None:
    # H: C 1 ms, T 4 ms, J 3 ms; L: C 2 ms, T 20 ms; tau_bit 1 us. Times in us.
    # L (B = 0): w = ceil((w + 3000 + 1) / 4000) * 1000: 0 -> 1000 -> 2000 (ceil(5001/4000) = 2)
    # -> 2000, so R_L = 2000 + 2000 = 4 ms: jitter lets two H frames fall before it.
    # H (B = 2 ms): busy period t = 2000 + ceil((t + 3000) / 4000) * 1000: 3000 -> 4000 -> 4000,
    # Q = ceil((4000 + 3000) / 4000) = 2. w(0) = 2000, R(0) = 3000 + 2000 + 1000 = 6 ms;
    # w(1) = 2000 + 1000 = 3000, R(1) = 3000 + 3000 - 4000 + 1000 = 3 ms.
    r = analyse([Message("H", 1, 1000, 4000, j=3000), Message("L", 2, 2000, 20_000)], 1)
    assert r["L"].queueing == (2000,) and r["L"].worst == 4000
    assert r["H"].busy_period == 4000 and r["H"].responses == (6000, 3000)
    with pytest.raises(ValueError):  # utilisation above 1
        analyse([Message("H", 1, 3, 4), Message("L", 2, 2, 4)], 1)


def test_rta_of_the_project_dbc_by_hand() -> None:
    # worst-case C from rig busload: 245.5, 123, 205.5, 163 us; T 1, 1, 10, 10 ms
    msgs, tau = can_rta.dbc_messages()
    r = analyse(msgs, tau)
    # RIG_Sensors: blocked by the longest lower frame (ECU_Status 205.5) -> 451 us
    assert r["RIG_Sensors"].worst == 205_500 + 245_500
    # ECU_Actuator: 205.5 + 245.5 queueing + 123 = 574 us
    assert r["ECU_Actuator"].worst == 205_500 + 245_500 + 123_000
    # ECU_Status: blocked by RIG_Status 163, then both 1 ms frames, then itself: 737 us
    assert r["ECU_Status"].worst == 163_000 + 245_500 + 123_000 + 205_500
    # RIG_Status: no blocking, everything before it: also 737 us
    assert r["RIG_Status"].worst == 245_500 + 123_000 + 205_500 + 163_000
    assert r["RIG_Status"].blocking == 0


# --- simulation against the analysis ----------------------------------------------------------


@dataclass(frozen=True)
class Stream:
    """One periodic message, sent by a node of its own (so a FIFO never inverts priorities)."""

    frame: Frame
    period_ns: int

    @property
    def name(self) -> str:
        return f"{self.frame.can_id:X}{'x' if self.frame.extended else ''}"


def as_messages(streams: Sequence[Stream], c_of: Callable[[Frame], int]) -> list[Message]:
    # priority from the arbitration bits, the way the analysis is fed in practice
    return [
        Message(
            s.name,
            can_rta.priority(s.frame.can_id, s.frame.extended, s.frame.remote),
            c_of(s.frame),
            s.period_ns,
        )
        for s in streams
    ]


def bus_for(
    streams: Sequence[Stream], rates: Bitrates, timing: Callable[[Frame], FrameTiming] | None
) -> Bus:
    bus = Bus(rates, timing=timing)
    for s in streams:
        bus.add_node(s.name, txqueuelen=100)
    return bus


EPS = 1  # ns: the blocking frame must start before the others are queued, or it would lose


def releases_in(lo: int, hi: int, period: int) -> int:
    """Releases j * period (j >= 0) with lo < j * period < hi."""
    return max(0, -(-hi // period) - (lo // period + 1))


def check_critical_instant(
    streams: Sequence[Stream], rates: Bitrates, timing: Callable[[Frame], FrameTiming]
) -> dict[str, tuple[int, ...]]:
    """For every message m: the longest lower-priority frame starts at t = 0, m and every other
    message are queued EPS later and then every period (Davis et al.'s critical instant);
    the simulated response of every instance q in m's busy period equals R_m(q) - EPS."""
    msgs = as_messages(streams, lambda f: timing(f).total_ns)
    tau = rates.nominal_bit_ns
    rta = analyse(msgs, tau)
    by_prio = sorted(zip(msgs, streams, strict=True), key=lambda p: p[0].priority)
    seen: dict[str, tuple[int, ...]] = {}
    for i, (m, s) in enumerate(by_prio):
        r = rta[m.name]
        lower = by_prio[i + 1 :]
        blocker = max(lower, key=lambda p: p[0].c)[1] if lower else None
        eps = EPS if blocker is not None else 0
        # The analysis counts higher-priority releases before w + tau_bit, the simulation
        # those at or before w - eps (when m starts): they agree when none falls in between.
        # The sets here are chosen so; this says so if a change of C or T breaks that.
        for q, w in enumerate(r.queueing):
            for k, _ in by_prio[:i]:
                assert releases_in(w - eps, w + tau, k.t) == 0, (m.name, q, k.name)
        until = eps + r.busy_period + max(x.c for x in msgs) + 1
        releases: list[Release] = []
        for other in streams:
            offset = 0 if other is blocker else eps
            releases += periodic(other.name, other.frame, other.period_ns, offset, until)
        result = simulate(bus_for(streams, rates, timing), releases, until)
        assert not result.dropped
        mine = [tx for tx in result.transmissions if tx.node == s.name][: r.instances]
        assert [tx.seq for tx in mine] == list(range(r.instances))
        simulated = tuple(tx.response_ns for tx in mine)
        assert simulated == tuple(x - eps for x in r.responses), m.name
        seen[m.name] = simulated
    return seen


def check_random_phases(
    streams: Sequence[Stream],
    rates: Bitrates,
    timing: Callable[[Frame], FrameTiming] | None,
    c_of: Callable[[Frame], int],
    seconds: int,
    seed: int,
    payload: Callable[[Stream, random.Random], bytes] | None = None,
) -> dict[str, int]:
    """A long run with random phases never sees a response above the analysis' bound."""
    rta = analyse(as_messages(streams, c_of), rates.nominal_bit_ns)
    rng = random.Random(seed)
    until = seconds * 1_000_000_000
    releases: list[Release] = []
    for s in streams:
        for t in range(rng.randrange(s.period_ns), until, s.period_ns):
            frame = s.frame
            if payload is not None:
                frame = Frame(
                    frame.can_id, payload(s, rng), frame.extended, fd=frame.fd, brs=frame.brs
                )
            releases.append(Release(t, s.name, frame))
    result = simulate(bus_for(streams, rates, timing), releases, until + 1_000_000_000)
    assert not result.dropped
    worst: dict[str, int] = {}
    for tx in result.transmissions:
        worst[tx.node] = max(worst.get(tx.node, 0), tx.response_ns)
    for name, w in worst.items():
        assert w <= rta[name].worst, (name, w, rta[name].worst)
    assert len(worst) == len(streams)
    return worst


def dbc_streams() -> list[Stream]:
    table = bus_load(load_dbc())
    return [
        Stream(
            Frame(f.frame_id, bytes(f.wire_bytes), f.extended, fd=f.is_fd, brs=f.brs),
            round(f.cycle_ms * MS),
        )
        for f in table.frames
        if f.cycle_ms is not None
    ]


def worst_timing(rates: Bitrates) -> Callable[[Frame], FrameTiming]:
    return lambda f: worst_case_timing(f, rates)


def test_worst_case_timing_is_the_busload_table() -> None:
    table = bus_load(load_dbc())
    assert Bitrates(table.nominal_bitrate, table.data_bitrate) == FD_RATES  # the DBC's rates
    for row, s in zip(table.frames, dbc_streams(), strict=True):
        assert worst_case_timing(s.frame, FD_RATES).total_ns == round(row.time_us * 1000)


def test_dbc_critical_instant_equals_the_analysis() -> None:
    seen = check_critical_instant(dbc_streams(), FD_RATES, worst_timing(FD_RATES))
    # RIG_Sensors waits for ECU_Status (the longest lower frame), then goes: 451 us - 1 ns
    assert seen["100"] == (451_000 - EPS,)


def test_dbc_random_phases_never_exceed_the_analysis() -> None:
    streams = dbc_streams()
    c = worst_timing(FD_RATES)
    check_random_phases(streams, FD_RATES, c, lambda f: c(f).total_ns, 5, seed=1)
    # exact wire times with random payloads are shorter, never longer
    check_random_phases(
        streams,
        FD_RATES,
        None,
        lambda f: c(f).total_ns,
        2,
        seed=2,
        payload=lambda s, rng: bytes(rng.randrange(256) for _ in s.frame.data),
    )


CLASSIC_125K = Bitrates(125_000, 125_000)
#: 14 classic frames at 125 kbit/s, 96.7 % worst-case load, priorities not rate monotonic
#: (0x010 every 100 ms outranks 0x080 every 5 ms): in 8 of them the busy period holds 2 or more
#: instances, and for one the worst response is not the first instance's.
SYNTHETIC = [
    Stream(Frame(0x010, bytes(8)), 100 * MS),
    Stream(Frame(0x020, bytes(4)), 15 * MS),
    Stream(Frame(0x040 << 18 | 0x1234, bytes(8), extended=True), 10 * MS),
    Stream(Frame(0x040, bytes(8)), 50 * MS),  # same base ID as the extended one: wins
    Stream(Frame(0x080, bytes(2)), 5 * MS),
    Stream(Frame(0x0C0, bytes(8)), 5 * MS),
    Stream(Frame(0x100, bytes(8)), 25 * MS),
    Stream(Frame(0x140 << 18 | 0x3FFFF, bytes(6), extended=True), 100 * MS),
    Stream(Frame(0x200, bytes(8)), 8 * MS),
    Stream(Frame(0x240, bytes(8)), 20 * MS),
    Stream(Frame(0x280, bytes(1)), 20 * MS),
    Stream(Frame(0x300, bytes(8)), 25 * MS),
    Stream(Frame(0x400 << 18, bytes(8), extended=True), 20 * MS),
    Stream(Frame(0x7F0, bytes(8)), 25 * MS),
]


def test_synthetic_high_load_set_is_hard() -> None:
    c = worst_timing(CLASSIC_125K)
    msgs = as_messages(SYNTHETIC, lambda f: c(f).total_ns)
    assert 0.96 < sum(m.c / m.t for m in msgs) < 0.97
    r = analyse(msgs, CLASSIC_125K.nominal_bit_ns)
    assert sum(x.instances >= 2 for x in r.values()) == 8
    assert any(x.worst_instance > 0 for x in r.values())


def test_synthetic_critical_instant_equals_the_analysis() -> None:
    check_critical_instant(SYNTHETIC, CLASSIC_125K, worst_timing(CLASSIC_125K))


def test_synthetic_random_phases_never_exceed_the_analysis() -> None:
    c = worst_timing(CLASSIC_125K)
    check_random_phases(SYNTHETIC, CLASSIC_125K, c, lambda f: c(f).total_ns, 20, seed=3)


def test_counterexample_simulated_second_instance_is_the_worst() -> None:
    # Davis et al.'s set with C = 1 ms forced (a timing override, as the paper assumes C):
    # the simulation shows the second instance of C at 3.5 ms, above the first's 3 ms.
    streams = [
        Stream(Frame(0x1), 2_500_000),
        Stream(Frame(0x2), 3_500_000),
        Stream(Frame(0x3), 3_500_000),
    ]
    rates = CLASSIC_125K

    def one_ms(_: Frame) -> FrameTiming:
        return FrameTiming(MS - 3 * 8000, MS, MS, 0)

    seen = check_critical_instant(streams, rates, one_ms)
    assert seen["3"] == (3 * MS, 3_500_000)


# --- measured load ----------------------------------------------------------------------------


def dbc_run(
    timing: Callable[[Frame], FrameTiming] | None, frame_of: Callable[[Stream], Frame]
) -> list[Transmission]:
    streams = dbc_streams()
    releases = [
        Release(t, s.name, frame_of(s)) for s in streams for t in range(0, 1000 * MS, s.period_ns)
    ]
    result = simulate(bus_for(streams, FD_RATES, timing), releases, 1100 * MS)
    assert not result.dropped
    return result.transmissions


def no_stuff_ns(frames: Sequence[Frame]) -> int:
    """The frames' time without a single dynamic stuff bit (FD, base ID, BRS), by hand: nominal
    SOF..BRS 17 + ACK, ACK delimiter, EOF, IFS 12; data ESI + DLC 5, 8n, stuff count + CRC +
    fixed stuff bits 27 (CRC-17) or 32 (CRC-21), CRC delimiter 1."""
    total = 0
    for f in frames:
        n = len(f.data)
        total += 29 * 2000 + (5 + 8 * n + (27 if n <= 16 else 32) + 1) * 500
    return total


def codec_frames(values: str) -> Callable[[Stream], Frame]:
    """Frames as the rig sends them: the DBC codec with E2E counter and CRC, every signal at 0
    (a plant at rest) or random within its DBC range."""
    codec = Codec(load_dbc())
    rng = random.Random(40)

    def frame_of(s: Stream) -> Frame:
        fc = codec.by_id(s.frame.can_id)
        vals: dict[str, float] = {}
        for sig in fc.message.signals:
            lo = sig.minimum if sig.minimum is not None else 0.0
            hi = sig.maximum if sig.maximum is not None else 0.0
            vals[sig.name] = 0.0 if values == "zero" else rng.uniform(lo, hi)
        data = fc.encode(vals)
        return Frame(s.frame.can_id, data, fd=s.frame.fd, brs=s.frame.brs)

    return frame_of


def test_measured_load_of_the_dbc_equals_busload() -> None:
    expected = bus_load(load_dbc()).total_pct / 100
    worst = dbc_run(worst_timing(FD_RATES), lambda s: s.frame)
    measured = load(worst, 0, 1000 * MS)
    assert abs(measured - expected) <= 0.01 * expected  # the criterion
    # every frame released in [0, 1 s) also ends in it, so the two are in fact the same sum
    assert measured == pytest.approx(expected, rel=1e-12)
    lines = [f"worst-case stuffing: {100 * measured:.3f} % (rig busload {100 * expected:.2f} %)"]
    for kind in ("zero", "random"):
        txs = dbc_run(None, codec_frames(kind))
        exact = load(txs, 0, 1000 * MS)
        floor = no_stuff_ns([tx.frame for tx in txs]) / (1000 * MS)
        assert floor < exact < measured
        lines.append(
            f"exact stuffing, signals {kind}: {100 * exact:.3f} % "
            f"({100 * (exact - measured) / measured:+.1f} % vs worst case; no stuffing at all "
            f"{100 * floor:.3f} %)"
        )
    print("\n".join(lines))


def test_load_window_clips_frames() -> None:
    bus = Bus(FD_RATES)
    bus.add_node("a")
    bus.send("a", Frame(0x000))  # 0 .. 106 us
    txs = bus.advance(1 * MS)
    assert load(txs, 0, 212_000) == pytest.approx(0.5)
    assert load(txs, 53_000, 106_000) == 1.0
    assert load(txs, 106_000, 1 * MS) == 0.0
    with pytest.raises(ValueError):
        load(txs, 5, 5)


# --- fault confinement (rig.bus.errors_model), ISO 11898-1:2015 §12.1.4 ------------------------

A, P, OFF = State.ERROR_ACTIVE, State.ERROR_PASSIVE, State.BUS_OFF


def test_tec_passive_at_128_and_bus_off_at_256() -> None:
    fc = FaultConfinement()
    changes = [fc.transmit_error() for _ in range(32)]  # + 8 each
    # 15 * 8 = 120 is still active, 16 * 8 = 128 passive, 31 * 8 = 248 passive, 32 * 8 bus-off
    assert [i + 1 for i, c in enumerate(changes) if c] == [16, 32]
    assert changes[15] == (A, P) and changes[31] == (P, OFF)
    assert fc.tec == 256 and fc.state is OFF
    # a bus-off node takes part in nothing
    assert fc.transmit_error() is None and fc.receive_error() is None
    assert fc.transmit_success() is None and fc.tec == 256


def test_success_counts_down_and_returns_to_active() -> None:
    fc = FaultConfinement(tec=128)
    assert fc.state is P
    assert fc.transmit_success() == (P, A) and fc.tec == 127
    fc = FaultConfinement(tec=0)
    assert fc.transmit_success() is None and fc.tec == 0  # never below 0


def test_receive_errors_and_the_rec_rules() -> None:
    fc = FaultConfinement()
    changes = [fc.receive_error() for _ in range(128)]  # rule 1: + 1
    assert [i + 1 for i, c in enumerate(changes) if c] == [128] and fc.rec == 128
    assert fc.receive_success() == (P, A) and fc.rec == 127  # rule 8: from > 127 back to 127
    assert fc.receive_success() is None and fc.rec == 126
    fc.receive_error(dominant_after_flag=True)  # rule 2: + 8
    assert fc.rec == 134
    fc.bit_error_in_error_flag(transmitter=False)  # rule 5
    fc.bit_error_in_error_flag(transmitter=True)  # rule 4
    assert (fc.tec, fc.rec) == (8, 142)
    # REC alone never makes a node bus-off
    for _ in range(1000):
        fc.receive_error()
    assert fc.state is P and fc.rec == 1142
    assert fc.receive_success() == (P, A) and fc.rec == 127  # not 1141: rule 8's reset


def test_a_lone_node_stays_error_passive() -> None:
    # Nobody acknowledges: every attempt is an ACK error. Error active, each costs 8 (rule 3);
    # error passive, exception 3a stops the count at 128 as long as no dominant bit comes
    # during the passive flag. So a node alone on the bus retries forever and never goes off.
    fc = FaultConfinement()
    for _ in range(1000):
        fc.transmit_error(ack_error=True)
    assert (fc.tec, fc.state) == (128, P)
    fc.transmit_error(ack_error=True, dominant_in_flag=True)  # a flag from another node
    assert fc.tec == 136
    fc.transmit_error(arbitration_stuff_error=True)  # exception 3b
    assert fc.tec == 136


def test_automatic_retransmission() -> None:
    # 31 failed attempts: TEC 248, then success: delivered at attempt 32, TEC 247
    fc = FaultConfinement()
    r = retransmit(fc, 31)
    assert (r.attempts, r.delivered, fc.tec, r.changes) == (32, True, 247, ((A, P),))
    # 32 failed attempts: bus-off at the 32nd, the frame is never delivered
    fc = FaultConfinement()
    r = retransmit(fc, 40)
    assert (r.attempts, r.delivered, r.changes) == (32, False, ((A, P), (P, OFF)))


def test_bus_off_recovery_on_an_idle_bus() -> None:
    fc = FaultConfinement(tec=256, bus_off=True)
    assert fc.observe([1] * 1407) is None and fc.recovery_sequences == 127
    assert fc.observe([1]) == (OFF, A)  # 128 x 11 = 1408 recessive bits
    assert (fc.tec, fc.rec, fc.state) == (0, 0, A)
    assert recovery_time_ns(FD_RATES) == 1408 * 2000  # 2.816 ms at 500 kbit/s
    # a dominant bit restarts the current run of 11, not the count of runs
    fc = FaultConfinement(tec=300, bus_off=True)
    fc.observe([1] * 10 + [0] + [1] * 10)
    assert fc.recovery_sequences == 0
    fc.observe([1])
    assert fc.recovery_sequences == 1


def test_bus_off_recovery_on_a_busy_bus_takes_128_frames() -> None:
    # Back-to-back frames: stuffing keeps runs inside a frame at <= 6 recessive bits, and each
    # frame ends with ACK delimiter + EOF 7 + intermission 3 = 11 recessive bits before the next
    # SOF: one recovery sequence per frame.
    rng = random.Random(128)
    frames = [
        Frame(rng.randrange(0x800), bytes(rng.randrange(256) for _ in range(8))) for _ in range(64)
    ] + [Frame(rng.randrange(0x800), bytes(32), fd=True, brs=True) for _ in range(64)]
    bits = [b for f in frames for b in encode(f).bits]
    fc = FaultConfinement(tec=256, bus_off=True)
    assert fc.observe(bits[:-1]) is None and fc.recovery_sequences == 127
    assert fc.observe(bits[-1:]) == (OFF, A)


def test_error_frame_on_the_wire() -> None:
    # active: 6 dominant, delimiter 8 recessive, intermission 3; with 3 bits of other flags
    assert error_frame_bits(True) == (0,) * 6 + (1,) * 11
    assert error_frame_bits(True, 3) == (0,) * 9 + (1,) * 11
    assert error_frame_bits(False) == (1,) * 17  # passive: a recessive flag
    with pytest.raises(ValueError):
        error_frame_bits(True, 7)
    # classic ID 0 DLC 0, error seen at bit 10: 11 bits sent + 17 error frame bits, 2 us each
    assert aborted_frame_ns(Frame(0), 10, FD_RATES) == (11 + 17) * 2000
    # FD ID 0 DLC 0 BRS (tests/test_wire.py): bits 0..18 nominal, ESI at 19; error at bit 21:
    # 19 nominal + 3 data-rate bits sent, then the error frame at the nominal rate
    assert aborted_frame_ns(Frame(0, fd=True, brs=True), 21, FD_RATES) == (19 + 17) * 2000 + 3 * 500
    with pytest.raises(ValueError):
        aborted_frame_ns(Frame(0), 53, FD_RATES)


def test_socketcan_error_frames() -> None:
    # Values from include/uapi/linux/can.h and can/error.h: CAN_ERR_FLAG 0x20000000,
    # CRTL 0x4, PROT 0x8, ACK 0x20, BUSOFF 0x40, BUSERROR 0x80, RESTARTED 0x100, CNT 0x200;
    # data[1]: TX_PASSIVE 0x20, RX_PASSIVE 0x10, TX_WARNING 0x08, RX_WARNING 0x04, ACTIVE 0x40
    fc = FaultConfinement()
    for _ in range(15):
        fc.transmit_error()
    for _ in range(100):
        fc.receive_error()
    change = fc.transmit_error()  # TEC 128, REC 100
    assert change == (A, P)
    ef = state_error_frame(fc, change)
    assert ef.can_id == 0x20000204 and ef.arbitration_id == 0x204
    assert ef.data == bytes([0, 0x20 | 0x04, 0, 0, 0, 0, 128, 100])
    change = fc.transmit_success()
    assert change is not None
    assert state_error_frame(fc, change).data == bytes([0, 0x40, 0, 0, 0, 0, 127, 100])
    for _ in range(17):  # 127 + 16 * 8 = 255 is still passive, 127 + 17 * 8 = 263 is not
        change = fc.transmit_error()
    assert change == (P, OFF)
    off = state_error_frame(fc, change)
    assert off.can_id == 0x20000040 and off.data == bytes(8)  # no counters in bus-off
    change = fc.observe([1] * 1408)
    assert change is not None
    back = state_error_frame(fc, change)
    assert back.can_id == 0x20000300 and back.data == bytes(8)  # RESTARTED, counters 0


def test_socketcan_bus_error_locations() -> None:
    # CAN_ERR_PROT_LOC_*: SOF 0x03, ID28_21 0x02, ID20_18 0x06, SRTR 0x04, IDE 0x05,
    # ID17_13 0x07, ID12_05 0x0F, ID04_00 0x0E, RTR 0x0C, RES0 0x09, DLC 0x0B, DATA 0x0A,
    # CRC_SEQ 0x08, CRC_DEL 0x18, ACK 0x19, ACK_DEL 0x1B, EOF 0x1A, INTERM 0x12
    # 0x123, 1 byte: SOF 0 | ID 00100100011 (bits 1..11) | RTR 0 (12) IDE 0 (13) r0 0 (14)
    # DLC 00 (15, 16): five zeros since the last ID bit, stuff bit 1 at 17 | DLC 01 (18, 19) |
    # data from 20. A stuff bit is reported where it sits: in the DLC.
    std = Frame(0x123, b"\x55")
    assert [location(std, i) for i in (0, 1, 8, 9, 11, 12, 13, 14, 15, 17, 19, 20)] == [
        0x03, 0x02, 0x02, 0x06, 0x06, 0x0C, 0x05, 0x09, 0x0B, 0x0B, 0x0B, 0x0A,
    ]  # fmt: skip
    assert encode(std).fields[17] == "stuff"
    w = encode(std)
    for name, loc in (("CRC", 0x08), ("CRC delimiter", 0x18), ("ACK slot", 0x19)):
        assert location(std, w.fields.index(name)) == loc
    assert location(std, w.fields.index("EOF")) == 0x1A
    # extended 0x15555555: no run of 5 in its ID, so bit i of the wire is field i
    ext = Frame(0x15555555, extended=True)
    assert [location(ext, i) for i in (1, 9, 12, 13, 14, 19, 27, 32, 33)] == [
        0x02, 0x06, 0x04, 0x05, 0x07, 0x0F, 0x0E, 0x0C, 0x0D,
    ]  # fmt: skip
    fc = FaultConfinement(tec=8, rec=3)
    ef = bus_error_frame(fc, CAN_ERR_PROT_BIT, std, 20, transmitter=True)
    assert ef.can_id == 0x20000000 | 0x8 | 0x80 | 0x200
    assert ef.data == bytes([0, 0, 0x01 | 0x80, 0x0A, 0, 0, 8, 3])
    ack = ack_error_frame(fc)
    assert ack.has(0x20) and ack.data[3] == 0x19 and ack.data[6:] == bytes([8, 3])
