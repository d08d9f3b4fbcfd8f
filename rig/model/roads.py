"""Road inputs of section 4: bump (eq 60), random ISO 8608 (eq 61), periodic (eq 62), flat.

``road.at(t)`` returns ``(zr_f, zr_f_dot, zr_r, zr_r_dot)`` in m and m/s as plain floats, C1 in t
so that solve_ivp sees a continuous tire force. Every evaluation goes through one compiled kernel,
``road_at(kind, rp, table, t)`` (rig.jit), which the plant step and the compiled simulator call
directly; the classes only build its arguments and check the random road's length.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from rig.errors import RigError
from rig.jit import jit
from rig.model.params import RoadParams, VehicleParams
from rig.model.scenario import Scenario

RoadSample = tuple[float, float, float, float]
FloatArray = npt.NDArray[np.float64]

#: Road kinds as the compiled kernels know them (``road_at``'s first argument).
FLAT, BUMP, PERIODIC, RANDOM = 0, 1, 2, 3
#: Columns of the random road's coefficient table (quintic Hermite per grid interval).
TABLE_COLUMNS = 11
_NO_TABLE = np.zeros((1, TABLE_COLUMNS))


@jit(inline=True)
def _bump_one(rp: FloatArray, t: float) -> tuple[float, float]:
    """Eq 60 at one wheel; rp = [t0, t1, half height, w, delay]."""
    if t < rp[0] or t > rp[1]:
        return 0.0, 0.0
    arg = rp[3] * (t - rp[0])  # cos(8 pi t) = cos(8 pi (t - 1)) for t0 = 1 s
    return rp[2] * (1.0 - math.cos(arg)), rp[2] * rp[3] * math.sin(arg)


@jit(inline=True)
def _random_one(table: FloatArray, u: float) -> tuple[float, float]:
    """(z in m, dz/dt in m/s) at u = x/dx grid units; NaN past the table (callers check)."""
    if u <= 0.0:
        return 0.0, 0.0
    i = int(u)
    if i >= table.shape[0]:
        return math.nan, math.nan
    s = u - i
    c = table[i]
    return (
        c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5])))),
        c[6] + s * (c[7] + s * (c[8] + s * (c[9] + s * c[10]))),
    )


@jit(inline=True)
def road_at(kind: int, rp: FloatArray, table: FloatArray, t: float) -> RoadSample:
    """(zr_f, zr_f_dot, zr_r, zr_r_dot) of road ``kind`` at t [s]: the one road evaluation.

    bump rp = [t0, t1, half, w, delay]; periodic rp = [amp0, w0, amp1, w1, ...];
    random rp = [nodes per s, rear delay in nodes] with ``table`` its coefficients.
    """
    if kind == BUMP:
        zf, zfd = _bump_one(rp, t)
        zr, zrd = _bump_one(rp, t - rp[4])
        return (zf, zfd, zr, zrd)
    if kind == PERIODIC:
        z = 0.0
        zd = 0.0
        for j in range(rp.shape[0] // 2):
            amp = rp[2 * j]
            w = rp[2 * j + 1]
            z += amp * math.sin(w * t)
            zd += amp * w * math.cos(w * t)
        return (z, zd, z, zd)
    if kind == RANDOM:
        u = t * rp[0]
        zf, zfd = _random_one(table, u)
        zr, zrd = _random_one(table, u - rp[1])
        return (zf, zfd, zr, zrd)
    return (0.0, 0.0, 0.0, 0.0)


@jit
def road_at_many(kind: int, rp: FloatArray, table: FloatArray, t: FloatArray) -> FloatArray:
    """``road_at`` for every time of ``t``: shape (len(t), 4)."""
    out = np.empty((t.shape[0], 4))
    for j in range(t.shape[0]):
        out[j, 0], out[j, 1], out[j, 2], out[j, 3] = road_at(kind, rp, table, t[j])
    return out


class Road(Protocol):
    """What the plant needs from a road: its kernel arguments and the plain-call views."""

    kind: int
    rp: FloatArray
    table: FloatArray

    def at(self, t: float) -> RoadSample: ...

    def at_many(self, t: FloatArray) -> FloatArray:
        """``at`` for many times at once: shape (len(t), 4)."""
        ...

    def check(self, t: float) -> None:
        """Raise a RigError naming the problem if the road has no value at t [s]."""
        ...

    def breakpoints(self) -> list[float]:
        """Times in s where the road's second derivative jumps (solve_ivp restarts there)."""
        ...


