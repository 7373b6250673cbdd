"""The differentiable build of one vortex-lattice step (issue 22, "gradients through the UVLM path"); the model and its
equations: kernels/uvlm.py (Katz & Plotkin, *Low-Speed Aerodynamics*, ch. 12-13); host side
warpmoth/core/uvlm_gradients.py.

Warp's reverse mode replays a dynamic loop's body backwards without the loop-carried values, so a kernel that sums
into a local variable over a runtime-length loop (the wake's induced velocity, the section sums) has no correct
adjoint.  This module therefore holds (module ``warpmoth_uvlm_<S>_grad``, adjoints on, compiled only for gradients):

- the forward kernels whose loops carry nothing (every iteration writes its own entry, or no loop): ring_grid,
  panel_geometry, influence_matrix, panel_loads, shed_wake_strengths (kernels/uvlm.py) and lattice_surface,
  section_wrench_density (kernels/aero_coupling.py), re-registered from the same Python functions: the same code,
  so the same numbers as the forward path;
- one-thread-per-term versions of the sums (each term added with wp.atomic_add, whose adjoint is exact): the wake's
  segments at the collocation points (:func:`wake_segments`, kernels/uvlm.py wake_velocity term by term, same terms
  in the same order), the right-hand side, the section loads (section_loads) and the total force (total_loads);
- the prescribed wake's convection (convect_wake with free_wake = 0: every vertex moves with the wind);
- the dense solve's adjoint (host: warpmoth/core/uvlm_gradients.py, recorded with wp.Tape.record_func): for
  A Gamma = rhs with adjoint Gbar, lambda = A^-T Gbar (the transposed matrix, :func:`transpose`, solved by the
  forward module's solve_dense), rhs_bar += lambda and A_bar -= lambda Gamma^T (:func:`solve_adjoint`; Giles,
  "An extended collection of matrix derivative results for forward and reverse mode AD", 2008, sec. 2.2.3).
"""

import functools
import types

import warp as wp

from .aero_coupling import aero_coupling
from .uvlm import uvlm


def uvlm_grad_module(S):
    """The Warp module of the differentiable lattice step of scalar type S (adjoints on)."""
    mod = wp.get_module(f"warpmoth_uvlm_{S.__name__}_grad")
    mod.options["enable_backward"] = True
    return mod


