"""Kinematics of the stub's plane and copter (sitl_stub.kinematics)."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl_stub.kinematics import (
    GRAVITY,
    CopterModel,
    CopterParams,
    FlyTo,
    Idle,
    Land,
    Loiter,
    PlaneModel,
    PlaneParams,
    Takeoff,
    VehicleState,
    reached,
)

DT = 0.02  # the simulator's 50 Hz physics step


def airborne_plane(x: float = 0.0, y: float = 0.0, yaw: float = 0.0, alt: float = 50.0,
                   v: float = 15.0, wind: tuple[float, float] = (0.0, 0.0)) -> VehicleState:
    return VehicleState(x=x, y=y, alt=alt, yaw=yaw, airspeed=v,
                        ve=v * math.sin(yaw) + wind[0], vn=v * math.cos(yaw) + wind[1],
                        on_ground=False)


def cross_track(s: VehicleState, a: tuple[float, float], b: tuple[float, float]) -> float:
    le, ln = b[0] - a[0], b[1] - a[1]
    return ((s.x - a[0]) * ln - (s.y - a[1]) * le) / math.hypot(le, ln)


def circumradius(p1: tuple[float, float], p2: tuple[float, float], p3: tuple[float, float]) -> float:
    a = math.dist(p1, p2)
    b = math.dist(p2, p3)
    c = math.dist(p1, p3)
    area2 = abs((p2[0] - p1[0]) * (p3[1] - p1[1]) - (p2[1] - p1[1]) * (p3[0] - p1[0]))
    return math.inf if area2 < 1e-15 else a * b * c / (2.0 * area2)


# --------------------------------------------------------------------------
# Plane
# --------------------------------------------------------------------------


waypoint = st.tuples(st.floats(-400, 400), st.floats(-400, 400), st.floats(20, 120))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    wps=st.lists(waypoint, min_size=1, max_size=5),
    use_prev=st.lists(st.booleans(), min_size=5, max_size=5),
    yaw0=st.floats(-math.pi, math.pi),
    wind=st.one_of(st.just((0.0, 0.0)), st.tuples(st.floats(-6, 6), st.floats(-6, 6))),
    speed=st.one_of(st.none(), st.floats(11.0, 22.0)),
)
def test_plane_turn_radius_never_below_minimum(wps, use_prev, yaw0, wind, speed) -> None:
    p = PlaneParams()
    m = PlaneModel(p)
    s = airborne_plane(yaw=yaw0, wind=wind)
    prev: tuple[float, float] | None = (s.x, s.y)
    track: list[tuple[float, float, float]] = []
    for i, (x, y, alt) in enumerate(wps):
        cmd = FlyTo(x, y, alt, prev=prev if use_prev[i] else None, speed=speed)
        for _ in range(int(40.0 / 0.05)):
            m.step(s, cmd, 0.05, wind)
            v = s.airspeed
            # lateral acceleration of the coordinated turn, against V^2 / R_min
            a_lat = GRAVITY * abs(math.tan(s.roll))
            assert a_lat <= v * v / p.min_turn_radius * (1 + 1e-9)
            assert abs(s.yaw_rate) * v <= v * v / p.min_turn_radius * (1 + 1e-9)
            track.append((s.x, s.y, v))
            if len(track) >= 3 and wind == (0.0, 0.0):
                (x1, y1, v1), (x2, y2, v2), (x3, y3, v3) = track[-3:]
                if v1 == v2 == v3:
                    # curvature of the sampled track itself
                    assert circumradius((x1, y1), (x2, y2), (x3, y3)) >= p.min_turn_radius * (1 - 1e-9)
            if reached(s, cmd, 10.0):
                break
        prev = (x, y)
    assert not s.crashed


def test_plane_max_bank_is_derived_from_turn_radius() -> None:
    p = PlaneParams()
    assert p.max_bank == pytest.approx(math.atan(15.0**2 / (GRAVITY * 40.0)))
    assert math.degrees(p.max_bank) == pytest.approx(29.8, abs=0.1)


def fly_square(wind: tuple[float, float], laps: int = 2, acceptance: float = 20.0):
    m = PlaneModel()
    side = 300.0
    wps = [(0.0, 0.0), (side, 0.0), (side, side), (0.0, side)]
    s = airborne_plane(x=-150.0, y=0.0, yaw=math.pi / 2, wind=wind)
    prev = (-150.0, 0.0)
    k = 0
    t = 0.0
    leg_t = 0.0
    switches = []
    worst_xtrack_late_in_leg = 0.0
    while k < 4 * laps and t < 600.0:
        tgt = wps[k % 4]
        cmd = FlyTo(tgt[0], tgt[1], 50.0, prev=prev)
        m.step(s, cmd, DT, wind)
        t += DT
        leg_t += DT
        if k >= 1 and leg_t > 15.0:
            worst_xtrack_late_in_leg = max(worst_xtrack_late_in_leg, abs(cross_track(s, prev, tgt)))
        if reached(s, cmd, acceptance):
            le, ln = tgt[0] - prev[0], tgt[1] - prev[1]
            within = math.hypot(s.x - tgt[0], s.y - tgt[1]) <= acceptance
            passed = (s.x - tgt[0]) * le + (s.y - tgt[1]) * ln >= 0.0
            switches.append((k, within, passed, abs(cross_track(s, prev, tgt))))
            prev = tgt
            k += 1
            leg_t = 0.0
    return k, switches, worst_xtrack_late_in_leg


def test_plane_follows_square() -> None:
    k, switches, late = fly_square((0.0, 0.0))
    assert k == 8, switches
    for _, within, passed, xt in switches:
        assert within or passed
        assert xt < 20.0  # it passed at the waypoint, not wide of it
    # the legs are 300 m long, so most of each leg is flown on the line
    assert late < 2.0


def test_plane_follows_square_in_wind() -> None:
    k, switches, _ = fly_square((4.0, -3.0))
    assert k == 8, switches
    for _, within, passed, xt in switches:
        assert within or passed
        assert xt < 30.0


@pytest.mark.parametrize("wind", [(0.0, 0.0), (0.0, 5.0), (0.0, -5.0), (3.0, 4.0)])
def test_plane_cross_track_decays(wind: tuple[float, float]) -> None:
    m = PlaneModel()
    a, b = (0.0, 0.0), (5000.0, 0.0)
    s = airborne_plane(x=0.0, y=-50.0, yaw=math.pi / 2, wind=wind)
    cmd = FlyTo(b[0], b[1], 50.0, prev=a)
    errs = []
    for _ in range(int(60.0 / DT)):
        m.step(s, cmd, DT, wind)
        errs.append(abs(cross_track(s, a, b)))
    # from 50 m off: below 1 m within 25 s and staying there, then ~exact
    assert max(errs[int(25.0 / DT):]) < 1.0
    assert errs[-1] < 0.01
    # with a crosswind the ground track is on the line while the nose crabs
    if wind[1] != 0.0:
        assert abs(s.vn) < 0.05
        assert abs(math.sin(s.yaw) * 15.0 + wind[0] - s.ve) < 1e-6


@pytest.mark.parametrize("radius, clockwise", [(60.0, True), (100.0, False), (40.0, True), (20.0, False)])
def test_plane_loiter_radius(radius: float, clockwise: bool) -> None:
    p = PlaneParams()
    m = PlaneModel(p)
    s = airborne_plane(x=0.0, y=-250.0, yaw=0.3)
    cmd = Loiter(0.0, 0.0, 60.0, radius, clockwise=clockwise)
    expect = max(radius, p.min_turn_radius)
    rs = []
    ang_rate_sign = []
    for i in range(int(150.0 / DT)):
        m.step(s, cmd, DT)
        if i * DT > 80.0:
            rs.append(math.hypot(s.x, s.y))
            # angular momentum about the centre: ENU counter-clockwise > 0
            ang_rate_sign.append(s.x * s.vn - s.y * s.ve)
    assert min(rs) >= 0.95 * expect and max(rs) <= 1.05 * expect
    if clockwise:
        assert max(ang_rate_sign) < 0.0
    else:
        assert min(ang_rate_sign) > 0.0
    assert abs(s.alt - 60.0) < 0.1


@pytest.mark.parametrize("target", [(30.0, 10.0), (-20.0, 5.0), (0.0, -30.0), (40.0, 40.0), (5.0, 0.0), (300.0, -200.0)])
def test_plane_direct_to_reaches_targets_inside_turn_circle(target: tuple[float, float]) -> None:
    # pure pursuit would orbit a target inside its turn circle for ever
    m = PlaneModel()
    s = airborne_plane()
    cmd = FlyTo(target[0], target[1], 50.0)
    for _ in range(int(120.0 / DT)):
        m.step(s, cmd, DT)
        if reached(s, cmd, 2.0):
            break
    else:
        pytest.fail(f"direct-to {target} not reached")


def test_plane_takeoff_and_land() -> None:
    p = PlaneParams()
    m = PlaneModel(p)
    yaw0 = math.radians(30.0)
    s = VehicleState(yaw=yaw0)
    cmd = Takeoff(50.0)
    t = 0.0
    liftoff = None
    while not reached(s, cmd, 0.0):
        m.step(s, cmd, DT, (1.0, -1.0))
        t += DT
        if liftoff is None and not s.on_ground:
            liftoff = (t, math.hypot(s.x, s.y))
        assert t < 60.0
        assert s.vu <= p.max_climb + 1e-9
    assert liftoff is not None and liftoff[1] > 10.0  # a ground roll first
    assert s.yaw == pytest.approx(yaw0)  # straight ahead
    assert abs(s.alt - 50.0) <= 1.0
    # Takeoff still commanded after completion: hold heading and altitude
    for _ in range(int(20.0 / DT)):
        m.step(s, cmd, DT)
    assert abs(s.alt - 50.0) < 0.05 and s.yaw == pytest.approx(yaw0)

    land = Land(s.x + 100.0 * math.sin(yaw0), s.y + 100.0 * math.cos(yaw0))
    while not reached(s, land, 0.0):
        m.step(s, land, DT)
        t += DT
        assert t < 200.0
        assert s.vu >= -p.land_sink - 1e-9
    assert s.on_ground and not s.crashed and s.alt == 0.0
    # Idle on the ground stays put
    x, y = s.x, s.y
    m.step(s, Idle(), DT)
    assert (s.x, s.y) == (x, y)


def test_plane_climb_and_sink_limits() -> None:
    p = PlaneParams()
    m = PlaneModel(p)
    s = airborne_plane(alt=50.0)
    for target in (200.0, 20.0):
        cmd = FlyTo(0.0, 5000.0, target, prev=(0.0, 0.0))
        for _ in range(int(60.0 / DT)):
            m.step(s, cmd, DT)
            assert -p.max_sink - 1e-9 <= s.vu <= p.max_climb + 1e-9
        assert abs(s.alt - target) < 0.1


def test_plane_flying_into_ground_crashes() -> None:
    m = PlaneModel()
    s = airborne_plane(alt=5.0)
    cmd = FlyTo(0.0, 5000.0, -10.0, prev=(0.0, 0.0))
    for _ in range(int(20.0 / DT)):
        m.step(s, cmd, DT)
    assert s.crashed and s.alt == 0.0 and s.groundspeed == 0.0


def test_reached_pass_line() -> None:
    cmd = FlyTo(100.0, 0.0, 50.0, prev=(0.0, 0.0))
    s = VehicleState(x=90.0, y=30.0)
    assert not reached(s, cmd, 5.0)
    s.x = 100.5  # past the line through the target perpendicular to the leg
    assert reached(s, cmd, 5.0)
    assert not reached(s, cmd, 5.0, pass_line=False)
    assert not CopterModel().reached(s, cmd, 5.0)
    assert PlaneModel().reached(s, cmd, 5.0)
    s = VehicleState(x=97.0, y=3.0)
    assert reached(s, cmd, 5.0, pass_line=False)
    # direct-to: radius only
    assert not reached(VehicleState(x=200.0), FlyTo(100.0, 0.0, 50.0), 5.0)
    assert reached(VehicleState(alt=49.2, on_ground=False), Takeoff(50.0), 0.0)
    assert not reached(VehicleState(alt=48.0, on_ground=False), Takeoff(50.0), 0.0)
    assert not reached(VehicleState(), Loiter(0, 0, 10, 50), 1e9)


# --------------------------------------------------------------------------
# Copter
# --------------------------------------------------------------------------


def copter_at(alt: float = 30.0) -> VehicleState:
    return VehicleState(alt=alt, on_ground=False)


@settings(max_examples=30, deadline=None)
@given(
    targets=st.lists(st.tuples(st.floats(-300, 300), st.floats(-300, 300), st.floats(5, 60)), min_size=1, max_size=3),
    speed=st.one_of(st.none(), st.floats(1.0, 20.0)),
)
def test_copter_limits_and_stop(targets, speed) -> None:
    p = CopterParams()
    m = CopterModel(p)
    s = copter_at()
    for x, y, alt in targets:
        cmd = FlyTo(x, y, alt, speed=speed)
        x0, y0 = s.x, s.y
        d0 = math.hypot(x - x0, y - y0)
        vmax = p.max_speed if speed is None else min(speed, p.max_speed)
        overshoot = 0.0
        for _ in range(int((d0 / vmax + 40.0) / DT)):
            ve, vn, yaw = s.ve, s.vn, s.yaw
            m.step(s, cmd, DT)
            assert math.hypot(s.ve - ve, s.vn - vn) <= p.max_accel * DT * (1 + 1e-9)
            assert math.hypot(s.ve, s.vn) <= vmax * (1 + 1e-9)
            assert -p.max_descent - 1e-9 <= s.vu <= p.max_climb + 1e-9
            assert abs(math.remainder(s.yaw - yaw, 2 * math.pi)) <= p.max_yaw_rate * DT * (1 + 1e-9)
            if d0 > 1e-6:
                along = ((s.x - x0) * (x - x0) + (s.y - y0) * (y - y0)) / d0
                overshoot = max(overshoot, along - d0)
        assert math.hypot(s.x - x, s.y - y) < 0.5
        assert math.hypot(s.ve, s.vn) < 0.05
        assert overshoot < 0.5
        assert abs(s.alt - alt) < 0.1


def test_copter_hovers() -> None:
    m = CopterModel()
    s = copter_at(25.0)
    for cmd in (Loiter(0.0, 0.0, 25.0, 10.0), Idle()):
        for _ in range(int(30.0 / DT)):
            m.step(s, cmd, DT, (5.0, 5.0))  # wind does not move a position-controlled copter
        assert math.hypot(s.x, s.y) < 1e-9 and abs(s.alt - 25.0) < 1e-9
        assert s.groundspeed == 0.0 and not s.on_ground
    assert s.airspeed == pytest.approx(math.hypot(5.0, 5.0))


def test_copter_yaw_follows_velocity() -> None:
    m = CopterModel()
    s = copter_at()
    cmd = FlyTo(-200.0, 0.0, 30.0)  # due west
    for _ in range(int(10.0 / DT)):
        m.step(s, cmd, DT)
    assert math.remainder(s.yaw - (-math.pi / 2), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_copter_takeoff_flyto_land() -> None:
    p = CopterParams()
    m = CopterModel(p)
    s = VehicleState()
    m.step(s, Idle(), DT)
    assert s.on_ground and s.alt == 0.0
    cmd = Takeoff(20.0)
    t = 0.0
    while not m.reached(s, cmd, 0.0):
        m.step(s, cmd, DT)
        t += DT
        assert t < 30.0
    assert math.hypot(s.x, s.y) < 1e-9  # straight up
    fly = FlyTo(50.0, -30.0, 20.0)
    while not m.reached(s, fly, 0.5):
        m.step(s, fly, DT)
    land = Land(50.0, -30.0)
    while not m.reached(s, land, 0.0):
        m.step(s, land, DT)
        t += DT
        assert t < 200.0
        assert s.vu >= -p.max_descent - 1e-9
    assert s.on_ground and s.alt == 0.0 and math.hypot(s.x - 50.0, s.y + 30.0) < 0.5


def test_params_validated() -> None:
    with pytest.raises(ValueError):
        PlaneParams(min_turn_radius=0.0)
    with pytest.raises(ValueError):
        PlaneParams(airspeed=30.0)
    with pytest.raises(ValueError):
        CopterParams(max_accel=-1.0)


# --------------------------------------------------------------------------
# Cost per step (printed, not asserted: machines differ)
# --------------------------------------------------------------------------


def test_step_cost_report() -> None:
    n = 20000
    plane = PlaneModel()
    cases = {
        "plane FlyTo leg": (plane, airborne_plane(y=-30.0, yaw=math.pi / 2), FlyTo(1e6, 0.0, 60.0, prev=(0.0, 0.0))),
        "plane Loiter": (plane, airborne_plane(), Loiter(0.0, 0.0, 50.0, 60.0)),
        "copter FlyTo": (CopterModel(), copter_at(), FlyTo(1e6, 1e6, 40.0)),
    }
    for name, (model, s, cmd) in cases.items():
        t0 = time.perf_counter()
        for _ in range(n):
            model.step(s, cmd, DT, (1.0, 2.0))
        us = (time.perf_counter() - t0) / n * 1e6
        print(f"\n{name}: {us:.2f} us/step")
