"""Tiny FMUs written in C and compiled by the tests (gcc), so the FMI 3.0 and the model-exchange
paths of rig.model.fmu run against real binaries. Both are a first-order lag tau dy/dt = u - y:
- ``Lag.fmu``, FMI 3.0 co-simulation, stepped exactly (y <- u + (y - u) exp(-h / tau));
  doStep fails with a logged message when |u| > 1e6;
- ``LagME.fmu``, FMI 2.0 model exchange: the state y and its derivative, integrated by the
  importer.
Functions the rig never calls are stubs returning an error (FMPy binds them all).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy

HEADERS = Path(fmpy.__file__).parent / "c-code"
IMPLEMENTED = {
    "fmi3InstantiateCoSimulation", "fmi3FreeInstance", "fmi3EnterInitializationMode",
    "fmi3ExitInitializationMode", "fmi3GetFloat64", "fmi3SetFloat64", "fmi3DoStep",
    "fmi3Terminate", "fmi3GetVersion",
}  # fmt: skip

#: The FMI 3.0 life cycle both C FMUs share (their ``Lag`` struct has a ``time``).
FMI3_LIFECYCLE = r"""
void fmi3FreeInstance(void *m) { free(m); }
int fmi3EnterInitializationMode(void *m, bool td, double tol, double t0, bool sd, double t1) {
    ((Lag *)m)->time = t0; return 0; }
int fmi3ExitInitializationMode(void *m) { return 0; }
int fmi3Terminate(void *m) { return 0; }
"""

SOURCE = (
    r"""
#include <math.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>
typedef void (*log_t)(void *env, int status, const char *category, const char *message);
typedef struct { double time, u, y, tau; void *env; log_t log; } Lag;
const char *fmi3GetVersion(void) { return "3.0"; }
void *fmi3InstantiateCoSimulation(const char *name, const char *token, const char *res,
    bool visible, bool loggingOn, bool eventModeUsed, bool earlyReturnAllowed,
    const unsigned *required, size_t nRequired, void *env, log_t log, void *update) {
    Lag *m = calloc(1, sizeof(Lag)); m->tau = 0.01; m->env = env; m->log = log; return m; }
"""
    + FMI3_LIFECYCLE
    + r"""static double *ref(Lag *m, unsigned vr) {
    switch (vr) { case 0: return &m->time; case 1: return &m->u; case 2: return &m->y;
                  case 3: return &m->tau; default: return NULL; } }
int fmi3GetFloat64(void *m, const unsigned *vr, size_t n, double *v, size_t nv) {
    for (size_t i = 0; i < n; i++) { double *p = ref(m, vr[i]); if (!p) return 3; v[i] = *p; }
    return 0; }
int fmi3SetFloat64(void *m, const unsigned *vr, size_t n, const double *v, size_t nv) {
    for (size_t i = 0; i < n; i++) { double *p = ref(m, vr[i]); if (!p) return 3; *p = v[i]; }
    return 0; }
int fmi3DoStep(void *inst, double t, double h, bool noSet, bool *event, bool *terminate,
               bool *early, double *last) {
    Lag *m = inst;
    *event = false; *terminate = false; *early = false; *last = t;
    if (fabs(m->u) > 1e6) { m->log(m->env, 3, "logStatusError", "input u out of range"); return 3; }
    m->y = m->u + (m->y - m->u) * exp(-h / m->tau);
    m->time = t + h; *last = m->time; return 0; }
"""
)

MODEL = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Lag"
    instantiationToken="{7c4e810f-3df3-4a00-8276-176fa3c9f000}">
  <CoSimulation modelIdentifier="lag" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="u" valueReference="1" causality="input" variability="continuous" start="0"/>
    <Float64 name="y" valueReference="2" causality="output" variability="continuous"/>
    <Float64 name="tau" valueReference="3" causality="parameter" variability="fixed" start="0.01"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="2"/>
  </ModelStructure>
</fmiModelDescription>
"""


def available() -> bool:
    return shutil.which("gcc") is not None


def build_lag_fmu(folder: Path) -> Path:
    """Compile and zip ``Lag.fmu`` (FMI 3.0, x86_64-linux) in ``folder``."""
    names = re.findall(
        r"typedef\s+[\w\s\*]+?\s+(fmi3\w+)TYPE\s*\(", (HEADERS / "fmi3FunctionTypes.h").read_text()
    )
    stubs = "".join(f"int {n}(void) {{ return 3; }}\n" for n in sorted(set(names) - IMPLEMENTED))
    src = folder / "lag.c"
    src.write_text(SOURCE + stubs)
    lib = folder / "lag.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-o", str(lib), str(src), "-lm"],
                   check=True, capture_output=True)  # fmt: skip
    fmu = folder / "Lag.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", MODEL)
        z.write(lib, "binaries/x86_64-linux/lag.so")
    return fmu


