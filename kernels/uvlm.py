"""Unsteady vortex-lattice method (UVLM) device code: Katz & Plotkin, *Low-Speed Aerodynamics* (2nd ed. 2001), ch. 12
(vortex rings, sec. 12.3) and ch. 13 (unsteady thin wing, sec. 13.12-13.13).  Host side: warpmoth/core/uvlm.py.

Everything is batched: every array has a leading instance index b, one thread per (instance, point).  All vectors are
in one inertial (world) frame in which the undisturbed air moves with the per-instance uniform wind.

Lattice (per instance)
- The surface comes in as vertices X[w, i, j] and their velocities, W wings x N spanwise sections x (M + 1) chordwise
  points (j = 0 leading edge, j = M trailing edge); flattened index ``g = (w N + i)(M + 1) + j``.  All wings are one
  lattice: each collocation point sees every wing's bound and wake rings.
- Panel (w, i, j), i < N - 1, j < M, has corners X[i, j], X[i+1, j], X[i+1, j+1], X[i, j+1]; ring index
  ``k = (w (N-1) + i) M + j``, K = W (N-1) M unknowns.
- Vortex rings (K&P 12.3): the ring grid is the surface grid shifted by a quarter panel chord,
  R[j] = X[j] + (X[j+1] - X[j]) / 4 (j < M) and R[M] = X[M] + (X[M] - X[M-1]) / 4, so each ring's leading segment
  lies on its panel's quarter chord and the last ring closes a quarter panel behind the trailing edge.  Ring k runs
  R[i,j] -> R[i+1,j] -> R[i+1,j+1] -> R[i,j+1] -> R[i,j]; a positive Gamma flows from section i to i+1 on the
  leading segment.
- Collocation point: the panel's mid-span point at 3/4 of its chord (bilinear in X); its velocity the same bilinear
  blend of the vertex velocities.  Normal n = (X[i+1,j+1] - X[i,j]) x (X[i+1,j] - X[i,j+1]) / |.|; with chord along
  +x and sections along +y, n = +z and Gamma > 0 lifts along +n (Kutta-Joukowski on the leading segment), i.e.
  n points to the side where the potential jump phi(+n) - phi(-n) is Gamma_k: a ring's strength is the potential
  jump over its area (K&P 13.12), the chordwise difference of neighbours the bound vortex between them.

Core regularisation (named): the Vatistas n = 2 core (Vatistas, Kozel & Mih 1991; the Bagai-Leishman rotor-wake core)
  applied to the finite-segment Biot-Savart law (K&P eq. 10.115, 2.68): with h the distance to the segment's line,
  1/h -> h / sqrt(h^4 + r_c^4), so v_theta = Gamma/(4 pi) (cos t1 - cos t2) h / sqrt(h^4 + r_c^4).  r_c is a
  per-instance length (host default: ``core_fraction`` = 0.1 of the instance's smallest panel side at its first step).
  Wake segments take the core of their age (aged_core):
  r_c^2 = r_c0^2 + min(r_w0^2 t / tau, r_w0^2) + 4 alpha delta nu t, the Lamb-Oseen growth with Squire's eddy
  viscosity (Bhagwat & Leishman 2002) after an initial wake core r_w0 reached at the age tau (host: core_growth,
  wake_core_radius, wake_core_ramp_time; all 0 by default in the class).
  At h = r_c the speed is 1/sqrt(2) of the singular one, at h = 5 r_c it differs by 0.08 %; on the segment's line
  (h = 0), at its end points and for a zero-length segment the velocity is exactly zero (no NaN), so coinciding wake
  and bound segments and collapsed rings are harmless.

Each step (host: VortexLattice.step), K&P 13.12 "time-stepping":
  1. ring_grid, panel_geometry: rings, collocation points, normals, areas, the kinematic velocity
     v_kin = wind - v_surface at each collocation point (the surface velocity relative to the air).
  2. wake_velocity_rhs: the wake-induced velocity v_w at each collocation point and the right-hand side
     -(v_kin + v_w) . n.  Wake ring row 0 starts on the bound trailing-edge ring's aft segment R[., M] of *this*
     step, which is the Kutta condition of K&P 13.12: the first wake ring carries the trailing-edge ring's
     circulation of the previous step, so the vorticity left on the trailing-edge line is Gamma_TE(t) -
     Gamma_TE(t - dt) (the shed vortex).
  3. influence_matrix: A(b, i, k) = v(ring k, Gamma = 1) at collocation i . n_i, one thread per (b, i), 4 K
     segments; the matrices are stored instance-major on the CPU, interleaved over instances on CUDA (mat_index).
  4. solve_dense: Gaussian elimination with partial pivoting (LU) of the K x K system, one thread per instance, in a
     scratch copy; cost K^3/3 multiply-adds per instance and step (the matrix changes every step with moving or
     deformed wings, so it is refactored every step; no warm start).  On CUDA the same elimination runs column by
     column (lu_pivot, lu_eliminate, lu_back_substitute, lu_finish: threads over rows and instances, 3 K launches
     in one captured graph), since one thread per instance leaves a GPU nearly idle.  A zero/non-finite pivot or
     solution sets the instance's flag and its Gamma to zero (the host reports it; nothing crashes).
  5. panel_loads: unsteady Bernoulli per panel (K&P eq. 13.37, 13.38; the jump of p = p_inf - rho (dphi/dt +
     |grad phi|^2 / 2) across the sheet):
        dp = rho [ (V . tau_c) dGamma/dc + (V . tau_s) dGamma/ds + dGamma/dt ],   F_panel = dp A n,
     V = v_kin + v_w the velocity of the air relative to the surface plus the wake-induced velocity (K&P's choice;
     the bound sheet's own mean tangential velocity is left out, zero for a planar lattice), tau_c / tau_s the
     panel's mean chordwise / spanwise unit vectors, dc / ds its mean chord / span lengths, A its area.
     dGamma/dc = (Gamma_ij - Gamma_i,j-1) / dc (zero ahead of the leading edge): the chordwise difference is the
     net spanwise bound vortex on the panel's leading segment, so this term is exactly the Kutta-Joukowski force
     rho V x (dGamma l) of that segment projected on n.  dGamma/ds: each chordwise (trailing-leg) segment's net
     circulation is split half and half between the two panels it borders (wholly to an edge panel), zero outside
     the wing, which keeps the sum of the legs' Kutta-Joukowski forces.  dGamma/dt = c0 Gamma(t) + c1 Gamma(t - dt)
     + c2 Gamma(t - dt - dt'): the host passes the backward difference of K&P 13.12 (``time_derivative="euler"``,
     first order: a lag of dt/2, e.g. 14 deg of phase on the added-mass force at k = 1 with U dt = c/4) or the
     variable-step BDF2 (default, second order; the first two steps of a run use Euler: the impulsive start).  The
     force is normal to each panel: leading-edge suction is NOT included (the thin-plate normal force; at angle of
     attack a the drag therefore holds the full N sin a, like the quasi-steady ``thin_airfoil`` fit without suction,
     and a plunging plate gets no thrust: tests/kernels/test_uvlm.py, impulse theorem).  The circulation terms as full
     Kutta-Joukowski vectors with this V (collocation-point velocity) over-predict the suction of a plunging, pitched
     plate by ~40 %: a right suction needs V at the bound segments, which is the other load model,
     panel_loads_kutta_joukowski (``loads = "kutta_joukowski"``, a second pass of ~2 K (4 K + S_w) evaluations).
     It acts at the panel's quarter-chord mid-span point (the midpoint of the ring's leading segment).
  6. section_loads: per section strip and per section: each panel's force goes half to each of its two bounding
     sections, with the moment about a given point per section (the sum over sections of (M_s + (P_s - O) x F_s) is
     the total moment about any O).
  7. convect_wake / shed_wake_strengths: the wake vertices of rows 0..n_wake move by dt times the wind (prescribed
     wake) or the wind plus the velocity induced by all bound and wake rings (free wake, explicit Euler, K&P 13.12)
     into rows 1..; the new row-0 ring takes Gamma_TE(t), older rings shift by one row.  The wake keeps at most L
     rows (the host's ``wake_rows``): the oldest row is dropped (truncation), so memory and cost per instance are
     bounded: wake vertices W N (L + 1), wake rings W (N - 1) L.

Discretisation (measured in tests/kernels/test_uvlm.py): the steady lift slope of a rectangular wing converges at
  order ~0.7 in the mesh (the tip edges); with U dt = panel chord the unsteady loads converge at first order in 1/M:
  the lattice's added mass is (1 + 1/M) times the flat plate's (the zero-net-circulation vortex system of M rings
  spans c + c/M), e.g. +25 % on the added-mass force at M = 4, so flapping-wing results need M >= 8 or the two-mesh
  extrapolation 2 F(2M) - F(M).  Wake rings much shorter than the panel chord (U dt << c/M) are less accurate at
  fixed M, not more (K&P's U dt ~ panel chord).

Cost per step and instance (segment evaluations; K = W (N-1) M; the wake's segments S_w = W [(n_wake + 1)(N - 1) +
  n_wake N] ~ 2 W N n_wake, n_wake <= L, each shared segment once, see wake_velocity):
  influence 4 K^2, wake right-hand side K S_w, solve K^3 / 3 multiply-adds, loads O(K); free wake additionally
  (4 K + S_w) W N (n_wake + 1).
"""

