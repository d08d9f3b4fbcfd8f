"""Locate and load the communication matrix; the DBC is the single source of truth for frames.

The repository keeps the DBC in its top-level ``dbc/`` folder; wheels and sdists carry that same
file as package data ``rig/dbc/canrig.dbc`` (``pyproject.toml`` maps the package ``rig.dbc`` to
``dbc/``). ``packaged_dbc`` finds it through ``importlib.resources`` wherever ``rig`` was
imported from: an installed wheel, a zip on ``sys.path``, an editable install or a checkout.
"""

from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import cantools
from cantools.database.can import Database, Message

from rig.errors import RigError
from rig.typechecking import StringPathLike

DBC_NAME = "canrig.dbc"


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "canrig"


def _materialise(resource: Traversable, name: str = DBC_NAME) -> Path:
    """A real file with ``resource``'s bytes (a zip member has no path that cantools, the
    child processes or ``cantools monitor`` could open), keyed by content, written atomically."""
    data = resource.read_bytes()
    folder = _cache_dir() / f"dbc-{hashlib.sha256(data).hexdigest()[:16]}"
    path = folder / name
    if not path.is_file() or path.read_bytes() != data:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{name}.{os.getpid()}"
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return path


def packaged_dbc(name: str = DBC_NAME) -> Path:
    """The DBC (or another file of ``dbc/``: ``name``, e.g. the built-in rig map) that ships
    with ``rig``: package data ``rig/dbc/NAME`` when installed (or zipped), else the checkout's
    ``dbc/NAME`` beside the ``rig`` package (editable installs and plain checkouts). Returns
    the installed location when neither exists, so the error names where it was looked for."""
    root = resources.files("rig")
    installed = root / "dbc" / name
    if installed.is_file():
        return installed if isinstance(installed, Path) else _materialise(installed, name)
    if isinstance(root, Path):
        checkout = root.parent / "dbc" / name
        if checkout.is_file():
            return checkout
        return Path(root) / "dbc" / name
    return Path(str(installed))


#: The project's DBC (see ``packaged_dbc``; override with --dbc or $CANRIG_DBC).
DEFAULT_DBC: Path = packaged_dbc()


def dbc_path(path: StringPathLike | None = None) -> Path:
    """The DBC to use: an explicit path, else $CANRIG_DBC, else the packaged one."""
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


def _attribute_value(db: Database, name: str, value: Any) -> Any:
    """Enum attributes are stored as an index on the object and as a name as default."""
    definition = db.dbc.attribute_definitions.get(name) if db.dbc else None
    if definition is not None and definition.type_name == "ENUM" and isinstance(value, int):
        choices = definition.choices or []
        if 0 <= value < len(choices):
            return choices[value]
    return value


def message_attribute(db: Database, message: Message, name: str) -> Any:
    """A BO_ attribute of ``message``, else the DBC's BA_DEF_DEF_ default, else None."""
    attributes = message.dbc.attributes if message.dbc else {}
    if name in attributes:
        return _attribute_value(db, name, attributes[name].value)
    definition = db.dbc.attribute_definitions.get(name) if db.dbc else None
    return None if definition is None else definition.default_value


def bus_attribute(db: Database, name: str) -> Any:
    """A network attribute (BA_ "Name" value;), else its default, else None."""
    if db.dbc is None:
        return None
    if name in db.dbc.attributes:
        return _attribute_value(db, name, db.dbc.attributes[name].value)
    definition = db.dbc.attribute_definitions.get(name)
    return None if definition is None else definition.default_value


def message_is_fd(db: Database, message: Message) -> bool:
    """CAN FD per VFrameFormat (StandardCAN_FD / ExtendedCAN_FD), or cantools' own flag."""
    frame_format = message_attribute(db, message, "VFrameFormat")
    if isinstance(frame_format, str):
        return frame_format.endswith("_FD")
    return bool(message.is_fd)


def message_brs(db: Database, message: Message) -> bool:
    """Bit rate switch per CANFD_BRS; meaningless (False) for classic frames."""
    return message_is_fd(db, message) and str(message_attribute(db, message, "CANFD_BRS")) == "1"