class _KernelRoad:
    """``at``/``at_many`` through ``road_at`` with this road's (kind, rp, table)."""

    kind = FLAT
    rp: FloatArray = np.zeros(1)
    table: FloatArray = _NO_TABLE

    def at(self, t: float) -> RoadSample:
        self.check(t)
        return road_at(self.kind, self.rp, self.table, float(t))

    def at_many(self, t: FloatArray) -> FloatArray:
        t = np.ascontiguousarray(t, dtype=np.float64)
        if t.size:
            self.check(float(t.max()))
        return road_at_many(self.kind, self.rp, self.table, t)

    def check(self, t: float) -> None:
        return None

    def breakpoints(self) -> list[float]:
        return []


class FlatRoad(_KernelRoad):
    """zr = 0 on both wheels."""


class BumpRoad(_KernelRoad):
    """Eq 60: zr = hb/2 (1 - cos 8 pi t) on [1, 1.25] s; rear delayed by (a+b)/V (sec 4.1)."""

    kind = BUMP

    def __init__(self, params: RoadParams, vehicle: VehicleParams) -> None:
        self.t0 = params.bump_start
        self.t1 = params.bump_end
        self.half = 0.5 * params.bump_height
        self.w = 2.0 * math.pi / (params.bump_end - params.bump_start)  # rad/s, 8 pi for eq 60
        self.delay = vehicle.wheelbase / params.bump_speed  # s, 0.216 s at 45 km/h
        self.rp = np.array([self.t0, self.t1, self.half, self.w, self.delay])

    def breakpoints(self) -> list[float]:
        return [self.t0, self.t1, self.t0 + self.delay, self.t1 + self.delay]


class PeriodicRoad(_KernelRoad):
    """Eq 62: sum of sines, the same on both wheels (as printed)."""

    kind = PERIODIC

    def __init__(self, params: RoadParams) -> None:
        self.terms = [
            (amp, 2.0 * math.pi * f)
            for amp, f in zip(params.periodic_amplitudes, params.periodic_freqs_hz, strict=True)
        ]
        self.rp = np.array([v for term in self.terms for v in term], dtype=np.float64)


