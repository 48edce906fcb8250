"""The vectorised physics against the plain scalar reference (STYLE 8), and determinism."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.physics import (
    DEFAULT,
    PAPER_SYSTEM1,
    BallState,
    EventKind,
    PaddleState,
    acceleration,
    racket_contact,
    simulate,
    table_bounce,
)
from spikepingpong.physics import reference as ref
from spikepingpong.sim import make_scenario


def random_states(n: int, seed: int) -> BallState:
    rng = np.random.default_rng(seed)
    p = np.c_[rng.uniform(-0.7, 0.7, n), rng.uniform(-1.3, 1.6, n), rng.uniform(0.03, 0.6, n)]
    v = np.c_[rng.uniform(-2, 2, n), rng.uniform(-8, 8, n), rng.uniform(-3, 3, n)]
    w = rng.normal(0, 80, (n, 3))
    return BallState(p, v, w)


@pytest.mark.parametrize("params", [DEFAULT, PAPER_SYSTEM1], ids=["default", "paper-system1"])
def test_vectorised_matches_scalar_reference_with_events(params):
    state = random_states(40, seed=11)
    out = simulate(state, params, 0.9)
    kinds_seen = set()
    for i in range(state.n):
        p, v, w, status, events = ref.simulate(tuple(state.p[i]), tuple(state.v[i]), tuple(state.w[i]), params, 0.9)
        assert status == out.final.status[i]
        np.testing.assert_allclose(out.final.p[i], p, atol=1e-9, rtol=0)
        np.testing.assert_allclose(out.final.v[i], v, atol=1e-9, rtol=0)
        np.testing.assert_allclose(out.final.w[i], w, atol=1e-9, rtol=0)
        mine = out.events.ball == i
        assert [e[0] for e in events] == list(out.events.kind[mine])
        # event times agree far inside the 0.01 ms the design asks for
        np.testing.assert_allclose(out.events.t[mine], [e[1] for e in events], atol=1e-9, rtol=0)
        kinds_seen |= {int(e[0]) for e in events}
    assert {EventKind.TABLE, EventKind.NET} <= kinds_seen  # the sample exercises the events


def test_acceleration_and_bounce_match_reference():
    s = random_states(200, seed=5)
    a = acceleration(s.v.T, s.w.T, DEFAULT).T
    v2, w2 = table_bounce(s.v, s.w, DEFAULT)
    for i in range(s.n):
        np.testing.assert_allclose(a[i], ref.acceleration(tuple(s.v[i]), tuple(s.w[i]), DEFAULT), atol=1e-12)
        rv, rw = ref.table_bounce(tuple(s.v[i]), tuple(s.w[i]), DEFAULT)
        np.testing.assert_allclose(v2[i], rv, atol=1e-12)
        np.testing.assert_allclose(w2[i], rw, atol=1e-12)


def test_paper_model_bounce_reverses_vz_only():
    s = random_states(20, seed=2)
    v2, w2 = table_bounce(s.v, s.w, PAPER_SYSTEM1)
    np.testing.assert_allclose(v2[:, :2], s.v[:, :2])
    np.testing.assert_allclose(v2[:, 2], -PAPER_SYSTEM1.table_restitution * s.v[:, 2])
    np.testing.assert_allclose(w2, s.w)


def test_result_does_not_depend_on_batching():
    s = random_states(5000, seed=9)  # large enough to be split into parallel blocks
    whole = simulate(s, DEFAULT, 0.3)
    part = simulate(BallState(s.p[:7], s.v[:7], s.w[:7]), DEFAULT, 0.3)
    np.testing.assert_array_equal(whole.final.p[:7], part.final.p)
    np.testing.assert_array_equal(whole.final.status[:7], part.final.status)


@pytest.mark.parametrize("paddles", ["per-ball", "shared", "none"])
@pytest.mark.parametrize("record_every", [5, 0])
def test_a_ball_flies_the_same_alone_as_in_any_lane_of_a_batch(paddles, record_every):
    """The kernel flies balls LANES at a time in lock step: a ball's final state, events and recorded path
    are the same numbers, bit for bit, alone or in any lane beside any companions (a batch that is not a
    multiple of the lanes; a paddle per ball, one shared or none; with and without a recorded path)."""
    from spikepingpong.physics.kernel import LANES

    n = 2 * LANES + 3
    s = random_states(n, seed=23)
    rng = np.random.default_rng(24)
    # a paddle per ball, facing it, a little way along its path: some balls meet it, some pass by
    centre = s.p + 0.25 * s.v / np.linalg.norm(s.v, axis=1, keepdims=True) + rng.normal(0, 0.03, (n, 3))
    rot = np.empty((n, 3, 3))
    for i in range(n):
        normal = -s.v[i] / np.linalg.norm(s.v[i])
        a = np.cross(normal, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a)
        rot[i] = np.c_[a, np.cross(normal, a), normal]
    vel, om = rng.normal(0, 1.0, (n, 3)), rng.normal(0, 3.0, (n, 3))
    stop_y = np.where(s.v[:, 1] < 0, -1.2, 1.5)
    stop_dir = np.where(s.v[:, 1] < 0, -1.0, 1.0)

    def paddle(i=None):
        if paddles == "none":
            return None
        if paddles == "shared":
            return PaddleState(centre[:1], rot[:1], vel[:1], om[:1])
        rows = slice(None) if i is None else slice(i, i + 1)
        return PaddleState(centre[rows], rot[rows], vel[rows], om[rows])

    whole = simulate(s, DEFAULT, 0.8, record_every=record_every, stop_y=stop_y, stop_dir=stop_dir, paddle=paddle())
    kinds = set(int(k) for k in whole.events.kind)
    assert {EventKind.TABLE, EventKind.PLANE} <= kinds, kinds
    if paddles == "per-ball":
        assert EventKind.RACKET in kinds
    for i in range(n):
        one = simulate(BallState(s.p[i], s.v[i], s.w[i]), DEFAULT, 0.8, record_every=record_every,
                       stop_y=stop_y[i], stop_dir=stop_dir[i], paddle=paddle(i))
        for f in ("p", "v", "w", "status"):
            np.testing.assert_array_equal(getattr(whole.final, f)[i], getattr(one.final, f)[0])
        if record_every:
            np.testing.assert_array_equal(whole.positions[:, i], one.positions[:, 0])
            np.testing.assert_array_equal(whole.velocities[:, i], one.velocities[:, 0])
        mine = whole.events.ball == i
        for f in ("kind", "t", "p", "v_in", "v_out", "w_out", "offset_mm"):
            np.testing.assert_array_equal(getattr(whole.events, f)[mine], getattr(one.events, f))


def test_no_balls_fly_to_no_events():
    z = np.zeros((0, 3))
    out = simulate(BallState(z, z, z), DEFAULT, 0.1, record_every=10)
    assert out.final.n == 0 and out.events.t.size == 0 and out.positions.shape == (11, 0, 3)


@pytest.mark.skipif(__import__("platform").machine().lower() not in ("x86_64", "amd64"), reason="x86 assembly")
def test_the_lanes_step_compiles_to_packed_arithmetic():
    """What makes the rollout fast is that LLVM vectorises the lanes' RK4 step: a libm call, Python's
    division model or a constant trip count each turn it back into scalar code, silently. A fresh build
    with the kernel's own options (not the cache, whose assembly numba does not keep) must hold packed
    square roots and divisions, on the host's widest registers where it has AVX2."""
    import re

    import numba

    from spikepingpong.physics import kernel
    from spikepingpong.physics.flight import kernel_constants

    options = {k: v for k, v in kernel._rk4_lanes.targetoptions.items() if k != "nopython"}  # (njit sets it)
    fresh = numba.njit(**options)(kernel._rk4_lanes.py_func)
    S = random_states(kernel.LANES, seed=3)
    lanes = np.ascontiguousarray(np.r_[S.p.T, S.v.T, S.w.T])
    Q = np.empty_like(lanes)
    spin_decay, drag_k, gravity, magnus, lift_scale, magnus_k = kernel_constants(DEFAULT)
    fresh(lanes, Q, 1e-3, float(np.exp(-0.5 * spin_decay * 1e-3)), drag_k, gravity, magnus, lift_scale, magnus_k)
    asm = "\n".join(fresh.inspect_asm().values())
    regs = "[yz]mm" if kernel._host_has("avx2") else "[xyz]mm"
    for op in ("sqrtpd", "divpd"):
        assert re.search(rf"\bv?{op}\s[^\n]*%{regs}", asm), f"the lanes' step is scalar code (no packed {op})"