import functools
import math
import types

import warp as wp

from .spatial import scalar_types
from .uvlm_loads import kutta_joukowski_loads
from .uvlm_solve import FLAG_SINGULAR, dense_solve_kernels  # noqa: F401  (FLAG_SINGULAR: the solve's flag)

FLAG_DIVERGED = 2  # convect_wake (free wake): an induced speed above the instance's bound, or a non-finite one


def uvlm_module(S, fast_math: bool = False):
    """The Warp module of the UVLM kernels of scalar type S (adjoints off; differentiable: kernels/uvlm_grad.py);
    ``fast_math``: a build of its own with CUDA fast math (approximate float32 division, sqrt; the CPU ignores it)."""
    mod = wp.get_module(f"warpmoth_uvlm_{S.__name__}" + ("_fast" if fast_math else ""))
    mod.options["enable_backward"], mod.options["fast_math"] = False, bool(fast_math)
    return mod


@functools.lru_cache(maxsize=None)
def uvlm(S, fast_math: bool = False):
    """@wp.func's and @wp.kernel's of the UVLM for scalar type S (wp.float32 / wp.float64), built once per build."""
    vec3, _, vec6, mat33, _ = scalar_types(S)
    MOD = uvlm_module(S, fast_math)
    zero = S(0.0)
    inv_four_pi = 1.0 / (4.0 * math.pi)  # Python float: Warp evaluates S(1/(4 pi)) in float32 inside functions

    @wp.func
    def segment_velocity_rel(r1: vec3, r2: vec3, n1: S, n2: S, gamma: S, rc: S) -> vec3:
        """Biot-Savart of the segment a -> b at p from r1 = p - a, r2 = p - b and their lengths (so that a ring
        computes each corner's vector and length once): see :func:`segment_velocity`."""
        r0 = r1 - r2
        cr = wp.cross(r1, r2)
        cr2 = wp.dot(cr, cr)
        l2 = wp.dot(r0, r0)
        if l2 == zero or n1 == zero or n2 == zero or cr2 == zero:
            return vec3(zero, zero, zero)
        h2 = cr2 / l2
        rc2 = rc * rc
        den = l2 * wp.sqrt(h2 * h2 + rc2 * rc2)
        s = gamma * S(inv_four_pi) * wp.dot(r0, r1 / n1 - r2 / n2) / den
        return s * cr

    @wp.func
    def segment_velocity(a: vec3, b: vec3, p: vec3, gamma: S, rc: S) -> vec3:
        """Velocity at p induced by the straight vortex segment a -> b of circulation gamma (Biot-Savart, K&P eq.
        10.115) with the Vatistas n = 2 core of radius rc: magnitude gamma/(4 pi) (cos t1 - cos t2) h/sqrt(h^4+rc^4),
        h the distance from p to the line.  Zero on the line, at the end points and for a zero-length segment."""
        r1 = p - a
        r2 = p - b
        return segment_velocity_rel(r1, r2, wp.length(r1), wp.length(r2), gamma, rc)

    @wp.func
    def ring_velocity(p0: vec3, p1: vec3, p2: vec3, p3: vec3, p: vec3, gamma: S, rc: S) -> vec3:
        """Velocity at p of the closed vortex ring p0 -> p1 -> p2 -> p3 -> p0 of circulation gamma (K&P 12.3): four
        segment evaluations sharing the corner vectors."""
        r0 = p - p0
        r1 = p - p1
        r2 = p - p2
        r3 = p - p3
        n0 = wp.length(r0)
        n1 = wp.length(r1)
        n2 = wp.length(r2)
        n3 = wp.length(r3)
        return (
            segment_velocity_rel(r0, r1, n0, n1, gamma, rc)
            + segment_velocity_rel(r1, r2, n1, n2, gamma, rc)
            + segment_velocity_rel(r2, r3, n2, n3, gamma, rc)
            + segment_velocity_rel(r3, r0, n3, n0, gamma, rc)
        )

    @wp.func
    def mat_index(b: int, r: int, c: int, K: int, B: int, inter: int) -> int:
        """Flat index of entry (r, c) of instance b's K x K matrix: instance-major [b][r][c] (inter = 0: one thread
        walks contiguous memory, the CPU layout) or interleaved [r][c][b] (inter = 1: the threads of a warp, one
        instance each, read consecutive words, the CUDA layout)."""
        if inter != 0:
            return (r * K + c) * B + b
        return (b * K + r) * K + c

    @wp.func
    def wake_point(
        ring_pts: wp.array2d(dtype=vec3), wake_pts: wp.array2d(dtype=vec3), b: int, w: int, i: int, r: int, N: int,
        M: int, L: int,
    ) -> vec3:
        """Wake vertex (w, i, row r): row 0 is the bound trailing-edge ring's aft point R[w, i, M] of this step."""
        if r == 0:
            return ring_pts[b, (w * N + i) * (M + 1) + M]
        return wake_pts[b, (w * N + i) * (L + 1) + r]

    @wp.func
    def wake_vertex_before_convection(
        ring_pts: wp.array2d(dtype=vec3), wake_in: wp.array2d(dtype=vec3), n_wake: int, b: int, q: int, N: int,
        M: int, L: int,
    ):
        """Wake vertex q = (w N + i)(L + 1) + r of the next step before it moves, and whether it moves (1) or not
        (0): row 0 is a placeholder, the trailing-edge ring's aft point (the next step reads the trailing edge
        instead); row r is row r - 1 of this step; rows past the wake's end copy its last vertex and do not move.
        The one row map of convect_wake and of the differentiable build's convect_prescribed (kernels/uvlm_grad.py)."""
        r = q % (L + 1)
        wi = q // (L + 1)
        i = wi % N
        w = wi // N
        p = vec3()
        moves = 0
        if r == 0:
            p = ring_pts[b, (w * N + i) * (M + 1) + M]
        else:
            p = wake_point(ring_pts, wake_in, b, w, i, wp.min(r - 1, n_wake), N, M, L)
            if r - 1 <= n_wake:
                moves = 1
        return p, moves

    @wp.func
    def wake_gamma_at(wake_gamma: wp.array2d(dtype=S), b: int, w: int, i: int, r: int, N: int, L: int,
                      n_wake: int) -> S:
        """Circulation of wake ring (w, i, r); zero outside the wake (i < 0, i >= N - 1, r < 0, r >= n_wake)."""
        if i < 0 or i >= N - 1 or r < 0 or r >= n_wake:
            return zero
        return wake_gamma[b, (w * (N - 1) + i) * L + r]

    @wp.func
    def aged_core(rc0: S, rw0: S, ramp: S, growth_dt: S, steps: S) -> S:
        """Core radius of a wake vortex ``steps`` time steps old: Squire's eddy-viscosity form of the Lamb-Oseen core
        growth, r_c(t)^2 = r_c0^2 + 4 alpha delta nu t (alpha = 1.25643; Bhagwat & Leishman 2002, J. AHS 47(2) eq. 8),
        with growth_dt = 4 alpha delta nu dt (host) and t = steps dt.  growth_dt = 0: the fixed core r_c0.  rw0: the
        shed wake's initial core (host ``wake_core_radius``), reached at the age tau (host ``wake_core_ramp_time``):
        r_c^2 gains min(ramp steps, rw0^2), ramp = rw0^2 dt / tau, so that the trailing-edge line (age 0) keeps the
        bound core (it cancels the bound trailing segment) and the core is a function of the age, not of the step."""
        return wp.sqrt(rc0 * rc0 + wp.min(ramp * steps, rw0 * rw0) + growth_dt * steps)

    @wp.func
    def wake_velocity(
        ring_pts: wp.array2d(dtype=vec3), wake_pts: wp.array2d(dtype=vec3), wake_gamma: wp.array2d(dtype=S),
        n_wake: int, b: int, p: vec3, W: int, N: int, M: int, L: int, rc: S, rw0: S, ramp: S, growth_dt: S,
    ) -> vec3:
        """Velocity at p induced by the wake rings of rows < n_wake, each segment with the core of its age
        (:func:`aged_core`: row r was shed r steps ago, a chordwise segment r -> r+1 has the mean age (r + 1/2) dt),
        summed segment by segment with each segment's net circulation (a segment shared by two rings is evaluated
        once: (n_wake + 1)(N - 1) spanwise + n_wake N chordwise segments per wing instead of 4 n_wake (N - 1)).
        Spanwise segment (r, i) -> (r, i+1) carries G[r, i] - G[r-1, i], chordwise (r, i) -> (r+1, i) carries
        G[r, i-1] - G[r, i] (ring orientation of the module docstring); identical to the sum over rings up to
        round-off (the core acts per segment, linearly in Gamma)."""
        v = vec3(zero, zero, zero)
        if n_wake == 0:
            return v
        for w in range(W):
            for i in range(N):
                for r in range(n_wake + 1):
                    r0 = p - wake_point(ring_pts, wake_pts, b, w, i, r, N, M, L)
                    n0 = wp.length(r0)
                    rc_s = aged_core(rc, rw0, ramp, growth_dt, S(float(r)))
                    rc_c = aged_core(rc, rw0, ramp, growth_dt, S(float(r)) + S(0.5))
                    if i < N - 1:
                        g = wake_gamma_at(wake_gamma, b, w, i, r, N, L, n_wake) - wake_gamma_at(
                            wake_gamma, b, w, i, r - 1, N, L, n_wake
                        )
                        r1 = p - wake_point(ring_pts, wake_pts, b, w, i + 1, r, N, M, L)
                        v += segment_velocity_rel(r0, r1, n0, wp.length(r1), g, rc_s)
                    if r < n_wake:
                        g = wake_gamma_at(wake_gamma, b, w, i - 1, r, N, L, n_wake) - wake_gamma_at(
                            wake_gamma, b, w, i, r, N, L, n_wake
                        )
                        r2 = p - wake_point(ring_pts, wake_pts, b, w, i, r + 1, N, M, L)
                        v += segment_velocity_rel(r0, r2, n0, wp.length(r2), g, rc_c)
        return v

    @wp.func
    def lattice_velocity(
        ring_pts: wp.array2d(dtype=vec3), gamma: wp.array2d(dtype=S), wake_pts: wp.array2d(dtype=vec3),
        wake_gamma: wp.array2d(dtype=S), n_wake: int, b: int, p: vec3, W: int, N: int, M: int, L: int, rc: S,
        rw0: S, ramp: S, growth_dt: S, with_bound: int,
    ) -> vec3:
        """Velocity at p induced by the wake rings of rows < n_wake (and the bound rings when with_bound != 0)."""
        v = wake_velocity(ring_pts, wake_pts, wake_gamma, n_wake, b, p, W, N, M, L, rc, rw0, ramp, growth_dt)
        if with_bound != 0:
            for w in range(W):
                for i in range(N - 1):
                    for j in range(M):
                        g = (w * N + i) * (M + 1) + j
                        v += ring_velocity(
                            ring_pts[b, g], ring_pts[b, g + M + 1], ring_pts[b, g + M + 2], ring_pts[b, g + 1], p,
                            gamma[b, (w * (N - 1) + i) * M + j], rc,
                        )
        return v

    @wp.kernel(module=MOD)
    def ring_grid(X: wp.array2d(dtype=vec3), M: int, ring_pts: wp.array2d(dtype=vec3)):
        """Ring vertices: the surface grid shifted a quarter panel chord aft (the last row a quarter panel behind
        the trailing edge)."""
        b, g = wp.tid()
        j = g % (M + 1)
        if j < M:
            ring_pts[b, g] = X[b, g] + S(0.25) * (X[b, g + 1] - X[b, g])
        else:
            ring_pts[b, g] = X[b, g] + S(0.25) * (X[b, g] - X[b, g - 1])

    @wp.kernel(module=MOD)
    def panel_geometry(
        X: wp.array2d(dtype=vec3), Xdot: wp.array2d(dtype=vec3), wind: wp.array(dtype=vec3), N: int, M: int,
        colloc: wp.array2d(dtype=vec3), normal: wp.array2d(dtype=vec3), area: wp.array2d(dtype=S),
        tau_c: wp.array2d(dtype=vec3), tau_s: wp.array2d(dtype=vec3), dc: wp.array2d(dtype=S),
        ds: wp.array2d(dtype=S), v_kin: wp.array2d(dtype=vec3), apply_pt: wp.array2d(dtype=vec3),
    ):
        """Per panel: collocation point (mid-span, 3/4 chord), unit normal, area, mean chordwise/spanwise unit
        vectors and lengths, the air's velocity relative to the surface at the collocation point, and the load's
        point (mid-span, 1/4 chord)."""
        b, k = wp.tid()
        j = k % M
        wi = k // M
        i = wi % (N - 1)
        w = wi // (N - 1)
        g = (w * N + i) * (M + 1) + j
        x00 = X[b, g]
        x01 = X[b, g + 1]
        x10 = X[b, g + M + 1]
        x11 = X[b, g + M + 2]
        q = S(0.75)
        colloc[b, k] = S(0.5) * ((x00 + q * (x01 - x00)) + (x10 + q * (x11 - x10)))
        q4 = S(0.25)
        apply_pt[b, k] = S(0.5) * ((x00 + q4 * (x01 - x00)) + (x10 + q4 * (x11 - x10)))
        v00 = Xdot[b, g]
        v01 = Xdot[b, g + 1]
        v10 = Xdot[b, g + M + 1]
        v11 = Xdot[b, g + M + 2]
        v_kin[b, k] = wind[b] - S(0.5) * ((v00 + q * (v01 - v00)) + (v10 + q * (v11 - v10)))
        nn = wp.cross(x11 - x00, x10 - x01)
        ln = wp.length(nn)
        area[b, k] = S(0.5) * ln
        if ln > zero:
            normal[b, k] = nn / ln
        else:
            normal[b, k] = vec3(zero, zero, zero)
        cv = S(0.5) * ((x01 - x00) + (x11 - x10))
        sv = S(0.5) * ((x10 - x00) + (x11 - x01))
        lc = wp.length(cv)
        ls = wp.length(sv)
        dc[b, k] = lc
        ds[b, k] = ls
        if lc > zero:
            tau_c[b, k] = cv / lc
        else:
            tau_c[b, k] = vec3(zero, zero, zero)
        if ls > zero:
            tau_s[b, k] = sv / ls
        else:
            tau_s[b, k] = vec3(zero, zero, zero)

    @wp.kernel(module=MOD)
    def influence_matrix(
        ring_pts: wp.array2d(dtype=vec3), colloc: wp.array2d(dtype=vec3), normal: wp.array2d(dtype=vec3),
        core: wp.array(dtype=S), W: int, N: int, M: int, K: int, B: int, inter: int, A: wp.array(dtype=S),
    ):
        """A(b, c, k) = normal velocity at collocation point c induced by bound ring k of unit circulation, stored at
        :func:`mat_index`; one thread per (instance, collocation point): the threads of a warp read the same ring
        vertices (one instance), 4 K segment evaluations each."""
        b, c = wp.tid()
        p = colloc[b, c]
        n = normal[b, c]
        rc = core[b]
        for w in range(W):
            for i in range(N - 1):
                for j in range(M):
                    g = (w * N + i) * (M + 1) + j
                    v = ring_velocity(
                        ring_pts[b, g], ring_pts[b, g + M + 1], ring_pts[b, g + M + 2], ring_pts[b, g + 1], p,
                        S(1.0), rc,
                    )
                    A[mat_index(b, c, (w * (N - 1) + i) * M + j, K, B, inter)] = wp.dot(v, n)

    @wp.kernel(module=MOD)
    def wake_velocity_rhs(
        ring_pts: wp.array2d(dtype=vec3), wake_pts: wp.array2d(dtype=vec3), wake_gamma: wp.array2d(dtype=S),
        n_wake: int, colloc: wp.array2d(dtype=vec3), normal: wp.array2d(dtype=vec3), v_kin: wp.array2d(dtype=vec3),
        core: wp.array(dtype=S), wake_core: wp.array(dtype=S), wake_ramp: wp.array(dtype=S),
        growth_dt: wp.array(dtype=S), W: int, N: int, M: int,
        L: int, v_wake: wp.array2d(dtype=vec3), rhs: wp.array2d(dtype=S),
    ):
        """Wake-induced velocity v_w at each collocation point and the no-penetration right-hand side
        -(v_kin + v_w) . n (K&P eq. 13.34)."""
        b, c = wp.tid()
        v = lattice_velocity(
            ring_pts, rhs, wake_pts, wake_gamma, n_wake, b, colloc[b, c], W, N, M, L, core[b], wake_core[b],
            wake_ramp[b],
            growth_dt[b], 0,
        )
        v_wake[b, c] = v
        rhs[b, c] = -wp.dot(v_kin[b, c] + v, normal[b, c])

    solve = dense_solve_kernels(S, MOD, mat_index)
    kj = kutta_joukowski_loads(S, MOD, lattice_velocity)

    @wp.kernel(module=MOD)
    def panel_loads(
        gamma: wp.array2d(dtype=S), gamma_prev: wp.array2d(dtype=S), v_kin: wp.array2d(dtype=vec3),
        v_wake: wp.array2d(dtype=vec3), normal: wp.array2d(dtype=vec3), area: wp.array2d(dtype=S),
        tau_c: wp.array2d(dtype=vec3), tau_s: wp.array2d(dtype=vec3), dc: wp.array2d(dtype=S),
        ds: wp.array2d(dtype=S), rho: wp.array(dtype=S), gamma_prev2: wp.array2d(dtype=S), c0: S, c1: S, c2: S,
        N: int, M: int, dp: wp.array2d(dtype=S), force: wp.array2d(dtype=vec3),
    ):
        """Pressure jump dp (p(-n) - p(+n)) and force dp A n of each panel (unsteady Bernoulli, K&P eq. 13.37; see
        the module docstring for the differences and what is left out)."""
        b, k = wp.tid()
        j = k % M
        i = (k // M) % (N - 1)
        G = gamma[b, k]
        Gc = zero
        if j > 0:
            Gc = gamma[b, k - 1]
        Gm = zero
        if i > 0:
            Gm = gamma[b, k - M]
        Gp = zero
        if i < N - 2:
            Gp = gamma[b, k + M]
        wi = S(0.5)
        if i == 0:
            wi = S(1.0)
        wo = S(0.5)
        if i == N - 2:
            wo = S(1.0)
        V = v_kin[b, k] + v_wake[b, k]
        d_c = zero
        if dc[b, k] > zero:
            d_c = (G - Gc) / dc[b, k]
        d_s = zero
        if ds[b, k] > zero:
            d_s = (wi * (G - Gm) + wo * (Gp - G)) / ds[b, k]
        dGdt = c0 * G + c1 * gamma_prev[b, k] + c2 * gamma_prev2[b, k]
        p = rho[b] * (wp.dot(V, tau_c[b, k]) * d_c + wp.dot(V, tau_s[b, k]) * d_s + dGdt)
        dp[b, k] = p
        force[b, k] = p * area[b, k] * normal[b, k]

    @wp.kernel(module=MOD)
    def section_loads(
        force: wp.array2d(dtype=vec3), apply_pt: wp.array2d(dtype=vec3), couple: wp.array2d(dtype=vec3),
        moment_pts: wp.array2d(dtype=vec3), N: int, M: int, sec_force: wp.array2d(dtype=vec3),
        sec_moment: wp.array2d(dtype=vec3), strip_force: wp.array2d(dtype=vec3),
    ):
        """Per section s (w, i): half of every panel force (and couple) of the strips i - 1 and i, and its moment
        about moment_pts[b, s]; per strip (w, i < N - 1): the strip's whole force."""
        b, s = wp.tid()
        i = s % N
        w = s // N
        P = moment_pts[b, s]
        F = vec3(zero, zero, zero)
        Mo = vec3(zero, zero, zero)
        for side in range(2):
            strip = i - 1 + side
            if strip >= 0 and strip < N - 1:
                for j in range(M):
                    k = (w * (N - 1) + strip) * M + j
                    f = S(0.5) * force[b, k]
                    F += f
                    Mo += wp.cross(apply_pt[b, k] - P, f) + S(0.5) * couple[b, k]
        sec_force[b, s] = F
        sec_moment[b, s] = Mo
        if i < N - 1:
            Fs = vec3(zero, zero, zero)
            for j in range(M):
                Fs += force[b, (w * (N - 1) + i) * M + j]
            strip_force[b, w * (N - 1) + i] = Fs

    @wp.kernel(module=MOD)
    def leading_edge_points(X: wp.array2d(dtype=vec3), M: int, out: wp.array2d(dtype=vec3)):
        """out[b, s] = X[b, s, j = 0]: each section's leading-edge vertex (the default moment points)."""
        b, s = wp.tid()
        out[b, s] = X[b, s * (M + 1)]

    @wp.kernel(module=MOD)
    def surface_from_nodes(
        node_R: wp.array3d(dtype=mat33), node_p: wp.array3d(dtype=vec3), node_eta: wp.array3d(dtype=vec6),
        chord: wp.array3d(dtype=S), side: wp.array(dtype=S), N: int, M: int, X: wp.array2d(dtype=vec3),
        Xdot: wp.array2d(dtype=vec3),
    ):
        """Lattice vertex g = (w N + i)(M + 1) + j and its velocity from the node frames (inertial R, p; body twist
        (V, Omega) in node axes): X = p + R r, Xdot = R (V + Omega x r), r = (0, 0, side[w] chord j / M) (the
        surface viz/usd.py draws; host twin: warpmoth.core.uvlm.surface_from_sections)."""
        b, g = wp.tid()
        j = g % (M + 1)
        s = g // (M + 1)
        i = s % N
        w = s // N
        R = node_R[b, w, i]
        r = vec3(zero, zero, side[w] * chord[b, w, i] * S(float(j)) / S(float(M)))
        eta = node_eta[b, w, i]
        X[b, g] = node_p[b, w, i] + R * r
        Xdot[b, g] = R * (vec3(eta[0], eta[1], eta[2]) + wp.cross(vec3(eta[3], eta[4], eta[5]), r))

    @wp.kernel(module=MOD)
    def section_wrench_density(
        sec_force: wp.array2d(dtype=vec3), sec_moment: wp.array2d(dtype=vec3), node_R: wp.array3d(dtype=mat33),
        weight: wp.array(dtype=S), N: int, F_bar: wp.array3d(dtype=vec6),
    ):
        """F_bar[b, w, i] = (R^T f, R^T m) / weight[i]: the section loads (inertial axes, moment about the section's
        point) as the sweeps' wrench density per unit span in node axes, (force, moment) order (host twin:
        warpmoth.core.uvlm.section_wrench_density)."""
        b, w, i = wp.tid()
        Rt = wp.transpose(node_R[b, w, i])
        f = Rt * sec_force[b, w * N + i] / weight[i]
        m = Rt * sec_moment[b, w * N + i] / weight[i]
        F_bar[b, w, i] = vec6(f[0], f[1], f[2], m[0], m[1], m[2])

    @wp.kernel(module=MOD)
    def total_loads(
        force: wp.array2d(dtype=vec3), apply_pt: wp.array2d(dtype=vec3), couple: wp.array2d(dtype=vec3),
        origin: wp.array(dtype=vec3), K: int, total_force: wp.array(dtype=vec3), total_moment: wp.array(dtype=vec3),
    ):
        """Sum of the panel forces and their moment (with the panels' couples) about origin[b], per instance."""
        b = wp.tid()
        F = vec3(zero, zero, zero)
        Mo = vec3(zero, zero, zero)
        for k in range(K):
            f = force[b, k]
            F += f
            Mo += wp.cross(apply_pt[b, k] - origin[b], f) + couple[b, k]
        total_force[b] = F
        total_moment[b] = Mo

    @wp.kernel(module=MOD)
    def convect_wake(
        ring_pts: wp.array2d(dtype=vec3), gamma: wp.array2d(dtype=S), wake_in: wp.array2d(dtype=vec3),
        wake_gamma_in: wp.array2d(dtype=S), n_wake: int, wind: wp.array(dtype=vec3), core: wp.array(dtype=S),
        wake_core: wp.array(dtype=S), wake_ramp: wp.array(dtype=S), growth_dt: wp.array(dtype=S),
        speed_bound: wp.array(dtype=S), free_wake: int,
        dt: S, W: int, N: int, M: int, L: int, wake_out: wp.array2d(dtype=vec3), flag: wp.array(dtype=int),
    ):
        """Wake vertex (w, i, r) of the next step: row r - 1 of this step (row 0 = the trailing-edge ring's aft
        points) moved by dt times the wind (prescribed) or the wind plus the induced velocity of all rings (free
        wake, explicit Euler).  Row 0 is a placeholder (the next step reads the trailing edge instead); rows past
        the wake's end copy its last vertex.  Free wake: an induced speed above speed_bound[b] (host: a multiple of
        the instance's largest surface speed relative to the air) or a non-finite one flags the instance
        FLAG_DIVERGED (a wake that has blown up: it keeps moving, the host reports it)."""
        b, q = wp.tid()
        p, moves = wake_vertex_before_convection(ring_pts, wake_in, n_wake, b, q, N, M, L)
        if moves == 0:
            wake_out[b, q] = p
            return
        v = wind[b]
        if free_wake != 0:
            vi = lattice_velocity(ring_pts, gamma, wake_in, wake_gamma_in, n_wake, b, p, W, N, M, L, core[b],
                                  wake_core[b], wake_ramp[b], growth_dt[b], 1)
            sp = wp.length(vi)
            if not (sp <= speed_bound[b]):
                flag[b] = flag[b] | FLAG_DIVERGED
            v += vi
        wake_out[b, q] = p + dt * v

    @wp.kernel(module=MOD)
    def shed_wake_strengths(
        gamma: wp.array2d(dtype=S), wake_gamma_in: wp.array2d(dtype=S), n_wake: int, N: int, M: int, L: int,
        wake_gamma_out: wp.array2d(dtype=S),
    ):
        """Wake ring (w, i, r) of the next step: r = 0 takes the trailing-edge ring's circulation of this step
        (Kutta condition), r > 0 the ring r - 1 of this step (the oldest row falls off at r = L)."""
        b, q = wp.tid()
        r = q % L
        wi = q // L
        if r == 0:
            wake_gamma_out[b, q] = gamma[b, wi * M + M - 1]
        elif r - 1 < n_wake:
            wake_gamma_out[b, q] = wake_gamma_in[b, q - 1]
        else:
            wake_gamma_out[b, q] = zero

    @wp.kernel(module=MOD)
    def induced_velocity_at(
        ring_pts: wp.array2d(dtype=vec3), gamma: wp.array2d(dtype=S), wake_pts: wp.array2d(dtype=vec3),
        wake_gamma: wp.array2d(dtype=S), n_wake: int, core: wp.array(dtype=S), wake_core: wp.array(dtype=S),
        wake_ramp: wp.array(dtype=S),
        growth_dt: wp.array(dtype=S), W: int, N: int, M: int, L: int, points: wp.array2d(dtype=vec3),
        out: wp.array2d(dtype=vec3),
    ):
        """Velocity induced by all bound and wake rings at arbitrary points (diagnostics, flow probes)."""
        b, q = wp.tid()
        out[b, q] = lattice_velocity(ring_pts, gamma, wake_pts, wake_gamma, n_wake, b, points[b, q], W, N, M, L,
                                     core[b], wake_core[b], wake_ramp[b], growth_dt[b], 1)

    @wp.kernel(module=MOD)
    def surface_speed_bound(Xdot: wp.array2d(dtype=vec3), wind: wp.array(dtype=vec3), P: int, factor: S,
                            out: wp.array(dtype=S)):
        """out[b] = factor x the largest surface speed relative to the air, max over the instance's vertices of
        |Xdot - wind| (the physical scale of the free wake's divergence bound)."""
        b = wp.tid()
        m = zero
        for g in range(P):
            m = wp.max(m, wp.length(Xdot[b, g] - wind[b]))
        out[b] = factor * m

    @wp.kernel(module=MOD)
    def segment_velocities(a: wp.array(dtype=vec3), b: wp.array(dtype=vec3), gamma: wp.array(dtype=S),
                           core: S, points: wp.array(dtype=vec3), out: wp.array2d(dtype=vec3)):
        """out[q, s] = velocity at points[q] of segment s (a[s] -> b[s], gamma[s]): the Biot-Savart kernel alone
        (tests, throughput bench)."""
        q, s = wp.tid()
        out[q, s] = segment_velocity(a[s], b[s], points[q], gamma[s], core)

    @wp.kernel(module=MOD)
    def segment_velocity_sums(a: wp.array(dtype=vec3), b: wp.array(dtype=vec3), gamma: wp.array(dtype=S),
                              core: S, n_seg: int, points: wp.array(dtype=vec3), out: wp.array(dtype=vec3)):
        """out[q] = sum over all segments of their velocity at points[q] (throughput bench: one thread per point)."""
        q = wp.tid()
        p = points[q]
        v = vec3(zero, zero, zero)
        for s in range(n_seg):
            v += segment_velocity(a[s], b[s], p, gamma[s], core)
        out[q] = v

    return types.SimpleNamespace(
        vec3=vec3, vec6=vec6, mat33=mat33, segment_velocity=segment_velocity, ring_velocity=ring_velocity,
        segment_velocity_rel=segment_velocity_rel, mat_index=mat_index, wake_point=wake_point,
        wake_vertex_before_convection=wake_vertex_before_convection,
        wake_gamma_at=wake_gamma_at, aged_core=aged_core, ring_grid=ring_grid, panel_geometry=panel_geometry,
        influence_matrix=influence_matrix, wake_velocity_rhs=wake_velocity_rhs, panel_loads=panel_loads,
        section_loads=section_loads, total_loads=total_loads, leading_edge_points=leading_edge_points,
        surface_from_nodes=surface_from_nodes, section_wrench_density=section_wrench_density, convect_wake=convect_wake,
        surface_speed_bound=surface_speed_bound, shed_wake_strengths=shed_wake_strengths,
        induced_velocity_at=induced_velocity_at, segment_velocities=segment_velocities,
        segment_velocity_sums=segment_velocity_sums, module=MOD, solve_dense=solve.solve_dense, lu_pivot=solve.lu_pivot,
        lu_eliminate=solve.lu_eliminate, lu_back_substitute=solve.lu_back_substitute, lu_finish=solve.lu_finish,
        panel_loads_kutta_joukowski=kj.panel_loads_kutta_joukowski)  # fmt: skip