def synthesize_profile(
    params: RoadParams, length: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Spatial profile z(x), slope z' and curvature z'' on a uniform grid (eq 61).

    Spectral synthesis: one-sided displacement PSD Gq(n) = Gq(n0) (n/n0)^-c for
    n_min <= n <= n_max (zero outside), uniform random phases from ``seed``; the derivatives
    come from the same spectrum (exact at the nodes). Returns (z in m, z' in m/m, z'' in 1/m,
    grid step in m); the profile is not yet ramped in.
    """
    dx = params.grid_step
    n_pts = 1 << max(10, math.ceil(math.log2(length / dx + 2.0)))  # power of 2, covers length
    dn = 1.0 / (n_pts * dx)  # 1/m, frequency resolution
    n = np.arange(n_pts // 2 + 1) * dn
    lo, hi = np.searchsorted(n, params.n_min), np.searchsorted(n, params.n_max, side="right")
    band = slice(int(lo), int(hi))  # n_min <= n <= n_max: the lines with power
    phase = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, n.size)
    nb = n[band]
    amp = np.sqrt(2.0 * (params.gq_n0 * (nb / params.n0) ** (-params.waviness)) * dn)  # m
    # irfft scaling: z = sum amp cos(...). Only the band's lines are computed; outside it the
    # spectra are +0 where amp = 0 made signed zeros: a zero term changes no sum, so the
    # profile has the same bits (an output of exactly 0 could differ in its sign alone)
    spec = np.zeros(n.size, dtype=complex)
    spec[band] = 0.5 * n_pts * amp * np.exp(1j * phase[band])
    jw = 2j * math.pi * nb
    line = spec[band]
    spectra = np.zeros((3, n.size), dtype=complex)
    spectra[0] = spec
    spectra[1, band] = jw * line
    spectra[2, band] = jw * jw * line
    z, slope, curv = (np.fft.irfft(s, n=n_pts) for s in spectra)
    return z, slope, curv, dx


class RandomRoad(_KernelRoad):
    """Eq 61 profile driven at V; rear wheel delayed by (a+b)/V; smooth start by a C2 ramp.

    The profile is tabulated (value, slope, curvature) on a fine spatial grid and evaluated by
    quintic Hermite interpolation: C2 in t, so solve_ivp's right-hand side is C1 (a C1 cubic
    Hermite road made DOP853 take 13x more evaluations), and still plain-float cheap.
    """

    kind = RANDOM

    def __init__(
        self, params: RoadParams, vehicle: VehicleParams, duration: float, seed: int
    ) -> None:
        self.speed = params.random_speed  # m/s
        self.delay = vehicle.wheelbase / self.speed  # s, rear behind front
        t = random_table(params, duration, seed)
        self.dx, self.x_end, self.profile_x, self.profile_z, self.table = t
        k = self.speed / self.dx  # d s / d t in 1/s
        self._rate = k  # nodes per second
        self._delay_nodes = self.delay * k
        self.rp = np.array([self._rate, self._delay_nodes])

    def check(self, t: float) -> None:
        """The table ends at ``x_end``: a RigError past it (the road was made too short)."""
        self._check_u(t * self._rate)

    def _check_u(self, u: float) -> None:
        if u > 0.0 and int(u) >= self.table.shape[0]:
            raise RigError(
                f"random road evaluated at x = {u * self.dx:.1f} m beyond its {self.x_end:.1f} m:"
                " make the road with the run's duration"
            )

    def _eval(self, u: float) -> tuple[float, float]:
        """(z in m, dz/dt in m/s) at u = x/dx grid units."""
        self._check_u(u)
        return _random_one(self.table, float(u))

    def profile(self, x: float) -> tuple[float, float]:
        """z(x) in m and dz/dx in m/m; zero before x = 0, error past the tabulated length."""
        z, zd = self._eval(x / self.dx)
        return z, zd / self.speed


class RandomTable(NamedTuple):
    """A random road's profile and its quintic Hermite table (``RandomRoad``)."""

    dx: float  # m, grid step
    x_end: float  # m, the last node
    x: FloatArray  # m, the nodes
    z: FloatArray  # m, the ramped profile at the nodes
    table: FloatArray  # (nodes - 1, 11) coefficients per interval


@lru_cache(maxsize=16)
def random_table(params: RoadParams, duration: float, seed: int) -> RandomTable:
    """The random road of ``params``, ``duration`` (s) and ``seed``, synthesised once per
    process: every run of a matrix or campaign with the same road shares it (the arrays are
    shared: nothing may write to them). Bit for bit what the synthesis makes."""
    speed = params.random_speed  # m/s
    length = speed * (duration + 1.0) + 4.0 * params.grid_step  # m, margin of 1 s
    z, z1, z2, dx = synthesize_profile(params, length, seed)
    n_used = min(z.size, math.ceil(length / dx) + 2)
    z, z1, z2 = z[:n_used], z1[:n_used], z2[:n_used]
    x: FloatArray = np.arange(n_used, dtype=np.float64) * dx
    ramp_len = params.ramp_in * speed  # m
    if ramp_len > 0.0:
        z, z1, z2 = _ramped(x, z, z1, z2, ramp_len)
    table = np.empty((n_used - 1, TABLE_COLUMNS))
    hermite_table(z, z1, z2, dx, speed / dx, table)
    return RandomTable(dx, (n_used - 1) * dx, x, z, table)


