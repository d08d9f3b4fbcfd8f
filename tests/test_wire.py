"""rig.bus.wire: frames bit by bit against hand derivations from ISO 11898-1:2015, CRCs against
the CRC catalogue and polynomial division, and the worst case against ``rig busload``.

The oracles here are independent of the code under test: hand-written bit strings, published
check values, a CRC by long division over GF(2) instead of a shift register, and a destuffer.
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import pytest
from crccheck.crc import Crc15Can, Crc17CanFd, Crc21CanFd

from rig.bus import load as busload
from rig.bus import wire
from rig.bus.wire import (
    CRC15_POLY,
    CRC17_POLY,
    CRC21_POLY,
    FD_SIZES,
    Bitrates,
    Frame,
    arbitration_field,
    crc,
    encode,
    timing,
    worst_case_bits,
)


def bits_of(text: str) -> list[int]:
    """'0110 1' -> [0, 1, 1, 0, 1] (spaces are for the reader)."""
    return [int(c) for c in text if c in "01"]


def byte_bits(data: bytes) -> list[int]:
    return [(b >> i) & 1 for b in data for i in range(7, -1, -1)]


def gf2_crc(bits: Sequence[int], width: int, poly: int, init: int = 0) -> int:
    """CRC as a remainder: (init * x^L + M(x) * x^width) mod G(x), by long division over GF(2).

    This is what the bitwise register computes, derived the other way round: every register
    step is r <- (r * x + b * x^width) mod G, so after L bits r = init * x^L + M * x^width."""
    generator = (1 << width) | poly
    message = 0
    for bit in bits:
        message = (message << 1) | bit
    value = (init << len(bits)) ^ (message << width)
    while value.bit_length() > width:
        value ^= generator << (value.bit_length() - 1 - width)
    return value


def destuff(bits: Sequence[int]) -> list[int]:
    """Remove the complement bit after every 5 equal bits (the receiver's rule)."""
    out: list[int] = []
    last, run, skip = -1, 0, False
    for bit in bits:
        if skip:
            assert bit != last, "a stuff bit must be the complement of the run"
            last, run, skip = bit, 1, False
            continue
        out.append(bit)
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            skip = True
    return out


# --- CRCs -------------------------------------------------------------------------------------

CHECK = byte_bits(b"123456789")


def test_crc_check_values_of_the_crc_catalogue() -> None:
    # reveng catalogue: CRC-15/CAN check 0x059E, CRC-17/CAN-FD 0x04F03, CRC-21/CAN-FD 0x0ED841
    assert crc(CHECK, CRC15_POLY, 15) == 0x059E
    assert crc(CHECK, CRC17_POLY, 17) == 0x04F03
    assert crc(CHECK, CRC21_POLY, 21) == 0x0ED841


def test_crc_against_crccheck_and_long_division() -> None:
    rng = random.Random(14)
    for _ in range(50):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 70)))
        bits = byte_bits(data)
        assert crc(bits, CRC15_POLY, 15) == Crc15Can.calc(data)
        assert crc(bits, CRC17_POLY, 17) == Crc17CanFd.calc(data)
        assert crc(bits, CRC21_POLY, 21) == Crc21CanFd.calc(data)
        # any bit length, and the ISO FD register start (1 followed by zeros)
        odd = bits[: rng.randrange(1, len(bits) + 1)]
        assert crc(odd, CRC17_POLY, 17, 1 << 16) == gf2_crc(odd, 17, CRC17_POLY, 1 << 16)
        assert crc(odd, CRC21_POLY, 21, 1 << 20) == gf2_crc(odd, 21, CRC21_POLY, 1 << 20)
        assert crc(odd, CRC15_POLY, 15) == gf2_crc(odd, 15, CRC15_POLY)
        # the byte-wise CRC-15 the timed wire counts classic frames with, from any register
        init = rng.randrange(1 << 15)
        assert wire.crc15_bytes(data, init) == gf2_crc(bits, 15, CRC15_POLY, init)


# --- frames worked out by hand ----------------------------------------------------------------

TAIL = "1 0 1 1111111 111"  # CRC delimiter, ACK slot (acknowledged), ACK delimiter, EOF, IFS


