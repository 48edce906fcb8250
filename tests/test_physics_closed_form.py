"""Ball physics against closed forms (DESIGN §4; STYLE 7). The laws are checked with the literature
values (`LITERATURE`), whose figures the sources give; the identified default uses the same laws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.physics import (
    PAPER_SYSTEM1,
    BallState,
    EventKind,
    PaddleState,
    Status,
    acceleration,
    racket_contact,
    reference,
    rk4_step,
    simulate,
    table_bounce,
)
from spikepingpong.physics.params import LITERATURE as LIT

G = C.GRAVITY
NO_AIR = PAPER_SYSTEM1


def one(p, v, w=(0.0, 0.0, 0.0)) -> BallState:
    return BallState(np.array([p], float), np.array([v], float), np.array([w], float))


def test_drag_free_flight_is_the_parabola():
    # beside the table (x = 1.5 m), so nothing but the floor stops it
    z0, vz, vy = 0.3, 3.0, 2.0
    r = simulate(one((1.5, 0.0, z0), (0.0, vy, vz)), NO_AIR, 2.0, record_every=1)
    z = r.positions[:, 0, 2]
    t = r.times
    flying = t <= r.events.t[0]
    np.testing.assert_allclose(z[flying], z0 + vz * t[flying] - 0.5 * G * t[flying] ** 2, atol=1e-12)
    assert z.max() == pytest.approx(z0 + vz**2 / (2 * G), abs=2e-6)  # the apex, sampled on the 1 ms grid
    # time of flight to the floor, from the closed form of the quadratic
    drop = z0 - (C.FLOOR_Z + C.BALL_RADIUS)
    t_floor = (vz + math.sqrt(vz**2 + 2 * G * drop)) / G
    assert r.final.status[0] == Status.FLOOR
    assert r.events.t[0] == pytest.approx(t_floor, abs=1e-9)  # located inside the step, to 1e-9 s
    assert r.final.p[0, 1] == pytest.approx(vy * t_floor, abs=1e-9)


def test_terminal_velocity_under_drag_alone():
    prm = LIT.replace(lift_max=0.0)
    v_term = math.sqrt(G / prm.drag_k)
    V = np.zeros((3, 1))
    W = np.zeros((3, 1))
    P = np.zeros((3, 1))
    t = 0.0
    for _ in range(1000):  # 1 s of a drop from rest: v(t) = v_T tanh(g t / v_T)
        P, V, W = rk4_step(P, V, W, 1e-3, prm)
        t += 1e-3
    assert -V[2, 0] == pytest.approx(v_term * math.tanh(G * t / v_term), abs=1e-9)
    for _ in range(100):
        P, V, W = rk4_step(P, V, W, 0.1, prm)
    assert -V[2, 0] == pytest.approx(v_term, rel=1e-6)
    assert prm.drag_k == pytest.approx(0.13, abs=0.005)  # DESIGN §4: k_D ~ 0.13 1/m


def test_ittf_drop_rebounds_to_23cm():
    # ITTF 2.1.3: dropped from 30 cm (the ball's bottom) onto the table, it rebounds to about 23 cm
    r = simulate(one((0.0, 0.3, 0.30 + C.BALL_RADIUS), (0.0, 0.0, 0.0)), LIT, 1.0, record_every=1)
    bounces = r.events.of(EventKind.TABLE).t
    between = (r.times > bounces[0]) & (r.times < bounces[1])
    rebound = r.positions[between, 0, 2].max() - C.BALL_RADIUS
    assert rebound == pytest.approx(0.23, abs=0.01)


def test_drop_bounce_time_is_exact_without_air():
    h = 0.5
    r = simulate(one((0.0, 0.3, h + C.BALL_RADIUS), (0.0, 0.0, 0.0)), NO_AIR, 0.5)
    t_bounce = r.events.of(EventKind.TABLE).t[0]
    assert t_bounce == pytest.approx(math.sqrt(2 * h / G), abs=1e-10)


@pytest.mark.parametrize(("spin", "axis", "sign"), [
    ((60.0, 0.0, 0.0), 2, -1),  # topspin (top turning towards -y, the way it flies) dips
    ((-60.0, 0.0, 0.0), 2, +1),  # backspin floats
    ((0.0, 0.0, 60.0), 0, +1),  # sidespin about +z curves a -y ball towards +x (w x v = +x)
    ((0.0, 0.0, -60.0), 0, -1),
])
def test_magnus_deflects_the_way_the_spin_says(spin, axis, sign):
    start = ((0.0, 1.2, 0.4), (0.0, -6.0, 0.5))
    plain = simulate(one(*start), LIT, 0.15).final.p[0]
    spun = simulate(one(*start, spin), LIT, 0.15).final.p[0]
    assert sign * (spun[axis] - plain[axis]) > 0.005


def test_magnus_linear_part_and_saturation():
    v = np.array([[0.0], [-5.0], [0.0]])
    small = np.array([[1.0], [0.0], [0.0]])  # S << 1: a_M = k_M (w x v)
    a0 = acceleration(v, np.zeros((3, 1)), LIT)
    a1 = acceleration(v, small, LIT)
    np.testing.assert_allclose((a1 - a0)[:, 0], LIT.magnus_k * np.cross(small[:, 0], v[:, 0]), rtol=1e-4)
    assert LIT.magnus_k == pytest.approx(0.0078, abs=2e-4)
    huge = np.array([[1e5], [0.0], [0.0]])  # C_L saturates at lift_max
    a2 = acceleration(v, huge, LIT)
    lift = np.linalg.norm((a2 - a0)[:, 0])
    assert lift == pytest.approx(LIT.lift_k * LIT.lift_max * 25.0, rel=1e-6)


def test_the_compiled_tanh_over_x_is_tanh_over_x():
    from spikepingpong.physics.flight import _tanh_over_x

    x = np.concatenate([np.linspace(0.0, 3.0, 30001), np.geomspace(1e-12, 1e3, 2001), [0.625, np.nextafter(0.625, 0)]])
    got = np.array([_tanh_over_x(float(v)) for v in x])
    want = np.where(x > 0, np.tanh(x) / np.where(x > 0, x, 1.0), 1.0)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=2e-15, atol=0)
    assert _tanh_over_x(1e6) == pytest.approx(1e-6, rel=1e-15)  # saturated (the exp's argument held at 40)
    assert _tanh_over_x(1e300) == pytest.approx(1e-300, rel=1e-15)  # no overflow on the way


def test_the_compiled_exp_is_numpy_s_exp_on_its_range():
    from spikepingpong.physics.flight import _exp_0_40

    y = np.concatenate([np.linspace(0.0, 40.0, 40001), np.log(2.0) * np.arange(0.5, 57.0, 1.0),
                        np.log(2.0) * np.arange(58) + 1e-12])
    y = y[y <= 40.0]
    got = np.array([np.divide(*_exp_0_40(float(v))) for v in y])
    np.testing.assert_allclose(got, np.exp(y), rtol=4.5e-16, atol=0)  # 2 ulp
    assert np.isnan(np.divide(*_exp_0_40(np.nan)))


def _slip(v, w):
    return v[:, :2] - C.BALL_RADIUS * np.cross(w, [0.0, 0.0, 1.0])[:, :2]


def test_bounce_sliding_and_rolling_regimes():
    # sliding: a fast skid with little normal speed keeps slipping the same way
    v = np.array([[0.0, -6.0, -0.5]])
    w = np.zeros((1, 3))
    v2, w2 = table_bounce(v, w, LIT)
    u_in, u_out = _slip(v, w), _slip(v2, w2)
    assert np.dot(u_in[0], u_out[0]) > 0 and np.linalg.norm(u_out) > 0.1
    assert w2[0, 0] > 0  # friction spins a forward skid into topspin (w_x > 0 for -y travel)
    assert v2[0, 2] == pytest.approx(0.5 * LIT.table_restitution)
    # rolling: a steep bounce with little slip ends rolling (slip exactly 0, hollow-ball 2/5 rule)
    v = np.array([[0.0, -1.0, -4.0]])
    v2, w2 = table_bounce(v, w, LIT)
    np.testing.assert_allclose(_slip(v2, w2), 0.0, atol=1e-12)
    assert v2[0, 1] == pytest.approx(-1.0 * (1 - 0.4))
    # topspin heavier than the roll reverses the slip's friction: the ball speeds up along -y
    v = np.array([[0.0, -3.0, -3.0]])
    w = np.array([[400.0, 0.0, 0.0]])
    v2, w2 = table_bounce(v, w, LIT)
    assert v2[0, 1] < -3.0 and w2[0, 0] < 400.0


def _energy(p, v, w, m=C.BALL_MASS, r=C.BALL_RADIUS):
    inertia = C.BALL_INERTIA_FACTOR * m * r * r
    return 0.5 * m * (v * v).sum(-1) + 0.5 * inertia * (w * w).sum(-1) + m * G * p[..., 2]


def test_energy_never_rises_in_flight_or_at_a_bounce():
    rng = np.random.default_rng(3)
    n = 400
    v = rng.normal(0, 4, (n, 3))
    v[:, 2] = -np.abs(v[:, 2]) - 0.1
    w = rng.normal(0, 150, (n, 3))
    v2, w2 = table_bounce(v, w, LIT)
    p = np.zeros((n, 3))
    assert np.all(_energy(p, v2, w2) <= _energy(p, v, w) + 1e-12)
    state = BallState(np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-1, 1, n), rng.uniform(0.1, 0.5, n)],
                      rng.normal(0, 4, (n, 3)), rng.normal(0, 100, (n, 3)))
    r = simulate(state, LIT, 0.8, record_every=1)
    # In flight drag dissipates and Magnus lift is normal to v: translational + potential energy
    # falls at every step that holds no event (rotation only decays; bounces are checked above).
    e = _energy(r.positions, r.velocities, np.zeros_like(r.velocities))
    rise = np.diff(e, axis=0)
    with_event = np.zeros_like(rise, bool)
    for b, t in zip(r.events.ball, r.events.t, strict=True):
        k = int(t / 1e-3)
        with_event[max(k - 1, 0):k + 1, b] = True
    assert rise[~with_event].max() <= 1e-12
    assert with_event.any()


def test_static_paddle_reflects_as_the_model_says():
    R = np.eye(3)  # paddle axes = world axes: face normal +z
    paddle = PaddleState.static([0.0, 0.0, 0.3], R)
    p = np.array([[0.01, -0.02, 0.3 + C.BALL_RADIUS]])
    v = np.array([[1.0, 0.0, -5.0]])
    res = racket_contact(p, v, np.zeros((1, 3)), paddle, LIT)
    assert res.hit[0]
    e_r = LIT.racket_restitution_0 - LIT.racket_restitution_slope * 5.0
    alpha = LIT.racket_grip / LIT.ball_mass
    np.testing.assert_allclose(res.v[0], [1.0 * (1 - alpha), 0.0, 5.0 * e_r], atol=1e-12)
    np.testing.assert_allclose(res.offset_mm[0], [10.0, -20.0], atol=1e-9)
    mirror = racket_contact(p, v, np.zeros((1, 3)), paddle, LIT.replace(racket_model="mirror"))
    np.testing.assert_allclose(mirror.v[0], [1.0, 0.0, 5.0 * 0.78], atol=1e-12)


def test_moving_paddle_adds_its_velocity():
    paddle = PaddleState(np.array([[0.0, 0.0, 0.3]]), np.eye(3)[None], np.array([[0.0, 0.0, 2.0]]),
                         np.zeros((1, 3)))
    p = np.array([[0.0, 0.0, 0.3 + C.BALL_RADIUS]])
    res = racket_contact(p, np.array([[0.0, 0.0, -3.0]]), np.zeros((1, 3)), paddle, LIT)
    e_r = LIT.racket_restitution_0 - LIT.racket_restitution_slope * 5.0
    assert res.v[0, 2] == pytest.approx(2.0 + 5.0 * e_r)


def test_ball_outside_the_paddle_radius_passes():
    # a paddle facing the incoming ball (normal +y); x right and y up as seen looking at the face
    R = np.column_stack([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    paddle = PaddleState.static([0.0, -1.5, 0.2], R)
    near = one((0.05, -1.2, 0.2), (0.0, -5.0, 0.0))
    far = one((0.09, -1.2, 0.2), (0.0, -5.0, 0.0))
    r_near = simulate(near, NO_AIR, 0.1, paddle=paddle)
    r_far = simulate(far, NO_AIR, 0.1, paddle=paddle)
    assert r_near.events.count(EventKind.RACKET, 1)[0] == 1 and r_near.final.v[0, 1] > 0
    hit = r_near.events.of(EventKind.RACKET)
    t_hit = (-1.2 - (-1.5 + C.BALL_RADIUS)) / 5.0
    drop_mm = 1000 * 0.5 * G * t_hit**2  # drag-free: the ball falls on its way to the face
    np.testing.assert_allclose(hit.offset_mm[0], [-50.0, -drop_mm], atol=1e-6)  # +x world is the face's left
    assert hit.p[0, 1] == pytest.approx(-1.5 + C.BALL_RADIUS, abs=1e-9)  # met exactly at the face
    assert r_far.events.count(EventKind.RACKET, 1)[0] == 0 and r_far.final.v[0, 1] == pytest.approx(-5.0)
    # a miss flies on past the paddle, where a drag-free ball would be: not frozen at the face's plane
    assert r_far.final.status[0] == Status.FLYING
    np.testing.assert_allclose(r_far.final.p[0], [0.09, -1.7, 0.2 - 0.5 * G * 0.1**2], atol=1e-9)
    # ... and on to the floor, its only event
    r_long = simulate(far, NO_AIR, 2.0, paddle=paddle)
    assert r_long.final.status[0] == Status.FLOOR and len(r_long.events.kind) == 1
    t_floor = math.sqrt(2 * (0.2 - C.FLOOR_Z - C.BALL_RADIUS) / G)
    np.testing.assert_allclose(r_long.events.t[0], t_floor, atol=1e-9)
    np.testing.assert_allclose(r_long.events.p[0, 1], -1.2 - 5.0 * t_floor, atol=1e-9)


def test_hollow_shell_factors_come_from_the_ball_inertia():
    from spikepingpong.physics.contact import ROLLING_ALPHA, SPIN_GAIN

    assert ROLLING_ALPHA == pytest.approx(2 / 5) and SPIN_GAIN == pytest.approx(3 / 2)


def test_paddle_rotation_must_be_proper():
    with pytest.raises(ValueError, match="rotation"):
        PaddleState.static([0.0, 0.0, 0.0], np.diag([1.0, 1.0, -1.0]))


def _numpy_paddle_verdict(R, centre, velocity, omega):
    """PaddleState's checks written out in numpy: None, or the field the error names."""
    if not (np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-6) and np.all(np.linalg.det(R) > 0)):
        return "rotation"
    for name, a in (("centre", centre), ("velocity", velocity), ("omega", omega)):
        if not np.all(np.isfinite(a)):
            return name
    return None


