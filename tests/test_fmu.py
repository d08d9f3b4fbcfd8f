"""FMU plants (rig.model.fmu): the half-car built as an FMU from the project's own plant gives
the built-in plant's records bit for bit; FMU errors are one line naming variable and time."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from rig.comm.rigmap import load_map
from rig.errors import RigError
from rig.model.fmu import FmuPlant, describe
from rig.model.generic_metrics import generic_metrics
from rig.model.plant import Derived
from rig.model.scenario import Scenario
from rig.run.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import build_halfcar_fmu  # noqa: E402

STATES = ("zc", "zc_dot", "phi", "phi_dot", "zuf", "zuf_dot", "zur", "zur_dot")


@pytest.fixture(scope="module")
def halfcar_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Built from source for this test module (no FMU binary is committed)."""
    return build_halfcar_fmu.build(tmp_path_factory.mktemp("fmu"))


def test_the_fmu_describes_the_plants_variables(halfcar_fmu: Path) -> None:
    info = describe(halfcar_fmu)
    assert info.fmi_version == "2.0" and info.co_simulation
    assert set(info.inputs) == {"uf", "ur"}
    assert set(STATES) | set(Derived._fields) <= set(info.outputs)
    assert info.parameters == ("scenario",)
    # the built-in rig's map fits the FMU plant too
    load_map(ROOT / "dbc" / "canrig.toml").validate_plant(
        "CanrigHalfCar.fmu", inputs=info.inputs, outputs=info.outputs, parameters=info.parameters
    )


@pytest.mark.parametrize("road,case", [("bump", "II"), ("random", "I")])
def test_fmu_plant_replays_the_builtin_plant_bit_for_bit(
    halfcar_fmu: Path, road: str, case: str
) -> None:
    """Drive the FMU with the forces the built-in plant applied in a closed-loop hil run:
    the FMU calls the same Plant.step with the same floats, so every state and derived
    signal must be equal to the last bit (np.array_equal, not a tolerance)."""
    sc = Scenario(road=road, case=case, controller="qlf", duration=0.5, impl="hil", seed=3)
    rec, _ = simulate(sc)
    states, derived = [], []
    start = {"scenario": json.dumps(sc.to_dict())}
    with FmuPlant(halfcar_fmu, sc.dt, inputs=("uf", "ur"), outputs=STATES, start=start) as p:
        for k in range(sc.n_ticks):
            states.append(p.read())
            p.step([rec["u_f"][k], rec["u_r"][k]])
            derived.append(p.get(Derived._fields))
    s, d = np.array(states), np.array(derived)
    assert np.any(rec["u_f"] != 0.0)  # the controller did act: a real sequence, not zeros
    for i, name in enumerate(STATES):
        assert np.array_equal(s[:, i], rec[name]), name
    for i, name in enumerate(Derived._fields):
        assert np.array_equal(d[:, i], rec[name]), name


def test_a_failing_dostep_is_one_line_with_the_time_and_the_fmus_message(
    halfcar_fmu: Path,
) -> None:
    # the FMU steps exactly one scenario tick (1 ms); asking for 2 ms makes its doStep fail
    with FmuPlant(halfcar_fmu, 0.002, inputs=("uf", "ur"), outputs=STATES) as p:
        with pytest.raises(RigError) as info:
            p.step([10.0, -20.0])
    msg = str(info.value)
    assert "\n" not in msg
    assert "CanrigHalfCar.fmu at t = 0.000000 s (tick 0): doStep failed" in msg
    assert "uf = 10, ur = -20" in msg
    assert "this FMU steps exactly one tick" in msg  # the FMU's own error, via its logger


def test_unknown_variable_and_wrong_type(halfcar_fmu: Path) -> None:
    with pytest.raises(RigError, match=r"CanrigHalfCar.fmu has no variable 'zcc'"):
        FmuPlant(halfcar_fmu, 0.001, inputs=("uf",), outputs=("zcc",))
    with pytest.raises(RigError, match=r"variable 'zc' is output, not an input"):
        FmuPlant(halfcar_fmu, 0.001, inputs=("zc",), outputs=())
    with pytest.raises(
        RigError, match=r"start value scenario = 3 does not fit its FMI type String"
    ):
        FmuPlant(halfcar_fmu, 0.001, inputs=(), outputs=(), start={"scenario": 3})


def test_an_unreadable_fmu(tmp_path: Path) -> None:
    with pytest.raises(RigError, match="not found: check the --fmu path"):
        describe(tmp_path / "missing.fmu")
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription")
    with pytest.raises(RigError, match=r"FMU .*bad.fmu could not be read"):
        describe(bad)


