"""Generalized dynamics of passive wings: thorax twist + modal coordinates of the strain modes, per stage.

One thread per (instance, wing), one kernel build per modal layout (m_X, m_Y, m_Z) (compile-time sizes of the
Jacobian and the modal mass matrix).  Algorithm (Jacobian columns + elimination of the modal accelerations):

1. Forward sweep root -> tip exactly as kernels/forward_sweep.py (same Strang factors, same section loads), carrying
   in addition the Jacobian J(X) (6 x NQ, node frame) of the node twist with respect to the modal rates q_dot: each
   factor exp(theta A) maps J <- Ad_{exp(-theta A)} J, and a passive factor adds its generator,
   J[:, k] += A dtheta/dq_dot_k = A f I_k (I_k = segment integral of mode k, f = 1/2 or 1 of the Strang split).
   Because theta is linear in q, the same J multiplies q_ddot in the node acceleration (eqs 2-4 factor by factor):
       eta_dot(X) = Ad_{g(X)^-1} eta_dot_j + zeta(X) + J(X) q_ddot,
   zeta being the acceleration with eta_dot_j = 0 and q_ddot = 0.  The lumped sums (trapezoidal weights w_i) give
       M_qq = sum_i w_i J_i^T M_i J_i,   C = sum_i w_i Ad_{g_i^-1}^T M_i J_i (root frame),
       F_q = -sum_i w_i J_i^T b_i,        b_i = M_i zeta_i - ad*_eta(M_s eta) - F_bar   (the (26)-(25) integrand),
   with M_i = M_s + M_add (structural + added mass, as in (24)).
2. Principle of virtual power for the modal coordinates (Galerkin projection of the strain balance on the modes):
       M_qq q_ddot + C^T eta_dot_j = F_q - Q_el,
       Q_el = K (q + beta q_dot) - rho (h + beta h_dot)   (Kelvin-Voigt law toward the rest strain h(t) alpha(X)),
   K_kl = int k(X) P_k P_l dX, rho_k = int k(X) P_k alpha(X) dX (warpmoth/model.py), D = beta K.
   With eta_dot_j = Ad_{jg_o} eta_dot_o + zeta_j: q_ddot = g - G eta_dot_o, G = M_qq^-1 C_o^T, g = M_qq^-1 r,
   r = F_q - Q_el - C^T zeta_j (C_o: C transported to the thorax frame).
3. The thorax sees the wing through its articulated inertia (the Schur complement of M_qq):
       M_j+ = Ad^T M_j Ad - C_o G,   F_j+ = F_j+(imposed) - C_o g,
   so (10)-(12) keep their form and kernels/thorax_dynamics.py solves the same 6x6 system; the stage kernel then
   forms q_ddot = g - G eta_dot_o.
Cost per wing and stage: O(N (NQ^2 + 36 NQ)) for the sums, O(NQ^3) for the Cholesky factorisation (NQ <= 18).

Linearly implicit option (numerics.integrator = "ros2"): the stage kernel integrates with the two-stage Rosenbrock
W-method ROS2 (Verwer, Spee, Blom & Hundsdorfer, SIAM J. Sci. Comput. 20 (1999) 1456; second order for any W,
L-stable for gamma = 1 + 1/sqrt 2), W = I - gamma h J with J the Jacobian of the elastic and damping forces only:
for the modal rows (M_qq + gamma h beta K + gamma^2 h^2 K) k_qd = M_qq F_qd - gamma h K F_q, k_q = F_q + gamma h k_qd.
This kernel outputs the affine map k_qd = a - A eta_dot_o (a = g, A = G for RK4).
"""

import functools
import types

import warp as wp

from .control import control_kernels
from .data import device_types
from .forward_sweep import forward_sweep
from .spatial import kernel_module, spatial
from .strain_modes import strain_modes


def generalized_dynamics(S, layout: tuple, controlled: bool = False, grad: bool = False, fast_math: bool = False):
    """The kernels of one modal layout (:func:`_generalized_dynamics`), one namespace per argument set however the
    arguments are passed (an lru_cache keys ``f(S, l)`` and ``f(S, l, fast_math=False)`` apart: built twice)."""
    return _generalized_dynamics(S, tuple(int(v) for v in layout), bool(controlled), bool(grad), bool(fast_math))


