"""The pytest plugin as a user meets it: fixtures, options, markers, failure output."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest

from rig.testing import paused, wait_for_signal

pytest_plugins = ["pytester"]


def test_user_test_failure_names_the_signal_and_keeps_the_run(pytester: pytest.Pytester) -> None:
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
    result.stdout.fnmatch_lines(
        ["*AssertionError: travel_f = 0.131957 m at t = 0.000 s is outside [[]-0.05, 0.05[]] m*"]
    )
    assert "rig/testing.py" not in result.stdout.str()  # the helper hides its own frame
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
    def pause_ecu(procs: dict[str, Any]) -> None:
        def window() -> None:
            wait_for_signal(can_client, "RIG_Status", "SimTime", lambda t: t >= 0.3, timeout=30)
            with paused(procs["ecu"]):
                threading.Event().wait(1.5)  # longer than the plant's 1 s lockstep answer timeout

        threading.Thread(target=window, daemon=True).start()

    run = hil_run(duration=1.0, on_started=pause_ecu)
    t = run.timing
    assert t["failsafe_events"] >= 1 and t["failsafe_ticks"] >= 1
    assert t["exit_codes"]["ecu"] == 0  # it resumed and finished the run
    fresh = run.plant_record()["fresh"]
    gap = np.nonzero(fresh == 0.0)[0]
    assert gap.size >= 5 and fresh[-1] == 1.0  # stale while stopped, fresh again after
    assert not run.healthy and any("fail-safe" in p for p in run.problems)
