"""The spike camera's measured trigger: the contact from the RGB-D track's kink (perception/contact_time.py)."""

from __future__ import annotations

import numpy as np
import pytest

from spikepingpong import constants as C
from spikepingpong.perception.contact_time import ContactTimer, ContactTimerConfig, contact_from_track

G = np.array([0.0, 0.0, -C.GRAVITY])


def _track(t_c: float, p_c, v_in, v_out, phase: float, noise: float, rng, t0: float = 0.0, t1: float = 0.6):
    """60 Hz measurements of a drag-free ball that meets the paddle at t_c, p_c with v_in and leaves with
    v_out (the closed form of each leg), with isotropic noise (m)."""
    t = np.arange(t0 + phase, t1, 1 / 60.0)
    s = (t - t_c)[:, None]
    v = np.where(s < 0, np.asarray(v_in, float), np.asarray(v_out, float))
    p = np.asarray(p_c, float) + v * s + 0.5 * G * s ** 2
    return t, p + rng.normal(0.0, noise, p.shape)


def test_the_kink_of_two_clean_legs_is_the_contact_to_a_millisecond():
    rng = np.random.default_rng(0)
    p_c = np.array([0.1, -1.55, 0.25])
    errors = []
    for k, phase in enumerate(np.linspace(0.0, 1 / 60.0, 7, endpoint=False)):
        v_in = np.array([0.3, -5.0 - 0.3 * k, 0.8])
        v_out = np.array([-0.4, 3.5 + 0.2 * k, 3.0])
        t, p = _track(0.4, p_c, v_in, v_out, phase, 0.003, rng)
        got = contact_from_track(t, p)
        assert got is not None
        errors.append(abs(got.t - 0.4))
        assert np.linalg.norm(got.p - p_c) < 0.015
    assert max(errors) < 2.5e-3 and np.mean(errors) < 1e-3, errors  # 3 mm noise; System 1's: 5-15 ms
    # an edge hit that leaves still towards the robot, only much slower, is a contact too
    t, p = _track(0.4, p_c, [0.0, -5.0, 0.5], [0.8, -0.5, 3.0], 0.004, 0.002, rng)
    got = contact_from_track(t, p)
    assert got is not None and abs(got.t - 0.4) < 1.5e-3


def test_weak_strokes_and_a_late_bounce_are_timed_inside_the_window_at_any_phase():
    rng = np.random.default_rng(3)
    p_c = np.array([0.0, -1.55, 0.25])
    worst = 0.0
    for v_in, v_out in (([0.0, -5.0, 0.5], [0.8, -0.5, 3.0]), ([0.0, -5.0, 0.5], [0.0, 2.0, 3.0]),
                        ([0.2, -6.0, 0.8], [0.0, 5.0, 3.0])):
        for phase in np.linspace(0.0, 1 / 60.0, 40, endpoint=False):
            t, p = _track(0.4, p_c, v_in, v_out, phase, 0.003, rng)
            got = contact_from_track(t, p)
            assert got is not None
            worst = max(worst, abs(got.t - 0.4))
    assert worst < 4e-3, worst  # inside the 10 ms window (a kink one frame early would be 3-15 ms off)
    # a real table bounce 60 ms before the contact (z continuous at the ball's radius, v_z reversed, friction
    # slowing v_y by 0.6 m/s) bends a 4-point incoming leg: 3 points are fitted then, and refined on 3.
    # (Nearer the contact than about 50 ms it can mislead the timer; launcher shots bounce >= 99 ms before.)
    t_b, z_b = 0.4 - 0.060, C.BALL_RADIUS
    v_after = np.array([0.0, -5.0, 2.4])  # leaving the table; arriving at the paddle 45 ms later:
    p_c2 = np.array([0.0, 0.0, z_b]) + v_after * 0.060 + 0.5 * G * 0.060 ** 2
    p_c2[1] = -1.55
    v_c = v_after + G * 0.060
    for phase in np.linspace(0.0, 1 / 60.0, 10, endpoint=False):
        t, p = _track(0.4, p_c2, v_c, [0.0, 4.0, 3.0], phase, 0.0015, rng)
        s_b = t - t_b
        before = s_b < 0  # the incoming ball before the bounce: v_y -5.6, coming down onto the table
        v_before = np.array([0.0, -5.6, -2.6])
        p_b = np.array([0.0, p_c2[1] + 5.0 * 0.060, z_b])
        p[before] = p_b + v_before * s_b[before, None] + 0.5 * G * s_b[before, None] ** 2
        p[before] += rng.normal(0.0, 0.0015, p[before].shape)
        got = contact_from_track(t, p)
        assert got is not None and abs(got.t - 0.4) < 2.5e-3, (phase, got)


def test_a_wild_last_frame_leaves_the_kink_as_found():
    rng = np.random.default_rng(4)
    for phase in np.linspace(0.0, 1 / 60.0, 12, endpoint=False):
        t, p = _track(0.4, [0.1, -1.55, 0.25], [0.2, -6.0, 0.8], [-0.3, 4.0, 3.0], phase, 0.002, rng)
        clean = contact_from_track(t, p)
        timer = ContactTimer()
        for k in range(len(t)):
            if timer.add(t[k], p[k]) is not None:
                break
        bad = p.copy()
        bad[k, 1] += 0.15  # the frame the refinement waits for, 15 cm off in y
        got = contact_from_track(t, bad)
        assert got is not None and abs(got.t - 0.4) < 5e-3 and abs(clean.t - 0.4) < 4e-3  # inside the window