def test_same_seed_same_episode():
    a = make_scenario("launcher-center-v0")
    b = make_scenario("launcher-center-v0")
    sa, sb = a.shots(6, rng=42), b.shots(6, rng=42)
    np.testing.assert_array_equal(sa.state.v, sb.state.v)
    assert sa.labels == sb.labels
    assert a.physics(7) == b.physics(7)
    ra = simulate(sa.state, a.physics(7), 1.2, stop_y=C.HITTING_PLANE_Y)
    rb = simulate(sb.state, b.physics(7), 1.2, stop_y=C.HITTING_PLANE_Y)
    np.testing.assert_array_equal(ra.final.p, rb.final.p)
    assert not np.array_equal(a.shots(6, rng=43).state.v, sa.state.v)


def test_bad_state_is_refused():
    with pytest.raises(ValueError, match="finite"):
        BallState(np.array([[0.0, np.nan, 0.0]]), np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="shape"):
        BallState(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="dt"):
        simulate(random_states(1, 0), DEFAULT, 1.0, dt=0.0)


def _random_rotations(n, rng):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    a, b, c, d = q.T
    return np.stack([
        np.stack([a*a + b*b - c*c - d*d, 2*(b*c - a*d), 2*(b*d + a*c)], -1),
        np.stack([2*(b*c + a*d), a*a - b*b + c*c - d*d, 2*(c*d - a*b)], -1),
        np.stack([2*(b*d - a*c), 2*(c*d + a*b), a*a - b*b - c*c + d*d], -1)], 1)