def test_generic_metrics_against_hand_computed_values() -> None:
    rec = {
        "t": np.array([0.0, 0.001, 0.002, 0.003]),
        "w": np.array([3.0, -4.0, 0.0, 0.0]),
        "fresh": np.array([1.0, 0.0, 1.0, 1.0]),
    }
    m = generic_metrics(rec, {"w": (-3.5, 10.0)})
    assert m["ticks"] == 4 and m["stale_ticks"] == 1
    assert m["signals"]["w"] == {"rms": 2.5, "peak": 4.0, "min": -4.0, "max": 3.0, "final": 0.0}
    assert m["limits"]["w"] == {"low": -3.5, "high": 10.0, "ok": False, "ticks_outside": 1,
                                "first_time_s": 0.001, "first_value": -4.0}  # fmt: skip
    assert not m["limits_ok"]
    assert generic_metrics(rec, {"w": (-5.0, 5.0)})["limits_ok"]
    assert set(m["signals"]) == {"w"}


# ---------------------------------------------------------------- FMI 3.0 (a C FMU)
@pytest.fixture(scope="module")
def lag_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    import _cfmu

    return _cfmu.build_lag_fmu(tmp_path_factory.mktemp("fmi3"))


def test_fmi3_cosimulation_fmu_steps_with_inputs_held(lag_fmu: Path) -> None:
    info = describe(lag_fmu)
    assert info.fmi_version == "3.0" and info.inputs == ("u",) and info.parameters == ("tau",)
    tau, dt = 0.02, 0.001
    y, seen = 0.0, []
    with FmuPlant(lag_fmu, dt, inputs=("u",), outputs=("y",), start={"tau": tau}) as p:
        for k in range(50):
            seen.append(p.read()[0])
            p.step([1.0 if k < 25 else -2.0])
    expected = []
    for k in range(50):  # the exact step of a lag with its input held (independent of the C)
        expected.append(y)
        u = 1.0 if k < 25 else -2.0
        y = u + (y - u) * math.exp(-dt / tau)
    assert seen == pytest.approx(expected, abs=1e-15, rel=0)


def test_fmi3_dostep_error_names_the_time_and_the_fmus_message(lag_fmu: Path) -> None:
    with FmuPlant(lag_fmu, 0.001, inputs=("u",), outputs=("y",)) as p:
        for _ in range(3):
            p.step([0.5])
        with pytest.raises(RigError) as info:
            p.step([2e6])
    assert str(info.value) == (
        "FMU Lag.fmu at t = 0.003000 s (tick 3): doStep failed (error) with u = 2e+06: "
        "FMU says [error] input u out of range"
    )


