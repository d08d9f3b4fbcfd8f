"""An FMU as the rig's plant, through FMPy: one ``doStep`` per tick, inputs held over the tick.

Why FMPy: it loads FMI 2.0 and 3.0 FMUs in-process (ctypes, no server), validates the model
description, and runs on Linux, macOS and Windows; a ``doStep`` of a small FMU costs a few
microseconds, well inside a 1 ms tick (docs/fmu.md). The plant's tick semantics are the
built-in plant's (docs/architecture.md): outputs at t_k are read before the step (the sensor
frame of tick k), the tick's inputs are set and held over ``[t_k, t_k + dt)``, then one
``doStep(t_k, dt)``.

Co-simulation FMUs (FMI 2.0 and 3.0) are supported, and model-exchange FMUs (FMI 2.0, 3.0), which
FMPy's CVode solver integrates over each tick instead of ``doStep`` (rig.model.fmu_me).
Every failure is one line naming the FMU, the variable and the simulated time
(``RigError``), with the FMU's own last log message.
"""

from __future__ import annotations

import itertools
import math
import shutil
import tempfile
import weakref
from collections.abc import Mapping, Sequence
from ctypes import byref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.errors import RigError
from rig.typechecking import StringPathLike

#: Start values may be any of these; each must match the variable's FMI type.
StartValue = float | int | bool | str
_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
_ERROR, _FATAL = 3, 4  # fmi2Status / fmi3Status codes


# FMI 2.0 log messages. FMPy's printf-formatting proxy (fmpy.logging.addLoggerProxy) keeps ONE
# process-wide pointer to the Python logger of the instance set up last, and every FMI 2.0
# instance's messages go through it. So the rig installs one logger for the whole process
# (never freed: a per-plant one was freed with the newest plant while an older plant could
# still log through it, a segfault) and finds the plant by the componentEnvironment it passed.
_PLANTS: weakref.WeakValueDictionary[int, FmuPlant] = weakref.WeakValueDictionary()
_ENV = itertools.count(1)
_LOGGER2: Any = None


def _log2(env: int | None, _name: bytes, status: int, category: bytes, msg: bytes) -> None:
    plant = _PLANTS.get(env or 0)
    if plant is not None:
        plant._on_log(status, category, msg)


def _fmi2_logger() -> Any:
    global _LOGGER2
    if _LOGGER2 is None:
        from fmpy import fmi2

        _LOGGER2 = fmi2.fmi2CallbackLoggerTYPE(_log2)
    return _LOGGER2


@dataclass(frozen=True)
class FmuVariable:
    name: str
    type: str  # Real | Integer | Boolean | String (FMI 2 names; FMI 3 Float64 -> Real)
    causality: str  # input | output | parameter | local | ...
    vr: int
    start: Any = None


@dataclass(frozen=True)
class FmuInfo:
    """What the rig needs from an FMU's modelDescription.xml."""

    path: Path
    name: str
    fmi_version: str
    co_simulation: bool
    model_exchange: bool
    variables: Mapping[str, FmuVariable]

    def names(self, *causalities: str) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables.values() if v.causality in causalities)

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.names("input")

    @property
    def outputs(self) -> tuple[str, ...]:
        """Readable every tick: outputs and locals (FMI lets a master read both)."""
        return self.names("output", "local")

    @property
    def parameters(self) -> tuple[str, ...]:
        return self.names("parameter")


def _type_name(t: str) -> str:
    return {"Float64": "Real", "Float32": "Real", "Int32": "Integer", "Int64": "Integer"}.get(t, t)


def describe(path: StringPathLike) -> FmuInfo:
    """Read an FMU's model description; errors name the file and what to do."""
    from fmpy import read_model_description

    p = Path(path)
    if not p.is_file():
        raise RigError(f"FMU {p} not found: check the --fmu path")
    try:
        md = read_model_description(str(p), validate=True)
    except Exception as exc:  # fmpy raises many kinds for a broken file; all are the FMU's
        raise RigError(f"FMU {p} could not be read: {str(exc).splitlines()[0]}") from None
    variables = {
        v.name: FmuVariable(v.name, _type_name(v.type), v.causality, v.valueReference, v.start)
        for v in md.modelVariables
    }
    return FmuInfo(
        path=p,
        name=md.modelName,
        fmi_version=md.fmiVersion,
        co_simulation=md.coSimulation is not None,
        model_exchange=md.modelExchange is not None,
        variables=variables,
    )


