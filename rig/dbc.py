"""Locate and load the communication matrix; the DBC is the single source of truth for frames."""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from rig.errors import RigError
from rig.typechecking import StringPathLike

#: The project's DBC, ``dbc/canrig.dbc`` beside the packages (override with $CANRIG_DBC).
DEFAULT_DBC = Path(__file__).resolve().parents[1] / "dbc" / "canrig.dbc"


def dbc_path(path: StringPathLike | None = None) -> Path:
    """The DBC to use: an explicit path, else $CANRIG_DBC, else the project's default."""
    if path is None:
        path = os.environ.get("CANRIG_DBC") or DEFAULT_DBC
    return Path(path)


@lru_cache(maxsize=8)
def _load(path: Path) -> Database:
    if not path.is_file():
        raise RigError(f"DBC file {path} not found: pass --dbc PATH or set CANRIG_DBC")
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except Exception as exc:  # cantools raises several kinds; all are the file's fault
        raise RigError(f"DBC file {path} could not be parsed: {exc}") from exc
    if not isinstance(db, Database):
        raise RigError(f"{path} is not a CAN database (DBC)")
    return db


def load_dbc(path: StringPathLike | None = None) -> Database:
    """Load (and cache) the DBC; errors name the file and what to do."""
    return _load(dbc_path(path).resolve())


def choices(message: Message, signal: str) -> dict[str, int]:
    """The VAL_ table of ``message.signal`` as label -> raw value (the DBC names every state
    and enum that travels on the bus; code looks them up instead of repeating the numbers)."""
    try:
        table = message.get_signal_by_name(signal).choices
    except KeyError:
        raise RigError(f"DBC frame {message.name} has no signal {signal!r}") from None
    if not table:
        raise RigError(f"DBC signal {message.name}.{signal} has no VAL_ table: declare its values")
    return {str(label): int(value) for value, label in table.items()}


def choice(message: Message, signal: str, label: str) -> int:
    """The raw value of ``label`` in the VAL_ table of ``message.signal``."""
    table = choices(message, signal)
    try:
        return table[label]
    except KeyError:
        raise RigError(
            f"DBC signal {message.name}.{signal} has no value {label!r}: "
            f"its VAL_ table has {', '.join(table)}"
        ) from None
