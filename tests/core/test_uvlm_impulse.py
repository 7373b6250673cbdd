"""The lattice's force against the fluid impulse of its vortex system (issue 22, validation 6), on a rigid flat plate
driven by VortexLattice.step directly (no simulator, no body dynamics), loads = "kutta_joukowski".

Reference (independent of the load kernel): the impulse of closed vortex rings in unbounded fluid,
I = rho sum_k Gamma_k A_k over bound and wake rings, A_k = (1/2) sum_q p_q x p_q+1 the vector area with the corners in
circulation order (Lamb, Hydrodynamics sec. 152; Saffman, Vortex Dynamics eq. 3.2.4), computed here in NumPy from
the ring vertices and circulations; the force on the body is F = -dI/dt when every free vortex moves with the fluid
(Saffman sec. 3.2; Wu 1981, AIAA J. 19(4)).

What the discrete lattice obeys (derived in the module's helpers, measured below): with dA/dt = sum_seg u_seg x l_seg
for a straight-sided ring whose vertices move at u (u_seg = the mean of the end velocities, exact for a polygon),

    F_n + dI/dt = R_n + O(dt),   R = rho sum_seg Gamma_seg u_ind(seg) x l_seg,

R the lattice's discrete self-force: the induced velocity of all rings on every bound segment (at its midpoint, as
the Kutta-Joukowski loads take it) and, for a free wake, on every wake segment (the mean of its end vertices'
velocities, as the explicit convection moves them); the trailing-edge line (net circulation Gamma_TE(t) -
Gamma_TE(t - dt)) moves with its vertices.  For a prescribed wake (not force-free) R is the bound segments' part
only.  For the exact vortex sheet R = 0 (a vortex system exerts no net force on itself); for the lattice it is a
spatial error, independent of dt, so F + dI/dt does NOT vanish as dt -> 0 at a fixed mesh:

- the time consistency (F + dI/dt - R -> 0 at first order in dt) holds in translation, pitch about the leading edge,
  flapping about the root chord and sweeping about the root normal (the hovering stroke), on a tapered plate (panels
  that differ from strip to strip): no term such as Gamma dA/dt of the rotating rings is missing;
- R of a smooth free wake is the bound lattice's own self-force by the one-point (midpoint) rule: the bound-wake
  cross terms cancel (to 5e-4 -> 3e-5 of max |F| from N = 5 to 17), the bound part is concentrated in the two tip
  strips (88 %, 75 %, 64 % of its x component at N = 5, 9, 17: the tip legs' induced velocity on the spanwise
  segments ending there, log-singular at the shared corner for the exact line integral) and shrinks at order
  ~0.5-0.7 in the spanwise mesh, not at all in M;
- a free wake that rolls up or roughens (flapping at small dt, the hawkmoth's hover wake at 160 steps a period) makes
  R grow with the roughness (the wake segments' vertex-velocity rule and the cores), so the drift there does not
  shrink with dt either (bench/uvlm_impulse.py);
- the impulsive start: the first step's Euler dGamma/dt carries the start's whole impulse; BDF2 at the second step,
  with the rest state as Gamma_n-2, takes half of it back (a time-integrated force error rho sum Gamma_0 A / 2 at
  every dt): warpmoth/core/uvlm.py (and uvlm_gradients.py) use Euler for the second step too (the cumulative tests
  below failed before that fix: pitch ratio 0.93, flap 1.32, hawkmoth x 1.17).
"""

import numpy as np
import pytest

from warpmoth.core.uvlm import UVLMState, VortexLattice, rectangular_wing

SPAN, CHORD, ALPHA, U_INF, OMEGA, TAPER = 4.0, 1.0, 0.1, 1.0, 1.0, 0.4