def test_a_table_bounce_and_a_missed_ball_are_not_contacts():
    rng = np.random.default_rng(1)
    # the bounce on the robot's half: z reverses, y goes on (friction changes it by under 1 m/s)
    t, p = _track(0.3, [0.0, -0.8, C.BALL_RADIUS], [0.0, -5.0, -2.5], [0.0, -4.4, 2.3], 0.005, 0.002, rng)
    assert contact_from_track(t, p) is None
    # a stroke's kink, but over the table (not where the paddle is): refused
    t, p = _track(0.3, [0.0, -1.0, 0.2], [0.0, -5.0, 0.5], [0.0, 4.0, 3.0], 0.005, 0.002, rng)
    assert contact_from_track(t, p) is None
    # no contact at all: the ball flies past the robot
    t, p = _track(0.3, [0.0, -1.5, 0.2], [0.0, -5.0, 0.5], [0.0, -5.0, 0.5], 0.005, 0.002, rng)
    assert contact_from_track(t, p) is None
    # a wild point in a leg makes it no line: that kink is refused, as is one with a gap of frames
    t, p = _track(0.4, [0.1, -1.55, 0.25], [0.0, -5.0, 0.8], [0.0, 4.0, 3.0], 0.003, 0.002, rng)
    m = int(np.argmin(p[:, 1]))
    bad = p.copy()
    bad[m + 1, 2] += 0.2
    assert contact_from_track(t, bad) is None
    assert contact_from_track(np.r_[t[: m - 1], t[m + 2:]], np.r_[p[: m - 1], p[m + 2:]]) is None


def test_the_timer_finds_it_as_the_frames_come_and_once():
    rng = np.random.default_rng(2)
    t, p = _track(0.4, [0.1, -1.55, 0.25], [0.2, -6.0, 0.8], [-0.3, 4.0, 3.0], 0.007, 0.002, rng)
    batch = contact_from_track(t, p)
    timer = ContactTimer()
    answers = []
    for k, (tk, pk) in enumerate(zip(t, p, strict=True)):
        if k == 5:
            assert timer.add(tk, None) is None and timer.add(tk, np.array([np.nan, 0, 0])) is None
        answers.append(timer.add(tk, pk))
        if k == 6:
            assert timer.add(tk, pk) is None and timer.add(tk - 0.01, pk) is None  # a repeat, out of order
    found = [(k, a) for k, a in enumerate(answers) if a is not None]
    assert len(found) == 1 and timer.contact is found[0][1]
    k, a = found[0]
    assert a.t == pytest.approx(batch.t, abs=1e-12)
    # a contact found but refused (its window held no stroke): the timer looks on with its track kept
    timer.reject()
    assert timer.contact is None and all(timer.add(tk, pk) is None for tk, pk in zip(t[k + 1:], p[k + 1:], strict=True))
    # as soon as the frame after the first candidate has its outgoing neighbours (the first candidate is
    # the last frame before the contact, or the first after it)
    after = int(np.searchsorted(t, 0.4))
    assert k in (after + ContactTimerConfig().outgoing, after + 1 + ContactTimerConfig().outgoing)


def test_config_and_input_errors_are_clear():
    with pytest.raises(ValueError, match="incoming and outgoing"):
        ContactTimerConfig(outgoing=2)
    with pytest.raises(ValueError, match="must be > 0"):
        ContactTimerConfig(min_dv=0.0)
    with pytest.raises(ValueError, match=r"t \(N,\) and p \(N, 3\)"):
        contact_from_track(np.zeros(4), np.zeros((4, 2)))
    assert contact_from_track(np.zeros(0), np.zeros((0, 3))) is None
    with pytest.raises(ValueError, match="finite"):
        contact_from_track(np.arange(8.0), np.r_[np.zeros((7, 3)), [[np.nan, 0, 0]]])
    with pytest.raises(ValueError, match="increasing"):
        contact_from_track(np.zeros(8), np.zeros((8, 3)))


def test_the_compiled_line_fit_is_least_squares():
    """Each leg's line (gravity taken out of z) is the least-squares one numpy's lstsq gives, to rounding;
    a single instant makes no line (NaN, which fails every check)."""
    from spikepingpong.perception.contact_time import _lines

    rng = np.random.default_rng(20723)
    for _ in range(200):
        n = int(rng.integers(2, 9))
        s = np.sort(rng.uniform(-0.1, 0.1, n))
        p = rng.normal(0.0, 1.0, (n, 3))
        q = p + np.c_[np.zeros((n, 2)), 0.5 * C.GRAVITY * s ** 2]
        A = np.c_[np.ones_like(s), s]
        coef, *_ = np.linalg.lstsq(A, q, rcond=None)
        r = np.linalg.norm(A @ coef - q, axis=1)
        p0, v, rmax, sse = _lines(s, p)
        np.testing.assert_allclose(p0, coef[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(v, coef[1], rtol=1e-9, atol=1e-9)
        assert rmax == pytest.approx(r.max(), rel=1e-9, abs=1e-12) and sse == pytest.approx(r @ r, rel=1e-9, abs=1e-12)
    for s in (np.array([0.01, 0.01]), np.array([0.1, 0.1, 0.1]), np.array([0.3]), np.zeros(0)):
        p0, v, rmax, sse = _lines(s, np.zeros((len(s), 3)))
        assert np.all(np.isnan(p0)) and np.all(np.isnan(v)) and np.isnan(rmax) and np.isnan(sse)
