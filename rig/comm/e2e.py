"""End-to-end protection of CAN frames in the manner of AUTOSAR E2E Profile 11.

Why profile 11: it is the AUTOSAR profile made for CAN and CAN FD signals. It costs one CRC
byte and one nibble per frame, a CRC-8 (SAE J1850 polynomial 0x1D: primitive, order 255, so
every 1- and 2-bit error is caught in codewords up to 255 bits, and every burst up to 8 bits;
weight-3 multiples start at 22 bits, so the Hamming distance is 3, not 4) and a 4-bit alive
counter 0..14. The
16-bit Data ID is not sent: it is folded into the CRC, so a frame from another sender (or a
stale ID mapping) fails the CRC instead of being accepted as the wrong signal (masquerading).
A pure-Python table CRC over 33 bytes costs well under a microsecond, cheap enough for 1 kHz.

The CRC conventions, exactly (profile 11 "DATAID BOTH" mode, which is also profile 1's):
AUTOSAR computes ``Crc_CalculateCRC8(DataID low byte, 1, 0xFF, FALSE)``, chains the high byte
and the payload with ``IsFirstCall = FALSE``, then XORs the result with 0xFF. Since a
``FALSE`` first call starts from ``StartValue ^ 0xFF = 0x00`` and the final XOR undoes the
library's output XOR, the effective CRC is poly 0x1D, **init 0x00, xorout 0x00**, not
reflected (the "CRC-8/GSM-A" parameter set), over ``[DataID & 0xFF, DataID >> 8,
payload without the CRC byte]``. The plain SAE J1850 CRC (init 0xFF, xorout 0xFF, check value
0x4B for b"123456789") is what ``crc8_sae_j1850(data)`` computes with its default arguments.

Receiver counter check (profile 11 semantics, ``delta = (received - last) mod 15``):
``delta == 1`` OK; ``delta == 0`` REPEATED; ``2 <= delta <= MaxDeltaCounter`` LOST (frames were
lost, the data is accepted and the loss counted); anything else WRONG_SEQUENCE (a jump beyond
the allowed gap, or a step backwards). The first frame after start (or ``reset()``) is accepted.
The remembered counter follows every frame with a good CRC, so the check resynchronises on the
next frame after a WRONG_SEQUENCE; a CRC error leaves it alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

import numpy as np
import numpy.typing as npt

from rig.jit import jit

#: SAE J1850 generator polynomial x^8 + x^4 + x^3 + x^2 + 1 (normal form).
POLY = 0x1D
#: The alive counter runs 0..14; 15 is not a valid counter value in profile 11.
COUNTER_MODULUS = 15
#: Profile 11's default MaxDeltaCounter when the DBC does not set E2E_MaxDeltaCounter.
DEFAULT_MAX_DELTA_COUNTER = 2


def _make_table(poly: int) -> tuple[int, ...]:
    """CRC of every single byte from a zero register: one table lookup replaces 8 shifts."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE: tuple[int, ...] = _make_table(POLY)
#: The same table as an array, for the compiled ``p11_crc_kernel``.
CRC8_ARRAY: npt.NDArray[np.int64] = np.array(CRC8_TABLE, dtype=np.int64)


def data_id_state(data_id: int) -> int:
    """The CRC register after the Data ID's two bytes (low, high): constant per frame."""
    t = CRC8_TABLE
    return t[t[data_id & 0xFF] ^ (data_id >> 8 & 0xFF)]


@jit
def p11_crc_kernel(
    table: npt.NDArray[np.int64], state: int, data: npt.NDArray[np.uint8], crc_byte: int
) -> int:
    """``p11_crc`` compiled: from the Data ID ``state``, every byte of ``data`` but crc_byte."""
    crc = state
    for j in range(data.shape[0]):
        if j != crc_byte:
            crc = table[crc ^ data[j]]
    return crc


def crc8_sae_j1850(data: bytes | Sequence[int], init: int = 0xFF, xorout: int = 0xFF) -> int:
    """CRC-8 with the SAE J1850 polynomial; the defaults are the SAE J1850 init/xorout (0xFF)."""
    table = CRC8_TABLE
    crc = init
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ xorout


def p11_crc(data_id: int, payload: bytes, crc_byte: int = 0) -> int:
    """Profile 11 CRC of a frame: Data ID (low, high), then every byte except the CRC byte."""
    table = CRC8_TABLE
    crc = table[table[data_id & 0xFF] ^ (data_id >> 8 & 0xFF)]
    for i, byte in enumerate(payload):
        if i != crc_byte:
            crc = table[crc ^ byte]
    return crc


class E2EStatus(Enum):
    """Outcome of receiving one frame (shared by the E2E check and the codec)."""

    OK = "ok"
    CRC_ERROR = "crc_error"
    REPEATED = "repeated"
    LOST = "lost"
    WRONG_SEQUENCE = "wrong_sequence"
    WRONG_LENGTH = "wrong_length"
    UNKNOWN_ID = "unknown_id"

    # Members are singletons compared by identity, so the identity hash is theirs too. Enum's
    # own __hash__ is a Python call (hash of the name), and the codec's stats and the ECU's
    # counters key dicts by status for every frame received.
    __hash__ = object.__hash__

    @property
    def accepted(self) -> bool:
        """Whether the data may be used: OK, or LOST (fresh data after a counted gap)."""
        return self is E2EStatus.OK or self is E2EStatus.LOST


class Protector:
    """Sender side: the alive counter that goes into the next frame (0..14, wrapping)."""

    __slots__ = ("counter",)

    def __init__(self, start: int = 0) -> None:
        self.counter = start % COUNTER_MODULUS

    def next_counter(self) -> int:
        """The counter for this frame; advances for the next one."""
        counter = self.counter
        self.counter = (counter + 1) % COUNTER_MODULUS
        return counter


class CounterCheck:
    """Receiver side: classify each frame's alive counter against the last one seen."""

    __slots__ = ("last", "max_delta")

    def __init__(self, max_delta: int = DEFAULT_MAX_DELTA_COUNTER) -> None:
        if not 1 <= max_delta < COUNTER_MODULUS:
            raise ValueError(f"MaxDeltaCounter must be 1..{COUNTER_MODULUS - 1}, got {max_delta}")
        self.max_delta = max_delta
        self.last: int | None = None

    def reset(self) -> None:
        """Forget the last counter: the next frame is accepted whatever its counter."""
        self.last = None

    def check(self, counter: int) -> E2EStatus:
        """Status of a frame whose CRC is good; remembers its counter."""
        if not 0 <= counter < COUNTER_MODULUS:
            return E2EStatus.WRONG_SEQUENCE  # 15 is never sent: do not resync on it
        last = self.last
        self.last = counter
        if last is None:
            return E2EStatus.OK
        delta = (counter - last) % COUNTER_MODULUS
        if delta == 1:
            return E2EStatus.OK
        if delta == 0:
            return E2EStatus.REPEATED
        if delta <= self.max_delta:
            return E2EStatus.LOST
        return E2EStatus.WRONG_SEQUENCE