# ------------------------------------------------------------------------------------------------ references (NumPy)
def vector_areas(grid):
    """Vector area (1/2) (p2 - p0) x (p3 - p1) = (1/2) sum_q p_q x p_q+1 of every ring of a vertex grid (.., ni, nj, 3),
    corners (i, j), (i+1, j), (i+1, j+1), (i, j+1): the lattice's circulation order (kernels/uvlm.py)."""
    c = [grid[..., :-1, :-1, :], grid[..., 1:, :-1, :], grid[..., 1:, 1:, :], grid[..., :-1, 1:, :]]
    return 0.5 * np.cross(c[2] - c[0], c[3] - c[1])


def ring_segments(grid):
    """The four segments (start, end) of every ring of a vertex grid, in circulation order: arrays (4, .., 3)."""
    c = [grid[..., :-1, :-1, :], grid[..., 1:, :-1, :], grid[..., 1:, 1:, :], grid[..., :-1, 1:, :]]
    return np.stack(c), np.stack([c[(q + 1) % 4] for q in range(4)])


def impulse_and_self_force(lat, s_in, s_out, rho, b=0):
    """After lat.step(s_in, s_out, ...): the fluid impulse I (bound rings of this step + the wake of s_in, whose row 0
    is this step's trailing edge) and the discrete self-force R of the module docstring, instance b, all wings."""
    W, N, M, L, nw = lat.W, lat.N, lat.M, lat.L, s_in.n_wake
    ring = lat.geometry()["ring_points"][b].reshape(W, N, M + 1, 3).astype(np.float64)
    g = s_out.gamma.numpy()[b].reshape(W, N - 1, M).astype(np.float64)
    wk = s_in.wake_points.numpy()[b].reshape(W, N, L + 1, 3)[:, :, : nw + 1].astype(np.float64)
    wk[:, :, 0] = ring[:, :, M]
    gw = s_in.wake_gamma.numpy()[b].reshape(W, N - 1, L)[:, :, :nw].astype(np.float64)
    snap = UVLMState(gamma=s_out.gamma, gamma_prev=s_out.gamma_prev, wake_points=s_in.wake_points,
                     wake_gamma=s_in.wake_gamma, n_wake=nw)  # fmt: skip

    def vel(p):
        q = np.zeros((lat.B,) + p.reshape(-1, 3).shape)
        q[b] = p.reshape(-1, 3)
        return lat.induced_velocity(snap, q)[b].reshape(p.shape)

    imp = np.einsum("wij,wijc->c", g, vector_areas(ring))
    a, e = ring_segments(ring)
    u = vel(0.5 * (a + e))
    te = np.zeros(a.shape[:-1], bool)
    te[2, :, :, M - 1] = True  # the trailing-edge rings' aft segments: the trailing-edge line
    gb = np.broadcast_to(g, a.shape[:-1]).copy()
    if lat.free_wake:
        u[te] = 0.5 * (vel(a[te]) + vel(e[te]))
    else:
        gb[te] = 0.0  # the loads leave the line out; a prescribed wake's row 0 does not move with u_ind
    R = np.einsum("qwij,qwijc->c", gb, np.cross(u, e - a))
    if nw:
        imp += np.einsum("wij,wijc->c", gw, vector_areas(wk))
        if lat.free_wake:
            uv = vel(wk)
            aw, ew = ring_segments(wk)
            ua, ue = ring_segments(uv)
            R += np.einsum("wij,qwijc->c", gw, np.cross(0.5 * (ua + ue), ew - aw))
    return rho * imp, rho * R