def test_classic_id_0_dlc_0_by_hand() -> None:
    # Unstuffed SOF..DLC: SOF 0, ID 00000000000, RTR 0, IDE 0, r0 0, DLC 0000 = 19 zeros.
    # CRC-15 of 19 zeros from a zero register is 0 (no feedback ever): 15 more zeros, 34 in all.
    # Stuffing puts a 1 after every 5th zero; a stuff bit starts a new run, so the next run of
    # zeros needs 5 again: 00000 1 00000 1 00000 1 00000 1 00000 1 00000 1 0000 (6 stuff bits,
    # the last 4 zeros make no run of 5). Then the 13-bit tail: 34 + 6 + 13 = 53 bits.
    # Worst case 55 + 10 * 0 = 55 bits: exact stuffing is 2 bits shorter.
    expected = "00000 1 00000 1 00000 1 00000 1 00000 1 00000 1 0000" + TAIL
    w = encode(Frame(0x000))
    assert list(w.bits) == bits_of(expected)
    assert (len(w.bits), w.dynamic_stuff, w.crc) == (53, 6, 0)
    assert (w.nominal_bits, w.data_bits) == (53, 0)
    assert worst_case_bits(Frame(0x000)) == (55, 0)


def test_classic_remote_0x7ff_by_hand() -> None:
    # SOF 0, ID 11111111111, RTR 1 (remote), IDE 0, r0 0, DLC 0000, no data field.
    # Stuffing: 0 | 11111 -> stuff 0 | 11111 -> stuff 0 | 1 (last ID bit) 1 (RTR) | 0 (IDE) 0 (r0)
    # 000 (DLC3..1) -> five zeros, stuff 1 | 0 (DLC0) | then the 15 CRC bits.
    header = bits_of("0 11111111111 1 0 0 0000")
    c = gf2_crc(header, 15, CRC15_POLY)
    crc_bits = "".join(str((c >> i) & 1) for i in range(14, -1, -1))
    assert crc_bits == "101010011101010"  # no run of 5 in it and none across its start
    expected = "0 11111 0 11111 0 1 1 0 0 000 1 0" + crc_bits + TAIL
    w = encode(Frame(0x7FF, remote=True))
    assert list(w.bits) == bits_of(expected)
    assert w.dynamic_stuff == 3 and len(w.bits) == 47 + 3


def test_fd_id_0_dlc_0_brs_by_hand() -> None:
    # Unstuffed: SOF 0, ID 0 x 11, RRS 0, IDE 0 (14 zeros), FDF 1, res 0, BRS 1, ESI 0, DLC 0000.
    # Dynamic stuffing: 00000 1 00000 1 0000 | FDF 1 | res 0 | BRS 1 | ESI 0, DLC 0000: these
    # five zeros end on the last bit of the dynamic region (no data), where ISO 11898-1:2015
    # inserts no dynamic stuff bit: the fixed stuff bit that opens the CRC field takes its place.
    # 2 dynamic stuff bits: stuff count 2 -> Gray 011, even parity 0 -> 0110.
    # CRC field: FSB 1 (complement of the last DLC bit), 0110, FSB 1 (complement of the
    # parity), CRC-17 bits c16..c0 with a FSB after every 4th (after c13, c9, c5, c1).
    # The CRC-17 covers the 24 stuffed bits SOF..DLC and the stuff count, register init 1 << 16.
    dynamic = "00000 1 00000 1 0000 1 0 1 0 0000"
    c = gf2_crc(bits_of(dynamic) + bits_of("0110"), 17, CRC17_POLY, 1 << 16)
    crc_bits = [(c >> i) & 1 for i in range(16, -1, -1)]
    field = [1, *bits_of("0110"), 1]
    for i, bit in enumerate(crc_bits):
        field.append(bit)
        if i % 4 == 3:
            field.append(1 - bit)
    expected = bits_of(dynamic) + field + bits_of(TAIL)
    frame = Frame(0x000, fd=True, brs=True)
    w = encode(frame)
    assert list(w.bits) == expected
    assert (w.dynamic_stuff, w.fixed_stuff, w.crc, w.crc_width) == (2, 6, c, 17)
    # Nominal: SOF..BRS 17 + 2 stuff = 19, ACK slot + delimiter + EOF 7 + IFS 3 = 12 -> 31.
    # Data rate: ESI + DLC 5, stuff count field 5, CRC 17 + 4 fixed = 21, CRC delimiter 1 -> 33.
    assert (w.nominal_bits, w.data_bits) == (31, 33)
    assert worst_case_bits(frame) == (33, 34)
    t = timing(frame, Bitrates(500_000, 2_000_000))
    assert (t.nominal_ns, t.data_ns) == (31 * 2000, 33 * 500)
    assert t.total_ns == 78_500 and t.eof_ns == 78_500 - 3 * 2000