class FmuPlant:
    """One instance of a co-simulation FMU, stepped by the rig's tick loop.

    ``inputs``/``outputs`` name the Real variables written/read every tick (in that order);
    ``start`` sets parameters and start values before initialisation.
    """

    def __init__(
        self,
        path: StringPathLike,
        dt: float,
        *,
        inputs: Sequence[str],
        outputs: Sequence[str],
        start: Mapping[str, StartValue] | None = None,
        instance_name: str = "plant",
        info: FmuInfo | None = None,
    ) -> None:
        self.info = info if info is not None else describe(path)
        self.path = self.info.path
        self.dt = dt
        self.t = 0.0
        self.tick = 0
        self.log: list[str] = []  # the FMU's own log messages (last ones name the cause)
        where = f"FMU {self.path.name}"
        #: model exchange (FMI 2.0, 3.0): FMPy's CVode integrates each tick (rig.model.fmu_me)
        self.model_exchange = not self.info.co_simulation
        if self.model_exchange and not self.info.model_exchange:
            raise RigError(
                f"{where} has neither a co-simulation nor a model-exchange interface; export "
                "it for co-simulation or model exchange (FMI 2.0 or 3.0)"
            )
        self._in = tuple(self._real(n, where, ("input",)) for n in inputs)
        self._out = tuple(self._real(n, where, ()) for n in outputs)
        self.input_names, self.output_names = tuple(inputs), tuple(outputs)
        self._fmi3 = self.info.fmi_version.startswith("3")
        self._dir = tempfile.mkdtemp(prefix="canrig-fmu-")
        self._fmu: Any = None
        #: worst of error (3) / fatal (4) a call returned: decides what close() may still call
        self._worst = 0
        self._vrs: dict[tuple[str, ...], list[int]] = {}
        from fmpy.fmi1 import FMICallException

        self._call_error = FMICallException
        try:
            self._instantiate(instance_name)
            self._initialise(dict(start or {}), where)
        except BaseException:
            self.close()
            raise

    def _real(self, name: str, where: str, causalities: tuple[str, ...]) -> int:
        v = self.info.variables.get(name)
        if v is None:
            raise RigError(f"{where} has no variable {name!r}: fix the map or the FMU")
        if causalities and v.causality not in causalities:
            raise RigError(f"{where}: variable {name!r} is {v.causality}, not an input")
        if v.type != "Real":
            raise RigError(f"{where}: variable {name!r} is {v.type}; the rig maps Real variables")
        return v.vr

    def _on_log(self, status: int, category: bytes | None, message: bytes | None) -> None:
        raw = (message or b"").decode("utf-8", "replace")
        text = ": ".join(line.strip() for line in raw.splitlines() if line.strip())
        if text:
            self.log.append(f"[{_STATUS[status] if 0 <= status < 6 else status}] {text}")
            del self.log[:-20]

    def _instantiate(self, instance_name: str) -> None:
        from fmpy import extract

        extract(str(self.path), self._dir)
        md_id = self._model_identifier()
        if self._fmi3:
            from fmpy.fmi3 import FMU3Model, FMU3Slave

            def log3(_env: Any, status: int, category: bytes, message: bytes) -> None:
                self._on_log(status, category, message)

            self._fmu = (FMU3Model if self.model_exchange else FMU3Slave)(
                guid=self._guid, unzipDirectory=self._dir, modelIdentifier=md_id,
                instanceName=instance_name,
            )  # fmt: skip
            self._fmu.instantiate(loggingOn=False, logMessage=log3)
            self._get, self._set = self._fmu.getFloat64, self._fmu.setFloat64
        else:
            from fmpy import fmi2

            env = next(_ENV)
            _PLANTS[env] = self
            callbacks = fmi2.fmi2CallbackFunctions()
            callbacks.logger = _fmi2_logger()
            callbacks.componentEnvironment = env
            callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
            callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
            try:  # formats the FMU's printf-style messages (FMPy's own logger proxy)
                from fmpy.logging import addLoggerProxy

                addLoggerProxy(byref(callbacks))
            except Exception:  # noqa: S110 - messages arrive unformatted, nothing lost
                pass
            self._callbacks = callbacks  # keep the C callbacks alive as long as the FMU
            kind = fmi2.FMU2Model if self.model_exchange else fmi2.FMU2Slave
            self._fmu = kind(
                guid=self._guid, unzipDirectory=self._dir, modelIdentifier=md_id,
                instanceName=instance_name,
            )  # fmt: skip
            self._fmu.instantiate(callbacks=callbacks, loggingOn=True)
            self._get, self._set = self._fmu.getReal, self._fmu.setReal

    def _model_identifier(self) -> str:
        from fmpy import read_model_description

        self._md = md = read_model_description(str(self.path), validate=False)
        self._guid = md.guid if md.guid is not None else md.instantiationToken
        interface = md.modelExchange if self.model_exchange else md.coSimulation
        return str(interface.modelIdentifier)

    def _initialise(self, start: dict[str, StartValue], where: str) -> None:
        fmu = self._fmu
        if not self._fmi3:
            fmu.setupExperiment(startTime=0.0)
        self._apply_start(start, where)
        self._call("initialisation", lambda: fmu.enterInitializationMode(startTime=0.0)
                   if self._fmi3 else fmu.enterInitializationMode())  # fmt: skip
        self._call("initialisation", fmu.exitInitializationMode)
        if self.model_exchange:
            from rig.model.fmu_me import MeStepper

            self._me_step = self._call(
                "initialisation", lambda: MeStepper(fmu, self._md, 0.0, self.dt)
            ).step

    def _apply_start(self, start: dict[str, StartValue], where: str) -> None:
        for name, value in start.items():
            v = self.info.variables.get(name)
            if v is None:
                raise RigError(f"{where} has no variable {name!r} to set a start value of")
            setter = {
                "Real": "setFloat64" if self._fmi3 else "setReal",
                "Integer": "setInt32" if self._fmi3 else "setInteger",
                "Boolean": "setBoolean",
                "String": "setString",
            }.get(v.type)
            ok = {
                "Real": isinstance(value, int | float) and not isinstance(value, bool),
                "Integer": isinstance(value, int) and not isinstance(value, bool),
                "Boolean": isinstance(value, bool),
                "String": isinstance(value, str),
            }.get(v.type, False)
            if setter is None or not ok:
                raise RigError(f"{where}: start value {name} = {value!r} does not fit its FMI "
                               f"type {v.type}")  # fmt: skip
            payload: Any = float(value) if v.type == "Real" else value
            fn = getattr(self._fmu, setter)
            self._call(f"setting {name} = {value!r}", lambda f=fn, r=v.vr, p=payload: f([r], [p]))

    def _call(self, what: str, fn: Any) -> Any:
        from fmpy.fmi1 import FMICallException

        try:
            return fn()
        except FMICallException as exc:
            self._failed(exc)
            raise self._error(f"{what} failed ({_status(exc)})") from None

    def _failed(self, exc: Any) -> None:
        status = getattr(exc, "status", None)
        if status in (_ERROR, _FATAL):
            self._worst = max(self._worst, status)

    def _error(self, what: str) -> RigError:
        log = f": FMU says {self.log[-1]}" if self.log else ""
        return RigError(
            f"FMU {self.path.name} at t = {self.t:.6f} s (tick {self.tick}): {what}{log}"
        )

    # --------------------------------------------------------------------- per tick
    def read(self) -> list[float]:
        """The outputs at t_k, in ``outputs`` order (the sensor frame of tick k)."""
        values = (
            self._call("reading the outputs", lambda: self._get(self._out)) if self._out else []
        )
        for name, value in zip(self.output_names, values, strict=True):
            if not math.isfinite(value):
                raise self._error(f"output {name!r} is {value}")
        return list(values)

    def step(self, inputs: Sequence[float]) -> None:
        """Hold ``inputs`` over [t_k, t_k + dt) and advance one tick (one ``doStep``)."""
        FMICallException = self._call_error  # noqa: N806 - an exception class, looked up once
        if self._in:
            self._set(self._in, list(inputs))
        try:
            if self.model_exchange:
                self._me_step(self.t, self.dt)
            else:
                self._fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=self.dt)
        except (FMICallException, RuntimeError) as exc:
            if isinstance(exc, FMICallException):
                self._failed(exc)
            given = ", ".join(f"{n} = {v:g}" for n, v in zip(self.input_names, inputs, strict=True))
            what = "doStep" if not self.model_exchange else "the model-exchange step (CVode)"
            cause = _status(exc) if isinstance(exc, FMICallException) else str(exc)
            raise self._error(f"{what} failed ({cause}) with {given or 'no inputs'}") from None
        self.tick += 1
        self.t = self.tick * self.dt  # no drift from summing dt

    def get(self, names: Sequence[str]) -> list[float]:
        """Any Real variables by name (e.g. for a record), now."""
        key = tuple(names)
        vrs = self._vrs.get(key)
        if vrs is None:
            vrs = self._vrs[key] = [self._real(n, f"FMU {self.path.name}", ()) for n in names]
        return list(self._call(f"reading {', '.join(key)}", lambda: self._get(vrs)))

    def close(self) -> None:
        """Terminate and free the instance, remove the unpacked files. Idempotent.

        Only what the FMI allows after the worst status seen: after error no
        ``terminate`` (free only), after fatal no call at all (the instance is abandoned)."""
        fmu, self._fmu = self._fmu, None
        if fmu is not None and self._worst >= _FATAL:
            # After fatal the FMI (2.0 and 3.0) forbids any further call, and pythonfmu 0.7.0
            # has already released its Python objects on the exception: terminate/freeInstance
            # used them after free and released them twice, corrupting the heap for a later
            # garbage collection (docs/fmu.md). The instance is leaked; its library is still
            # unloaded (not an FMI call): a pythonfmu library loaded at exit aborts the process.
            try:
                fmu.freeLibrary()
            except Exception:  # noqa: S110 - a library that cannot be unloaded stays loaded
                pass
        elif fmu is not None:
            if self._worst < _ERROR:
                try:
                    fmu.terminate()
                except Exception:  # noqa: S110 - a refusing instance is still freed below
                    pass
            try:
                fmu.freeInstance()
            except Exception:  # noqa: S110
                pass
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _status(exc: Any) -> str:
    status = getattr(exc, "status", None)
    return _STATUS[status] if isinstance(status, int) and 0 <= status < 6 else str(exc)