def rigid_motion(kind, t):
    """Rotation R(t), its rate, origin p(t) and its rate of a rigid plate (chord along +x, span along +y):
    "surge": accelerating surge x = -(U t + t^2 / 4) with plunge z = 0.1 sin(t); "pitch": surge U and nose-up pitch
    0.05 + 0.15 sin(t) about the leading edge; "flap": surge U and flapping 0.4 sin(t) about the root chord (x axis)."""
    p, pd = np.array([-U_INF * t, 0.0, 0.0]), np.array([-U_INF, 0.0, 0.0])
    if kind == "surge":
        p = np.array([-U_INF * t - 0.25 * t * t, 0.0, 0.1 * np.sin(OMEGA * t)])
        pd = np.array([-U_INF - 0.5 * t, 0.0, 0.1 * OMEGA * np.cos(OMEGA * t)])
        return np.eye(3), np.zeros((3, 3)), p, pd
    if kind == "pitch":
        th, thd = 0.05 + 0.15 * np.sin(OMEGA * t), 0.15 * OMEGA * np.cos(OMEGA * t)
        c, s = np.cos(th), np.sin(th)
        return (np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
                thd * np.array([[-s, 0, c], [0, 0, 0], [-c, 0, -s]]), p, pd)  # fmt: skip
    ph, phd = 0.4 * np.sin(OMEGA * t), 0.4 * OMEGA * np.cos(OMEGA * t)
    c, s = np.cos(ph), np.sin(ph)
    if kind == "sweep":
        return (np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
                phd * np.array([[-s, -c, 0], [c, -s, 0], [0, 0, 0]]), p, pd)  # fmt: skip
    return (np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            phd * np.array([[0, 0, 0], [0, -s, -c], [0, c, -s]]), p, pd)  # fmt: skip


def run_plate(kind, N, M, dt, T, free_wake, rho=1.2):
    """Step the plate (root chord CHORD, tip chord (1 - TAPER) CHORD of the flapping one, (1 - TAPER / 2) CHORD of the
    others, flat, at ALPHA) through ``kind`` for T with the whole wake kept; per step the lattice's total force F, the
    impulse I and the self-force R (arrays (steps, 3))."""
    steps = int(round(T / dt))
    X0 = rectangular_wing(1, SPAN, CHORD, N, M, ALPHA, y0=0.0 if kind in ("flap", "sweep") else None)
    X0[..., [0, 2]] *= 1.0 - TAPER * np.abs(X0[..., 1:2]) / SPAN  # a tapered plate: panels differ from strip to strip
    lat = VortexLattice(1, N, M, wake_rows=steps + 1, free_wake=free_wake, loads="kutta_joukowski")
    s0, s1 = lat.new_state(), lat.new_state()
    out = []
    for n in range(steps):
        Rm, Rd, p, pd = rigid_motion(kind, n * dt)
        X = p + np.einsum("ij,...j->...i", Rm, X0)
        V = pd + np.einsum("ij,...j->...i", Rd, X0)
        ld = lat.step(s0, s1, X, V, rho=rho, dt=dt)
        imp, R = impulse_and_self_force(lat, s0, s1, rho)
        out.append((ld.total_force.numpy()[0].astype(np.float64).copy(), imp, R))
        s0, s1 = s1, s0
    assert lat.flags.numpy()[0] == 0
    F, I, R = (np.array(x) for x in zip(*out))
    return F, I, R


def local_mismatch(F, I, R, dt, skip=4):
    """max_n |F_n + dI/dt(t_n) - R_n| / max |F| (central difference, after the start's first steps) and the same
    without R."""
    e = F[1:-1] + (I[2:] - I[:-2]) / (2 * dt)
    scale = np.linalg.norm(F[1:-1][skip:], axis=1).max()
    d = e[skip:] - R[1:-1][skip:]
    return np.linalg.norm(d, axis=1).max() / scale, np.linalg.norm(e[skip:], axis=1).max() / scale


