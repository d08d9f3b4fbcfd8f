"""Example HIL tests: copy this file and run it with pytest (canrig's plugin is loaded).

Each test starts real plant and ECU processes on a fresh bus (a private user-space bus, or
vcan0 with ``--canrig-bus socketcan:vcan0``), runs a scenario in lockstep and checks the run.
"""

from __future__ import annotations

from rig.testing import Capture, assert_cycle_time, assert_within


def test_qlf_keeps_the_suspension_travel_within_its_limit_on_the_bump(hil_run):
    run = hil_run(road="bump", case="II", controller="qlf", duration=2.0)
    rec = run.plant_record()
    for wheel in ("f", "r"):
        assert_within(rec[f"travel_{wheel}"], -0.15, 0.15, name=f"travel_{wheel}",
                      times=rec["t"], unit="m")  # fmt: skip
    assert run.metrics["constraints_ok"]


def test_the_plant_is_passive_within_5_ms_when_the_ecu_goes_silent(hil_run):
    run = hil_run(duration=1.0, faults=["drop:ECU_Actuator:0.5-0.6"])
    assert run.timing["first_failsafe_time_s"] <= 0.5 + 0.005
    assert (run.plant_record()["u_f"][505:600] == 0.0).all()


def test_the_sensor_frame_comes_every_millisecond_of_simulated_time(hil_run):
    ticks = Capture.read(hil_run(duration=0.5).capture).signal("RIG_Sensors", "Tick")
    assert_cycle_time(ticks * 1e-3, 1e-3, mean_tol_s=1e-9, jitter_s=1e-9, frame="RIG_Sensors")
