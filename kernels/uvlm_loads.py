"""Kutta-Joukowski panel loads of the vortex lattice (``loads = "kutta_joukowski"``, kernels/uvlm.py step 5's other
load model): forces on the bound vortex segments with the full local velocity plus the dGamma/dt term (Simpson,
Palacios & Murua, J. Aircraft 50(6), 2013, eqs. 10-11).  Built into the UVLM module by kernels/uvlm.py (uvlm(S))."""

import types

import warp as wp

from .spatial import scalar_types


def kutta_joukowski_loads(S, MOD, lattice_velocity):
    """The Kutta-Joukowski load kernel of scalar type S in the Warp module MOD; lattice_velocity is kernels/uvlm.py's
    velocity induced by every bound and wake ring at a point."""
    vec3 = scalar_types(S)[0]
    zero = S(0.0)

    @wp.func
    def ring_point_velocity(Xdot: wp.array2d(dtype=vec3), b: int, g: int, M: int) -> vec3:
        """Velocity of ring vertex g: the same blend of the surface vertices' velocities as ring_grid's positions."""
        j = g % (M + 1)
        if j < M:
            return Xdot[b, g] + S(0.25) * (Xdot[b, g + 1] - Xdot[b, g])
        return Xdot[b, g] + S(0.25) * (Xdot[b, g] - Xdot[b, g - 1])

    @wp.func
    def segment_kj_force(
        ring_pts: wp.array2d(dtype=vec3), Xdot: wp.array2d(dtype=vec3), gamma: wp.array2d(dtype=S),
        wake_pts: wp.array2d(dtype=vec3), wake_gamma: wp.array2d(dtype=S), n_wake: int, b: int, ga: int, gb: int,
        g_net: S, wind: vec3, W: int, N: int, M: int, L: int, rc: S, rw0: S, ramp: S, growth_dt: S,
    ) -> vec3:
        """Kutta-Joukowski force per unit density on the bound segment ring_pts[ga] -> ring_pts[gb] of net
        circulation g_net: g_net (V x l), V the air's velocity relative to the segment at its midpoint (wind plus
        the velocity induced there by every bound and wake ring, minus the segment's own velocity), l = b - a
        (Katz & Plotkin sec. 12.3 / 13.12, Simpson, Palacios & Murua 2013 eq. 10).  The segment's own line and the
        collinear segment of its neighbour induce exactly zero on it (segment_velocity on the line)."""
        a = ring_pts[b, ga]
        c = ring_pts[b, gb]
        mid = S(0.5) * (a + c)
        v_seg = S(0.5) * (ring_point_velocity(Xdot, b, ga, M) + ring_point_velocity(Xdot, b, gb, M))
        V = wind - v_seg + lattice_velocity(ring_pts, gamma, wake_pts, wake_gamma, n_wake, b, mid, W, N, M, L, rc,
                                            rw0, ramp, growth_dt, 1)
        return g_net * wp.cross(V, c - a)

    @wp.kernel(module=MOD)
    def panel_loads_kutta_joukowski(
        gamma: wp.array2d(dtype=S), gamma_prev: wp.array2d(dtype=S), gamma_prev2: wp.array2d(dtype=S),
        ring_pts: wp.array2d(dtype=vec3), Xdot: wp.array2d(dtype=vec3), wind: wp.array(dtype=vec3),
        wake_pts: wp.array2d(dtype=vec3), wake_gamma: wp.array2d(dtype=S), n_wake: int,
        normal: wp.array2d(dtype=vec3), area: wp.array2d(dtype=S), apply_pt: wp.array2d(dtype=vec3),
        rho: wp.array(dtype=S), core: wp.array(dtype=S), wake_core: wp.array(dtype=S), wake_ramp: wp.array(dtype=S),
        growth_dt: wp.array(dtype=S), c0: S, c1: S, c2: S, W: int, N: int, M: int, L: int,
        dp: wp.array2d(dtype=S), force: wp.array2d(dtype=vec3), couple: wp.array2d(dtype=vec3),
    ):
        """Panel loads as Kutta-Joukowski forces on the bound vortex segments plus the unsteady term (the
        ``loads = "kutta_joukowski"`` option; Simpson, Palacios & Murua, J. Aircraft 50(6), 2013, eqs. 10-11, the
        form PteraSoftware uses): F_k = rho sum_seg G_seg (V_seg x l_seg) + rho dGamma_k/dt A_k n_k.  Each panel
        takes its leading (spanwise) segment, net G_k - G_(k, j-1) (G_k at the leading edge), its outboard
        chordwise leg R[i+1, j] -> R[i+1, j+1], net G_k - G_(i+1, j) (G_k at the last strip), and at the first
        strip its inboard leg R[i, j+1] -> R[i, j], net G_k; every bound segment but the trailing-edge line (net
        Gamma_TE(t) - Gamma_TE(t - dt), the shed vortex, left out as in K&P 13.12 and PteraSoftware) once.  With V
        the full local velocity at each segment (the bound sheet's own induced velocity included) the force holds the
        leading-edge suction: the force obeys the impulse theorem in every direction (tests/kernels/test_uvlm.py),
        at 2 or 3 lattice_velocity evaluations (4 K + S_w segments each) per panel.  force[b, k] acts at
        apply_pt[b, k] with the couple couple[b, k] (the segments' moments about that point); dp is the force's
        normal component per area."""
        b, k = wp.tid()
        j = k % M
        wi = k // M
        i = wi % (N - 1)
        w = wi // (N - 1)
        g = (w * N + i) * (M + 1) + j
        G = gamma[b, k]
        rc = core[b]
        rw0 = wake_core[b]
        ramp = wake_ramp[b]
        gd = growth_dt[b]
        U = wind[b]
        P = apply_pt[b, k]
        g_lead = G
        if j > 0:
            g_lead = G - gamma[b, k - 1]
        f = segment_kj_force(ring_pts, Xdot, gamma, wake_pts, wake_gamma, n_wake, b, g, g + M + 1, g_lead, U, W, N, M,
                             L, rc, rw0, ramp, gd)
        mo = wp.cross(S(0.5) * (ring_pts[b, g] + ring_pts[b, g + M + 1]) - P, f)
        g_out = G
        if i < N - 2:
            g_out = G - gamma[b, k + M]
        fo = segment_kj_force(ring_pts, Xdot, gamma, wake_pts, wake_gamma, n_wake, b, g + M + 1, g + M + 2, g_out, U,
                              W, N, M, L, rc, rw0, ramp, gd)
        f += fo
        mo += wp.cross(S(0.5) * (ring_pts[b, g + M + 1] + ring_pts[b, g + M + 2]) - P, fo)
        if i == 0:
            fi = segment_kj_force(ring_pts, Xdot, gamma, wake_pts, wake_gamma, n_wake, b, g + 1, g, G, U, W, N, M, L,
                                  rc, rw0, ramp, gd)
            f += fi
            mo += wp.cross(S(0.5) * (ring_pts[b, g + 1] + ring_pts[b, g]) - P, fi)
        dGdt = c0 * G + c1 * gamma_prev[b, k] + c2 * gamma_prev2[b, k]
        n = normal[b, k]
        # the ring's own area along +n (minus its vector area with the corners in circulation order, the area whose
        # Gamma the fluid impulse counts): -d(rho Gamma S_ring)/dt = rho dGamma/dt A_ring + the segments' motion
        A_ring = S(0.5) * wp.cross(ring_pts[b, g + 1] - ring_pts[b, g + M + 1], ring_pts[b, g + M + 2] - ring_pts[b, g])
        F = rho[b] * (f + dGdt * A_ring)
        force[b, k] = F
        couple[b, k] = rho[b] * mo
        dp[b, k] = zero
        if area[b, k] > zero:
            dp[b, k] = wp.dot(F, n) / area[b, k]

    return types.SimpleNamespace(panel_loads_kutta_joukowski=panel_loads_kutta_joukowski)