def test_paddle_checks_are_numpys_tolerances_in_one_compiled_pass():
    rng = np.random.default_rng(3)
    verdicts = set()
    for trial in range(600):
        n = int(rng.integers(1, 4))
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        w, x, y, z = q.T
        R = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                      np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                      np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)
        arrays = [rng.normal(size=(n, 3)) for _ in range(3)]
        kind = trial % 6
        if kind == 1:  # noise either side of the 1e-6 tolerance
            R = R + rng.normal(0.0, 10 ** rng.uniform(-8, -5), R.shape)
        elif kind == 2:
            R[int(rng.integers(n)), :, 2] *= -1  # a reflection
        elif kind == 3:
            R[int(rng.integers(n)), int(rng.integers(3)), int(rng.integers(3))] = np.nan
        elif kind == 4:
            bad = (np.nan, np.inf, -np.inf)[trial % 3]
            arrays[int(rng.integers(3))][int(rng.integers(n)), int(rng.integers(3))] = bad
        elif kind == 5:  # a scale just inside or outside rtol + atol
            R = R * (1 + rng.uniform(-2e-6, 2e-6))
        expected = _numpy_paddle_verdict(R, *arrays)
        verdicts.add(expected)
        if expected is None:
            PaddleState(arrays[0], R, arrays[1], arrays[2])
        else:
            with pytest.raises(ValueError, match=f"PaddleState.{expected}"):
                PaddleState(arrays[0], R, arrays[1], arrays[2])
    assert verdicts == {None, "rotation", "centre", "velocity", "omega"}