def test_fd_run_ending_on_the_last_data_bit_gets_only_the_fixed_stuff_bit() -> None:
    # ID 0x000, no BRS, 1 byte 0xE0: SOF + ID + RRS + IDE are 14 zeros (stuffed as above:
    # 00000 1 00000 1 0000), FDF 1, then res 0, BRS 0, ESI 0, DLC3 0, DLC2 0: five zeros, stuff
    # 1; DLC1 0, DLC0 1, data 111 (four ones), data 00000: five zeros ending on the last data
    # bit, so no dynamic stuff bit, only the fixed one (1). 3 dynamic stuff bits: Gray 010,
    # parity 1 -> 0101, then the fixed stuff bit 0 (complement of the parity 1).
    frame = Frame(0x000, data=b"\xe0", fd=True)
    dynamic = bits_of("00000 1 00000 1 0000 1 00000 1 0 1 111 00000")
    c = gf2_crc(dynamic + bits_of("0101"), 17, CRC17_POLY, 1 << 16)
    w = encode(frame)
    assert list(w.bits[: len(dynamic)]) == dynamic
    assert w.dynamic_stuff == 3 and w.crc == c
    assert list(w.bits[len(dynamic) : len(dynamic) + 6]) == bits_of("1 0101 0")
    assert w.fields[len(dynamic)] == "fixed stuff"
    assert w.data_bits == 0  # no BRS: every bit at the nominal rate


def test_classic_stuff_bit_after_the_last_crc_bit() -> None:
    # Classic stuffing covers the CRC sequence to its last bit, so when the last CRC bit
    # completes a run of 5 equal bits a stuff bit follows before the CRC delimiter; otherwise
    # the run there is shorter than 5. Checked on the output over all 2048 base IDs.
    after = 0
    for can_id in range(0x800):
        w = encode(Frame(can_id))
        i = w.fields.index("CRC delimiter")
        if w.fields[i - 1] == "stuff":
            assert len(set(w.bits[i - 6 : i - 1])) == 1 and w.bits[i - 1] != w.bits[i - 2]
            after += 1
            continue
        assert w.fields[i - 1] == "CRC"
        run = 1  # equal bits ending at the last CRC bit (a stuff bit may start the run)
        while w.bits[i - 1 - run] == w.bits[i - 1]:
            run += 1
        assert run < 5
    assert after > 10  # about 2048 / 32 expected


# --- every format and DLC: structure, stuffing and CRC from independent rules -----------------


def random_frames(rng: random.Random, count: int) -> list[Frame]:
    frames = []
    for _ in range(count):
        extended = rng.random() < 0.5
        can_id = rng.randrange(1 << (29 if extended else 11))
        kind = rng.randrange(4)
        fill = rng.choice(["random", "zeros", "ones", "alternate"])

        def payload(n: int, fill: str = fill) -> bytes:
            if fill == "zeros":
                return bytes(n)
            if fill == "ones":
                return b"\xff" * n
            if fill == "alternate":
                return b"\x0f" * n
            return bytes(rng.randrange(256) for _ in range(n))

        if kind == 0:  # classic remote, any DLC 0..15
            frames.append(Frame(can_id, extended=extended, remote=True, dlc=rng.randrange(16)))
        elif kind == 1:  # classic data, DLC 0..15
            dlc = rng.randrange(16)
            frames.append(Frame(can_id, payload(min(dlc, 8)), extended=extended, dlc=dlc))
        else:
            size = rng.choice(FD_SIZES)
            esi = rng.random() < 0.2
            frames.append(
                Frame(can_id, payload(size), extended=extended, fd=True, brs=kind == 3, esi=esi)
            )
    return frames


FIELDS_CLASSIC_STD = ["SOF", *["ID"] * 11, "RTR", "IDE", "r0", *["DLC"] * 4]
FIELDS_CLASSIC_EXT = ["SOF", *["ID"] * 11, "SRR", "IDE", *["ID"] * 18, "RTR", "r1", "r0"]
FIELDS_CLASSIC_EXT += ["DLC"] * 4
FIELDS_FD_STD = ["SOF", *["ID"] * 11, "RRS", "IDE", "FDF", "res", "BRS", "ESI", *["DLC"] * 4]
FIELDS_FD_EXT = ["SOF", *["ID"] * 11, "SRR", "IDE", *["ID"] * 18, "RRS", "FDF", "res", "BRS"]
FIELDS_FD_EXT += ["ESI", *["DLC"] * 4]
TAIL_FIELDS = ["CRC delimiter", "ACK slot", "ACK delimiter", *["EOF"] * 7, *["intermission"] * 3]


