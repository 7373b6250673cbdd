"""UVLM (kernels/uvlm.py, warpmoth/core/uvlm.py) against independent references: Biot-Savart quadrature and closed
forms, Ampere's law, lifting-line theory (Helmbold; Prandtl-Glauert series solved here), Wagner's indicial lift
(R.T. Jones' approximation), Theodorsen's function for plunge and pitch (scipy Hankel functions), flat-plate added
mass; plus exact properties (rho = 0, mirror symmetry, batch independence, load sums, layouts, precisions).

Discretisation facts the tolerances rest on (measured here, and the reason for Richardson extrapolation):
- the lift slope of a rectangular wing converges slowly (order ~0.7, the tip edge), so the lattice is refined three
  times with the panel shape fixed and extrapolated with the observed order;
- with U dt = panel chord (K&P's choice, kept in every refinement) the unsteady errors are first order in 1/M: the
  ring lattice's discrete added mass is (1 + 1/M) times the flat plate's (its zero-net-circulation vortex system
  spans c + c/M), so two meshes M, 2M extrapolate as 2 F(2M) - F(M) and the residual is O(1/M^2) + 3-D effects.
"""

import numpy as np
import pytest
import warp as wp

from warpmoth.core.errors import SceneError
from warpmoth.core.uvlm import (
    VortexLattice,
    dgamma_dt_weights,
    rectangular_wing,
    section_wrench_density,
    surface_from_sections,
    wake_rows_for,
)
from warpmoth.kernels.uvlm import uvlm

ALPHA = np.deg2rad(2.0)
U = 1.0
C = 1.0


# ------------------------------------------------------------------------------------------------ helpers
def _segment_velocities(a, b, gam, rc, pts, S=wp.float64):
    k = uvlm(S)
    n = np.float64 if S == wp.float64 else np.float32
    A = wp.array(np.asarray(a, n).reshape(-1, 3), dtype=k.vec3, device="cpu")
    Bv = wp.array(np.asarray(b, n).reshape(-1, 3), dtype=k.vec3, device="cpu")
    G = wp.array(np.asarray(gam, n).reshape(-1), dtype=S, device="cpu")
    P = wp.array(np.asarray(pts, n).reshape(-1, 3), dtype=k.vec3, device="cpu")
    out = wp.zeros((P.shape[0], A.shape[0]), dtype=k.vec3, device="cpu")
    wp.launch(k.segment_velocities, dim=out.shape, inputs=[A, Bv, G, S(rc), P], outputs=[out], device="cpu")
    return out.numpy().astype(np.float64)


def _ring(a, gamma=1.0):
    """Square ring of side a in the plane z = 0, centred on the origin, counter-clockwise seen from +z."""
    h = 0.5 * a
    p = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], dtype=np.float64)
    return p, np.roll(p, -1, axis=0), np.full(4, gamma)


def _translate(lat, X0, dt, steps, rho=1.0, moment_points=None):
    """The wing X0 translating at -U x through still air for ``steps`` steps; yields each step's loads."""
    s0, s1 = lat.new_state(), lat.new_state()
    V = np.zeros_like(X0)
    V[..., 0] = -U
    for n in range(steps):
        X = X0.copy()
        X[..., 0] -= U * dt * n
        loads = lat.step(s0, s1, X, V, rho=rho, dt=dt, moment_points=moment_points)
        s0, s1 = s1, s0
        yield loads


def steady_lift_slope(AR, M, N1, wake_chords=200.0, step_chords=5.0, spacing="uniform"):
    """C_L / alpha of a flat rectangular wing once its prescribed wake is ``wake_chords`` long and steady.  In the
    steady state every wake ring carries Gamma_TE, so the result depends on the wake's length only, not on the ring
    length: long steps reach it in few steps (checked in test_steady_state_independent_of_step_length)."""
    L = int(round(wake_chords / step_chords))
    lat = VortexLattice(1, N1 + 1, M, wake_rows=L)
    X0 = rectangular_wing(1, AR * C, C, N1 + 1, M, ALPHA, spacing=spacing)
    for loads in _translate(lat, X0, step_chords * C / U, L + 12):
        pass
    return loads.total_force.numpy()[0, 2] / (0.5 * U**2 * AR * C * C) / ALPHA


def helmbold(AR):
    """Helmbold's lift slope of an unswept wing, a = 2 pi AR / (2 + sqrt(AR^2 + 4)) (Helmbold 1942; DATCOM 4.1.3.2
    at zero sweep and Mach)."""
    return 2 * np.pi * AR / (2 + np.sqrt(AR**2 + 4))


def prandtl_lifting_line(AR, n=200):
    """Prandtl's lifting-line lift slope of a flat rectangular wing (2-D slope 2 pi), by Glauert's Fourier series of
    the circulation (odd terms, n collocation angles; Anderson, Fundamentals of Aerodynamics, sec. 5.3)."""
    th = (np.arange(1, n + 1) - 0.5) * np.pi / n
    odd = np.arange(1, 2 * n, 2)
    mu = 2 * np.pi / (4 * AR)
    A = np.linalg.solve(np.sin(np.outer(th, odd)) * (1 + np.outer(mu / np.sin(th), odd)), mu * np.ones(n))
    return np.pi * AR * A[0]


def wagner_jones(s):
    """R.T. Jones' approximation of Wagner's indicial lift (NACA Rep. 681, 1940): 1 - 0.165 e^-0.0455 s - 0.335
    e^-0.3 s, s = 2 U t / c."""
    return 1 - 0.165 * np.exp(-0.0455 * s) - 0.335 * np.exp(-0.3 * s)


def theodorsen(k):
    """C(k) = H1(2)(k) / (H1(2)(k) + i H0(2)(k)) (Theodorsen, NACA Rep. 496, 1935)."""
    from scipy.special import hankel2

    return hankel2(1, k) / (hankel2(1, k) + 1j * hankel2(0, k))


# ------------------------------------------------------------------------------------------------ Biot-Savart
def test_segment_velocity_matches_quadrature_of_biot_savart():
    """dv = Gamma/(4 pi) dl x r / |r|^3 integrated along the segment by adaptive quadrature (no core) at random
    points, float64 to 1e-10 relative."""
    from scipy.integrate import quad

    rng = np.random.default_rng(3)
    a = rng.normal(size=3)
    b = a + rng.normal(size=3)
    pts = rng.normal(size=(6, 3)) * 1.5
    v = _segment_velocities(a, b, [2.5], 0.0, pts)[:, 0]
    for p, vk in zip(pts, v):
        ref = np.zeros(3)
        for c in range(3):
            def f(t, c=c):
                r = p - (a + t * (b - a))
                return 2.5 / (4 * np.pi) * np.cross(b - a, r)[c] / np.linalg.norm(r) ** 3
            ref[c] = quad(f, 0.0, 1.0, epsabs=1e-13, epsrel=1e-13)[0]
        np.testing.assert_allclose(vk, ref, rtol=1e-10, atol=1e-12)


def test_square_ring_centre_velocity_closed_form():
    """Centre of a square ring of side a: |v| = 2 sqrt(2) Gamma / (pi a) along the ring's right-hand normal."""
    a, g = 0.7, 1.3
    p0, p1, gam = _ring(a, g)
    v = _segment_velocities(p0, p1, gam, 0.0, [[0.0, 0.0, 0.0]])[0].sum(0)
    np.testing.assert_allclose(v, [0.0, 0.0, 2 * np.sqrt(2) * g / (np.pi * a)], rtol=1e-13, atol=1e-15)


def test_vatistas_core_profile_of_a_long_segment():
    """A segment 2e4 long along +x seen from its middle at distance h along +y: v = +z Gamma/(2 pi) h / sqrt(h^4 +
    rc^4) (Vatistas n = 2; the finite length changes it by ~ (h/1e4)^2)."""
    rc = 0.05
    hs = np.array([0.01, 0.03, 0.05, 0.1, 0.5])
    v = _segment_velocities([-1e4, 0, 0], [1e4, 0, 0], [1.0], rc, np.stack([0 * hs, hs, 0 * hs], 1))[:, 0]
    np.testing.assert_allclose(v[:, 2], hs / np.sqrt(hs**4 + rc**4) / (2 * np.pi), rtol=1e-8)
    np.testing.assert_array_equal(v[:, :2], 0.0)


