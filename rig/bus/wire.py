"""The bits of a CAN / CAN FD frame on the wire and how long they take (ISO 11898-1:2015).

Pure code, no I/O and no clock: the timed bus (``rig.bus.arbitration``) and ``rig busload`` both
count bits here, so the exact length of a frame and its worst case come from one place.

A frame on the wire, bit by bit (0 = dominant, 1 = recessive), from SOF to the end of the
3-bit intermission, after which the bus is idle and a new SOF may start at once:

- Classic base format: SOF, ID[10:0], RTR, IDE (0), r0 (0; FDF in the 2015 standard), DLC[3:0],
  data (none in a remote frame), CRC-15 (over SOF..data, unstuffed, init 0). Extended: SOF,
  ID[28:18], SRR (1), IDE (1), ID[17:0], RTR, r1 (0; FDF), r0 (0), DLC, data, CRC-15. Dynamic
  stuffing (a complement bit after 5 equal bits; the stuff bit starts the next run) runs from SOF
  to the last CRC bit, including a stuff bit right after it.
- CAN FD base format: SOF, ID[10:0], RRS (0), IDE (0), FDF (1), res (0), BRS, ESI, DLC, data.
  Extended: SOF, ID[28:18], SRR (1), IDE (1), ID[17:0], RRS (0), FDF, res, BRS, ESI, DLC, data.
  Dynamic stuffing runs from SOF to the last data bit (the last DLC bit without data); no
  dynamic stuff bit follows that last bit: the fixed stuff bit that opens the CRC field takes its
  place. Then the stuff count (number of dynamic stuff bits mod 8, Gray coded, plus an even
  parity bit) and the CRC-17 (up to 16 data bytes) or CRC-21 sequence, with a fixed stuff bit
  (complement of the bit before it) before the stuff count and after every 4 bits of stuff count
  and CRC: 1 + 4 + 1 + 17 + 4 = 27 or 1 + 4 + 1 + 21 + 5 = 32 bits. The CRC covers SOF..data
  *with* its dynamic stuff bits and the stuff count, not the fixed stuff bits; its register
  starts at 1 followed by zeros (ISO 11898-1:2015 §10.4.2.6; the pre-ISO Bosch CAN FD 1.0
  started at 0 and had no stuff count).
- Both: CRC delimiter (1), ACK slot (0 here: some receiver acknowledged), ACK delimiter (1), EOF
  (7 x 1), intermission (3 x 1).

Bit rates: with BRS, ESI .. CRC delimiter run at the data bit rate and the rest at the nominal
one. The rate really switches at the sample points of BRS and of the CRC delimiter; counting
BRS as nominal and the delimiter as data is what ``rig busload`` has always done, and keeps
the exact lengths and the worst case comparable field by field. Not modelled: bit timing
(segments, sample point, synchronisation) and the transmitter delay compensation; error frames
are ``rig.bus.errors_model``'s.

Worst case (``frame_bits``, derived in docs/dbc.md "Bus load"): a stuffed run of ``L`` bits has
at most ``floor((L - 1) / 4)`` stuff bits (the first after 5 equal bits, then one every 4, as a
stuff bit starts the next run). Classic: ``L = g + 8n`` (SOF..CRC; g = 34 for 11-bit IDs, 54 for
29-bit) plus a 13-bit tail: 55 + 10n bits for 11-bit IDs, 135 for 8 bytes, 160 extended. FD:
nominal = the arbitration phase SOF..BRS (a = 17 bits, 36 extended) with ``floor((a - 1) / 4)``
stuff bits, plus ACK, ACK delimiter, EOF, IFS (12); data = ESI + DLC + 8n, the rest of the
dynamic stuff bits of SOF..data (``floor((a + 4 + 8n) / 4)`` in all), the fixed-stuffed CRC
field (27 bits up to 16 bytes, 32 above) and the CRC delimiter. ``n`` is the payload on the wire
(FD pads to the next DLC size). Real frames do not reach this bound (the CRC and the fixed bits
break the pattern); ``encode``'s exact count is never above it (tests/test_wire.py).

Long module: the readable bit-by-bit encoder (``encode``) and the fast length counter the
timed bus uses for every frame (``exact_bits``, tested equal to ``encode``) are one formula and
stay in one place. ``exact_bits`` runs the same stuffing rule (``_stuff_step``) a byte per
table lookup and the CRC-15 a byte per step, and counts the bits before the data once per ID:
a 32-byte FD frame in ~4 µs against ``encode``'s ~150 µs (``tools/bench_wire.py``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

DOMINANT = 0
RECESSIVE = 1

#: Payload sizes a CAN FD DLC can express, indexed by the DLC (ISO 11898-1:2015 Table 5).
FD_SIZES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_FD_DLC = {n: dlc for dlc, n in enumerate(FD_SIZES)}
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF

#: Generator polynomials without their top term (ISO 11898-1:2015 §10.4.2.6):
#: x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
CRC15_POLY = 0x4599
#: x^17 + x^16 + x^14 + x^13 + x^11 + x^6 + x^4 + x^3 + x + 1
CRC17_POLY = 0x1685B
#: x^21 + x^20 + x^13 + x^11 + x^7 + x^4 + x^3 + 1
CRC21_POLY = 0x102899

#: Bits after the CRC delimiter: ACK slot, ACK delimiter, EOF 7; then the 3-bit intermission.
EOF_BITS = 7
INTERMISSION_BITS = 3
#: Unstuffed arbitration field: ID 11 + RTR/RRS + IDE; extended ID 11 + SRR + IDE + ID 18 + RTR/RRS.
ARBITRATION_BITS_STANDARD = 13
ARBITRATION_BITS_EXTENDED = 32

#: Gray code of the stuff count mod 8 (ISO 11898-1:2015 Table 4), MSB first.
_GRAY = (0b000, 0b001, 0b011, 0b010, 0b110, 0b111, 0b101, 0b100)
NS_PER_S = 1_000_000_000


def wire_length(n_bytes: int, is_fd: bool) -> int:
    """Bytes actually sent: classic CAN 0..8; CAN FD rounds up to the next DLC size."""
    if n_bytes < 0 or n_bytes > (64 if is_fd else 8):
        raise ValueError(
            f"{n_bytes} bytes do not fit a {'CAN FD' if is_fd else 'classic CAN'} frame"
        )
    if not is_fd:
        return n_bytes
    return next(size for size in FD_SIZES if size >= n_bytes)


def _stuff(bits: int) -> int:
    """Worst-case dynamic stuff bits in a stuffed run of ``bits`` bits."""
    return (bits - 1) // 4 if bits > 0 else 0


def frame_bits(n_bytes: int, is_fd: bool, brs: bool, extended: bool = False) -> tuple[int, int]:
    """Worst-case (bits at the nominal rate, bits at the data rate) of one frame.

    Classic frames, and FD frames without bit rate switch, have all their bits nominal.
    """
    n = wire_length(n_bytes, is_fd)
    if not is_fd:
        stuffed = (54 if extended else 34) + 8 * n
        return stuffed + _stuff(stuffed) + 13, 0
    arbitration = 36 if extended else 17
    dynamic = arbitration + 5 + 8 * n  # SOF .. end of the data field
    arb_stuff = _stuff(arbitration)
    crc_field = 27 if n <= 16 else 32  # stuff count + CRC-17/21 + fixed stuff bits
    nominal = arbitration + arb_stuff + 12
    data = 5 + 8 * n + (_stuff(dynamic) - arb_stuff) + crc_field + 1
    if brs:
        return nominal, data
    return nominal + data, 0


def frame_time_s(
    n_bytes: int,
    is_fd: bool,
    brs: bool,
    extended: bool = False,
    nominal_bitrate: float = 500_000.0,
    data_bitrate: float = 2_000_000.0,
) -> float:
    """Worst-case time one frame occupies the bus, in seconds."""
    nominal, data = frame_bits(n_bytes, is_fd, brs, extended)
    return nominal / nominal_bitrate + (data / data_bitrate if data else 0.0)


def crc(bits: Iterable[int], poly: int, width: int, init: int = 0) -> int:
    """CRC register after shifting ``bits`` in MSB first (no reflection, no final XOR), as the
    CAN controller computes it bit by bit (ISO 11898-1:2015 §10.4.2.6)."""
    top = width - 1
    mask = (1 << width) - 1
    reg = init
    for bit in bits:
        feedback = bit ^ ((reg >> top) & 1)
        reg = (reg << 1) & mask
        if feedback:
            reg ^= poly
    return reg


@dataclass(frozen=True, slots=True)
class Frame:
    """A data or remote frame as it goes on the wire.

    ``dlc`` is only needed where the length does not say it: a classic remote frame's requested
    length (0..15), or a classic DLC of 9..15 (8 data bytes, SocketCAN's ``len8_dlc``).
    """

    can_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    fd: bool = False
    brs: bool = False
    esi: bool = False
    dlc: int | None = None

    def __post_init__(self) -> None:
        limit = MAX_EXTENDED_ID if self.extended else MAX_STANDARD_ID
        if not 0 <= self.can_id <= limit:
            raise ValueError(f"ID 0x{self.can_id:X} is outside 0..0x{limit:X}")
        if self.fd:
            if self.remote:
                raise ValueError("CAN FD has no remote frames")
            if len(self.data) not in FD_SIZES:
                raise ValueError(f"{len(self.data)} bytes is not a CAN FD length {FD_SIZES}")
            if self.dlc is not None and self.dlc != FD_SIZES.index(len(self.data)):
                raise ValueError(f"DLC {self.dlc} does not match {len(self.data)} bytes")
            return
        if self.brs or self.esi:
            raise ValueError("BRS and ESI exist only in CAN FD frames")
        if self.remote:
            if self.data:
                raise ValueError("a remote frame carries no data")
            if self.dlc is not None and not 0 <= self.dlc <= 15:
                raise ValueError(f"DLC {self.dlc} is outside 0..15")
            return
        if len(self.data) > 8:
            raise ValueError(f"{len(self.data)} bytes do not fit a classic CAN frame")
        if self.dlc is not None and (not 0 <= self.dlc <= 15 or min(self.dlc, 8) != len(self.data)):
            raise ValueError(f"DLC {self.dlc} does not match {len(self.data)} bytes")

    @property
    def dlc_code(self) -> int:
        """The 4-bit DLC field."""
        if self.dlc is not None:
            return self.dlc
        return FD_SIZES.index(len(self.data)) if self.fd else len(self.data)


@dataclass(frozen=True)
class WireFrame:
    """The exact bit sequence of one frame, SOF to the end of the intermission.

    ``fields[i]`` names bit ``i`` (``"stuff"`` and ``"fixed stuff"`` for the inserted ones);
    ``fast[i]`` is True where the bit runs at the data bit rate.
    """

    bits: tuple[int, ...]
    fields: tuple[str, ...]
    fast: tuple[bool, ...]
    crc: int
    crc_width: int
    dynamic_stuff: int
    fixed_stuff: int

    @property
    def data_bits(self) -> int:
        return sum(self.fast)

    @property
    def nominal_bits(self) -> int:
        return len(self.bits) - self.data_bits

    def __str__(self) -> str:
        return "".join(map(str, self.bits))


@dataclass(frozen=True)
class Bitrates:
    """Nominal (arbitration) and data bit rates in bit/s.

    Time is integer nanoseconds everywhere on the timed bus, so a bit must last a whole number
    of ns: the rate must divide 1e9 (every usual CAN rate does: 125 k .. 1 M, 2 M, 4 M, 5 M,
    8 M). Integers add without drift over any run length and make lockstep reproducible.
    """

    nominal: int = 500_000
    data: int = 2_000_000

    def __post_init__(self) -> None:
        for name, rate in (("nominal", self.nominal), ("data", self.data)):
            if rate <= 0 or NS_PER_S % rate:
                raise ValueError(
                    f"{name} bit rate {rate} bit/s: a bit must last a whole number of ns "
                    "(the rate must divide 1e9)"
                )

    @property
    def nominal_bit_ns(self) -> int:
        return NS_PER_S // self.nominal

    @property
    def data_bit_ns(self) -> int:
        return NS_PER_S // self.data


@dataclass(frozen=True, slots=True)
class FrameTiming:
    """Where a frame's time goes, in ns from its SOF.

    ``eof_ns``: end of EOF, when receivers take the frame and the sender gets its TX
    confirmation; ``total_ns``: end of the intermission, when the bus can carry the next SOF
    (what ``rig busload`` and the schedulability analysis count as a frame's time).
    ``nominal_ns`` / ``data_ns`` split ``total_ns`` into the arbitration-rate and data-rate parts.
    """

    eof_ns: int
    total_ns: int
    nominal_ns: int
    data_ns: int


def _id_bits(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def _header(frame: Frame) -> list[tuple[int, str]]:
    """SOF .. last data bit, unstuffed, each bit with its field name."""
    bits: list[tuple[int, str]] = [(DOMINANT, "SOF")]
    rtr = RECESSIVE if frame.remote else DOMINANT
    rtr_name = "RRS" if frame.fd else "RTR"
    if frame.extended:
        bits += [(b, "ID") for b in _id_bits(frame.can_id >> 18, 11)]
        bits += [(RECESSIVE, "SRR"), (RECESSIVE, "IDE")]
        bits += [(b, "ID") for b in _id_bits(frame.can_id & 0x3FFFF, 18)]
        bits.append((rtr, rtr_name))
        if not frame.fd:
            bits += [(DOMINANT, "r1"), (DOMINANT, "r0")]
    else:
        bits += [(b, "ID") for b in _id_bits(frame.can_id, 11)]
        bits += [(rtr, rtr_name), (DOMINANT, "IDE")]
        if not frame.fd:
            bits.append((DOMINANT, "r0"))
    if frame.fd:
        bits += [(RECESSIVE, "FDF"), (DOMINANT, "res")]
        bits += [(int(frame.brs), "BRS"), (int(frame.esi), "ESI")]
    bits += [(b, "DLC") for b in _id_bits(frame.dlc_code, 4)]
    for byte in frame.data:
        bits += [(b, "data") for b in _id_bits(byte, 8)]
    return bits


def arbitration_field(frame: Frame) -> tuple[int, ...]:
    """The unstuffed bits that decide arbitration: ID + RTR/RRS + IDE for a base frame, ID[28:18]
    + SRR + IDE + ID[17:0] + RTR/RRS for an extended one. A lower sequence (the first differing
    bit dominant) wins; stuff bits cannot change that, since equal prefixes stuff alike."""
    return _arbitration_field(frame.can_id, frame.extended, frame.remote)


@lru_cache(maxsize=4096)
def _arbitration_field(can_id: int, extended: bool, remote: bool) -> tuple[int, ...]:
    n = ARBITRATION_BITS_EXTENDED if extended else ARBITRATION_BITS_STANDARD
    return tuple(bit for bit, _ in _header(Frame(can_id, b"", extended, remote))[1 : 1 + n])


def _dynamic_stuff(
    bits: Sequence[tuple[int, str]], stuff_after_last: bool
) -> tuple[list[tuple[int, str]], int]:
    out: list[tuple[int, str]] = []
    last, run, count = -1, 0, 0
    for i, (bit, name) in enumerate(bits):
        out.append((bit, name))
        if bit == last:
            run += 1
        else:
            last, run = bit, 1
        if run == 5 and (stuff_after_last or i < len(bits) - 1):
            last, run = 1 - bit, 1
            out.append((last, "stuff"))
            count += 1
    return out, count


_TAIL = (
    [(RECESSIVE, "CRC delimiter"), (DOMINANT, "ACK slot"), (RECESSIVE, "ACK delimiter")]
    + [(RECESSIVE, "EOF")] * EOF_BITS
    + [(RECESSIVE, "intermission")] * INTERMISSION_BITS
)


def _wire(seq: list[tuple[int, str]], brs: bool, crc_value: int, width: int, n: int) -> WireFrame:
    names = tuple(name for _, name in seq)
    fast = (False,) * len(seq)
    if brs:  # ESI .. CRC delimiter at the data rate
        first, last = names.index("ESI"), names.index("CRC delimiter")
        fast = tuple(first <= i <= last for i in range(len(seq)))
    bits = tuple(b for b, _ in seq)
    return WireFrame(bits, names, fast, crc_value, width, n, names.count("fixed stuff"))


@lru_cache(maxsize=4096)
def encode(frame: Frame) -> WireFrame:
    """The exact bits of ``frame`` on the wire (cached: periodic traffic repeats itself)."""
    header = _header(frame)
    if not frame.fd:
        crc15 = crc((b for b, _ in header), CRC15_POLY, 15)
        body, stuffed = _dynamic_stuff(header + [(b, "CRC") for b in _id_bits(crc15, 15)], True)
        return _wire(body + _TAIL, False, crc15, 15, stuffed)
    body, stuffed = _dynamic_stuff(header, False)
    count_bits = _id_bits(_GRAY[stuffed % 8], 3)
    count_bits.append(sum(count_bits) % 2)  # even parity over the Gray code and itself
    width, poly = (17, CRC17_POLY) if len(frame.data) <= 16 else (21, CRC21_POLY)
    crc_value = crc([b for b, _ in body] + count_bits, poly, width, 1 << (width - 1))
    field: list[tuple[int, str]] = []

    def fixed_stuff() -> None:  # the complement of the bit before it
        field.append((1 - (field[-1][0] if field else body[-1][0]), "fixed stuff"))

    fixed_stuff()
    field += [(bit, "stuff count" if i < 3 else "stuff parity") for i, bit in enumerate(count_bits)]
    fixed_stuff()
    for i, bit in enumerate(_id_bits(crc_value, width)):
        field.append((bit, "CRC"))
        if i % 4 == 3:
            fixed_stuff()
    return _wire(body + field + _TAIL, frame.brs, crc_value, width, stuffed)


@lru_cache(maxsize=4096)  # frames of a bus take a few lengths, and the timed wire asks often
def _timing(nominal_bits: int, data_bits: int, rates: Bitrates) -> FrameTiming:
    return bits_timing(nominal_bits, data_bits, rates)


def bits_timing(nominal_bits: int, data_bits: int, rates: Bitrates) -> FrameTiming:
    """The timing of a frame of ``nominal_bits`` + ``data_bits`` (intermission included)."""
    nominal_ns = nominal_bits * rates.nominal_bit_ns
    data_ns = data_bits * rates.data_bit_ns
    total = nominal_ns + data_ns
    return FrameTiming(total - INTERMISSION_BITS * rates.nominal_bit_ns, total, nominal_ns, data_ns)


def timing(frame: Frame, rates: Bitrates) -> FrameTiming:
    """Exact timing of ``frame`` at ``rates``, from its actual stuff bits (``exact_bits``,
    cached: a paced bus sees the same traffic frames again and again; the rig's own frames
    miss, 0.5 µs each)."""
    return _timing(*cached_exact_bits(frame), rates)


def _stuff_step(state: int, bit: int) -> tuple[int, bool]:
    """One bit through ``_dynamic_stuff``'s rule. ``state`` = last bit on the wire * 4 + the
    length of its run - 1 (runs of 1..4: a 5th equal bit gets its stuff bit at once, and the
    stuff bit starts a run of its own). The new state, and whether a stuff bit follows."""
    last, run = state >> 2, (state & 3) + 1
    run = run + 1 if bit == last else 1
    if run == 5:
        return (1 - bit) << 2, True
    return bit << 2 | (run - 1), False


def _stuff_bits(state: int, value: int, n_bits: int) -> tuple[int, int, bool]:
    """The ``n_bits`` low bits of ``value``, MSB first, from ``state``: the state after, the
    stuff bits inserted, whether the last bit got one."""
    count, stuffed = 0, False
    for i in range(n_bits - 1, -1, -1):
        state, stuffed = _stuff_step(state, (value >> i) & 1)
        count += stuffed
    return state, count, stuffed


#: ``_stuff_bits`` of every byte from every state, at ``state << 8 | byte``: the data field
#: goes through the stuffing rule a byte per step (a 32-byte frame in ~3 µs, not ~15).
_STUFF_BYTE = tuple(_stuff_bits(s, b, 8) for s in range(8) for b in range(256))
#: ... and of every 7-bit value, at ``state << 7 | value``: a CRC-15 is 8 + 7 bits.
_STUFF_7 = tuple(_stuff_bits(s, b, 7) for s in range(8) for b in range(128))
#: CRC-15 of one byte from a zero register: byte-wise CRC, ``reg << 8 ^ T[reg >> 7 ^ byte]``
#: (the usual table-driven form of ``crc``, equal to it bit for bit; tests/test_wire.py).
_CRC15_BYTE = tuple(crc(_id_bits(b, 8), CRC15_POLY, 15) for b in range(256))
_CRC15_MASK = (1 << 15) - 1


def crc15_bytes(data: bytes, init: int = 0) -> int:
    """``crc(bits of data, CRC15_POLY, 15, init)`` a byte per step."""
    reg = init
    for byte in data:
        reg = (reg << 8 & _CRC15_MASK) ^ _CRC15_BYTE[(reg >> 7 ^ byte) & 0xFF]
    return reg


@dataclass(frozen=True, slots=True)
class _Head:
    """SOF .. DLC of a frame (everything before the data), as ``exact_bits`` needs it."""

    n_bits: int
    state: int  # stuffing state after the last DLC bit
    stuff: int  # dynamic stuff bits inserted up to here (one after the last DLC bit included)
    stuffed: bool  # the last DLC bit got a stuff bit
    stuff_before_esi: int  # of them, those up to and right after BRS (FD)
    crc15: int  # the CRC-15 register after these bits (classic)


@lru_cache(maxsize=4096)
def _head(
    can_id: int, extended: bool, remote: bool, fd: bool, brs: bool, esi: bool, dlc: int
) -> _Head:
    """``_header``'s bits before the data, counted once per ID and flags (cached)."""
    rtr = "1" if remote else "0"
    if extended:
        text = f"0{can_id >> 18:011b}11{can_id & 0x3FFFF:018b}{rtr}" + ("" if fd else "00")
    else:
        text = f"0{can_id:011b}{rtr}0" + ("" if fd else "0")
    if fd:
        text += f"10{int(brs)}{int(esi)}"
    text += f"{dlc:04b}"
    at_esi = 36 if extended else 17  # ESI's index: SOF, ID (+ SRR, IDE, ID), RRS..BRS
    state, before, _ = _stuff_bits(0, int(text[1:at_esi], 2), at_esi - 1)  # from SOF's state
    state, after, stuffed = _stuff_bits(state, int(text[at_esi:], 2), len(text) - at_esi)
    crc15 = crc((int(b) for b in text), CRC15_POLY, 15)
    return _Head(len(text), state, before + after, stuffed, before, crc15)


#: Nominal-rate bits after the CRC delimiter: ACK slot, ACK delimiter, EOF, intermission.
_TAIL_BITS = 2 + EOF_BITS + INTERMISSION_BITS


def exact_bits(frame: Frame) -> tuple[int, int]:
    """(nominal, data) bits of ``frame`` as ``encode`` lays them out, counted without building
    the sequence (the timed bus asks this of every frame; tests/test_wire.py checks it equals
    ``encode``'s lengths): the part before the data once per ID (``_head``), the data a byte
    per step. A CAN FD frame's length needs no CRC: the CRC field is fixed."""
    dlc = frame.dlc
    if dlc is None:  # ``dlc_code``, inlined: this runs for every frame of a timed run
        dlc = _FD_DLC[len(frame.data)] if frame.fd else len(frame.data)
    head = _head(frame.can_id, frame.extended, frame.remote, frame.fd, frame.brs, frame.esi, dlc)
    state, stuff, stuffed, table = head.state, head.stuff, head.stuffed, _STUFF_BYTE
    for byte in frame.data:
        state, n, stuffed = table[state << 8 | byte]
        stuff += n
    n_bits = head.n_bits + 8 * len(frame.data)
    if not frame.fd:
        crc = crc15_bytes(frame.data, head.crc15)
        state, n, _ = table[state << 8 | crc >> 7]
        stuff += n + _STUFF_7[state << 7 | (crc & 0x7F)][1]
        return n_bits + 15 + stuff + 1 + _TAIL_BITS, 0
    stuff -= stuffed  # FD: no dynamic stuff bit after the last data bit (a fixed one instead)
    crc_field = 27 if len(frame.data) <= 16 else 32
    if not frame.brs:
        return n_bits + stuff + crc_field + 1 + _TAIL_BITS, 0
    # ESI .. CRC delimiter run at the data rate; stuff bits inserted before ESI do not
    esi = 36 if frame.extended else 17
    nominal = esi + head.stuff_before_esi + _TAIL_BITS
    return nominal, n_bits - esi + stuff - head.stuff_before_esi + crc_field + 1


#: ``exact_bits`` behind a cache, for frames that come again (traffic, a paced bus). Not for
#: the rig's own frames: their counters and CRCs make every one new, and a miss costs 0.5 µs
#: more than the count itself (hashing the frame, the LRU's bookkeeping).
cached_exact_bits = lru_cache(maxsize=4096)(exact_bits)


def worst_case_bits(frame: Frame) -> tuple[int, int]:
    """``frame_bits`` for ``frame``: the longest any frame of its format and length can be."""
    n = 0 if frame.remote else len(frame.data)
    return frame_bits(n, frame.fd, frame.brs, frame.extended)


def worst_case_timing(frame: Frame, rates: Bitrates) -> FrameTiming:
    """Timing of ``frame`` as if it had the worst-case stuff bits (what ``rig busload`` and the
    schedulability analysis assume)."""
    return _timing(*worst_case_bits(frame), rates)