def expected_header(f: Frame) -> list[int]:
    """SOF..data written from the field list of ISO 11898-1:2015 (Figures 15-18)."""
    base, ext = (f.can_id >> 18, f.can_id & 0x3FFFF) if f.extended else (f.can_id, 0)
    ids = [(base >> i) & 1 for i in range(10, -1, -1)]
    ids_ext = [(ext >> i) & 1 for i in range(17, -1, -1)]
    dlc = f.dlc_code
    dlc_bits = [(dlc >> i) & 1 for i in range(3, -1, -1)]
    rtr = int(f.remote)
    if not f.fd:
        arb = ids + ([1, 1] + ids_ext + [rtr, 0, 0] if f.extended else [rtr, 0, 0])
        return [0, *arb, *dlc_bits, *byte_bits(f.data)]
    arb = ids + ([1, 1] + ids_ext + [0] if f.extended else [0, 0])
    return [0, *arb, 1, 0, int(f.brs), int(f.esi), *dlc_bits, *byte_bits(f.data)]


def test_every_format_and_dlc_against_the_standard_rules() -> None:
    rng = random.Random(2015)
    frames = random_frames(rng, 600)
    frames += [Frame(0, bytes(n), fd=True, brs=True) for n in FD_SIZES]
    frames += [Frame(0x1FFFFFFF, b"\xff" * n, extended=True, fd=True) for n in FD_SIZES]
    for f in frames:
        w = encode(f)
        header = expected_header(f)
        names = [n for n in w.fields if n not in ("stuff", "fixed stuff")]
        fields = {
            (False, False): FIELDS_CLASSIC_STD,
            (False, True): FIELDS_CLASSIC_EXT,
            (True, False): FIELDS_FD_STD,
            (True, True): FIELDS_FD_EXT,
        }[(f.fd, f.extended)]
        n_data = 0 if f.remote else len(f.data)
        assert names[: len(fields)] == fields
        assert names[len(fields) : len(fields) + 8 * n_data] == ["data"] * (8 * n_data)
        assert names[-13:] == TAIL_FIELDS
        assert list(w.bits[-13:]) == bits_of(TAIL)
        if not f.fd:
            # stuffed region SOF..last CRC bit (and the stuff bit that may follow it)
            end = w.fields.index("CRC delimiter")
            plain = destuff(w.bits[:end])
            assert plain[: len(header)] == header
            assert plain[len(header) :] == [
                (gf2_crc(header, 15, CRC15_POLY) >> i) & 1 for i in range(14, -1, -1)
            ]
            assert w.dynamic_stuff == end - len(plain) and w.fixed_stuff == 0
            assert not any(w.fast)
            continue
        # FD: dynamic region SOF..last data bit, then the fixed-stuffed CRC field
        end = w.fields.index("fixed stuff")
        region = w.bits[:end]
        assert destuff(region) == header
        stuffed = end - len(header)
        assert w.dynamic_stuff == stuffed
        gray = [0b000, 0b001, 0b011, 0b010, 0b110, 0b111, 0b101, 0b100][stuffed % 8]
        count = [(gray >> 2) & 1, (gray >> 1) & 1, gray & 1]
        count.append(sum(count) % 2)
        width, poly = (17, CRC17_POLY) if len(f.data) <= 16 else (21, CRC21_POLY)
        c = gf2_crc(list(region) + count, width, poly, 1 << (width - 1))
        crc_field = w.bits[end : w.fields.index("CRC delimiter")]
        # fixed stuff bits at 0, 5, and after every 4th CRC bit, each the previous bit inverted
        expected = [1 - region[-1], *count, 1 - count[-1]]
        for i in range(width):
            expected.append((c >> (width - 1 - i)) & 1)
            if i % 4 == 3:
                expected.append(1 - expected[-1])
        assert list(crc_field) == expected
        assert w.fixed_stuff == (6 if width == 17 else 7)
        # with BRS exactly ESI..CRC delimiter run at the data rate
        fast = [i for i, x in enumerate(w.fast) if x]
        if f.brs:
            assert fast[0] == w.fields.index("ESI")
            assert fast[-1] == w.fields.index("CRC delimiter")
            assert len(fast) == fast[-1] - fast[0] + 1
        else:
            assert not fast


def test_no_six_equal_bits_inside_the_stuffed_region() -> None:
    # The receiver's stuff rule: six equal bits SOF..CRC are a stuff error (ISO 11898-1 §10.9.6).
    for f in random_frames(random.Random(6), 400):
        w = encode(f)
        end = w.fields.index("CRC delimiter")
        text = "".join(map(str, w.bits[:end]))
        assert "000000" not in text and "111111" not in text