def run_hawkmoth(steps_per_period, N=8, M=2, periods=0.5):
    """bench/uvlm_impulse.py's case at the lattice: free-flying hawkmoth, no gravity, free wake kept whole,
    Kutta-Joukowski loads; per lattice solve the total force F, the impulse I and the self-force R, and dt."""
    import warpmoth

    ov = {"thorax.mode": "free", "environment.gravity": [0.0, 0.0, 0.0], "aerodynamics.model": "uvlm",
          "aerodynamics.uvlm.wake": "free", "aerodynamics.uvlm.wake_periods": periods + 0.5, "numerics.nodes": N,
          "aerodynamics.uvlm.chordwise_panels": M, "numerics.steps_per_period": steps_per_period,
          "aerodynamics.uvlm.loads": "kutta_joukowski"}  # fmt: skip
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", ov))
    lat, rho = sim.aero.lattice, float(sim.model.arrays["air_density"][0])
    solve, out = sim.aero.solve, []

    def solve_and_record(state):
        solve(state)
        s_out, s_in = sim.aero.states
        imp, R = impulse_and_self_force(lat, s_in, s_out, rho)
        out.append((sim.aero.loads.total_force.numpy()[0].astype(np.float64).copy(), imp, R))

    sim.aero.solve = solve_and_record
    r = sim.run(periods=periods)
    assert r.status[0] == 0 and lat.flags.numpy()[0] == 0
    F, I, R = (np.array(x) for x in zip(*out))
    return F, I, R, float(sim.model.arrays["dt"][0])


def cumulative_drift(F, I, R, dt, per_component=True):
    """max_n |I_n + dt sum_(m <= n) (F_m - R_m)| over max_n |I_n|, per component or of the vectors' norms (I = 0
    before the first step: the lattice starts from rest), and the same without R."""
    q = I + dt * np.cumsum(F - R, axis=0)
    q0 = I + dt * np.cumsum(F, axis=0)
    if per_component:
        scale = np.abs(I).max(axis=0)
        return np.abs(q).max(axis=0) / scale, np.abs(q0).max(axis=0) / scale
    scale = np.linalg.norm(I, axis=1).max()
    return np.linalg.norm(q, axis=1).max() / scale, np.linalg.norm(q0, axis=1).max() / scale


# ------------------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("kind", ["surge", "pitch", "flap", "sweep"])
def test_kutta_joukowski_force_is_minus_the_impulse_rate_at_first_order_in_dt(kind):
    """Prescribed wake (smooth at every dt), tapered plate, N = 5, M = 2, T = 3, U dt = 0.125 and 0.0625 chords: the
    lattice's force plus the rate of change of its fluid impulse, minus the bound segments' self-force R, is a time
    error: measured max |F + dI/dt - R| / max |F| = 0.0234 -> 0.0109 (surge), 0.0287 -> 0.0156 (pitch), 0.0464 ->
    0.0212 (flap), 0.0199 -> 0.0088 (sweep): ratios 2.15, 1.84, 2.19, 2.26 per halved step, first order (asserted
    > 1.7).  A missing term leaves a mismatch that does not shrink (tried: the segments' own motion dropped, ratios
    0.8-1.2; the dGamma/dt area term dropped, 0.8-1.1; the ring vertices moving with the surface vertices instead of
    the quarter-panel points, sweep 1.50).  Without R the mismatch does not shrink (0.039 -> 0.035, 0.081 -> 0.081,
    0.19 -> 0.21, 0.028 -> 0.026; asserted ratio < 1.3): R (max |R| / max |F| = 0.035, 0.081, 0.22, 0.025: the wake's
    pull on the bound vortices and the bound lattice's self-force) is no time error."""
    m = {}
    for dt in (0.125, 0.0625):
        F, I, R = run_plate(kind, 5, 2, dt, 3.0, free_wake=False)
        m[dt] = local_mismatch(F, I, R, dt)
    assert m[0.125][0] / m[0.0625][0] > 1.7, m
    assert m[0.125][1] / m[0.0625][1] < 1.3, m


