"""The pytest plugin as a user meets it: fixtures, options, markers, failure output."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import pytest

from rig.comm.dbc import choice, load_dbc
from rig.testing import paused, wait_for_signal

pytest_plugins = ["pytester"]


def test_user_test_failure_names_the_signal_and_keeps_the_run(pytester: pytest.Pytester) -> None:
    # front travel at t = 0, Case II (docs/model.md): zc + a sin(phi) - zuf, a = 1.2 m
    travel = 0.06 + 1.2 * math.sin(0.06)  # m, 0.13196
    pytester.makepyfile(
        test_user="""
        from rig.testing import assert_within

        def test_tight_travel(hil_run):
            run = hil_run(road="bump", case="II", controller="passive", duration=0.3)
            rec = run.plant_record()
            assert_within(rec["travel_f"], -0.05, 0.05, name="travel_f", times=rec["t"], unit="m")

        def test_healthy(hil_run):
            assert hil_run(duration=0.2).healthy
        """
    )
    result = pytester.runpytest_subprocess("--canrig-keep", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    message = f"travel_f = {travel:.6g} m at t = 0.000 s is outside [[]-0.05, 0.05[]] m"
    result.stdout.fnmatch_lines([f"*AssertionError: {message}*"])
    assert "rig/testing/helpers.py" not in result.stdout.str()  # the helper hides its frame
    kept = pytester.path / "canrig-runs" / "test_tight_travel"
    assert (kept / "run1-bump-II-passive" / "summary.json").is_file()
    assert not (pytester.path / "canrig-runs" / "test_healthy").exists()  # passed: not kept


def test_markers_and_options_are_registered(pytester: pytest.Pytester) -> None:
    result = pytester.runpytest_subprocess("--markers")
    result.stdout.fnmatch_lines(["*socketcan:*", "*realtime:*", "*slow:*", "*hil:*"])
    result = pytester.runpytest_subprocess("--help")
    result.stdout.fnmatch_lines(["*--canrig-bus*", "*--canrig-mode*", "*--canrig-keep*"])


def test_hil_tests_get_the_hil_marker(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        test_m="""
        def test_uses_bus(canrig_bus):
            assert canrig_bus.startswith(("rigbus:", "socketcan:"))

        def test_plain():
            pass
        """
    )
    result = pytester.runpytest_subprocess("-m", "hil", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, deselected=1)


def test_stopping_the_ecu_for_a_window_trips_the_failsafe_and_it_recovers(
    hil_run: Any, can_client: Any
) -> None:
    failsafe = choice(load_dbc().get_message_by_name("RIG_Status"), "State", "failsafe")
    errors: list[BaseException] = []
    threads: list[threading.Thread] = []

    def pause_ecu(procs: dict[str, Any]) -> None:
        def window() -> None:
            try:
                wait_for_signal(can_client, "RIG_Status", "SimTime", lambda t: t >= 0.3, timeout=30)
                with paused(procs["ecu"]):  # stopped until the plant says it went passive
                    wait_for_signal(can_client, "RIG_Status", "State", lambda s: s == failsafe,
                                    timeout=30)  # fmt: skip
            except BaseException as exc:  # reported by the test, not lost in the thread
                errors.append(exc)

        threads.append(threading.Thread(target=window, daemon=True))
        threads[0].start()

    run = hil_run(duration=1.0, on_started=pause_ecu)
    threads[0].join(30)
    assert not errors, errors
    t = run.timing
    assert t["exit_codes"]["ecu"] == 0  # it resumed and finished the run
    fresh = run.plant_record()["fresh"]
    gap = np.nonzero(fresh == 0.0)[0]
    # one stretch of stale ticks while it was stopped; the 5th went passive; fresh again after
    assert gap.size >= 5 and np.array_equal(gap, np.arange(gap[0], gap[0] + gap.size))
    assert t["failsafe_events"] == 1 and t["first_failsafe_tick"] == gap[0] + 4
    assert t["failsafe_ticks"] == gap[-1] + 1 - (gap[0] + 4)  # left at the first fresh tick
    assert fresh[gap[-1] + 1 :].size > 0 and np.all(fresh[gap[-1] + 1 :] == 1.0)
    assert not run.healthy and any("fail-safe" in p for p in run.problems)


def test_hil_run_takes_the_wire_options_of_rig_launch(hil_run: Any) -> None:
    """``hil_run(traffic=..., ecu_exec_us=..., txqueuelen=..., wire=...)`` reach the run: the
    lockstep run has the stale ticks the offline model gives for the same options (bit for
    bit, docs/bus.md "The timed link"), and ``wire="ideal"`` turns the model off."""
    from rig.model.scenario import Scenario
    from rig.run.sim import run_offline_hil
    from rig.run.spec import WireSpec

    sc: dict[str, Any] = {"road": "random", "case": "II", "controller": "qlf", "duration": 0.3}
    traffic = "load:60:0x050,0x051"
    # wire="timed": auto is timed on rigbus but ideal on the guest's vcan0 (docs/bus.md)
    run = hil_run(
        wire="timed", traffic=[traffic], ecu_exec_us=250.0, txqueuelen=4, rerun=False, **sc
    )
    wire = WireSpec("timed", ecu_exec_s=250e-6, txqueuelen=4, traffic=(traffic,))
    _p, _e, loop = run_offline_hil(Scenario().replace(impl="hil", **sc), wire=wire)
    _p, _e, default = run_offline_hil(
        Scenario().replace(impl="hil", **sc), wire=WireSpec("timed", traffic=(traffic,))
    )
    assert loop.health.stale_ticks != default.health.stale_ticks  # the options matter ...
    assert run.timing["stale_ticks"] == loop.health.stale_ticks > 0  # ... and got through
    assert run.summary["run"]["wire"] == "timed" and run.summary["run"]["traffic"] == [traffic]
    assert run.timing["wire"]["ecu_exec_us"] == pytest.approx(250.0)
    ideal = hil_run(wire="ideal", rerun=False, **sc)
    assert ideal.summary["run"]["wire"] == "ideal" and ideal.timing["stale_ticks"] == 0