@jit
def hermite_table(
    z: FloatArray, z1: FloatArray, z2: FloatArray, dx: float, k: float, table: FloatArray
) -> None:
    """Per interval, the quintic Hermite of (z, z', z'') at both ends as a polynomial in
    s = (x - x_i)/dx (Horner: about 20 flops per call), and its slope's coefficients in m/s
    (``k``: nodes per second); one row of ``table`` per interval. Each column is the numpy
    expression it replaces, operation for operation (tests/test_roads.py checks the bits)."""
    for i in range(table.shape[0]):
        p0, p1 = z[i], z[i + 1]
        m0, m1 = z1[i] * dx, z1[i + 1] * dx
        c0, c1 = z2[i] * dx * dx, z2[i + 1] * dx * dx
        dp = p1 - p0
        a3 = 10.0 * dp - 6.0 * m0 - 4.0 * m1 - 1.5 * c0 + 0.5 * c1
        a4 = -15.0 * dp + 8.0 * m0 + 7.0 * m1 + 1.5 * c0 - c1
        a5 = 6.0 * dp - 3.0 * m0 - 3.0 * m1 - 0.5 * c0 + 0.5 * c1
        row = table[i]
        row[0], row[1], row[2], row[3], row[4], row[5] = p0, m0, 0.5 * c0, a3, a4, a5
        row[6], row[7] = k * m0, k * c0
        row[8], row[9], row[10] = 3.0 * k * a3, 4.0 * k * a4, 5.0 * k * a5


def _ramped(
    x: FloatArray, z: FloatArray, z1: FloatArray, z2: FloatArray, ramp_len: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(z, z', z'') times the smootherstep ramp w(s) = 10s^3 - 15s^4 + 6s^5 over
    ``ramp_len`` (w, w', w'' = 0 at both ends). Beyond the ramp w = 1 and w' = w'' = 0, so
    the products are the profile itself: computed on the ramp's nodes only, bit for bit the
    same wherever z', z'' are not zero (a zero could differ in its sign; then every node)."""
    end = int(np.searchsorted(x, ramp_len, side="left"))  # x[end:] >= ramp_len: s = 1
    if not (np.all(z1[end:] != 0.0) and np.all(z2[end:] != 0.0)):
        end = x.size
    s = np.minimum(x[:end] / ramp_len, 1.0)
    w = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
    w1 = 30.0 * s * s * (1.0 - s) ** 2 / ramp_len
    w2 = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / ramp_len**2
    h, h1, h2 = z[:end], z1[:end], z2[:end]
    out = z.copy(), z1.copy(), z2.copy()
    out[0][:end] = w * h
    out[1][:end] = w1 * h + w * h1
    out[2][:end] = w2 * h + 2.0 * w1 * h1 + w * h2
    return out


def make_road(
    source: Scenario | RoadParams,
    vehicle: VehicleParams | None = None,
    duration: float | None = None,
    *,
    kind: str | None = None,
) -> Road:
    """The road of a scenario, or of ``RoadParams`` with an explicit ``kind``."""
    if isinstance(source, Scenario):
        params = source.road_params
        kind = kind or source.road
        vehicle = vehicle or source.vehicle
        duration = duration if duration is not None else source.duration
    else:
        params = source
        if kind is None:
            raise RigError("make_road(RoadParams) needs kind= bump|random|periodic|flat")
    vehicle = vehicle or VehicleParams()
    if kind == "flat":
        return FlatRoad()
    if kind == "bump":
        return BumpRoad(params, vehicle)
    if kind == "periodic":
        return PeriodicRoad(params)
    if kind == "random":
        if duration is None:
            raise RigError("the random road needs the run's duration")
        return RandomRoad(params, vehicle, duration, params.seed)
    raise RigError(f"road {kind!r} is not valid: use one of bump|random|periodic|flat")