def test_free_wake_mismatch_is_the_lattice_self_force_and_shrinks_with_the_span_mesh():
    """Free wake, the accelerating plunging surge (a smooth wake), tapered plate, T = 2.  (1) Time: F + dI/dt - R
    shrinks at first order (N = 5, M = 2, U dt = 0.125 -> 0.0625 chords: measured 0.0395 -> 0.0183 of max |F|, ratio
    2.16; asserted > 1.7).  (2) Space: what stays as dt -> 0 is R, here the bound lattice's self-force by the midpoint
    rule (on the rectangular plate the bound-wake cross terms cancel to 4.7e-4, 1.2e-4, 2.7e-5 of max |F| at N = 5, 9,
    17, the bound-bound part is 8.0e-3, 5.3e-3, 3.2e-3): at U dt = 0.0625, max |R| / max |F| = 6.8e-3, 4.9e-3, 3.3e-3
    at N = 5, 9, 17 (M = 2: ratios 1.38, 1.50 per doubling, order ~0.5; M = 1, 2, 4 at N = 9: 5.2e-3, 4.9e-3, 4.6e-3):
    asserted to fall by > 1.3x per doubling of the span panels and to change by < 10 % from M = 2 to 4."""
    m = {}
    for dt in (0.125, 0.0625):
        F, I, R = run_plate("surge", 5, 2, dt, 2.0, free_wake=True)
        m[dt] = local_mismatch(F, I, R, dt)
    assert m[0.125][0] / m[0.0625][0] > 1.7, m
    r = {}
    for N, M in ((5, 2), (9, 2), (17, 2), (9, 4)):
        F, I, R = run_plate("surge", N, M, 0.0625, 2.0, free_wake=True)
        r[(N, M)] = np.linalg.norm(R[4:], axis=1).max() / np.linalg.norm(F[4:], axis=1).max()
    assert r[(5, 2)] / r[(9, 2)] > 1.3 and r[(9, 2)] / r[(17, 2)] > 1.3, r
    assert abs(r[(9, 4)] / r[(9, 2)] - 1) < 0.1, r


@pytest.mark.parametrize("kind", ["pitch", "flap"])
def test_time_integral_of_the_force_balances_the_impulse_from_the_start(kind):
    """The lattice starts from rest (I = 0 before the first step) with the plate already moving: an impulsive start.
    The sum I_n + dt sum_(m <= n) (F_m - R_m) must stay at 0 to first order in dt, the start's impulse included
    (prescribed wake, tapered plate, N = 5, M = 2, T = 3, U dt = 0.125 -> 0.0625).  Measured, max over n / max |I|,
    with Euler dGamma/dt at the first two steps (the patch): 0.0336 -> 0.0158 (pitch), 0.187 -> 0.095 (flap), ratios
    2.1, 2.0; with BDF2 at the second step (Gamma_n-2 = the rest state's 0) half the start's bound impulse is lost at
    every dt: 0.058 -> 0.064 (pitch), 0.29 -> 0.21 (flap).  Asserted: ratio > 1.7 per halved step."""
    q = {}
    for dt in (0.125, 0.0625):
        F, I, R = run_plate(kind, 5, 2, dt, 3.0, free_wake=False)
        q[dt] = cumulative_drift(F, I, R, dt, per_component=False)[0]
    assert q[0.125] / q[0.0625] > 1.7, q


def test_hawkmoth_impulse_drift_is_the_lattice_self_force_plus_a_first_order_error():
    """bench/uvlm_impulse.py's case at the lattice (free-flying hawkmoth, no gravity, free wake kept whole,
    Kutta-Joukowski loads, N = 8, M = 2, half a period, 20, 40, 80 steps a period; ~3 s).  Measured with the start fix,
    max_n |I_n + dt sum (F_m - R_m)| / max |I| = 0.156, 0.094, 0.036 (x), 0.209, 0.089, 0.041 (z): first order
    (ratios 1.7, 2.6 and 2.3, 2.2; asserted > 1.5); without the fix x stays at 0.41, 0.35, 0.33.  Without R (the
    conservation issue 22 asks for) the x drift stays 0.124, 0.125, 0.134: the lattice's self-force, no time error."""
    q = [cumulative_drift(*run_hawkmoth(spp))[0] for spp in (20, 40, 80)]
    for c in (0, 2):
        assert q[0][c] / q[1][c] > 1.5 and q[1][c] / q[2][c] > 1.5, q