ME_SOURCE = r"""
#include <stdlib.h>
typedef struct { double time, u, y, tau; } Lag;
const char *fmi2GetTypesPlatform(void) { return "default"; }
const char *fmi2GetVersion(void) { return "2.0"; }
void *fmi2Instantiate(const char *n, int kind, const char *guid, const char *res,
                      const void *callbacks, int visible, int loggingOn) {
    Lag *m = calloc(1, sizeof(Lag)); m->tau = 0.01; return m; }
void fmi2FreeInstance(void *m) { free(m); }
int fmi2SetupExperiment(void *m, int td, double tol, double t0, int sd, double t1) { return 0; }
int fmi2EnterInitializationMode(void *m) { return 0; }
int fmi2ExitInitializationMode(void *m) { return 0; }
int fmi2Terminate(void *m) { return 0; }
static double *ref(Lag *m, unsigned vr) {
    switch (vr) { case 0: return &m->u; case 1: return &m->y; case 2: return &m->tau;
                  default: return 0; } }
int fmi2GetReal(void *m, const unsigned *vr, size_t n, double *v) {
    for (size_t i = 0; i < n; i++) { double *p = ref(m, vr[i]); if (!p) return 3; v[i] = *p; }
    return 0; }
int fmi2SetReal(void *m, const unsigned *vr, size_t n, const double *v) {
    for (size_t i = 0; i < n; i++) { double *p = ref(m, vr[i]); if (!p) return 3; *p = v[i]; }
    return 0; }
int fmi2SetTime(void *m, double t) { ((Lag *)m)->time = t; return 0; }
int fmi2SetContinuousStates(void *m, const double *x, size_t n) { ((Lag *)m)->y = x[0]; return 0; }
int fmi2GetContinuousStates(void *m, double *x, size_t n) { x[0] = ((Lag *)m)->y; return 0; }
int fmi2GetDerivatives(void *inst, double *dx, size_t n) {
    Lag *m = inst; dx[0] = (m->u - m->y) / m->tau; return 0; }
int fmi2GetNominalsOfContinuousStates(void *m, double *x, size_t n) { x[0] = 1.0; return 0; }
int fmi2GetEventIndicators(void *m, double *z, size_t n) { return 0; }
int fmi2EnterEventMode(void *m) { return 0; }
typedef struct { int needed, terminate, nominals, values, defined; double next; } EventInfo;
int fmi2NewDiscreteStates(void *m, EventInfo *e) {
    e->needed = 0; e->terminate = 0; e->nominals = 0; e->values = 0; e->defined = 0;
    e->next = 0.0; return 0; }
int fmi2EnterContinuousTimeMode(void *m) { return 0; }
int fmi2CompletedIntegratorStep(void *m, int noSet, int *enter, int *terminate) {
    *enter = 0; *terminate = 0; return 0; }
"""

ME_MODEL = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="LagME"
    guid="{2f0c3b1e-8d55-4f3e-9a43-1b8e5b6c7d01}" numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="lagme" completedIntegratorStepNotNeeded="true"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous">
      <Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous"
        initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(y)" valueReference="3" causality="local"
        variability="continuous"><Real derivative="2"/></ScalarVariable>
    <ScalarVariable name="tau" valueReference="2" causality="parameter" variability="fixed">
      <Real start="0.01"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="2"/></Outputs>
    <Derivatives><Unknown index="3"/></Derivatives>
  </ModelStructure>
</fmiModelDescription>
"""


def _build(folder: Path, source: str, version: str, model: str, stem: str, platform: str) -> Path:
    """Compile ``source`` with a stub (returning error) for every other FMI ``version``
    function and zip it with ``model`` as ``{stem}.fmu``."""
    header = (HEADERS / f"fmi{version}FunctionTypes.h").read_text()
    pattern = rf"typedef\s+[\w\s\*]+?\s+fmi{version}(\w+)TYPE\s*\("
    names = {f"fmi{version}" + n for n in re.findall(pattern, header)}
    done = set(re.findall(rf"(fmi{version}\w+)\(", source))
    stubs = "".join(f"int {n}(void) {{ return 3; }}\n" for n in sorted(names - done))
    lower = stem.lower()
    src = folder / f"{lower}.c"
    src.write_text(source + stubs)
    lib = folder / f"{lower}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-o", str(lib), str(src)],
                   check=True, capture_output=True)  # fmt: skip
    fmu = folder / f"{stem}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", model)
        z.write(lib, f"binaries/{platform}/{lower}.so")
    return fmu


def build_lag_me_fmu(folder: Path) -> Path:
    """Compile and zip ``LagME.fmu`` (FMI 2.0 model exchange, linux64) in ``folder``."""
    return _build(folder, ME_SOURCE, "2", ME_MODEL, "LagME", "linux64")


ME3_SOURCE = (
    r"""