@functools.lru_cache(maxsize=None)
def _generalized_dynamics(S, layout: tuple, controlled: bool, grad: bool, fast_math: bool):
    """Kernels of one modal layout; ``controlled``: the build that reads the control input (kernels/control.py), else
    the scene's laws (the fast path, a module of its own).  ``grad``: the differentiable build (warpmoth/gradients.py;
    controlled, RK4 only, module ``..._grad``): as in kernels/forward_sweep.py, because Warp's adjoint does not run a
    dynamic loop forward, the node loop reloads its carried frame, twists and Jacobian from the node storage (node_R,
    node_p, node_eta, node_zeta, node_J, written by every sweep of this build) and the code after it reloads the
    running sums M_j, Bsum, C, M_qq, F_q from arrays the loop writes (M_root, B_root, carry_C, modal_mass, carry_Fq);
    the Cholesky solves, the Legendre recurrence and the Jacobian update have constant loop ranges; the ROS2 branch
    is left out.  It also has ``rest_modal_state`` (the initial modal state q = K^-1 rho h(0), warpmoth/model.py
    rest_modal_state, on the device so that it is taped).  ``fast_math`` (numerics.fast_math, CUDA float32): the
    scene-law build in a module of its own compiled with fast math (``..._fast``)."""
    mx, my, mz = (int(v) for v in layout)
    NQ = mx + my + mz
    if NQ < 1:
        raise ValueError(f"layout {layout}: no passive mode")
    if grad and not controlled:
        raise ValueError("the differentiable modal build is the controlled one")
    if fast_math and (grad or controlled):
        raise ValueError("fast_math: the scene-law build only")
    GRAD = bool(grad)
    sp = spatial(S)
    fsw = forward_sweep(S, GRAD)
    modes = strain_modes(S)
    ctl = control_kernels(S)  # control input (kernels/control.py)
    part = f"modal_{mx}_{my}_{mz}" + ("_ctl" if controlled else "") + ("_fast" if fast_math else "")
    MOD = kernel_module(S, part, GRAD)
    CONTROLLED = bool(controlled)
    D = device_types(S)
    Model, ThoraxState, StageRates, SweepOutput = D.Model, D.ThoraxState, D.StageRates, D.SweepOutput
    vec3, vec6, mat33, mat66 = sp.vec3, sp.vec6, sp.mat33, sp.mat66
    vq = wp.types.vector(NQ, S)
    m6q = wp.types.matrix((6, NQ), S)
    mqq = wp.types.matrix((NQ, NQ), S)
    PROFILE_NONE = 0
    zero = S(0.0)
    one = S(1.0)
    half = S(0.5)

    @wp.func
    def forward_substitute(L: mqq, b: vq) -> vq:
        """y = L^-1 b."""
        y = vq()
        for i in range(NQ):
            t = b[i]
            for k in range(i):
                t = t - L[i, k] * y[k]
            y[i] = t / L[i, i]
        return y

    @wp.func
    def rotate_jacobian(Et: mat33, J: m6q) -> m6q:
        """Ad_{exp(-theta A)} applied to every column (pure rotation Et)."""
        out = m6q()
        for k in range(NQ):
            v = Et * vec3(J[0, k], J[1, k], J[2, k])
            o = Et * vec3(J[3, k], J[4, k], J[5, k])
            for r in range(3):
                out[r, k] = v[r]
                out[3 + r, k] = o[r]
        return out

    @wp.func
    def translate_jacobian(J: m6q, d: S) -> m6q:
        """Translation by d along s: V <- V - (d, 0, 0) x Omega for every column (elementary_translation)."""
        out = J
        for k in range(NQ):
            out[1, k] = J[1, k] + d * J[5, k]
            out[2, k] = J[2, k] - d * J[4, k]
        return out

    # the differentiable build integrates the modes with constant loop ranges only (kernels/strain_modes.py)
    segment_integral = modes.mode_segment_integral_unrolled if GRAD else modes.mode_segment_integral

    # element writes v[i] = x into a fresh local inside a function (Warp's adjoint of an in-place element write does
    # not clear the element's adjoint, and a dynamic loop's body would carry it over)
    @wp.func
    def segment_coefficients(span: S, xa: S, xb: S) -> vq:
        """I_k of every mode over the segment [xa, xb] (kernels/strain_modes.py)."""
        coef = vq()
        for k in range(mx):
            coef[k] = segment_integral(k, span, xa, xb)
        for k in range(my):
            coef[mx + k] = segment_integral(k, span, xa, xb)
        for k in range(mz):
            coef[mx + my + k] = segment_integral(k, span, xa, xb)
        return coef

    @wp.func
    def load_jacobian(node_J: wp.array3d(dtype=vec6), b: int, w: int, i: int) -> m6q:
        """The Jacobian of node i from its stored columns."""
        J = m6q()
        for k in range(NQ):
            col = node_J[b, w, i * NQ + k]
            for rr in range(6):
                J[rr, k] = col[rr]
        return J

    @wp.func
    def translate_jacobian_copy(J: m6q, d: S) -> m6q:
        """:func:`translate_jacobian` as J + a fresh matrix (the differentiable build: no in-place update)."""
        D = m6q()
        for k in range(NQ):
            D[1, k] = d * J[5, k]
            D[2, k] = -d * J[4, k]
        return J + D

    @wp.func
    def transport_columns(R: mat33, p: vec3, X: m6q) -> m6q:
        """Ad_{g^-1}^T (wrench_to_parent) applied to every column."""
        out = m6q()
        for k in range(NQ):
            f = R * vec3(X[0, k], X[1, k], X[2, k])
            m = R * vec3(X[3, k], X[4, k], X[5, k]) + wp.cross(p, f)
            for r in range(3):
                out[r, k] = f[r]
                out[3 + r, k] = m[r]
        return out

    @wp.func
    def cholesky(A: mqq) -> mqq:
        """Lower-triangular L with L L^T = A (A symmetric positive definite); constant loop ranges only (Warp's
        adjoint of a dynamic loop is wrong, see warpmoth/gradients.py), the same arithmetic in both builds."""
        L = mqq()
        for j in range(NQ):
            s = A[j, j]
            for k in range(j):
                s = s - L[j, k] * L[j, k]
            d = wp.sqrt(s)
            L[j, j] = d
            for i in range(NQ):
                if i > j:
                    t = A[i, j]
                    for k in range(j):
                        t = t - L[i, k] * L[j, k]
                    L[i, j] = t / d
        return L

    @wp.func
    def back_substitute(L: mqq, y: vq) -> vq:
        """x = L^-T y; constant loop ranges only (as :func:`cholesky`)."""
        x = vq()
        for ii in range(NQ):  # a forward constant range (a negative-step range is not unrolled)
            i = NQ - 1 - ii
            t = y[i]
            for k in range(NQ):
                if k > i:
                    t = t - L[k, i] * x[k]
            x[i] = t / L[i, i]
        return x

    @wp.func
    def add_generator_columns(Jn: m6q, axis: int, start: int, count: int, coef: vq, f: S) -> m6q:
        """Jn[3 + axis, k] += f coef[k] for start <= k < start + count (constant loop range: the differentiable
        build)."""
        D = m6q()  # every entry of a fresh matrix set once (Warp's adjoint of an in-place v[i] = v[i] + x is not)
        for k in range(NQ):
            if k >= start and k < start + count:
                D[3 + axis, k] = f * coef[k]
        return Jn + D

    @wp.func
    def modal_rotation(
        GR: mat33, eta: vec6, zeta: vec6, J: m6q, axis: int, q: S, qd: S, qdd: S, passive: int, start: int,
        count: int, coef: vq, f: S,
    ):  # fmt: skip
        """One Strang factor exp(q A) (forward_sweep.rotate_twists) with the Jacobian; a passive factor (qdd = 0: its
        acceleration is J q_ddot) adds A f I_k to the columns start .. start + count - 1 (coef = I_k of the
        segment)."""
        E = sp.rot_axis(axis, q)
        Et = wp.transpose(E)
        eta_n, zeta_n = fsw.rotate_twists(Et, eta, zeta, axis, qd, qdd)
        Jn = rotate_jacobian(Et, J)
        if passive == 1:
            if wp.static(GRAD):
                Jn = add_generator_columns(Jn, axis, start, count, coef, f)
            else:
                for k in range(count):
                    Jn[3 + axis, start + k] = Jn[3 + axis, start + k] + f * coef[start + k]
        return GR * E, eta_n, zeta_n, Jn

    translate = translate_jacobian_copy if GRAD else translate_jacobian

    @wp.kernel(module=MOD)
    def wing_modal_sweep(
        # model and control input
        model: Model,
        control: ctl.ControlState,
        # state in: the stage state; ROS2: the first stage's rates (shift_scale 2) or none (0), gamma (0: RK4)
        state: ThoraxState,
        shift: StageRates,
        shift_scale: S,
        gamma: S,
        store_mass: int,
        # outputs: articulated M_j+, F_j+ of the wing, modal map (bias, gain), node speeds (store_mass: M_qq)
        out: SweepOutput,
    ):
        """Steps 1-3 of the module docstring for one wing."""
        b, w = wp.tid()
        t = state.t[b]
        gamma_h = gamma * model.dt[b]
        n_nodes = model.nodes
        kind_x = model.torsion_profile
        kind_y = model.bend_y_profile
        kind_z = model.bend_z_profile
        has_x = kind_x != PROFILE_NONE or mx > 0
        has_yz = kind_y != PROFILE_NONE or kind_z != PROFILE_NONE or my > 0 or mz > 0
        px_on = int(mx > 0)
        py_on = int(my > 0)
        pz_on = int(mz > 0)
        mirror = one
        side = -one
        if w == 1:
            mirror = -one
            side = one
        if wp.static(CONTROLLED):  # controlled kinematic laws (kernels/control.py), as in kernels/forward_sweep.py
            rl, beta, hx, hy, hz, pl = ctl.wing_laws(
                control, model.flap[b], model.pitch[b], model.torsion[b], model.bend_y[b], model.bend_z[b], b, w, t
            )
            R_oj, P_oj = fsw.joint_pose(beta[0], model.root_position[b], w, rl[0])
            eta_j, zeta_j = ctl.joint_twist(R_oj, P_oj, state.eta[b], rl, beta)
        else:  # the scene's laws
            rl, hx, hy, hz, pl = fsw.scene_laws(
                model.flap[b], model.pitch[b], model.torsion[b], model.bend_y[b], model.bend_z[b], model.omega[b], t
            )
            R_oj, P_oj = fsw.joint_pose(model.stroke_plane[b], model.root_position[b], w, rl[0])
            eta_j, zeta_j = ctl.joint_twist_about_axis(R_oj, P_oj, state.eta[b], rl)
        R_o = sp.quat_to_rot(state.q[b])
        R_wj = R_o * R_oj
        g_j = wp.transpose(R_wj) * model.gravity[b]
        span = model.span[b]
        dX = span / S(n_nodes - 1)
        mw = model.wing_mass[b]
        mu, sigma = fsw.wing_densities(mw, model.leading_edge_mass_fraction[b], span, model.membrane_area[b])
        rle = model.leading_edge_radius[b]
        cmax = model.chord_max[b]
        rho = model.air_density[b]
        x_ac = model.center_chord_fraction[b]
        c_rot = model.rotational_coefficient[b]
        wind_j = wp.transpose(R_wj) * model.wind[b]
        ax1 = model.torsion_alpha1[b]
        ax2 = model.torsion_alpha2[b]
        ay1 = model.bend_y_alpha1[b]
        ay2 = model.bend_y_alpha2[b]
        az1 = model.bend_z_alpha1[b]
        az2 = model.bend_z_alpha2[b]
        hx = hx * mirror
        hy = hy * mirror
        qv = vq()
        qdv = vq()
        for k in range(NQ):
            qv[k] = state.wing_q[b, w, k]
            qdv[k] = state.wing_qd[b, w, k]
        pl = pl * mirror
        GR = mat33(one, zero, zero, zero, one, zero, zero, zero, one)
        Gp = vec3(zero, zero, zero)
        eta = eta_j
        zeta = vec6()
        GR, eta, zeta = fsw.elementary_rotation(GR, eta, zeta, 0, pl[0], pl[1], pl[2])
        if wp.static(GRAD):
            GR_root = GR
            eta_root = eta
            zeta_root = zeta
        J = m6q()
        Mj = mat66()
        Bsum = vec6()
        C = m6q()
        Mqq = mqq()
        Fq = vq()
        speed2 = zero
        for i in range(n_nodes):
            x = S(float(i)) * dX
            if wp.static(GRAD):  # the carried frame, twists and Jacobian of node i - 1, from the node storage
                if i == 0:
                    GR = GR_root
                    Gp = vec3(zero, zero, zero)
                    eta = eta_root
                    zeta = zeta_root
                    J = m6q()
                else:
                    GR = out.node_R[b, w, i - 1]
                    Gp = out.node_p[b, w, i - 1]
                    eta = out.node_eta[b, w, i - 1]
                    zeta = out.node_zeta[b, w, i - 1]
                    J = load_jacobian(out.node_J, b, w, i - 1)
            if i > 0:
                xa = x - dX
                coef = segment_coefficients(span, xa, x)
                # segment integrals (angle, rate) of each strain: imposed profile integral x h(t), or modal sums
                px = fsw.profile_integral(kind_x, ax1, ax2, xa, x)
                sx0 = hx[0]
                sx1 = hx[1]
                sx2 = hx[2]
                if mx > 0:
                    px = one
                    sx0 = zero
                    sx1 = zero
                    sx2 = zero
                    for k in range(mx):
                        sx0 = sx0 + coef[k] * qv[k]
                        sx1 = sx1 + coef[k] * qdv[k]
                Gp, eta, zeta = fsw.elementary_translation(GR, Gp, eta, zeta, half * dX)
                J = translate(J, half * dX)
                if has_yz:
                    py = fsw.profile_integral(kind_y, ay1, ay2, xa, x)
                    pz = fsw.profile_integral(kind_z, az1, az2, xa, x)
                    sy0 = hy[0]
                    sy1 = hy[1]
                    sy2 = hy[2]
                    sz0 = hz[0]
                    sz1 = hz[1]
                    sz2 = hz[2]
                    if my > 0:
                        py = one
                        sy0 = zero
                        sy1 = zero
                        sy2 = zero
                        for k in range(my):
                            sy0 = sy0 + coef[mx + k] * qv[mx + k]
                            sy1 = sy1 + coef[mx + k] * qdv[mx + k]
                    if mz > 0:
                        pz = one
                        sz0 = zero
                        sz1 = zero
                        sz2 = zero
                        for k in range(mz):
                            sz0 = sz0 + coef[mx + my + k] * qv[mx + my + k]
                            sz1 = sz1 + coef[mx + my + k] * qdv[mx + my + k]
                    hpx = half * px
                    hpy = half * py
                    GR, eta, zeta, J = modal_rotation(
                        GR, eta, zeta, J, 0, hpx * sx0, hpx * sx1, hpx * sx2, px_on, 0, mx, coef, half
                    )
                    GR, eta, zeta, J = modal_rotation(
                        GR, eta, zeta, J, 1, hpy * sy0, hpy * sy1, hpy * sy2, py_on, mx, my, coef, half
                    )
                    GR, eta, zeta, J = modal_rotation(
                        GR, eta, zeta, J, 2, pz * sz0, pz * sz1, pz * sz2, pz_on, mx + my, mz, coef, one
                    )
                    GR, eta, zeta, J = modal_rotation(
                        GR, eta, zeta, J, 1, hpy * sy0, hpy * sy1, hpy * sy2, py_on, mx, my, coef, half
                    )
                    GR, eta, zeta, J = modal_rotation(
                        GR, eta, zeta, J, 0, hpx * sx0, hpx * sx1, hpx * sx2, px_on, 0, mx, coef, half
                    )
                elif has_x:
                    GR, eta, zeta, J = modal_rotation(
                        GR, eta, zeta, J, 0, px * sx0, px * sx1, px * sx2, px_on, 0, mx, coef, one
                    )
                Gp, eta, zeta = fsw.elementary_translation(GR, Gp, eta, zeta, half * dX)
                J = translate(J, half * dX)
            v2 = wp.max(wp.length_sq(sp.lin(eta)), wp.length_sq(sp.ang(eta)))
            if v2 > speed2 or not wp.isfinite(v2):
                speed2 = v2
            weight = dX
            if i == 0 or i == n_nodes - 1:
                weight = half * dX
            Ms, Ma, Fbar, fs, fr, fav, m_u, ms_u, w_l = fsw.section_loads(
                model.aero_terms, model.coefficients, model.chord_shape, mu, rle, sigma, cmax, span, rho, x_ac, c_rot,
                side, x, GR, g_j, wind_j, eta,
            )  # fmt: skip
            if model.aero_model != 0:  # "uvlm": the lattice's held section wrench (warpmoth/core/aero_coupling.py)
                Fbar = Fbar + model.section_wrench[b, w, i]
            Mu = Ms + Ma
            bi = Mu * zeta - sp.coad(eta, Ms * eta) - Fbar
            Mj = Mj + weight * sp.congruence_pose(GR, Gp, Mu)
            Bsum = Bsum + weight * sp.wrench_to_parent(GR, Gp, bi)
            MuJ = Mu * J
            Mqq = Mqq + weight * (wp.transpose(J) * MuJ)
            Fq = Fq - weight * (wp.transpose(J) * bi)
            C = C + weight * transport_columns(GR, Gp, MuJ)
            if wp.static(GRAD):  # the carry for the next node and the running sums for the code after the loop
                out.node_R[b, w, i] = GR
                out.node_p[b, w, i] = Gp
                out.node_eta[b, w, i] = eta
                out.node_zeta[b, w, i] = zeta
                for k in range(NQ):
                    out.node_J[b, w, i * NQ + k] = vec6(J[0, k], J[1, k], J[2, k], J[3, k], J[4, k], J[5, k])
                    out.carry_C[b, w, k] = vec6(C[0, k], C[1, k], C[2, k], C[3, k], C[4, k], C[5, k])
                    out.carry_Fq[b, w, k] = Fq[k]
                    for l in range(NQ):
                        out.modal_mass[b, w, k * NQ + l] = Mqq[k, l]
                out.M_root[b, w] = Mj
                out.B_root[b, w] = Bsum
        if wp.static(GRAD):  # the running sums after the loop, from the arrays it wrote
            Mj = out.M_root[b, w]
            Bsum = out.B_root[b, w]
            C = m6q()
            Mqq = mqq()
            Fq = vq()
            for k in range(NQ):
                ck = out.carry_C[b, w, k]
                for rr in range(6):
                    C[rr, k] = ck[rr]
                Fq[k] = out.carry_Fq[b, w, k]
                for l in range(NQ):
                    Mqq[k, l] = out.modal_mass[b, w, k * NQ + l]
        # --- elastic and damping generalized forces toward the rest strain alpha(X) h(t) (module docstring, step 2)
        Kq = mqq()
        damp = vq()
        rest = vq()
        for k in range(NQ):
            damp[k] = model.modal_damping[b, k]
            for l in range(NQ):
                Kq[k, l] = model.modal_stiffness[b, k, l]
        for k in range(mx):
            rest[k] = model.modal_rest[b, k] * (hx[0] + damp[k] * hx[1])
        for k in range(my):
            rest[mx + k] = model.modal_rest[b, mx + k] * (hy[0] + damp[mx + k] * hy[1])
        for k in range(mz):
            rest[mx + my + k] = model.modal_rest[b, mx + my + k] * (hz[0] + damp[mx + my + k] * hz[1])
        Kqd = Kq * qdv
        Qel = Kq * qv - rest
        if wp.static(GRAD):  # a fresh vector (no in-place update: see add_generator_columns)
            Dq = vq()
            for k in range(NQ):
                Dq[k] = damp[k] * Kqd[k]
            Qel = Qel + Dq
        else:
            for k in range(NQ):
                Qel[k] = Qel[k] + damp[k] * Kqd[k]
        r = Fq - Qel - wp.transpose(C) * zeta_j
        if store_mass == 1:
            for k in range(NQ):
                for l in range(NQ):
                    out.modal_mass[b, w, k * NQ + l] = Mqq[k, l]
        # --- elimination of q_ddot (step 3): articulated wing seen from the thorax
        C_o = transport_columns(R_oj, P_oj, C)
        L = cholesky(Mqq)
        y = forward_substitute(L, r)
        Y = m6q()  # rows of L^-1 C_o^T as columns: Y[:, k] = (L^-1 C_o^T)[k, :]
        for i in range(6):
            ci = vq()
            for k in range(NQ):
                ci[k] = C_o[i, k]
            yi = forward_substitute(L, ci)
            for k in range(NQ):
                Y[i, k] = yi[k]
        Cg = Y * y  # C_o M_qq^-1 r
        CG = Y * wp.transpose(Y)  # C_o M_qq^-1 C_o^T
        out.M_plus[b, w] = sp.congruence_pose(R_oj, P_oj, Mj) - CG
        out.F_plus[b, w] = sp.wrench_to_parent(R_oj, P_oj, -Bsum - Mj * zeta_j) - Cg
        out.node_speed_sq_max[b, w] = speed2
        # --- the modal rate map k_qd = a - A eta_dot_o: RK4 a = M_qq^-1 r, A = M_qq^-1 C_o^T; ROS2 with W
        Lw = L
        rhs = r
        if wp.static(not GRAD):  # ROS2 (the differentiable build is RK4 only)
            if gamma_h != zero or shift_scale != zero:
                sq = vq()
                sqd = vq()
                for k in range(NQ):
                    sq[k] = shift_scale * shift.wing_q[b, w, k]
                    sqd[k] = shift_scale * shift.wing_qd[b, w, k]
                W = Mqq + gamma_h * gamma_h * Kq
                for k in range(NQ):
                    for l in range(NQ):
                        W[k, l] = W[k, l] + gamma_h * damp[k] * Kq[k, l]
                Lw = cholesky(W)
                rhs = r - Mqq * sqd - gamma_h * (Kq * (qdv - sq))
        a = back_substitute(Lw, forward_substitute(Lw, rhs))
        for k in range(NQ):
            out.modal_bias[b, w, k] = a[k]
        A = m6q()  # columns: rows of W^-1 C_o^T
        for i in range(6):
            ci = vq()
            for k in range(NQ):
                ci[k] = C_o[i, k]
            Ai = back_substitute(Lw, forward_substitute(Lw, ci))
            for k in range(NQ):
                A[i, k] = Ai[k]
        for k in range(NQ):
            out.modal_gain[b, w, k] = vec6(A[0, k], A[1, k], A[2, k], A[3, k], A[4, k], A[5, k])

    rest_modal_state = None
    if GRAD:

        @wp.kernel(module=MOD)
        def rest_modal_state(model: Model, state_a: ThoraxState, state_b: ThoraxState):
            """(q, q_dot) = K^-1 rho (h(0), h_dot(0)) of the rest strain at t = 0 (warpmoth/model.py rest_modal_state;
            the left wing mirrored for K_X, K_Y) into both states."""
            b, w = wp.tid()
            mirror = one
            if w == 1:
                mirror = -one
            omega = model.omega[b]
            hx = fsw.harmonic_law(model.torsion[b], omega, zero) * mirror
            hy = fsw.harmonic_law(model.bend_y[b], omega, zero) * mirror
            hz = fsw.harmonic_law(model.bend_z[b], omega, zero)
            Kq = mqq()
            rq = vq()
            rqd = vq()
            for k in range(NQ):
                for l in range(NQ):
                    Kq[k, l] = model.modal_stiffness[b, k, l]
            for k in range(mx):
                rq[k] = model.modal_rest[b, k] * hx[0]
                rqd[k] = model.modal_rest[b, k] * hx[1]
            for k in range(my):
                rq[mx + k] = model.modal_rest[b, mx + k] * hy[0]
                rqd[mx + k] = model.modal_rest[b, mx + k] * hy[1]
            for k in range(mz):
                rq[mx + my + k] = model.modal_rest[b, mx + my + k] * hz[0]
                rqd[mx + my + k] = model.modal_rest[b, mx + my + k] * hz[1]
            L = cholesky(Kq)
            q = back_substitute(L, forward_substitute(L, rq))
            qd = back_substitute(L, forward_substitute(L, rqd))
            for k in range(NQ):
                state_a.wing_q[b, w, k] = q[k]
                state_a.wing_qd[b, w, k] = qd[k]
                state_b.wing_q[b, w, k] = q[k]
                state_b.wing_qd[b, w, k] = qd[k]

    return types.SimpleNamespace(
        wing_modal_sweep=wing_modal_sweep, rest_modal_state=rest_modal_state, NQ=NQ, module=MOD
    )