# --- worst case: the one formula of rig busload -----------------------------------------------


def test_busload_uses_the_wire_formula() -> None:
    # one formula in one place: rig.bus.load re-exports rig.bus.wire's functions
    assert busload.frame_bits is wire.frame_bits
    assert busload.frame_time_s is wire.frame_time_s
    assert busload.wire_length is wire.wire_length
    # and the hand formulas of docs/dbc.md: 55 + 10n (11-bit), 80 + 10n (29-bit), FD 32 bytes
    for n in range(9):
        assert worst_case_bits(Frame(1, bytes(n))) == (55 + 10 * n, 0)
        assert worst_case_bits(Frame(1, bytes(n), extended=True)) == (80 + 10 * n, 0)
    assert worst_case_bits(Frame(1, bytes(32), fd=True, brs=True)) == (33, 359)
    assert worst_case_bits(Frame(1, remote=True, dlc=8)) == (55, 0)  # no data on the wire


def test_exact_length_never_exceeds_the_worst_case_in_either_phase() -> None:
    rng = random.Random(11898)
    frames = random_frames(rng, 800)
    # the stuffing-heavy corner: all-zero and all-one payloads with all-zero / all-one IDs
    for n in FD_SIZES:
        for fill in (0x00, 0xFF):
            for ext in (False, True):
                can_id = 0 if fill == 0 else (0x1FFFFFFF if ext else 0x7FF)
                frames.append(Frame(can_id, bytes([fill]) * n, extended=ext, fd=True, brs=True))
                if n <= 8:
                    frames.append(Frame(can_id, bytes([fill]) * n, extended=ext))
    for f in frames:
        w = encode(f)
        nominal, data = worst_case_bits(f)
        assert w.nominal_bits <= nominal and w.data_bits <= data, f
        # and never below the unstuffed length (hand count of the fields, no stuff bits)
        n = 0 if f.remote else len(f.data)
        if f.fd:
            crc_field = 4 + (17 if n <= 16 else 21)
            plain = (41 if f.extended else 22) + 8 * n + crc_field + 13
        else:
            plain = (67 if f.extended else 47) + 8 * n
        assert len(w.bits) - w.dynamic_stuff - w.fixed_stuff == plain


# --- arbitration field, frame checks, bit rates -----------------------------------------------


def test_arbitration_field_bits() -> None:
    # 0x123 = 001 0010 0011; data frame: RTR 0, IDE 0
    assert arbitration_field(Frame(0x123)) == tuple(bits_of("00100100011 0 0"))
    assert arbitration_field(Frame(0x123, remote=True)) == tuple(bits_of("00100100011 1 0"))
    assert arbitration_field(Frame(0x123, b"\x00" * 12, fd=True)) == tuple(
        bits_of("00100100011 0 0")
    )
    # 0x123 << 18 | 0x2A: base 0x123, SRR 1, IDE 1, extension 0x0002A, RTR 0
    ext = Frame(0x123 << 18 | 0x2A, extended=True)
    assert arbitration_field(ext) == tuple(bits_of("00100100011 1 1 00 0000 0000 0010 1010 0"))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"can_id": 0x800},
        {"can_id": 0x20000000, "extended": True},
        {"can_id": 1, "fd": True, "remote": True},
        {"can_id": 1, "data": bytes(9)},
        {"can_id": 1, "data": bytes(9), "fd": True},
        {"can_id": 1, "brs": True},
        {"can_id": 1, "remote": True, "data": b"\x00"},
        {"can_id": 1, "data": bytes(8), "dlc": 7},
        {"can_id": 1, "data": bytes(12), "fd": True, "dlc": 8},
    ],
)
def test_invalid_frames_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        Frame(**kwargs)  # type: ignore[arg-type]


def test_classic_dlc_above_8_carries_8_bytes() -> None:
    a, b = encode(Frame(5, bytes(8))), encode(Frame(5, bytes(8), dlc=15))
    assert len(a.bits) - a.dynamic_stuff == len(b.bits) - b.dynamic_stuff  # same fields
    assert Frame(5, bytes(8), dlc=15).dlc_code == 15


def test_bit_rates_must_give_whole_nanoseconds() -> None:
    assert Bitrates(125_000, 8_000_000).nominal_bit_ns == 8000
    assert Bitrates(125_000, 8_000_000).data_bit_ns == 125
    with pytest.raises(ValueError):
        Bitrates(33_333, 2_000_000)
    with pytest.raises(ValueError):
        Bitrates(500_000, 0)
