"""candump's filter syntax, applied in user space with the kernel's CAN_RAW semantics.

The same argument must select the same frames on a rigbus as candump's on vcan0, so the
parsing follows can-utils 2020.11.0 ``candump.c`` and the matching follows Linux's
``af_can.c`` (``find_rcv_list``, ``can_rcv_filter``) and ``raw.c`` (``raw_rcv``):

- ``<can_id>:<can_mask>`` matches when ``can_id & mask == id & mask``; ``<can_id>~<can_mask>``
  when they differ (``CAN_INV_FILTER``). ``can_id`` is the SocketCAN id with its flags
  (``CAN_EFF_FLAG`` 0x80000000, ``CAN_RTR_FLAG`` 0x40000000), so ``123:7FF`` also matches the
  EFF id 0x123 and RTR frames, ``123:C00007FF`` only SFF data frames. As in candump, an id of
  exactly 8 hex digits gets ``CAN_EFF_FLAG`` (``12345678:1FFFFFFF`` is the 29-bit id only);
  ``CAN_ERR_FLAG`` is cleared from every mask, so data filters never pass error frames.
- ``#<error_mask>``: error frames pass when ``can_id & error_mask`` (default 0: none).
- ``j``/``J``: join, a frame must match every data filter (``CAN_RAW_JOIN_FILTERS``). As in
  the kernel, error frames then pass only when there is at most one data filter.
- no data filter given: the socket default ``0:0`` (every data frame).

Stricter than candump's ``sscanf``: a token must be only hex digits and its separator
(no ``0x``, no trailing text); candump silently ignores what follows a number.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import can

from rig.errors import RigError
from rig.monitor.candump import (
    CAN_EFF_FLAG,
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    CAN_ERR_MASK,
    CAN_RTR_FLAG,
    can_id_of,
)

CAN_INV_FILTER = 0x20000000
_ID_MASK = re.compile(r"([0-9A-Fa-f]{1,8})([:~])([0-9A-Fa-f]{1,8})")
_ERR = re.compile(r"#([0-9A-Fa-f]{1,8})")
_LOOKS_LIKE_FILTER = re.compile(r"[0-9A-Fa-f]+[^0-9A-Za-z_/.-]|[0-9A-Fa-f]+$|#")
SYNTAX = "<can_id>:<can_mask>, <can_id>~<can_mask>, #<error_mask> or j (all hex)"


@dataclass(frozen=True)
class CanFilter:
    """One ``struct can_filter`` as candump hands it to setsockopt (flags included)."""

    can_id: int
    can_mask: int

    @property
    def inverted(self) -> bool:
        return bool(self.can_id & CAN_INV_FILTER)

    def matches(self, cid: int) -> bool:
        """af_can: mask reduced to EFF/RTR/id bits, id pre-masked, then (in)equality."""
        mask = self.can_mask & (CAN_EFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG)
        want = self.can_id & ~CAN_INV_FILTER & mask
        return ((cid & mask) != want) if self.inverted else ((cid & mask) == want)


@dataclass
class FilterSet:
    """The filters of one candump interface argument: data filters, error mask, join."""

    filters: list[CanFilter] = field(default_factory=list)
    err_mask: int = 0
    join: bool = False

    def matches(self, msg: can.Message) -> bool:
        """Would candump's socket with these filters receive ``msg``?"""
        cid = can_id_of(msg)
        data_filters = self.filters or [CanFilter(0, 0)]
        if cid & CAN_ERR_FLAG:
            if not cid & (self.err_mask & CAN_ERR_MASK):
                return False
            return not (self.join and len(data_filters) > 1)
        hits = sum(f.matches(cid) for f in data_filters)
        if self.join and len(data_filters) > 1:
            return hits == len(data_filters)
        return hits > 0

    def extend(self, other: FilterSet) -> None:
        """Merge another argument's filters (one bus here, where candump opens one per name)."""
        self.filters.extend(other.filters)
        self.err_mask |= other.err_mask
        self.join = self.join or other.join


def parse_token(token: str, into: FilterSet) -> None:
    """Parse one comma-separated filter into ``into``; `RigError` says what is accepted."""
    if m := _ID_MASK.fullmatch(token):
        can_id, can_mask = int(m.group(1), 16), int(m.group(3), 16) & ~CAN_ERR_FLAG
        if len(m.group(1)) == 8:  # candump: `if (*(ptr+8) == ':')` -> 29-bit filter
            can_id |= CAN_EFF_FLAG
        if m.group(2) == "~":
            can_id |= CAN_INV_FILTER
        into.filters.append(CanFilter(can_id, can_mask))
    elif m := _ERR.fullmatch(token):
        into.err_mask |= int(m.group(1), 16)
    elif token in ("j", "J"):
        into.join = True
    else:
        raise RigError(f"bad CAN filter {token!r}: expected {SYNTAX}")


def parse_filters(text: str) -> FilterSet:
    """A comma-separated filter list such as ``123:7FF,400~700,#FF,j``."""
    out = FilterSet()
    for token in text.split(","):
        parse_token(token.strip(), out)
    return out


def _is_filter(token: str) -> bool:
    """Meant as a filter (valid or not): so a typo is reported as a bad filter, not a bad bus."""
    return bool(_LOOKS_LIKE_FILTER.match(token)) or token in ("j", "J")


def parse_dump_args(args: Sequence[str], extra: Iterable[str] = ()) -> tuple[str | None, FilterSet]:
    """candump's ``<ifname>[,filter]*`` arguments (the name optional here) plus ``--filter`` lists.

    Returns the one interface name given (or None) and the merged filters; two different
    names are an error because ``rig dump`` watches one bus.
    """
    name: str | None = None
    out = FilterSet()
    for arg in args:
        head, sep, rest = arg.partition(",")
        if not _is_filter(head.strip()):
            if not head:
                raise RigError(f"bad argument {arg!r}: empty interface name")
            if name is not None and head != name:
                raise RigError(f"rig dump watches one bus: got both {name!r} and {head!r}")
            name = head
            if sep:
                out.extend(parse_filters(rest))
        else:
            out.extend(parse_filters(arg))
    for text in extra:
        out.extend(parse_filters(text))
    return name, out