def test_one_paddle_shared_by_several_balls():
    R = np.column_stack([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    paddle = PaddleState.static([0.0, -1.5, 0.2], R)  # one paddle, broadcast to both balls
    balls = BallState(np.array([[0.05, -1.2, 0.2], [0.09, -1.2, 0.2]]), np.array([[0.0, -5.0, 0.0]] * 2),
                      np.zeros((2, 3)))
    r = simulate(balls, NO_AIR, 0.1, paddle=paddle)
    assert list(r.events.count(EventKind.RACKET, 2)) == [1, 0]  # the near ball is struck, the far one flies on
    assert r.final.v[0, 1] > 0 and r.final.v[1, 1] == pytest.approx(-5.0)


def test_restitution_falls_with_impact_speed():
    prm = LIT.replace(table_restitution=0.95, table_restitution_slope=0.02)
    v = np.array([[0.0, -4.0, -3.0], [0.0, -4.0, -1.0], [0.0, -4.0, -60.0]])
    v2, _ = table_bounce(v, np.zeros((3, 3)), prm)
    np.testing.assert_allclose(v2[:, 2], [(0.95 - 0.06) * 3.0, (0.95 - 0.02) * 1.0, 0.0])  # clipped at e = 0
    ref = [reference.table_bounce(tuple(vi), (0.0, 0.0, 0.0), prm)[0][2] for vi in v]
    np.testing.assert_allclose(v2[:, 2], ref)