# ---------------------------------------------------------------- model exchange (a C FMU)
def test_model_exchange_fmu_is_integrated_by_cvode_over_each_tick(tmp_path: Path) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    import _cfmu

    fmu = _cfmu.build_lag_me_fmu(tmp_path)
    info = describe(fmu)
    assert info.model_exchange and not info.co_simulation
    tau, dt = 0.02, 0.001
    y, worst = 0.0, 0.0
    with FmuPlant(fmu, dt, inputs=("u",), outputs=("y",), start={"tau": tau}) as p:
        for k in range(300):
            worst = max(worst, abs(p.read()[0] - y))
            u = 1.0 if (k // 50) % 2 else -2.0  # a square wave: the input jumps at ticks
            p.step([u])
            y = u + (y - u) * math.exp(-dt / tau)  # exact solution with u held over the tick
    # CVode at a relative tolerance of 1e-6, restarted at each input jump: measured 4e-5
    assert worst < 1e-4
    assert abs(y) > 0.5  # the lag did move (not a trivially zero comparison)


def test_fmi3_model_exchange_fmu_is_integrated_through_its_time_event(tmp_path: Path) -> None:
    """FMI 3.0 model exchange (fmpy.fmi3.FMU3Model): CVode integrates each tick, stopping at
    the FMU's time event t_switch (between two ticks), where the lag's gain steps 1 -> 2."""
    sys.path.insert(0, str(ROOT / "tests"))
    import _cfmu

    fmu = _cfmu.build_lag_me3_fmu(tmp_path)
    info = describe(fmu)
    assert info.fmi_version == "3.0" and info.model_exchange and not info.co_simulation
    tau, dt, ts = 0.02, 0.001, 0.0125
    inputs = [1.0 if (k // 50) % 2 else -2.0 for k in range(300)]  # jumps at ticks
    exact, y = [], 0.0
    for k, u in enumerate(inputs):  # the exact solution, piece by piece around the event
        exact.append(y)
        for a, b in ((k * dt, min((k + 1) * dt, ts)), (max(k * dt, ts), (k + 1) * dt)):
            if b > a:
                target = (1.0 if b <= ts else 2.0) * u
                y = target + (y - target) * math.exp(-(b - a) / tau)
    with FmuPlant(fmu, dt, inputs=("u",), outputs=("y",), start={"tau": tau}) as p:
        seen = []
        for u in inputs:
            seen.append(p.read()[0])
            p.step([u])
        seen.append(p.read()[0])
    worst = max(abs(g - w) for g, w in zip(seen, [*exact, y], strict=True))
    # CVode at a relative tolerance of 1e-6, restarted at each input jump and at the event
    assert worst < 1e-4
    assert abs(y) > 1.5  # the gain did switch (|y| -> 2 |u|, not |u|)


def test_a_non_finite_output_stops_the_run_naming_the_output(halfcar_fmu: Path) -> None:
    with FmuPlant(halfcar_fmu, 0.001, inputs=("uf", "ur"), outputs=STATES) as p:
        p.step([math.nan, 0.0])  # a NaN force makes the whole state NaN after one step
        with pytest.raises(RigError) as info:
            p.read()
    assert str(info.value) == (
        "FMU CanrigHalfCar.fmu at t = 0.001000 s (tick 1): output 'zc' is nan"
    )


# ------------------------------------------------- failed instances in one long-lived process
_AFTER_FAILURES = r"""
import gc, math, sys
from pathlib import Path
from rig.errors import RigError
from rig.model.fmu import FmuPlant
halfcar, lag, lag_me = map(Path, sys.argv[1:4])
for _ in range(20):
    try:  # a Python exception in the pythonfmu slave: doStep returns fatal
        with FmuPlant(halfcar, 0.002, inputs=("uf", "ur"), outputs=("zc",)) as p:
            p.step([1.0, 2.0])
    except RigError as exc:
        assert "doStep failed (fatal)" in str(exc), exc
    try:  # the C FMU's doStep returns error
        with FmuPlant(lag, 0.001, inputs=("u",), outputs=("y",)) as p:
            p.step([2e6])
    except RigError as exc:
        assert "doStep failed (error)" in str(exc), exc
    gc.collect()  # walks every live object: a released-twice one crashes here
    # two FMI 2.0 plants alive at once; the newer one goes first, then the older one logs
    older = FmuPlant(halfcar, 0.002, inputs=("uf", "ur"), outputs=("zc",))
    newer = FmuPlant(halfcar, 0.001, inputs=("uf", "ur"), outputs=("zc",))
    newer.close()
    del newer
    gc.collect()
    try:
        older.step([1.0, 2.0])
    except RigError as exc:  # the older plant's own message reached the older plant
        assert "this FMU steps exactly one tick" in str(exc), exc
    older.close()
    with FmuPlant(lag_me, 0.001, inputs=("u",), outputs=("y",), start={"tau": 0.02}) as p:
        for _ in range(20):
            p.step([1.0])
        assert abs(p.read()[0] - (1.0 - math.exp(-20 * 0.001 / 0.02))) < 1e-4
print("survived")
"""


def test_failed_fmus_leave_the_process_intact(
    halfcar_fmu: Path, lag_fmu: Path, tmp_path: Path
) -> None:
    """A fatal doStep must end all calls to that instance (FMI 2.0): pythonfmu 0.7.0 has
    already released its Python objects, so the terminate/freeInstance the rig used to send
    released them twice and a later garbage collection segfaulted the whole pytest run (in
    whichever test ran next). And FMI 2.0 messages go through FMPy's one process-wide logger
    pointer: a per-plant logger freed with a newer plant crashed an older plant's next log
    message. In a child process, so a crash fails this test only."""
    sys.path.insert(0, str(ROOT / "tests"))
    import _cfmu

    lag_me = _cfmu.build_lag_me_fmu(tmp_path)
    code = [sys.executable, "-X", "faulthandler", "-c", _AFTER_FAILURES]
    p = subprocess.run(
        [*code, str(halfcar_fmu), str(lag_fmu), str(lag_me)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert (p.returncode, p.stdout.strip()) == (0, "survived"), p.stderr[-3000:]
