"""Roads of section 4: bump (eq 60), ISO 8608 random (eq 61), periodic (eq 62), flat."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import welch

from rig.errors import RigError
from rig.model.params import ISO8608_GQ_N0, RoadParams, VehicleParams
from rig.model.roads import RandomRoad, make_road, random_table, synthesize_profile
from rig.model.scenario import Scenario

V = VehicleParams()
P = RoadParams()
DELAY_BUMP = 2.7 / (45.0 / 3.6)  # s, (a+b)/V = 0.216 s (sec 4.1)
DELAY_RANDOM = 2.7 / (72.0 / 3.6)  # s, 0.135 s


def test_bump_eq_60() -> None:
    road = make_road(P, V, kind="bump")
    assert road.at(0.999) == (0.0, 0.0, 0.0, 0.0)
    zf, zfd, _, _ = road.at(1.125)  # top of the bump: hb
    assert zf == pytest.approx(0.02) and zfd == pytest.approx(0.0, abs=1e-12)
    t = 1.07
    assert road.at(t)[0] == pytest.approx(0.01 * (1.0 - math.cos(8.0 * math.pi * t)))
    assert road.at(1.2501)[0] == 0.0
    h = 1e-6
    assert road.at(t)[1] == pytest.approx((road.at(t + h)[0] - road.at(t - h)[0]) / (2 * h))


@pytest.mark.parametrize("kind, delay", [("bump", DELAY_BUMP), ("random", DELAY_RANDOM)])
def test_rear_wheel_is_delayed_by_wheelbase_over_speed(kind: str, delay: float) -> None:
    road = make_road(P, V, 5.0, kind=kind)
    for t in np.linspace(0.5, 4.0, 97):
        zf, zfd, _, _ = road.at(float(t))
        _, _, zr, zrd = road.at(float(t) + delay)
        assert zr == pytest.approx(zf, abs=1e-12) and zrd == pytest.approx(zfd, abs=1e-10)
    # the front wheel is already on the road input while the rear has not reached it yet
    start = P.bump_start if kind == "bump" else 0.0  # s, where the front input begins
    zf, _, zr, zrd = road.at(start + 0.5 * delay)
    assert zf != 0.0 and (zr, zrd) == (0.0, 0.0)
    assert road.at(start + 1.5 * delay)[2] != 0.0  # and the rear has, one delay later


def test_periodic_eq_62_same_on_both_wheels() -> None:
    road = make_road(P, V, kind="periodic")
    t = 0.37
    z = 0.0254 * math.sin(2 * math.pi * t) + 0.005 * math.sin(10.5 * math.pi * t)
    z += 0.001 * math.sin(21.5 * math.pi * t)
    zf, zfd, zr, zrd = road.at(t)
    assert zf == pytest.approx(z, rel=1e-12) and (zr, zrd) == (zf, zfd)
    h = 1e-6
    assert zfd == pytest.approx((road.at(t + h)[0] - road.at(t - h)[0]) / (2 * h), rel=1e-6)


@pytest.mark.parametrize("kind", ["flat", "bump", "periodic", "random"])
def test_at_many_gives_the_same_floats_as_at(kind: str) -> None:
    road = make_road(P, V, 4.0, kind=kind)
    t = np.arange(0, 4000, dtype=np.float64) * 0.001 + 0.0004
    assert np.array_equal(road.at_many(t), np.array([road.at(float(x)) for x in t]))


def test_flat() -> None:
    assert make_road(P, V, kind="flat").at(3.0) == (0.0, 0.0, 0.0, 0.0)


def _random(params: RoadParams, duration: float = 30.0) -> RandomRoad:
    road = make_road(params, V, duration, kind="random")
    assert isinstance(road, RandomRoad)
    return road


def test_random_psd_matches_iso8608_over_the_band() -> None:
    """Welch PSD of zr_f(t) sampled off the grid (0.7 ms) vs Gq(n) of eq 61, by octave band.

    Tolerance: 10 % per octave from 0.044 1/m up to n_max; 30 % for the two lowest octaves
    together (0.011-0.044 1/m: only ~3000 m of road, so few independent long waves).
    """
    duration = 150.0  # s: 3000 m of road, ~36 Welch segments of 164 m
    road = _random(P, duration)
    dt = 0.0007  # s, not a multiple of the 1 ms node spacing: tests the interpolation too
    t = np.arange(P.ramp_in + 0.5, duration, dt)
    at = road.at
    z = np.array([at(float(tk))[0] for tk in t])
    speed = P.random_speed
    f, pxx = welch(z, fs=1.0 / dt, nperseg=1 << 15)
    n = f / speed  # 1/m, n = f/V (sec 4.2)
    gq = pxx * speed  # temporal PSD (m^2/Hz) to spatial (m^3)
    dn = n[1] - n[0]

    def ratio(lo: float, hi: float) -> float:
        band = (n >= lo) & (n < hi)
        measured = float(np.sum(gq[band]) * dn)
        # integral of Gq(n0) (n/n0)^-2 over the band (eq 61, c = 2)
        return measured / (P.gq_n0 * P.n0**2 * (1.0 / lo - 1.0 / hi))

    assert ratio(0.011, 0.044) == pytest.approx(1.0, abs=0.3)
    lo = 0.044
    while lo < 2.8:
        hi = min(2.0 * lo, 2.83)
        assert ratio(lo, hi) == pytest.approx(1.0, abs=0.1), (lo, hi)
        lo = hi
    assert ratio(2.9, 4.0) < 1e-3  # nothing synthesised above the band
    # point check at n0 itself (eq 61's reference): mean over 0.08..0.125 1/m
    near = (n > 0.08) & (n < 0.125)
    assert float(np.mean(gq[near] * (n[near] / P.n0) ** 2)) == pytest.approx(P.gq_n0, rel=0.2)


def test_random_road_is_c1_smooth_start_and_seeded() -> None:
    road = _random(P, 10.0)
    assert road.at(0.0) == (0.0, 0.0, 0.0, 0.0)
    assert abs(road.at(0.05)[0]) < 1e-5  # smootherstep ramp: tiny at first
    h = 1e-7
    for t in np.linspace(1.5, 8.0, 50):
        t = float(t)
        zd = (road.at(t + h)[0] - road.at(t - h)[0]) / (2 * h)
        assert road.at(t)[1] == pytest.approx(zd, rel=1e-4, abs=1e-9)
    node = 1.0 / road._rate * 123  # a grid node: value and slope continuous across it
    eps = 1e-9
    a, b = road.at(3.0 + node - eps), road.at(3.0 + node + eps)
    assert a[0] == pytest.approx(b[0], abs=1e-9) and a[1] == pytest.approx(b[1], abs=1e-7)
    same = _random(P, 10.0)
    other = _random(RoadParams(seed=2), 10.0)
    assert same.at(4.2) == road.at(4.2) and other.at(4.2) != road.at(4.2)


def test_iso_class_scales_the_roughness() -> None:
    assert RoadParams().gq_n0 == 64e-6  # class B, the paper's value (docs/model.md)
    assert ISO8608_GQ_N0["C"] == 256e-6
    b = _random(RoadParams(iso_class="B"), 10.0)
    c = _random(RoadParams(iso_class="C"), 10.0)
    assert c.at(5.0)[0] == pytest.approx(2.0 * b.at(5.0)[0])  # sqrt(256/64): same phases
    with pytest.raises(RigError, match="iso_class"):
        RoadParams(iso_class="Z")


def test_random_road_knows_its_length_and_scenario_seed() -> None:
    road = _random(P, 2.0)
    with pytest.raises(RigError, match="beyond"):
        road.at(10.0)
    sc = Scenario(road="random", seed=7, duration=2.0)
    assert sc.road_params.seed == 7
    r7 = make_road(sc)
    assert r7.at(1.5) == _random(RoadParams(seed=7), 2.0).at(1.5)
    with pytest.raises(RigError, match="kind"):
        make_road(P, V)


def test_random_road_table_is_the_array_formulas_bit_for_bit() -> None:
    """The ramp applied to the ramp's nodes only (w = 1 beyond) and the compiled Hermite
    table give the same bits as the smootherstep and table formulas as numpy array
    expressions over every node (the table the plant and the simulators read)."""
    sc = Scenario().replace(road="random", duration=4.0, seed=5)
    rp = sc.road_params
    length = rp.random_speed * (sc.duration + 1.0) + 4.0 * rp.grid_step
    z, z1, z2, dx = synthesize_profile(rp, length, sc.seed)
    n = min(z.size, math.ceil(length / dx) + 2)
    z, z1, z2 = z[:n], z1[:n], z2[:n]
    x = np.arange(n) * dx
    ramp_len = rp.ramp_in * rp.random_speed
    s = np.minimum(x / ramp_len, 1.0)  # the formula over every node
    w = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
    w1 = 30.0 * s * s * (1.0 - s) ** 2 / ramp_len
    want = w * z
    random_table.cache_clear()
    got = random_table(rp, sc.duration, sc.seed)
    assert ramp_len > 10 * dx and x[-1] > 2 * ramp_len  # the ramp is a part of the road
    assert got.z.tobytes() == want.tobytes()
    w2 = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / ramp_len**2
    zz, zz1, zz2 = want, w1 * z + w * z1, w2 * z + 2.0 * w1 * z1 + w * z2
    # the quintic Hermite table as numpy array expressions (the compiled kernel's oracle)
    p0, p1 = zz[:-1], zz[1:]
    m0, m1 = zz1[:-1] * dx, zz1[1:] * dx
    c0, c1 = zz2[:-1] * dx * dx, zz2[1:] * dx * dx
    dp = p1 - p0
    a3 = 10.0 * dp - 6.0 * m0 - 4.0 * m1 - 1.5 * c0 + 0.5 * c1
    a4 = -15.0 * dp + 8.0 * m0 + 7.0 * m1 + 1.5 * c0 - c1
    a5 = 6.0 * dp - 3.0 * m0 - 3.0 * m1 - 0.5 * c0 + 0.5 * c1
    k = rp.random_speed / dx
    columns = [p0, m0, 0.5 * c0, a3, a4, a5, k * m0, k * c0, 3.0 * k * a3, 4.0 * k * a4]
    columns.append(5.0 * k * a5)
    assert got.table.tobytes() == np.stack(columns, axis=1).tobytes()
    assert random_table(rp, sc.duration, sc.seed) is got  # synthesised once per process
