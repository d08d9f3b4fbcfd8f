"""Model-exchange FMUs (FMI 2.0, 3.0) as the rig's plant: FMPy's CVode integrates each tick.

A model-exchange FMU has no ``doStep``: the importer integrates its derivatives. Here each
tick's inputs are set and held, the solver restarts from the tick's state (the inputs jump
at tick boundaries, a zero-order hold), and CVode (SUNDIALS, shipped with FMPy) integrates
to ``t_k + dt`` with at most one tick per internal step, handling time, state and step
events by the FMI event iteration as FMPy's own ``simulate_fmu`` does (docs/fmu.md). FMI 3.0
differs only in names: ``updateDiscreteStates`` (same six results as FMI 2.0's
``newDiscreteStates``) and ``getContinuousStateDerivatives`` (FMPy 0.3.32, fmpy.fmi3.FMU3Model).
"""

from __future__ import annotations

import math
from typing import Any

#: CVode relative tolerance: a lag driven by ±2 steps stays within 4e-5 of its exact
#: solution (tests/test_fmu.py); FMPy's own default, 1e-5, gave 3e-4.
RELATIVE_TOLERANCE = 1e-6


class _HeldInputs:
    """FMPy's solvers call ``input.apply`` inside their callbacks; the rig's inputs are
    already set and held for the whole tick, so there is nothing to apply."""

    def apply(self, time: float, **_: Any) -> None:
        return None


class MeStepper:
    """One tick ``step(t, dt)`` of an initialised FMI 2.0 or 3.0 model-exchange instance."""

    def __init__(self, fmu: Any, md: Any, t0: float, dt: float) -> None:
        from fmpy.sundials import CVodeSolver

        self.fmu = fmu
        fmi3 = str(md.fmiVersion).startswith("3")
        self._update = fmu.updateDiscreteStates if fmi3 else fmu.newDiscreteStates
        get_dx = fmu.getContinuousStateDerivatives if fmi3 else fmu.getDerivatives
        self.next_event: float | None = None
        self._event_iteration()
        fmu.enterContinuousTimeMode()
        self.needs_completed = bool(md.modelExchange.needsCompletedIntegratorStep)
        self.solver = CVodeSolver(
            nx=md.numberOfContinuousStates, nz=md.numberOfEventIndicators,
            get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
            get_dx=get_dx, get_z=fmu.getEventIndicators,
            get_nominals=fmu.getNominalsOfContinuousStates, set_time=fmu.setTime,
            input=_HeldInputs(), startTime=t0, maxStep=dt,
            relativeTolerance=RELATIVE_TOLERANCE,
        )  # fmt: skip

    def _event_iteration(self) -> None:
        """Event mode: update discrete states until the FMU needs no more."""
        while True:
            (needed, terminate, _nominals, _values, defined, next_time) = self._update()
            if terminate:
                raise RuntimeError("the FMU asked to terminate the simulation")
            if not needed:
                break
        self.next_event = next_time if defined else None

    def step(self, t: float, dt: float) -> None:
        """Integrate [t, t + dt) with the inputs already set (held over the tick)."""
        fmu, solver = self.fmu, self.solver
        end = t + dt
        solver.reset(t)  # the inputs jumped at the tick boundary: restart from the state
        time = t
        while time < end and not math.isclose(time, end, rel_tol=0.0, abs_tol=1e-12):
            target = end
            if self.next_event is not None and time < self.next_event < target:
                target = self.next_event
            state_event, _roots, time = solver.step(time, target)
            fmu.setTime(time)
            step_event = False
            if self.needs_completed:
                step_event, terminate = fmu.completedIntegratorStep()
                if terminate:
                    raise RuntimeError("the FMU asked to terminate the simulation")
            time_event = self.next_event is not None and math.isclose(
                time, self.next_event, rel_tol=0.0, abs_tol=1e-12
            )
            if state_event or time_event or step_event:
                fmu.enterEventMode()
                self._event_iteration()
                fmu.enterContinuousTimeMode()
                solver.reset(time)