def test_ring_obeys_ampere_circulation_and_is_solenoidal_far_away():
    """Circulation of the ring's velocity around a closed loop threading it = Gamma (Ampere / Stokes), around one
    not threading it = 0 (singular cores: a core of radius rc holds back the fraction ~ (rc/R)^4/2 of Gamma); far
    away the field is the dipole (3 (m.e)e - m) / (4 pi r^3), m = Gamma A n."""
    a, g, rc = 1.0, 1.7, 0.0
    p0, p1, gam = _ring(a, g)
    t = np.linspace(0.0, 2 * np.pi, 401)[:-1]
    for centre, expect in (((0.5, 0.0, 0.0), g), ((2.0, 0.0, 0.0), 0.0)):  # circle around the side x = a/2, or not
        R = 0.2
        pts = np.stack([centre[0] + R * np.cos(t), 0 * t, R * np.sin(t)], 1)
        tang = np.stack([-np.sin(t), 0 * t, np.cos(t)], 1) * R
        v = _segment_velocities(p0, p1, gam, rc, pts).sum(1)
        circ = np.sum(np.einsum("ij,ij->i", v, tang)) * (2 * np.pi / len(t))
        assert abs(abs(circ) - expect) < 1e-9 * g
    e = np.array([0.3, -0.5, 0.8])
    e /= np.linalg.norm(e)
    r = 200.0
    v = _segment_velocities(p0, p1, gam, rc, [r * e]).sum(1)[0]
    m = np.array([0, 0, g * a * a])
    dip = (3 * np.dot(m, e) * e - m) / (4 * np.pi * r**3)
    np.testing.assert_allclose(v, dip, rtol=2e-4, atol=1e-6 * np.linalg.norm(dip))


def test_segment_is_finite_on_its_line_end_points_and_when_degenerate():
    """Singular core (rc = 0): zero on the segment's line and at its end points; a zero-length segment is zero
    everywhere, including at its own point."""
    v = _segment_velocities([[0, 0, 0], [1, 1, 1]], [[1, 0, 0], [1, 1, 1]], [1.0, 1.0], 0.0,
                            [[0.5, 0, 0], [0, 0, 0], [1, 0, 0], [3, 0, 0], [1, 1, 1], [0.3, 2.0, -1.0]])
    assert np.all(np.isfinite(v))
    np.testing.assert_array_equal(v[:4, 0], 0.0)
    np.testing.assert_array_equal(v[:, 1], 0.0)
    assert np.all(np.linalg.norm(v[4:, 0], axis=1) > 0.0)


# ------------------------------------------------------------------------------------------------ steady
def test_steady_state_independent_of_step_length():
    """The steady solution depends on the wake's length only: a 30-chord wake of rings one panel chord long or 3
    chords long gives the same lift to 1e-4 (so the long-step steady runs below are the steady VLM)."""
    a1 = steady_lift_slope(4, 2, 6, wake_chords=30.0, step_chords=0.5)
    a2 = steady_lift_slope(4, 2, 6, wake_chords=30.0, step_chords=3.0)
    assert abs(a1 / a2 - 1) < 1e-4


@pytest.mark.parametrize("AR", [4, 8])
def test_steady_lift_slope_converges_towards_lifting_line(AR):
    """Three lattices of square panels (side c/M): (M, N-1) = (1, AR), (2, 2 AR), (4, 4 AR) (values 4.125, 3.898,
    3.762 at AR 4; 4.868, 4.743, 4.667 at AR 8).  Asserted: (i) the lift slope decreases monotonically and the
    successive differences shrink (ratio < 0.75: convergence; measured 0.60 / 0.61, order ~0.7); (ii) the Richardson
    extrapolate with the observed order lies within 10 % below Helmbold's formula and below Prandtl's lifting line
    (lifting-line theories over-predict the slope of low-aspect-ratio rectangular wings: at AR 40, where they are
    accurate, the lattice meets Prandtl's to 0.02 %, next test; measured here: extrapolate 3.556 vs Helmbold 3.883 at
    AR 4, 4.550 vs 4.906 at AR 8, i.e. -8.4 % and -7.3 %, and vs Prandtl 4.028 / 4.840)."""
    a = np.array([steady_lift_slope(AR, M, M * AR) for M in (1, 2, 4)])
    d1, d2 = a[0] - a[1], a[1] - a[2]
    ratio = d2 / d1
    assert 0 < ratio < 0.75, (a, ratio)
    a_inf = a[2] - d2 * ratio / (1 - ratio)
    ref = helmbold(AR)
    assert -0.10 < a_inf / ref - 1 < 0.0, (a, a_inf, ref)
    assert a_inf < prandtl_lifting_line(AR)
    assert np.all(np.diff(a) < 0)


def test_high_aspect_ratio_lift_slope_matches_prandtl_lifting_line():
    """As AR -> infinity lifting-line theory becomes exact: at AR = 40 the lattice (M = 2, 40 spanwise panels) is
    within 1 % of Prandtl's lifting line (Glauert series) and of Helmbold within 3 % (measured 5.8568 vs 5.8578,
    -0.02 %, and vs 5.977, -2.0 %)."""
    a = steady_lift_slope(40, 2, 40, wake_chords=400.0, step_chords=10.0)
    assert abs(a / prandtl_lifting_line(40) - 1) < 0.01, a
    assert abs(a / helmbold(40) - 1) < 0.03, a