@pytest.mark.parametrize("model", ["rubber", "mirror"])
def test_racket_contact_matches_reference(model):
    rng = np.random.default_rng(4)
    n = 300
    prm = DEFAULT.replace(racket_model=model)
    R = _random_rotations(n, rng)
    centre = rng.normal(0, 0.3, (n, 3))
    offset = np.einsum("nij,nj->ni", R, np.c_[rng.uniform(-0.09, 0.09, (n, 2)), np.zeros(n)])
    p = centre + offset + C.BALL_RADIUS * R[:, :, 2]
    v, w = rng.normal(0, 5, (n, 3)), rng.normal(0, 100, (n, 3))
    vp, om = rng.normal(0, 2, (n, 3)), rng.normal(0, 5, (n, 3))
    res = racket_contact(p, v, w, PaddleState(centre, R, vp, om), prm)
    assert 0 < res.hit.sum() < n  # both hits and misses are exercised
    for i in range(n):
        hit, rv, rw, off = ref.racket_contact(tuple(p[i]), tuple(v[i]), tuple(w[i]), tuple(centre[i]),
                                              R[i].tolist(), tuple(vp[i]), tuple(om[i]), prm)
        assert hit == res.hit[i]
        np.testing.assert_allclose(res.v[i], rv, atol=1e-12)
        np.testing.assert_allclose(res.w[i], rw, atol=1e-9)
        np.testing.assert_allclose(res.offset_mm[i], off, atol=1e-9)


@pytest.mark.parametrize("name,decay", [("default", 0.3), ("default", 0.0), ("paper-system1", 0.3)])
def test_the_compiled_rk4_step_equals_the_scalar_reference_ball_by_ball(name, decay):
    from spikepingpong.physics import get_params, rk4_step
    from spikepingpong.physics import reference as ref

    prm = get_params(name).replace(spin_decay=decay)
    rng = np.random.default_rng(5)
    n = 40
    P = rng.normal(0, 0.5, (3, n))
    V = rng.normal(0, 5.0, (3, n))
    W = rng.normal(0, 150.0, (3, n))
    W[:, :3] = 0.0  # no spin: the Magnus term's 0/0 guard
    h = rng.uniform(1e-4, 5e-2, n)  # one step length per ball
    P1, V1, W1 = rk4_step(P, V, W, h, prm)
    for i in range(n):
        p, v, w = ref.rk4(tuple(P[:, i]), tuple(V[:, i]), tuple(W[:, i]), float(h[i]), prm)
        np.testing.assert_allclose(P1[:, i], p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(V1[:, i], v, rtol=0, atol=1e-10)
        np.testing.assert_allclose(W1[:, i], w, rtol=1e-13, atol=1e-12)


def test_racket_contact_broadcasts_each_paddle_field_on_its_own():
    """The rollout passes one centre per ball (moved along the velocity) with one rotation for all."""
    R = np.eye(3)[None]
    centres = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]])
    p = centres + np.array([0.0, 0.0, C.BALL_RADIUS])
    v = np.array([[0.0, 0.0, -3.0], [0.0, 0.0, -3.0]])
    res = racket_contact(p, v, np.zeros((2, 3)), PaddleState(centres, R, np.zeros((1, 3)), np.zeros((1, 3))), DEFAULT)
    np.testing.assert_allclose(res.offset_mm, 0.0, atol=1e-9)  # each ball at its own paddle's centre
    assert res.hit.all()
    from spikepingpong.physics.contact import racket_arrays

    with pytest.raises(ValueError, match="rows"):
        racket_arrays(p, v, np.zeros((2, 3)), np.zeros((3, 3)), R, np.zeros(3), np.zeros(3), DEFAULT)