@functools.lru_cache(maxsize=None)
def uvlm_grad(S):
    """The differentiable lattice-step kernels of scalar type S (module docstring), built once."""
    k = uvlm(S)
    ac = aero_coupling(S)
    MOD = uvlm_grad_module(S)
    vec3 = k.vec3
    seg, wake_point, wake_gamma_at, aged_core, mat_index = (k.segment_velocity_rel, k.wake_point, k.wake_gamma_at,
                                                            k.aged_core, k.mat_index)  # fmt: skip
    wake_vertex_before_convection = k.wake_vertex_before_convection  # the row map of convect_wake (one definition)

    def again(kern):
        return wp.Kernel(kern.func, key=kern.key, module=MOD)

    @wp.kernel(module=MOD)
    def wake_segments(
        ring_pts: wp.array2d(dtype=vec3), wake_pts: wp.array2d(dtype=vec3), wake_gamma: wp.array2d(dtype=S),
        n_wake: int, colloc: wp.array2d(dtype=vec3), core: wp.array(dtype=S), wake_core: wp.array(dtype=S),
        wake_ramp: wp.array(dtype=S), growth_dt: wp.array(dtype=S), W: int, N: int, M: int, L: int,
        v_wake: wp.array2d(dtype=vec3),
    ):
        """v_wake[b, c] += the velocity at collocation point c of wake vertex q = (w N + i)(n_wake + 1) + r's two
        segments (spanwise r, i -> i + 1 and chordwise r -> r + 1, each with its net circulation and the core of its
        age): kernels/uvlm.py wake_velocity, one thread per term (launch over q < W N (n_wake + 1); v_wake zeroed)."""
        b, c, q = wp.tid()
        r = q % (n_wake + 1)
        wi = q // (n_wake + 1)
        i = wi % N
        w = wi // N
        p = colloc[b, c]
        rc = core[b]
        rw0 = wake_core[b]
        ramp = wake_ramp[b]
        gdt = growth_dt[b]
        r0 = p - wake_point(ring_pts, wake_pts, b, w, i, r, N, M, L)
        n0 = wp.length(r0)
        if i < N - 1:
            g = wake_gamma_at(wake_gamma, b, w, i, r, N, L, n_wake) - wake_gamma_at(wake_gamma, b, w, i, r - 1, N, L,
                                                                                     n_wake)  # fmt: skip
            r1 = p - wake_point(ring_pts, wake_pts, b, w, i + 1, r, N, M, L)
            wp.atomic_add(v_wake, b, c, seg(r0, r1, n0, wp.length(r1), g, aged_core(rc, rw0, ramp, gdt, S(float(r)))))
        if r < n_wake:
            g = wake_gamma_at(wake_gamma, b, w, i - 1, r, N, L, n_wake) - wake_gamma_at(wake_gamma, b, w, i, r, N, L,
                                                                                         n_wake)  # fmt: skip
            r2 = p - wake_point(ring_pts, wake_pts, b, w, i, r + 1, N, M, L)
            rc_c = aged_core(rc, rw0, ramp, gdt, S(float(r)) + S(0.5))
            wp.atomic_add(v_wake, b, c, seg(r0, r2, n0, wp.length(r2), g, rc_c))

    @wp.kernel(module=MOD)
    def no_penetration_rhs(v_kin: wp.array2d(dtype=vec3), v_wake: wp.array2d(dtype=vec3),
                           normal: wp.array2d(dtype=vec3), rhs: wp.array2d(dtype=S)):
        """rhs = -(v_kin + v_w) . n (K&P eq. 13.34; kernels/uvlm.py wake_velocity_rhs)."""
        b, c = wp.tid()
        rhs[b, c] = -wp.dot(v_kin[b, c] + v_wake[b, c], normal[b, c])

    @wp.kernel(module=MOD)
    def section_terms(
        force: wp.array2d(dtype=vec3), apply_pt: wp.array2d(dtype=vec3), couple: wp.array2d(dtype=vec3),
        moment_pts: wp.array2d(dtype=vec3), N: int, M: int, sec_force: wp.array2d(dtype=vec3),
        sec_moment: wp.array2d(dtype=vec3),
    ):
        """kernels/uvlm.py section_loads term by term: thread (b, s, side M + j) adds half of panel j of strip
        i - 1 + side to section s = (w, i) and its moment about moment_pts[b, s] (sec_force, sec_moment zeroed)."""
        b, s, t = wp.tid()
        side = t // M
        j = t % M
        i = s % N
        w = s // N
        strip = i - 1 + side
        if strip >= 0 and strip < N - 1:
            kk = (w * (N - 1) + strip) * M + j
            f = S(0.5) * force[b, kk]
            wp.atomic_add(sec_force, b, s, f)
            wp.atomic_add(sec_moment, b, s, wp.cross(apply_pt[b, kk] - moment_pts[b, s], f) + S(0.5) * couple[b, kk])

    @wp.kernel(module=MOD)
    def total_force(force: wp.array2d(dtype=vec3), out: wp.array(dtype=vec3)):
        """out[b] += force[b, k] (the total force; out zeroed)."""
        b, kk = wp.tid()
        wp.atomic_add(out, b, force[b, kk])

    @wp.kernel(module=MOD)
    def convect_prescribed(
        ring_pts: wp.array2d(dtype=vec3), wake_in: wp.array2d(dtype=vec3), n_wake: int, wind: wp.array(dtype=vec3),
        dt: S, N: int, M: int, L: int, wake_out: wp.array2d(dtype=vec3),
    ):
        """kernels/uvlm.py convect_wake with free_wake = 0: row r of the next step is row r - 1 of this step moved by
        dt times the wind (row 0: the trailing edge placeholder; rows past the wake's end copy its last vertex)."""
        b, q = wp.tid()
        p, moves = wake_vertex_before_convection(ring_pts, wake_in, n_wake, b, q, N, M, L)
        if moves == 0:
            wake_out[b, q] = p
            return
        v = wind[b]
        wake_out[b, q] = p + dt * v

    @wp.kernel(module=MOD)
    def copy_scalar(src: wp.array2d(dtype=S), dst: wp.array2d(dtype=S)):
        """dst = src (gamma_prev of the next state: the circulation of this step's input)."""
        b, kk = wp.tid()
        dst[b, kk] = src[b, kk]

    # --- the solve's adjoint (not taped: launched by the backward function recorded with record_func)
    @wp.kernel(module=MOD)
    def transpose(A: wp.array(dtype=S), K: int, B: int, inter: int, At: wp.array(dtype=S)):
        """At(b) = A(b)^T (mat_index layout)."""
        b, r, c = wp.tid()
        At[mat_index(b, r, c, K, B, inter)] = A[mat_index(b, c, r, K, B, inter)]

    @wp.kernel(module=MOD)
    def solve_adjoint(lam: wp.array2d(dtype=S), gamma: wp.array2d(dtype=S), K: int, B: int, inter: int,
                      A_bar: wp.array(dtype=S), rhs_bar: wp.array2d(dtype=S)):
        """A_bar(b)[c, kk] -= lam[c] Gamma[kk], and rhs_bar[c] += lam[c] once per row (kk = 0)."""
        b, c, kk = wp.tid()
        A_bar[mat_index(b, c, kk, K, B, inter)] = A_bar[mat_index(b, c, kk, K, B, inter)] - lam[b, c] * gamma[b, kk]
        if kk == 0:
            rhs_bar[b, c] = rhs_bar[b, c] + lam[b, c]

    return types.SimpleNamespace(
        vec3=vec3, module=MOD, solve_dense=k.solve_dense, lu_pivot=k.lu_pivot, lu_eliminate=k.lu_eliminate,
        lu_back_substitute=k.lu_back_substitute, lu_finish=k.lu_finish, ring_grid=again(k.ring_grid),
        panel_geometry=again(k.panel_geometry), influence_matrix=again(k.influence_matrix),
        panel_loads=again(k.panel_loads), shed_wake_strengths=again(k.shed_wake_strengths),
        lattice_surface=again(ac.lattice_surface), section_wrench_density=again(ac.section_wrench_density),
        wake_segments=wake_segments, no_penetration_rhs=no_penetration_rhs, section_terms=section_terms,
        total_force=total_force, convect_prescribed=convect_prescribed, copy_scalar=copy_scalar, transpose=transpose,
        solve_adjoint=solve_adjoint,
    )  # fmt: skip