#include <stdbool.h>
#include <stdlib.h>
typedef void (*log_t)(void *env, int status, const char *category, const char *message);
typedef struct { double time, u, y, tau, ts, gain; bool switched; } Lag;
const char *fmi3GetVersion(void) { return "3.0"; }
void *fmi3InstantiateModelExchange(const char *name, const char *token, const char *res,
    bool visible, bool loggingOn, void *env, log_t log) {
    Lag *m = calloc(1, sizeof(Lag)); m->tau = 0.01; m->ts = 0.0125; m->gain = 1.0; return m; }
"""
    + FMI3_LIFECYCLE
    + r"""static double *ref(Lag *m, unsigned vr) {
    switch (vr) { case 0: return &m->time; case 1: return &m->u; case 2: return &m->y;
                  case 4: return &m->tau; case 5: return &m->ts; default: return NULL; } }
int fmi3GetFloat64(void *inst, const unsigned *vr, size_t n, double *v, size_t nv) {
    Lag *m = inst;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 3) { v[i] = (m->gain * m->u - m->y) / m->tau; continue; }
        double *p = ref(m, vr[i]); if (!p) return 3; v[i] = *p; }
    return 0; }
int fmi3SetFloat64(void *m, const unsigned *vr, size_t n, const double *v, size_t nv) {
    for (size_t i = 0; i < n; i++) { double *p = ref(m, vr[i]); if (!p) return 3; *p = v[i]; }
    return 0; }
int fmi3SetTime(void *m, double t) { ((Lag *)m)->time = t; return 0; }
int fmi3SetContinuousStates(void *m, const double *x, size_t n) { ((Lag *)m)->y = x[0]; return 0; }
int fmi3GetContinuousStates(void *m, double *x, size_t n) { x[0] = ((Lag *)m)->y; return 0; }
int fmi3GetContinuousStateDerivatives(void *inst, double *dx, size_t n) {
    Lag *m = inst; dx[0] = (m->gain * m->u - m->y) / m->tau; return 0; }
int fmi3GetNominalsOfContinuousStates(void *m, double *x, size_t n) { x[0] = 1.0; return 0; }
int fmi3GetEventIndicators(void *m, double *z, size_t n) { return 0; }
int fmi3GetNumberOfEventIndicators(void *m, size_t *n) { *n = 0; return 0; }
int fmi3GetNumberOfContinuousStates(void *m, size_t *n) { *n = 1; return 0; }
int fmi3EnterEventMode(void *m) { return 0; }
/* a time event at t_switch: the gain of the lag goes from 1 to 2 */
int fmi3UpdateDiscreteStates(void *inst, bool *needed, bool *terminate, bool *nominals,
                             bool *values, bool *defined, double *next) {
    Lag *m = inst;
    if (!m->switched && m->time >= m->ts - 1e-12) { m->switched = true; m->gain = 2.0; }
    *needed = false; *terminate = false; *nominals = false; *values = false;
    *defined = !m->switched; *next = m->ts; return 0; }
int fmi3EnterContinuousTimeMode(void *m) { return 0; }
int fmi3CompletedIntegratorStep(void *m, bool noSet, bool *enter, bool *terminate) {
    *enter = false; *terminate = false; return 0; }
"""
)

ME3_MODEL = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Lag3ME"
    instantiationToken="{5b0d7e2a-6c1f-4f0e-9d3b-2a4c6e8f0a13}">
  <ModelExchange modelIdentifier="lag3me"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="u" valueReference="1" causality="input" variability="continuous" start="0"/>
    <Float64 name="y" valueReference="2" causality="output" variability="continuous"
        initial="exact" start="0"/>
    <Float64 name="der(y)" valueReference="3" causality="local" variability="continuous"
        derivative="2"/>
    <Float64 name="tau" valueReference="4" causality="parameter" variability="fixed" start="0.01"/>
    <Float64 name="t_switch" valueReference="5" causality="parameter" variability="fixed"
        start="0.0125"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="2"/>
    <ContinuousStateDerivative valueReference="3"/>
  </ModelStructure>
</fmiModelDescription>
"""


def build_lag_me3_fmu(folder: Path) -> Path:
    """Compile and zip ``Lag3ME.fmu`` (FMI 3.0 model exchange, x86_64-linux) in ``folder``: the
    lag tau dy/dt = g u - y whose gain g steps from 1 to 2 at the time event t_switch."""
    return _build(folder, ME3_SOURCE, "3", ME3_MODEL, "Lag3ME", "x86_64-linux")