# ------------------------------------------------------------------------------------------------ unsteady
def _impulsive_mid_strip(AR, M, N1, s_max):
    """Mid-span strip lift of an impulsively started wing (U dt = c / M), normalised by the same strip's steady lift
    of the same lattice; s = 2 U t / c."""
    dt = C / M / U
    steps = int(round(s_max * C / (2 * U * dt))) + 1
    X0 = rectangular_wing(1, AR * C, C, N1 + 1, M, ALPHA, spacing="cosine")
    lat = VortexLattice(1, N1 + 1, M, wake_rows=steps + 1)
    mid = np.array([ld.strip_force.numpy()[0, N1 // 2, 2] for ld in _translate(lat, X0, dt, steps)])
    lat2 = VortexLattice(1, N1 + 1, M, wake_rows=40)
    for ld in _translate(lat2, X0, 10.0, 52):
        pass
    s = 2 * U * dt * np.arange(steps) / C
    return s, mid / ld.strip_force.numpy()[0, N1 // 2, 2]


def test_impulsive_start_follows_wagner():
    """AR = 100 (cosine spacing, mid-span strip; at AR = 20 the 3-D wing approaches its own steady lift 0.04 faster
    than Wagner at s = 2-8, measured), M = 4 and 8 with U dt = c/M: the error against Wagner (Jones) decreases at
    every s in [1, 12], and the first-order extrapolate 2 L(8) - L(4) is within 0.03 of Wagner at s = 1 and 0.02
    for s in [2, 12] (measured +0.025, +0.015, +0.006, +0.003, +0.008 at s = 1, 2, 4, 8, 12; the budget: the
    O(1/M^2) residual, which is largest where Gamma changes fastest, the 3-D wing's faster approach, ~0.01 at AR
    100 by the AR-20 figure scaled with 1/AR, and Jones' fit of Wagner's function, good to ~0.005).  The infinite
    spike of the start is at s = 0 only."""
    pts = np.array([1.0, 2.0, 4.0, 8.0, 12.0])
    runs = {}
    for M in (4, 8):
        s, r = _impulsive_mid_strip(100, M, 10, 12.0)
        runs[M] = np.interp(pts, s, r)
    err4, err8 = runs[4] - wagner_jones(pts), runs[8] - wagner_jones(pts)
    assert np.all(np.abs(err8) < np.abs(err4)), (err4, err8)
    ext = 2 * runs[8] - runs[4]
    tol = np.where(pts < 1.5, 0.03, 0.02)
    assert np.all(np.abs(ext - wagner_jones(pts)) < tol), (ext, wagner_jones(pts))


def test_impulsive_start_impulse_is_the_flat_plate_added_mass():
    """The lift impulse of the start (rho sum Gamma_j dc, the dGamma/dt spike) -> the 2-D flat plate's apparent
    mass rho pi c^2/4 times the normal velocity U sin(alpha) (Theodorsen's non-circulatory term); the lattice gives
    (1 + 1/M) of it (its vortex system spans c + c/M), extrapolated 2 I(8) - I(4) within 1e-3."""
    imp = {}
    for M in (4, 8):
        X0 = rectangular_wing(1, 100 * C, C, 11, M, ALPHA, spacing="cosine")
        lat = VortexLattice(1, 11, M, wake_rows=2)
        ld = next(_translate(lat, X0, C / M / U, 1))
        g = ld.gamma.numpy()[0].reshape(10, M)[5]
        imp[M] = g.sum() * C / M / (np.pi * C * C / 4 * U * np.sin(ALPHA))
    assert abs(imp[4] - 1) > abs(imp[8] - 1) > 0.05
    assert abs(2 * imp[8] - imp[4] - 1) < 1e-3, imp


def _harmonic_mid_strip(k, M, h0=0.0, a0=0.0, pivot=0.25, periods=2, wake_periods=1.5, AR=100, N1=4):
    """Complex amplitude of the mid-span lift per unit span for the plunge z = h0 cos(w t) and the nose-up pitch
    alpha = a0 cos(w t) about the chord fraction ``pivot``, w = 2 k U / c, fitted over the last period; U dt = c/M
    (rounded to a whole number of steps per period)."""
    w = 2 * k * U / C
    T = 2 * np.pi / w
    spp = int(round(T / (C / M / U)))
    dt = T / spp
    lat = VortexLattice(1, N1 + 1, M, wake_rows=int(wake_periods * spp))
    s0, s1 = lat.new_state(), lat.new_state()
    X0 = rectangular_wing(1, AR * C, C, N1 + 1, M, 0.0, spacing="cosine")
    xr = X0[..., 0] - pivot * C  # chordwise distance from the pivot
    width = np.diff(X0[0, 0, :, 0, 1])[N1 // 2]
    t = dt * np.arange(periods * spp)
    lift = []
    for tn in t:
        al, ald = a0 * np.cos(w * tn), -a0 * w * np.sin(w * tn)
        X = X0.copy()
        V = np.zeros_like(X)
        X[..., 0] = pivot * C + xr * np.cos(al) - U * tn
        X[..., 2] = h0 * np.cos(w * tn) - xr * np.sin(al)
        V[..., 0] = -xr * np.sin(al) * ald - U
        V[..., 2] = -h0 * w * np.sin(w * tn) - xr * np.cos(al) * ald
        ld = lat.step(s0, s1, X, V, rho=1.0, dt=dt)
        s0, s1 = s1, s0
        lift.append(ld.strip_force.numpy()[0, N1 // 2, 2] / width)
    tt, ll = t[-spp:], np.array(lift[-spp:])
    A, B = np.linalg.lstsq(np.stack([np.cos(w * tt), np.sin(w * tt)], 1), ll, rcond=None)[0]
    return A - 1j * B


def _plunge_mid_strip(k, M, h0=0.02):
    return _harmonic_mid_strip(k, M, h0=h0) / h0


@pytest.mark.parametrize("k, Ms", [(0.1, (2, 4)), (0.5, (4, 8)), (1.0, (8, 16))])
def test_harmonic_plunge_matches_theodorsen(k, Ms):
    """Lift of a plunging plate (rho = 1, b = c/2): L = pi rho b^2 w^2 h - 2 pi rho U b C(k) i w h for z = h e^{iwt}
    (Theodorsen 1935).  Two lattices M, 2M (U dt = c/M): the amplitude and phase errors both shrink, and the
    first-order extrapolate is within 1.5 % in amplitude and 1 deg in phase (measured: 0.2 %/0.1 deg at k = 0.1,
    0.3 %/0.4 deg at 0.5, 0.3 %/0.6 deg at 1.0; single lattices err by up to 9 % and 5 deg: k = 0.5, M = 4)."""
    ref = np.pi * 0.25 * (2 * k) ** 2 - 2 * np.pi * 0.5 * theodorsen(k) * 1j * (2 * k)
    L1, L2 = (_plunge_mid_strip(k, M) for M in Ms)
    e_amp = [abs(abs(L) / abs(ref) - 1) for L in (L1, L2)]
    e_ph = [abs(np.angle(L / ref)) for L in (L1, L2)]
    assert e_amp[1] < e_amp[0] and e_ph[1] < e_ph[0], (e_amp, e_ph)
    ext = 2 * L2 - L1
    assert abs(abs(ext) / abs(ref) - 1) < 0.015, (ext, ref)
    assert abs(np.degrees(np.angle(ext / ref))) < 1.0, (ext, ref)


# ------------------------------------------------------------------------------------------------ exact properties
def _flapping_pair(B=1, mirror_pair=True):
    """Two wings (right: sections along +y, left: its mirror image, sections root to tip along -y) flapping about
    the x axis and pitching, in a wind with no side component; positions and velocities for 12 steps."""
    N, M = 5, 3
    span, chord, dt = 2.0, 0.5, 0.05
    R = rectangular_wing(B, span, chord, N, M, 0.1, y0=0.2)[:, 0]
    frames = []
    for n in range(12):
        t = n * dt
        phi, dphi = 0.6 * np.sin(3 * t), 1.8 * np.cos(3 * t)
        c, s = np.cos(phi), np.sin(phi)
        Xr = R.copy()
        Xr[..., 1], Xr[..., 2] = c * R[..., 1] - s * R[..., 2], s * R[..., 1] + c * R[..., 2]
        Vr = np.zeros_like(Xr)
        Vr[..., 1], Vr[..., 2] = -dphi * Xr[..., 2], dphi * Xr[..., 1]
        Xl, Vl = Xr.copy(), Vr.copy()
        Xl[..., 1] *= -1
        Vl[..., 1] *= -1
        frames.append((np.stack([Xr, Xl], 1), np.stack([Vr, Vl], 1)))
    return frames, N, M, dt


def test_two_wing_lattice_gives_mirror_symmetric_loads_and_wings_interact():
    frames, N, M, dt = _flapping_pair()
    lat = VortexLattice(1, N, M, wings=2, wake_rows=20)
    one = VortexLattice(1, N, M, wings=1, wake_rows=20)
    s0, s1, o0, o1 = lat.new_state(), lat.new_state(), one.new_state(), one.new_state()
    wind = (1.5, 0.0, -0.3)
    for X, V in frames:
        ld = lat.step(s0, s1, X, V, wind=wind, rho=1.2, dt=dt)
        lo = one.step(o0, o1, X[:, :1], V[:, :1], wind=wind, rho=1.2, dt=dt)
        s0, s1, o0, o1 = s1, s0, o1, o0
        f = ld.section_force.numpy()[0].reshape(2, N, 3)
        m = ld.section_moment.numpy()[0].reshape(2, N, 3)
        scale = np.abs(f).max()
        np.testing.assert_allclose(f[1] * [1, -1, 1], f[0], atol=1e-12 * scale)
        # moments about each section's leading-edge point: axial vector, mirrored as (-mx, my, -mz)
        np.testing.assert_allclose(m[1] * [-1, 1, -1], m[0], atol=1e-12 * np.abs(m).max())
        tot = ld.total_force.numpy()[0]
        assert abs(tot[1]) < 1e-12 * scale
    fo = lo.section_force.numpy()[0]
    assert np.max(np.abs(fo - f[0])) > 1e-3 * scale  # the left wing's rings change the right wing's loads


def test_rho_zero_gives_exactly_zero_loads():
    frames, N, M, dt = _flapping_pair()
    lat = VortexLattice(1, N, M, wings=2, wake_rows=20)
    s0, s1 = lat.new_state(), lat.new_state()
    for X, V in frames[:5]:
        ld = lat.step(s0, s1, X, V, wind=(1.0, 0.2, 0.0), rho=0.0, dt=dt)
        s0, s1 = s1, s0
        for arr in (ld.panel_force, ld.panel_dp, ld.section_force, ld.section_moment, ld.total_force):
            np.testing.assert_array_equal(arr.numpy(), 0.0)
    assert np.any(s0.gamma.numpy() != 0.0)  # the flow is solved; only the loads vanish


def test_section_loads_sum_to_the_total_force_and_moment():
    frames, N, M, dt = _flapping_pair()
    lat = VortexLattice(1, N, M, wings=2, wake_rows=20)
    s0, s1 = lat.new_state(), lat.new_state()
    O = np.array([0.3, -0.2, 0.1])
    for X, V in frames[:4]:
        P = X[:, :, :, 0, :] + 0.1  # arbitrary moment points per section
        ld = lat.step(s0, s1, X, V, wind=(1.0, 0.0, 0.0), rho=1.2, dt=dt, moment_points=P, origin=O)
        s0, s1 = s1, s0
    F = ld.section_force.numpy()[0]
    Mo = ld.section_moment.numpy()[0]
    Pf = P.reshape(-1, 3)
    np.testing.assert_allclose(F.sum(0), ld.total_force.numpy()[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose((Mo + np.cross(Pf - O, F)).sum(0), ld.total_moment.numpy()[0], rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(ld.strip_force.numpy()[0].sum(0), F.sum(0), rtol=1e-12, atol=1e-14)
    pf = ld.panel_force.numpy()[0]
    np.testing.assert_allclose(pf.sum(0), F.sum(0), rtol=1e-12, atol=1e-14)


def test_batch_instances_are_independent_and_step_does_not_write_its_input():
    """Instance b of a batch of 3 (different pitch) equals a batch of one, to round-off; state_in is unchanged."""
    N, M, dt = 6, 3, 0.2
    alphas = np.deg2rad([1.0, 4.0, -3.0])
    X0 = rectangular_wing(3, 4.0, 1.0, N, M, alphas)
    batch = VortexLattice(3, N, M, wake_rows=8)
    F3 = [ld.total_force.numpy().copy() for ld in _translate(batch, X0, dt, 10)]
    single = VortexLattice(1, N, M, wake_rows=8, core_radius=batch._core.numpy()[1])
    F1 = [ld.total_force.numpy().copy() for ld in _translate(single, X0[1:2], dt, 10)]
    np.testing.assert_allclose(np.array(F3)[:, 1], np.array(F1)[:, 0], rtol=1e-13, atol=1e-15)
    s0, s1 = batch.new_state(), batch.new_state()
    V = np.zeros_like(X0)
    V[..., 0] = -U
    batch.step(s0, s1, X0, V, dt=dt)
    before = [a.numpy().copy() for a in (s1.gamma, s1.wake_points, s1.wake_gamma)]
    X1 = X0.copy()
    X1[..., 0] -= dt
    batch.step(s1, s0, X1, V, dt=dt)
    for a, b in zip(before, (s1.gamma, s1.wake_points, s1.wake_gamma)):
        np.testing.assert_array_equal(a, b.numpy())


def test_free_wake_moves_wake_vertices_with_the_local_velocity():
    """Free wake: each shed vertex moves by dt (wind + induced velocity there), the induced velocity taken from an
    independent sum of the segments' Biot-Savart velocities over the state's rings; prescribed: by dt wind."""
    N, M, dt = 4, 2, 0.25
    X0 = rectangular_wing(1, 3.0, 1.0, N, M, np.deg2rad(8.0))
    for free in (False, True):
        lat = VortexLattice(1, N, M, wake_rows=6, free_wake=free)
        s0, s1 = lat.new_state(), lat.new_state()
        V = np.zeros_like(X0)
        for n in range(4):
            lat.step(s0, s1, X0, V, wind=(1.0, 0.0, 0.1), dt=dt)
            s_in, s_out = s0, s1
            s0, s1 = s1, s0
        nw = s_in.n_wake
        ring = lat.geometry()["ring_points"][0].reshape(N, M + 1, 3)
        wp_in = s_in.wake_points.numpy()[0].reshape(N, 6 + 1, 3).copy()
        wp_in[:, 0] = ring[:, M]
        wp_out = s_out.wake_points.numpy()[0].reshape(N, 7, 3)
        # all rings of s_in's wake and of the bound lattice with s_out's (this step's) circulation, as segments
        gb = s_out.gamma.numpy()[0].reshape(N - 1, M)
        gw = s_in.wake_gamma.numpy()[0].reshape(N - 1, 6)
        a, b, g = [], [], []
        for grid, gam, rows in ((ring, gb, M), (wp_in, gw, nw)):
            for i in range(N - 1):
                for j in range(rows):
                    c = [grid[i, j], grid[i + 1, j], grid[i + 1, j + 1], grid[i, j + 1]]
                    for q in range(4):
                        a.append(c[q]), b.append(c[(q + 1) % 4]), g.append(gam[i, j])
        src = wp_in[:, : nw + 1].reshape(-1, 3)
        v = np.array([1.0, 0.0, 0.1]) + (
            _segment_velocities(a, b, g, lat._core.numpy()[0], src).sum(1) if free else 0.0
        )
        np.testing.assert_allclose(wp_out[:, 1 : nw + 2].reshape(-1, 3), src + dt * v, rtol=1e-12, atol=1e-14)


def test_wake_cores_grow_with_age_squire_lamb_oseen():
    """Free wake with aged cores: each shed vertex moves by dt (wind + induced velocity), the induced velocity summed
    independently over the rings' segments with each segment's core from its age t (row r: r dt, chordwise segments
    (r + 1/2) dt): r_c^2 = r_c0^2 + min(rw0^2 t / tau, rw0^2) + 4 alpha delta nu t (Bhagwat & Leishman 2002, alpha =
    1.25643), the bound rings and the trailing-edge line (t = 0) with r_c0.  A large nu makes the growth visible."""
    N, M, dt, L, rw0, tau, delta, nu = 4, 2, 0.25, 6, 0.3, 0.5, 2.0, 0.01
    X0 = rectangular_wing(1, 3.0, 1.0, N, M, np.deg2rad(8.0))
    lat = VortexLattice(1, N, M, wake_rows=L, free_wake=True, core_growth=delta, kinematic_viscosity=nu,
                        wake_core_ramp_time=tau)
    lat.set_wake_core_radius(rw0)
    s0, s1 = lat.new_state(), lat.new_state()
    for n in range(5):
        lat.step(s0, s1, X0, np.zeros_like(X0), wind=(1.0, 0.0, 0.1), dt=dt)
        s_in, s_out = s0, s1
        s0, s1 = s1, s0
    nw = s_in.n_wake
    rc0 = lat._core.numpy()[0]

    def core(age):
        return np.sqrt(rc0**2 + min(rw0**2 * age / tau, rw0**2) + 4.0 * 1.25643 * delta * nu * age)

    ring = lat.geometry()["ring_points"][0].reshape(N, M + 1, 3)
    wk = s_in.wake_points.numpy()[0].reshape(N, L + 1, 3).copy()
    wk[:, 0] = ring[:, M]
    gb = s_out.gamma.numpy()[0].reshape(N - 1, M)
    gw = s_in.wake_gamma.numpy()[0].reshape(N - 1, L)
    segs = {}  # core radius -> (a, b, gamma) lists
    for i in range(N - 1):
        for j in range(M):
            c = [ring[i, j], ring[i + 1, j], ring[i + 1, j + 1], ring[i, j + 1]]
            for q in range(4):
                segs.setdefault(rc0, []).append((c[q], c[(q + 1) % 4], gb[i, j]))
        for r in range(nw):
            c = [wk[i, r], wk[i + 1, r], wk[i + 1, r + 1], wk[i, r + 1]]
            ages = [r * dt, (r + 0.5) * dt, (r + 1) * dt, (r + 0.5) * dt]
            for q in range(4):
                segs.setdefault(core(ages[q]), []).append((c[q], c[(q + 1) % 4], gw[i, r]))
    src = wk[:, : nw + 1].reshape(-1, 3)
    v = np.array([1.0, 0.0, 0.1])
    for rc, lst in segs.items():
        a, b, g = zip(*lst)
        v = v + _segment_velocities(a, b, g, rc, src).sum(1)
    out = s_out.wake_points.numpy()[0].reshape(N, L + 1, 3)[:, 1 : nw + 2].reshape(-1, 3)
    np.testing.assert_allclose(out, src + dt * v, rtol=1e-12, atol=1e-13)
    # the growth matters here (not a test that cannot fail): fixed cores move the vertices measurably differently
    moved = np.abs(out - src - dt * np.array([1.0, 0.0, 0.1])).max()
    assert moved > 1e-3 and not lat.diverged()[0]


def test_exploding_free_wake_is_flagged_diverged():
    """An induced speed at a wake vertex above divergence_factor x the largest surface speed relative to the air sets
    FLAG_DIVERGED (here a bound of 1e-6 x that speed, which the first wake row's induced speed exceeds); the
    default factor (50) does not flag the same calm flow."""
    N, M = 4, 2
    X0 = rectangular_wing(1, 3.0, 1.0, N, M, np.deg2rad(8.0))
    for factor, expect in ((1e-6, True), (50.0, False)):
        lat = VortexLattice(1, N, M, wake_rows=4, free_wake=True, divergence_factor=factor)
        for _ in _translate(lat, X0, 0.25, 3):
            pass
        assert lat.diverged()[0] == expect and not lat.singular()[0], factor


@pytest.mark.slow  # compiles the float32 module (~20 s on 2 cores); the run itself takes 0.1 s
def test_float32_agrees_with_float64():
    a = {}
    for prec in ("float64", "float32"):
        lat = VortexLattice(2, 7, 3, wake_rows=10, precision=prec)
        X0 = rectangular_wing(2, 4.0, 1.0, 7, 3, np.deg2rad([3.0, 6.0]))
        a[prec] = [ld.total_force.numpy().astype(np.float64).copy() for ld in _translate(lat, X0, 0.3, 12)]
    np.testing.assert_allclose(a["float32"], a["float64"], rtol=1e-4, atol=1e-6)


def test_wake_is_truncated_at_wake_rows():
    lat = VortexLattice(1, 3, 2, wake_rows=5)
    X0 = rectangular_wing(1, 2.0, 1.0, 3, 2, ALPHA)
    s0, s1 = lat.new_state(), lat.new_state()
    V = np.zeros_like(X0)
    V[..., 0] = -U
    counts = []
    for n in range(8):
        X = X0.copy()
        X[..., 0] -= 0.5 * n
        lat.step(s0, s1, X, V, dt=0.5)
        s0, s1 = s1, s0
        counts.append(s0.n_wake)
    assert counts == [1, 2, 3, 4, 5, 5, 5, 5]
    assert wake_rows_for(1.5, 40) == 60


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_memory_bytes_is_what_the_lattice_allocates(precision):
    """lattice_memory_bytes (the figure checked before allocating) = the bytes of every Warp array a VortexLattice and
    two states hold, exactly (so a missed or added buffer fails here)."""
    lat = VortexLattice(3, 7, 4, wings=2, wake_rows=11, precision=precision)
    held = sum(a.capacity for a in vars(lat).values() if isinstance(a, wp.array))
    states = [lat.new_state(), lat.new_state()]
    held += sum(a.capacity for st in states for a in vars(st).values() if isinstance(a, wp.array))
    assert lat.memory_bytes() == held


def test_bdf2_weights_are_exact_for_quadratics():
    for dt, dtp in ((0.1, 0.1), (0.1, 0.07), (0.05, 0.2)):
        c0, c1, c2 = dgamma_dt_weights(dt, dtp)
        f = lambda t: 3.0 - 2.0 * t + 5.0 * t * t  # noqa: E731
        t = 1.3
        np.testing.assert_allclose(c0 * f(t) + c1 * f(t - dt) + c2 * f(t - dt - dtp), -2.0 + 10.0 * t, rtol=1e-10)


def test_bad_input_is_refused_with_the_key_and_rule():
    with pytest.raises(SceneError, match="sections"):
        VortexLattice(1, 1, 2)
    with pytest.raises(SceneError, match="precision"):
        VortexLattice(1, 3, 2, precision="float16")
    with pytest.raises(SceneError, match="time_derivative"):
        VortexLattice(1, 3, 2, time_derivative="rk4")
    lat = VortexLattice(1, 3, 2, wake_rows=2)
    s0, s1 = lat.new_state(), lat.new_state()
    X = rectangular_wing(1, 2.0, 1.0, 3, 2, 0.0)
    V = np.zeros_like(X)
    with pytest.raises(SceneError, match="positions"):
        lat.step(s0, s1, X[:, :, :2], V, dt=0.1)
    with pytest.raises(SceneError, match="rho"):
        lat.step(s0, s1, X, V, rho=-1.0, dt=0.1)
    with pytest.raises(SceneError, match="state_out is state_in"):
        lat.step(s0, s0, X, V, dt=0.1)
    bad = X.copy()
    bad[0, 0, 0, 0, 0] = np.nan
    with pytest.raises(SceneError, match="non-finite"):
        lat.step(s0, s1, bad, V, dt=0.1)
    with pytest.raises(SceneError, match="dt"):
        lat.step(s0, s1, X, V, dt=0.0)


def test_collapsed_wing_is_flagged_not_crashed():
    """A wing collapsed to a line (zero chord): the influence matrix is singular; the instance is flagged and its
    circulation zeroed, the other instance of the batch is solved."""
    lat = VortexLattice(2, 3, 2, wake_rows=2, core_radius=0.01)
    X = rectangular_wing(2, 2.0, 1.0, 3, 2, ALPHA)
    X[1, ..., 0] = 0.0
    X[1, ..., 2] = 0.0
    V = np.zeros_like(X)
    V[..., 0] = -U
    s0, s1 = lat.new_state(), lat.new_state()
    ld = lat.step(s0, s1, X, V, dt=0.1)
    assert list(lat.singular()) == [False, True]
    g = ld.gamma.numpy()
    assert np.all(g[1] == 0.0) and np.all(np.isfinite(g)) and np.any(g[0] != 0.0)


# ------------------------------------------------------------------------------------------------ coupling helpers
def _rot(axis, ang):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis) * ang).as_matrix()


def _frame(t, w, i):
    """Node frame (R, p) of section i of wing w at time t: a flapping rotation about a tilted axis times a
    per-section twist, the origin moving along with it and drifting (a rigid motion per section)."""
    sgn = (-1.0, 1.0)[w]
    R1 = _rot([1, 0.2 * sgn, 0], 0.7 * np.sin(2 * t))
    R = R1 @ _rot([0, sgn, 0.1], 0.3 * i * np.sin(3 * t + i))
    p = R1 @ np.array([0.1 * t, sgn * 0.05 * i, 0.02 * i * i]) + np.array([0.3 * t * t, 0.0, 0.0])
    return R, p


def _sections(t, N=6, h=1e-6):
    """R (1, 2, N, 3, 3), p (1, 2, N, 3) and the body twists (V, Omega) in node axes by central differences of the
    frames (independent of the code under test): V = R^T dp/dt, Omega^ = R^T dR/dt."""
    R, p, eta = np.zeros((1, 2, N, 3, 3)), np.zeros((1, 2, N, 3)), np.zeros((1, 2, N, 6))
    for w in range(2):
        for i in range(N):
            (Ri, pi), (Rp, pp), (Rm, pm) = _frame(t, w, i), _frame(t + h, w, i), _frame(t - h, w, i)
            Om = Ri.T @ (Rp - Rm) / (2 * h)
            R[0, w, i], p[0, w, i] = Ri, pi
            eta[0, w, i, :3] = Ri.T @ ((pp - pm) / (2 * h))
            eta[0, w, i, 3:] = [Om[2, 1], Om[0, 2], Om[1, 0]]
    return R, p, eta


def test_surface_from_sections_velocities_are_the_time_derivative_of_the_vertices():
    """Vertex velocities from the node twists = central differences of the vertex positions (to 1e-7)."""
    M, chord, sides = 3, np.linspace(0.03, 0.01, 6), (-1.0, 1.0)
    t, h = 0.37, 1e-5
    X, Xd = surface_from_sections(*_sections(t), chord, sides, M)
    Xp = surface_from_sections(*_sections(t + h), chord, sides, M)[0]
    Xm = surface_from_sections(*_sections(t - h), chord, sides, M)[0]
    np.testing.assert_allclose(Xd, (Xp - Xm) / (2 * h), atol=1e-7)
    # the chord runs along side * a from the leading edge (viz/usd.py wing_surface_points)
    R, p, _ = _sections(t)
    np.testing.assert_allclose(X[0, 1, 2, M] - X[0, 1, 2, 0], chord[2] * R[0, 1, 2, :, 2], atol=1e-15)
    np.testing.assert_allclose(X[0, 0, 2, M] - X[0, 0, 2, 0], -chord[2] * R[0, 0, 2, :, 2], atol=1e-15)


def test_section_wrench_density_integrates_back_to_the_lattice_total():
    """sum_i w_i (R_i f-bar_i) = total force, sum_i w_i (R_i m-bar_i + (P_i - O) x R_i f-bar_i) = total moment about O,
    for the lattice of two moving, twisting wings (the frames the sweeps would get)."""
    N, M, dt = 6, 3, 0.01
    chord, sides = np.linspace(0.03, 0.01, N), (-1.0, 1.0)
    w = np.full(N, 0.05)
    w[[0, -1]] *= 0.5
    lat = VortexLattice(1, N, M, wings=2, wake_rows=6)
    s0, s1 = lat.new_state(), lat.new_state()
    O = np.array([0.01, 0.02, -0.03])
    for n in range(4):
        R, p, eta = _sections(0.2 + n * dt, N)
        X, Xd = surface_from_sections(R, p, eta, chord, sides, M)
        ld = lat.step(s0, s1, X, Xd, wind=(0.5, 0.1, 0.0), rho=1.2, dt=dt, moment_points=p, origin=O)
        s0, s1 = s1, s0
    Fb = section_wrench_density(ld.section_force.numpy(), ld.section_moment.numpy(), R, w)
    fw = np.einsum("bwnij,bwnj->bwni", R, Fb[..., :3]) * w[None, None, :, None]
    mw = np.einsum("bwnij,bwnj->bwni", R, Fb[..., 3:]) * w[None, None, :, None]
    tot_f = ld.total_force.numpy()[0]
    np.testing.assert_allclose(fw.sum((1, 2))[0], tot_f, rtol=1e-12, atol=1e-15)
    tot_m = (mw + np.cross(p - O, fw)).sum((1, 2))[0]
    np.testing.assert_allclose(tot_m, ld.total_moment.numpy()[0], rtol=1e-11, atol=1e-15)
    assert np.linalg.norm(tot_f) > 0


def test_interleaved_matrix_layout_gives_identical_results():
    """The CUDA matrix layout (interleaved over instances) run on the CPU: the same numbers, bit for bit."""
    X0 = rectangular_wing(3, 4.0, 1.0, 5, 3, np.deg2rad([2.0, 5.0, -1.0]))
    out = {}
    for layout in ("instance", "interleaved"):
        lat = VortexLattice(3, 5, 3, wake_rows=6, matrix_layout=layout)
        out[layout] = [ld.panel_force.numpy().copy() for ld in _translate(lat, X0, 0.3, 8)]
    np.testing.assert_array_equal(out["instance"], out["interleaved"])


@pytest.mark.parametrize("k, Ms", [(0.1, (2, 4)), (0.5, (4, 8)), (1.0, (8, 16))])
def test_harmonic_pitch_matches_theodorsen(k, Ms):
    """Pitch alpha = a0 e^{iwt} about the quarter chord (a = -1/2 semichords from mid-chord), rho = 1, b = c/2:
    L = pi rho b^2 (U alpha' - b a alpha'') + 2 pi rho U b C(k) (U alpha + b (1/2 - a) alpha') (Theodorsen 1935;
    Bisplinghoff, Ashley & Halfman eq. 5-310 with h = 0).  As the plunge test: errors shrink from M to 2M, and the
    first-order extrapolate is within 1.5 % and 1 deg (measured 0.07 %/0.08 deg, 0.04 %/0.22 deg, 0.23 %/0.24 deg at
    k = 0.1, 0.5, 1; single lattices err by up to 7.5 % and 4.9 deg)."""
    a, b, w = -0.5, 0.5, 2 * k * U / C
    ref = np.pi * b * b * (1j * w * U + b * a * w * w)
    ref += 2 * np.pi * U * b * theodorsen(k) * (U + b * (0.5 - a) * 1j * w)
    a0 = np.deg2rad(1.0)
    L1, L2 = (_harmonic_mid_strip(k, M, a0=a0, pivot=0.25) / a0 for M in Ms)
    e_amp = [abs(abs(L) / abs(ref) - 1) for L in (L1, L2)]
    e_ph = [abs(np.angle(L / ref)) for L in (L1, L2)]
    ext = 2 * L2 - L1
    assert e_amp[1] < e_amp[0] and e_ph[1] < e_ph[0], (e_amp, e_ph)
    assert abs(abs(ext) / abs(ref) - 1) < 0.015, (ext, ref)
    assert abs(np.degrees(np.angle(ext / ref))) < 1.0, (ext, ref)


def test_yawed_wing_loads_match_kutta_joukowski_on_the_segments():
    """Rectangular wing (AR 4, alpha 4 deg) in 15 deg sideslip, steady: the Bernoulli panel loads against an
    independent Kutta-Joukowski sum rho V x Gamma l over every bound segment (plus the first wake row's leading
    segments, which sit on the trailing-edge rings' aft segments), V the relative wind plus the velocity induced by
    all bound and wake segments at each segment's midpoint (summed here, segment by segment).  The two are the same
    discrete force up to where the velocity is taken (collocation point vs segment midpoint), O(panel size):
    measured 0.3 % on the normal force, 0.02 % on the pitching moment, 4.5 % on the rolling moment, which in sideslip
    comes from the trailing legs' forces, i.e. the (V . tau_s) dGamma/ds term (dropping it flips the rolling moment's
    sign).  The Bernoulli force is normal to the plate (no leading-edge suction); Kutta-Joukowski's has the suction,
    so its x force is smaller."""
    AR, M, N1, L, dt = 4, 4, 16, 40, 5.0
    beta, alpha = np.deg2rad(15.0), np.deg2rad(4.0)
    X0 = rectangular_wing(1, AR, 1.0, N1 + 1, M, alpha)
    Uv = np.array([np.cos(beta), np.sin(beta), 0.0])  # the wing moves along -Uv through still air
    lat = VortexLattice(1, N1 + 1, M, wake_rows=L)
    s0, s1 = lat.new_state(), lat.new_state()
    V = np.zeros_like(X0)
    V[...] = -Uv
    steps = L + 12
    for n in range(steps):
        X = X0 - Uv * dt * n
        O = X[0, 0, N1 // 2, 0]
        ld = lat.step(s0, s1, X, V, rho=1.0, dt=dt, origin=O)
        s_in = s0
        s0, s1 = s1, s0
    ring = lat.geometry()["ring_points"][0].reshape(N1 + 1, M + 1, 3)
    g = ld.gamma.numpy()[0].reshape(N1, M)
    nw = s_in.n_wake
    wpts = s_in.wake_points.numpy()[0].reshape(N1 + 1, L + 1, 3).copy()
    wpts[:, 0] = ring[:, M]
    wg = s_in.wake_gamma.numpy()[0].reshape(N1, L)
    a, b, gam, bound = [], [], [], []
    for grid, G, rows, is_wake in ((ring, g, M, False), (wpts, wg, nw, True)):
        for i in range(N1):
            for j in range(rows):
                c = [grid[i, j], grid[i + 1, j], grid[i + 1, j + 1], grid[i, j + 1]]
                for q in range(4):
                    a.append(c[q]), b.append(c[(q + 1) % 4]), gam.append(G[i, j])
                    bound.append(not is_wake or (j == 0 and q == 0))
    a, b, gam, bound = np.array(a), np.array(b), np.array(gam), np.array(bound)
    mids = 0.5 * (a[bound] + b[bound])
    v = Uv + _segment_velocities(a, b, gam, lat._core.numpy()[0], mids).sum(1)
    F = np.cross(v, (b[bound] - a[bound]) * gam[bound, None])
    Fkj, Mkj = F.sum(0), np.cross(mids - O, F).sum(0)
    Fb, Mb = ld.total_force.numpy()[0], ld.total_moment.numpy()[0]
    assert abs(Fb[2] / Fkj[2] - 1) < 0.01, (Fb, Fkj)
    assert abs(Mb[1] / Mkj[1] - 1) < 0.01, (Mb, Mkj)
    assert abs(Mb[0] / Mkj[0] - 1) < 0.10, (Mb, Mkj)
    chord = np.array([np.cos(alpha), 0.0, -np.sin(alpha)])
    assert abs(Fb @ chord) < 1e-12 * np.linalg.norm(Fb)
    assert 0 < Fkj[0] < Fb[0]


def test_default_moment_points_are_the_leading_edge_vertices():
    frames, N, M, dt = _flapping_pair()
    out = []
    for explicit in (False, True):
        lat = VortexLattice(1, N, M, wings=2, wake_rows=4)
        s0, s1 = lat.new_state(), lat.new_state()
        for X, V in frames[:3]:
            ld = lat.step(s0, s1, X, V, wind=(1.0, 0.0, 0.0), rho=1.2, dt=dt,
                          moment_points=X[:, :, :, 0, :] if explicit else None)
            s0, s1 = s1, s0
        out.append(ld.section_moment.numpy().copy())
    np.testing.assert_array_equal(out[0], out[1])
    assert np.abs(out[0]).max() > 0


def _ring_vector_areas(grid):
    """(1/2) sum_q p_q x p_q+1 of every ring of a vertex grid (n_i, n_j, 3) -> (n_i - 1, n_j - 1, 3)."""
    c = [grid[:-1, :-1], grid[1:, :-1], grid[1:, 1:], grid[:-1, 1:]]
    return 0.5 * sum(np.cross(c[q], c[(q + 1) % 4]) for q in range(4))


def _impulse_vs_loads(M, free_wake, k=0.5, AR=8.0, N1=6, h0=0.05):
    """Fluid impulse I = rho sum Gamma_k S_k over bound and wake rings (S_k the ring's vector area; Lamb,
    Hydrodynamics sec. 152; Saffman, Vortex Dynamics ch. 3) and the lattice force of a pitched (3 deg), plunging
    wing: the force on the wing is -dI/dt (no wake truncation here).  Returns (F_z from the panel loads, -dI_z/dt by
    central differences, and the mean x forces of both) from the second step on."""
    return _impulse_vs_loads_series(M, free_wake, "bernoulli", k, AR, N1, h0)[:4]


def test_normal_force_obeys_the_impulse_theorem():
    """The panel loads' lift against minus the rate of change of the fluid impulse of the vortex system (an
    independent route to the force: no pressure, no dGamma/dt stencil), pitched plunging wing AR 8, k = 0.5, from the
    start: relative RMS difference 6.1 % (M = 4), 2.7 % (M = 8), 1.2 % (M = 16) prescribed, 2.8 % free wake (M = 8),
    measured: first order, asserted decreasing and < 4 % at M = 8 for both wakes.  The x force differs by the
    leading-edge suction the panel loads leave out: the impulse gives the plunging plate's thrust (mean x force
    < 0.003, Knoller-Betz), the loads a drag (mean > 0.05)."""
    rel = {}
    for M, free in ((4, False), (8, False), (8, True)):
        fz, dIz, fx, dIx = _impulse_vs_loads(M, free)
        rel[(M, free)] = np.sqrt(np.mean((fz - dIz) ** 2) / np.mean(fz**2))
        assert dIx < 0.003 < 0.05 < fx, (M, free, fx, dIx)
    assert rel[(8, False)] < rel[(4, False)], rel
    assert rel[(8, False)] < 0.04 and rel[(8, True)] < 0.04, rel


def test_device_surface_and_wrench_kernels_match_their_host_twins():
    """kernels surface_from_nodes / section_wrench_density (what the coupling will launch) = the host functions."""
    k = uvlm(wp.float64)
    N, M = 6, 3
    R, p, eta = _sections(0.41, N)
    chord, sides = np.linspace(0.03, 0.01, N), np.array([-1.0, 1.0])
    X, Xd = surface_from_sections(R, p, eta, chord, sides, M)
    Xo = wp.zeros((1, 2 * N * (M + 1)), dtype=k.vec3, device="cpu")
    Xdo = wp.zeros_like(Xo)
    wp.launch(k.surface_from_nodes, dim=Xo.shape, device="cpu",
              inputs=[wp.array(R, dtype=k.mat33), wp.array(p, dtype=k.vec3), wp.array(eta, dtype=k.vec6),
                      wp.array(np.broadcast_to(chord, (1, 2, N)).copy(), dtype=wp.float64),
                      wp.array(sides, dtype=wp.float64), N, M], outputs=[Xo, Xdo])
    np.testing.assert_allclose(Xo.numpy().reshape(X.shape), X, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(Xdo.numpy().reshape(X.shape), Xd, rtol=1e-14, atol=1e-16)
    rng = np.random.default_rng(0)
    f, m, w = rng.normal(size=(1, 2 * N, 3)), rng.normal(size=(1, 2 * N, 3)), rng.uniform(0.5, 1.0, N)
    Fb = wp.zeros((1, 2, N), dtype=k.vec6, device="cpu")
    wp.launch(k.section_wrench_density, dim=(1, 2, N), device="cpu",
              inputs=[wp.array(f, dtype=k.vec3), wp.array(m, dtype=k.vec3), wp.array(R, dtype=k.mat33),
                      wp.array(w, dtype=wp.float64), N], outputs=[Fb])
    np.testing.assert_allclose(Fb.numpy(), section_wrench_density(f, m, R, w), rtol=1e-14, atol=1e-15)


# ------------------------------------------------------------------------------------------------ Kutta-Joukowski loads
def glauert_lift_and_drag_factor(AR, n=200):
    """Prandtl's lifting line of a flat rectangular wing by Glauert's series (as prandtl_lifting_line): the lift slope
    and the induced-drag factor C_Di / C_L^2 = (1 + delta) / (pi AR), delta = sum_n n (A_n / A_1)^2 - 1 (Anderson,
    Fundamentals of Aerodynamics, eq. 5.61-5.62)."""
    th = (np.arange(1, n + 1) - 0.5) * np.pi / n
    odd = np.arange(1, 2 * n, 2)
    mu = 2 * np.pi / (4 * AR)
    A = np.linalg.solve(np.sin(np.outer(th, odd)) * (1 + np.outer(mu / np.sin(th), odd)), mu * np.ones(n))
    return np.pi * AR * A[0], np.sum(odd * A**2) / (np.pi * AR * A[0] ** 2)


def _steady_forces(AR, M, N1, loads, L=40):
    lat = VortexLattice(1, N1 + 1, M, wake_rows=L, loads=loads)
    X0 = rectangular_wing(1, AR * C, C, N1 + 1, M, ALPHA)
    for ld in _translate(lat, X0, 5.0 * C / U, L + 12):
        pass
    return ld.total_force.numpy()[0] / (0.5 * U**2 * AR * C * C)


def test_kutta_joukowski_steady_drag_is_the_lifting_line_induced_drag():
    """Steady flat wing AR 8 at 2 deg.  loads = "bernoulli" is the normal force: C_D / C_L = tan(alpha) exactly (no
    suction).  loads = "kutta_joukowski" (segment forces with the full local velocity) keeps the leading-edge suction,
    so its drag is the induced drag: C_D / C_L^2 against Glauert's lifting line, 0.0425 at AR 8 (measured 0.0385 at
    M = 2, N - 1 = 16, 0.0397 at M = 4, N - 1 = 32: -9 % and -7 %, approaching it as the lattice refines; 5x below the
    normal force's 0.21).  The lift is the same normal force to O(alpha^2) (measured +0.1 %)."""
    _, k_ll = glauert_lift_and_drag_factor(8.0)
    ratio = []
    for M, N1 in ((2, 16), (4, 32)):
        fb = _steady_forces(8.0, M, N1, "bernoulli")
        fk = _steady_forces(8.0, M, N1, "kutta_joukowski")
        assert abs(fb[0] / fb[2] - np.tan(ALPHA)) < 1e-9, fb
        assert abs(fk[2] / fb[2] - 1) < 5e-3, (fk, fb)
        assert abs(fk[1]) < 1e-12 and abs(fb[1]) < 1e-12
        ratio.append(fk[0] / fk[2] ** 2 / k_ll)
    assert all(abs(r - 1) < 0.10 for r in ratio), ratio
    assert abs(ratio[1] - 1) < abs(ratio[0] - 1), ratio


def test_kutta_joukowski_force_obeys_the_impulse_theorem_in_both_directions():
    """The pitched plunging wing of test_normal_force_obeys_the_impulse_theorem (AR 8, k = 0.5, M = 8, free wake):
    with loads = "kutta_joukowski" the x force (thrust/drag: suction against the normal force's tilt) follows
    -dI_x/dt too: relative RMS difference 0.14 measured (the normal force: 2.8, it has no suction); asserted < 0.25,
    an error 10x smaller.  The lift matches -dI_z/dt as the normal force's does (2.9 % measured, < 4 % asserted)."""
    fz, dIz, fx, dIx, sx, sdx = _impulse_vs_loads_series(8, True, "kutta_joukowski")
    assert np.sqrt(np.mean((fz - dIz) ** 2) / np.mean(dIz**2)) < 0.04
    assert np.sqrt(np.mean((sx - sdx) ** 2) / np.mean(sdx**2)) < 0.25
    *_, bx, bdx = _impulse_vs_loads_series(8, True, "bernoulli")
    assert np.sqrt(np.mean((bx - bdx) ** 2) / np.mean(bdx**2)) > 2.0


def _impulse_vs_loads_series(M, free_wake, loads, k=0.5, AR=8.0, N1=6, h0=0.05):
    """_impulse_vs_loads with a load model: (F_z, -dI_z/dt, mean F_x, mean -dI_x/dt, F_x, -dI_x/dt)."""
    w = 2 * k * U / C
    T = 2 * np.pi / w
    spp = int(round(T / (C / M / U)))
    dt = T / spp
    steps = int(1.5 * spp)
    lat = VortexLattice(1, N1 + 1, M, wake_rows=steps + 2, free_wake=free_wake, loads=loads)
    s0, s1 = lat.new_state(), lat.new_state()
    X0 = rectangular_wing(1, AR * C, C, N1 + 1, M, np.deg2rad(3.0))
    F, I = [], []
    for n in range(steps):
        t = n * dt
        X = X0.copy()
        X[..., 0] -= U * t
        X[..., 2] += h0 * np.sin(w * t)
        V = np.zeros_like(X)
        V[..., 0] = -U
        V[..., 2] = h0 * w * np.cos(w * t)
        ld = lat.step(s0, s1, X, V, rho=1.0, dt=dt)
        ring = lat.geometry()["ring_points"][0].reshape(N1 + 1, M + 1, 3)
        wpts = s0.wake_points.numpy()[0].reshape(N1 + 1, lat.L + 1, 3)[:, : s0.n_wake + 1].copy()
        wpts[:, 0] = ring[:, M]
        g = ld.gamma.numpy()[0].reshape(N1, M)
        gw = s0.wake_gamma.numpy()[0].reshape(N1, lat.L)[:, : s0.n_wake]
        imp = np.einsum("ij,ijc->c", g, _ring_vector_areas(ring))
        if s0.n_wake:
            imp += np.einsum("ij,ijc->c", gw, _ring_vector_areas(wpts))
        I.append(imp)
        F.append(ld.total_force.numpy()[0].copy())
        s0, s1 = s1, s0
    I, F = np.array(I), np.array(F)
    dI = -(I[2:] - I[:-2]) / (2 * dt)
    Fm = F[1:-1]
    return Fm[4:, 2], dI[4:, 2], Fm[4:, 0].mean(), dI[4:, 0].mean(), Fm[4:, 0], dI[4:, 0]


def test_column_parallel_solve_equals_the_per_instance_solve_and_numpy():
    """The CUDA solve (solver = "columns": one launch per pivot column, threads over rows and instances) does the
    same partial-pivoting elimination as the per-instance solve_dense: on a flapping two-wing lattice the circulations
    agree to round-off over 12 steps, in both matrix layouts; on random systems both match numpy.linalg.solve, and a
    singular instance is flagged and zeroed without touching its neighbours."""
    B, N, M = 2, 6, 3
    R = rectangular_wing(B, 0.05, 0.02, N, M, 0.2, y0=0.005)[:, 0]
    out = {}
    for solver, layout in (("instance", "instance"), ("columns", "instance"), ("columns", "interleaved")):
        lat = VortexLattice(B, N, M, wings=2, wake_rows=8, free_wake=True, solver=solver, matrix_layout=layout)
        s0, s1 = lat.new_state(), lat.new_state()
        g = []
        for n in range(12):
            phi, dphi = 0.8 * np.sin(0.4 * n), 0.8 * 0.4 / 1e-3 * np.cos(0.4 * n)
            X = R.copy()
            X[..., 1], X[..., 2] = np.cos(phi) * R[..., 1] - np.sin(phi) * R[..., 2], np.sin(phi) * R[..., 1]
            V = np.zeros_like(X)
            V[..., 1], V[..., 2] = -dphi * X[..., 2], dphi * X[..., 1]
            Xl, Vl = X.copy(), V.copy()
            Xl[..., 1] *= -1
            Vl[..., 1] *= -1
            ld = lat.step(s0, s1, np.stack([X, Xl], 1), np.stack([V, Vl], 1), wind=(1.0, 0, 0), rho=1.2, dt=1e-3)
            g.append(ld.gamma.numpy().copy())
            s0, s1 = s1, s0
        out[(solver, layout)] = np.array(g)
    ref = out[("instance", "instance")]
    assert np.abs(ref).max() > 1e-4
    for key, g in out.items():
        np.testing.assert_allclose(g, ref, rtol=0, atol=1e-12 * np.abs(ref).max(), err_msg=str(key))
    rng = np.random.default_rng(3)
    for solver in ("instance", "columns"):
        lat = VortexLattice(3, N, M, wings=2, wake_rows=4, solver=solver, matrix_layout="instance")
        A = rng.normal(size=(3, lat.K, lat.K)) + 4 * np.eye(lat.K)
        rhs = rng.normal(size=(3, lat.K))
        A[1, :, 5] = 0.0
        lat._A.assign(A.ravel())
        lat._rhs.assign(rhs)
        x = wp.zeros((3, lat.K), dtype=wp.float64)
        lat.launch_solve(x)
        x = x.numpy()
        np.testing.assert_allclose(x[[0, 2]], np.linalg.solve(A[[0, 2]], rhs[[0, 2]][..., None])[..., 0], rtol=1e-10,
                                   atol=1e-12)
        assert np.all(x[1] == 0) and list(lat.flags.numpy()) == [0, 1, 0], solver
