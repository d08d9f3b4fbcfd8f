"""tools/uml/uml.py's mirror discovery (host-side, no guest needed): it reuses whatever Debian
mirror the machine's apt is configured with and never needs a host name of its own."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

UML_PY = Path(__file__).resolve().parents[2] / "tools" / "uml" / "uml.py"


@pytest.fixture
def uml(monkeypatch: pytest.MonkeyPatch):
    spec = importlib.util.spec_from_file_location("canrig_uml_tool", UML_PY)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "canrig_uml_tool", mod)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "_host_codename", lambda: "bookworm")
    monkeypatch.delenv("CANRIG_UML_MIRROR", raising=False)
    return mod


def _etc(tmp_path: Path, sources: dict[str, str], main_list: str = "") -> Path:
    etc = tmp_path / "apt"
    (etc / "sources.list.d").mkdir(parents=True)
    (etc / "sources.list").write_text(main_list)
    for name, text in sources.items():
        (etc / "sources.list.d" / name).write_text(text)
    return etc


DEB822 = """\
Types: deb
# a comment
URIs: http://mirror.example/debian
Suites: bookworm bookworm-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb
URIs: http://mirror.example/debian-security
Suites: bookworm-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
"""


def test_deb822_main_archive(uml, tmp_path: Path) -> None:
    etc = _etc(
        tmp_path, {"debian.sources": DEB822, "other.list": "deb https://x.example/apt y main\n"}
    )
    uri, key, suite = uml.find_mirror(etc)
    assert (uri, key, suite) == (
        "http://mirror.example/debian",
        "/usr/share/keyrings/debian-archive-keyring.gpg",
        "bookworm",
    )


def test_one_line_format_with_signed_by(uml, tmp_path: Path) -> None:
    etc = _etc(
        tmp_path,
        {},
        "deb http://mirror.example/debian-security bookworm-security main\n"
        "deb [arch=amd64 signed-by=/k/debian.gpg] http://mirror.example/debian "
        "bookworm main contrib\n",
    )
    assert uml.find_mirror(etc) == ("http://mirror.example/debian", "/k/debian.gpg", "bookworm")


def test_inline_key_block_is_not_reused_as_a_path(uml, tmp_path: Path) -> None:
    text = DEB822.split("\n\n")[0].replace(
        "Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg",
        "Signed-By:\n -----BEGIN PGP PUBLIC KEY BLOCK-----\n .\n abc\n"
        " -----END PGP PUBLIC KEY BLOCK-----",
    )
    etc = _etc(tmp_path, {"debian.sources": text})
    assert uml.find_mirror(etc)[1] is None


def test_no_mirror_is_a_clear_error(uml, tmp_path: Path) -> None:
    etc = _etc(
        tmp_path,
        {"node.sources": "Types: deb\nURIs: https://n.example/node\nSuites: x\nComponents: main\n"},
    )
    with pytest.raises(uml.UmlError, match="CANRIG_UML_MIRROR"):
        uml.find_mirror(etc)


def test_override(uml, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CANRIG_UML_MIRROR", "http://other.example/debian")
    assert uml.find_mirror(_etc(tmp_path, {}))[0] == "http://other.example/debian"
