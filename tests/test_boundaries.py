"""The ECU is the device under test: it may use the shared bus/codec layer, never the plant."""

from __future__ import annotations

import ast
from pathlib import Path

ECU = Path(__file__).resolve().parents[1] / "ecu"
ALLOWED: tuple[str, ...] = ("rig.dbc", "rig.codec", "rig.e2e", "rig.bus", "rig.errors")
ALLOWED += ("rig.typechecking", "rig.recording")


def _allowed(module: str) -> bool:
    return any(module == a or module.startswith(a + ".") for a in ALLOWED)


def forbidden_imports(source: str) -> list[str]:
    """The rig modules a source imports that the ECU may not."""
    bad: list[str] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "rig":  # from rig import plant
                names = [f"rig.{alias.name}" for alias in node.names]
            else:
                names = [node.module]
        else:
            continue
        bad += [n for n in names if (n == "rig" or n.startswith("rig.")) and not _allowed(n)]
    return bad


def test_checker_catches_forbidden_imports() -> None:
    src = "import rig.plant\nfrom rig import sim, errors\nfrom rig.roads import bump\nimport rig\n"
    assert forbidden_imports(src) == ["rig.plant", "rig.sim", "rig.roads", "rig"]
    assert forbidden_imports("from rig.bus.spec import open_bus\nimport rig.errors\n") == []


def test_ecu_imports_only_shared_rig_modules() -> None:
    files = sorted(ECU.rglob("*.py"))
    assert files, f"no modules under {ECU}"
    bad = {
        str(f.relative_to(ECU)): hits
        for f in files
        if (hits := forbidden_imports(f.read_text(encoding="utf-8")))
    }
    assert not bad, f"ecu/ imports plant-side rig modules: {bad}"


def test_ecu_nominal_model_defaults_to_the_plants_table_1() -> None:
    """The ECU keeps its own calibration (it may not import the plant), so the two copies of
    Table 1 must agree by default; a scenario may make them differ on purpose."""
    from ecu.calibration import ControllerParams
    from rig.params import ActuatorParams, VehicleParams

    c, v = ControllerParams(), VehicleParams()
    for name in ("a", "b", "ksf", "ksr", "knsf", "knsr", "csf", "csr"):
        assert getattr(c, name) == getattr(v, name), name
    assert c.u_max == ActuatorParams().u_max
