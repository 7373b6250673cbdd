"""Forward spatial sweep root -> tip of one wing (paper sec. IV-B and VI step 1).

One thread per (instance, wing).  It evaluates
- the joint kinematics (1)-(4): ^o g_j(r), eta_j, zeta_j;
- the continuous kinematics (17)-(19) on the N nodes X_i = i l/(N-1), split as
  eta_dot(X) = Ad_{g(X)^-1 g(0)} eta_dot_j + zeta(X)   (zeta: the part free of the root acceleration);
- the reductions to the root (24) M_j, (26) F_gyr,j, (25) F_ext,j with trapezoidal weights,
  and their transport to the thorax frame for (11)-(12).

Discretisation of (17)-(19): each segment [X_k, X_k+1] is the symmetric (Strang) product
    T(d/2) Rx(qx/2) Ry(qy/2) Rz(qz) Ry(qy/2) Rx(qx/2) T(d/2),   q_c = integral of K_c over the segment,
of one-parameter subgroups of SE(3); for torsion alone (K_Y = K_Z = 0) it is exact, in general it is
second order in d.  Because every factor is exp(q(t) A) with a constant generator A, the node twists
and accelerations below are the exact time derivatives of the node poses (eqs 2-4 applied factor by
factor), so the lumped model conserves momentum to the time integrator's accuracy.
"""


import functools
import types

import warp as wp

from . import layout as L
from .aerodynamics import aerodynamics
from .spatial import kernel_module, spatial


@functools.lru_cache(maxsize=None)
def forward_sweep(S):
    sp = spatial(S)
    MOD = kernel_module(S)
    aero = aerodynamics(S)
    vec3, vec4, vec6, mat33, mat66 = sp.vec3, sp.vec4, sp.vec6, sp.mat33, sp.mat66
    zero = S(0.0)
    one = S(1.0)
    half = S(0.5)
    big = S(float("inf"))

    @wp.func
    def elementary_rotation(GR: mat33, eta: vec6, zeta: vec6, axis: int, q: S, qd: S, qdd: S):
        """Compose with exp(q A), A = (0, e_axis): eta <- Ad eta + qd A, zeta <- Ad zeta + ad_eta(qd A) + qdd A (eqs 2-4)."""
        E = sp.rot_axis(axis, q)
        Et = wp.transpose(E)
        A = sp.join(vec3(zero, zero, zero), sp.unit_axis(axis))
        eta_n = sp.join(Et * sp.lin(eta), Et * sp.ang(eta)) + qd * A
        zeta_n = sp.join(Et * sp.lin(zeta), Et * sp.ang(zeta)) + sp.ad(eta_n, qd * A) + qdd * A
        return GR * E, eta_n, zeta_n

    @wp.func
    def elementary_translation(GR: mat33, Gp: vec3, eta: vec6, zeta: vec6, d: S):
        """Compose with a translation d along the local s axis (Gamma = (1, 0, 0), inextensible): Ad_{T^-1} with R = 1."""
        off = vec3(d, zero, zero)
        return Gp + GR * off, sp.join(sp.lin(eta) - wp.cross(off, sp.ang(eta)), sp.ang(eta)), \
            sp.join(sp.lin(zeta) - wp.cross(off, sp.ang(zeta)), sp.ang(zeta))

    @wp.func
    def profile_integral(kind: int, a1: S, a2: S, xa: S, xb: S) -> S:
        """Integral over [xa, xb] of the strain profile alpha(X) (sec. VII: alpha1 (1 - exp(-alpha2 X)))."""
        if kind == L.PROFILE_EXP_SATURATING:
            return a1 * ((xb - xa) + (wp.exp(-a2 * xb) - wp.exp(-a2 * xa)) / a2)
        if kind == L.PROFILE_UNIFORM:
            return a1 * (xb - xa)
        return zero

    @wp.func
    def profile_value(kind: int, a1: S, a2: S, x: S) -> S:
        """Strain profile alpha(X) itself (for the strain rates of the joint power)."""
        if kind == L.PROFILE_EXP_SATURATING:
            return a1 * (one - wp.exp(-a2 * x))
        if kind == L.PROFILE_UNIFORM:
            return a1
        return zero

    @wp.func
    def chord(shape: int, cmax: S, span: S, x: S) -> S:
        """Chord c(X): elliptic c_max sqrt(1 - (2X/l - 1)^2) or uniform c_max."""
        if shape == L.CHORD_ELLIPTIC:
            u = S(2.0) * x / span - one
            return cmax * wp.sqrt(wp.max(one - u * u, zero))
        return cmax

    @wp.func
    def section_mass(mu: S, sigma: S, c: S, side: S):
        """Mass m and first moment ms (about P) per unit length of a cross-section: rod + membrane strip along side*a."""
        return mu + sigma * c, vec3(zero, zero, side * sigma * c * c * half)

    @wp.func
    def section_inertia(mu: S, rle: S, sigma: S, c: S, side: S) -> mat66:
        """Per-unit-length 6x6 inertia M(X) of a cross-section (eq 8): leading-edge rod + rigid membrane strip of
        chord c along side*a from the leading edge (areal density sigma)."""
        m, ms = section_mass(mu, sigma, c, side)
        r2 = rle * rle
        strip = sigma * c * c * c / S(3.0)
        I = mat33(mu * r2 * half + strip, zero, zero, zero, mu * r2 * S(0.25) + strip, zero, zero, zero, mu * r2 * S(0.25))
        return sp.rigid_inertia(m, ms, I)

    @wp.func
    def wing_mount(w: int, beta: S) -> mat33:
        """Fixed rotation thorax -> wing frame at r = 0: columns (s, n, a); right: (-y, x, z), left: (y, x, -z), tilted by beta about y."""
        Ry = sp.rot_axis(1, beta)
        if w == 0:
            return Ry * mat33(zero, one, zero, -one, zero, zero, zero, zero, one)
        return Ry * mat33(zero, one, zero, one, zero, zero, zero, zero, -one)

    @wp.func
    def joint_pose(params: wp.array2d(dtype=S), b: int, w: int, r: S):
        """^o g_j(r_j) of eq (1): mount rotation times rotation r about the joint axis a_j, root position P_j."""
        mirror = one
        if w == 1:
            mirror = -one
        R = wing_mount(w, params[L.STROKE_PLANE, b]) * sp.rot_axis(2, r)
        P = vec3(params[L.ROOT_X, b], mirror * params[L.ROOT_X + 1, b], params[L.ROOT_X + 2, b])
        return R, P

    @wp.kernel(module=MOD)
    def wing_forward_sweep(
        params: wp.array2d(dtype=S),
        n_nodes: int,
        chord_shape: int,
        kind_x: int,
        kind_y: int,
        kind_z: int,
        coef_model: int,
        aero_terms: int,
        store: int,
        p_o: wp.array(dtype=vec3),
        q_o: wp.array(dtype=vec4),
        eta_o: wp.array(dtype=vec6),
        time: wp.array(dtype=S),
        # outputs per (instance, wing)
        M_plus: wp.array2d(dtype=mat66),
        F_plus: wp.array2d(dtype=vec6),
        M_root: wp.array2d(dtype=mat66),
        B_root: wp.array2d(dtype=vec6),
        zeta_root: wp.array2d(dtype=vec6),
        H_thorax: wp.array2d(dtype=vec6),
        Hf_thorax: wp.array2d(dtype=vec6),
        C_thorax: wp.array2d(dtype=vec4),
        aero_root: wp.array3d(dtype=vec6),
        wing_energy: wp.array2d(dtype=vec4),
        node_speed_max: wp.array2d(dtype=S),
        # per-node storage (store == 1)
        node_R: wp.array3d(dtype=mat33),
        node_p: wp.array3d(dtype=vec3),
        node_eta: wp.array3d(dtype=vec6),
        node_zeta: wp.array3d(dtype=vec6),
        node_F: wp.array3d(dtype=vec6),
        node_M: wp.array3d(dtype=mat66),
        node_Ma: wp.array3d(dtype=mat66),
        node_Fav: wp.array3d(dtype=vec6),
        node_xidot: wp.array3d(dtype=vec3),
    ):
        """Eqs (1)-(4), (17)-(19), (24)-(26) for one wing; transports M_j and F_j-terms to the thorax for (11)-(12)."""
        b, w = wp.tid()
        t = time[b]
        omega = params[L.OMEGA, b]
        mirror = one
        side = -one  # membrane along -a (right wing) / +a (left wing): both hang below the leading edge at rest
        if w == 1:
            mirror = -one
            side = one
        # --- joint, eqs (1)-(4)
        rl = sp.harmonic_law(params, L.LAW_FLAP, b, omega, t)
        R_oj, P_oj = joint_pose(params, b, w, rl[0])
        Az = sp.join(vec3(zero, zero, zero), vec3(zero, zero, one))
        eta_j = sp.twist_to_child(R_oj, P_oj, eta_o[b]) + rl[1] * Az
        zeta_j = sp.ad(eta_j, rl[1] * Az) + rl[2] * Az
        R_o = sp.quat_to_rot(q_o[b])
        R_wj = R_o * R_oj
        g_vec = vec3(params[L.GRAVITY_X, b], params[L.GRAVITY_X + 1, b], params[L.GRAVITY_X + 2, b])
        g_j = wp.transpose(R_wj) * g_vec  # gravity in frame j
        # --- wing geometry
        span = params[L.SPAN, b]
        dX = span / S(n_nodes - 1)
        mw = params[L.WING_MASS, b]
        mu = mw * params[L.LE_FRACTION, b] / span
        sigma = mw * (one - params[L.LE_FRACTION, b]) / params[L.MEMBRANE_AREA, b]
        rle = params[L.LE_RADIUS, b]
        cmax = params[L.CHORD_MAX, b]
        rho = params[L.AIR_DENSITY, b]
        x_ac = params[L.AC_FRACTION, b]
        c_rot = params[L.C_ROT, b]
        wind = vec3(params[L.WIND_X, b], params[L.WIND_X + 1, b], params[L.WIND_X + 2, b])
        wind_j = wp.transpose(R_wj) * wind  # wind in frame j
        hx = sp.harmonic_law(params, L.LAW_TORSION, b, omega, t) * mirror
        hy = sp.harmonic_law(params, L.LAW_BEND_Y, b, omega, t) * mirror
        hz = sp.harmonic_law(params, L.LAW_BEND_Z, b, omega, t)
        # --- root pitch (feathering) factor, then node 0
        pl = sp.harmonic_law(params, L.LAW_PITCH, b, omega, t) * mirror
        GR = mat33(one, zero, zero, zero, one, zero, zero, zero, one)
        Gp = vec3(zero, zero, zero)
        eta = eta_j
        zeta = vec6()
        GR, eta, zeta = elementary_rotation(GR, eta, zeta, 0, pl[0], pl[1], pl[2])
        Mj = mat66()
        Bsum = vec6()
        Faero_stat = vec6()
        Faero_rot = vec6()
        Hj = vec6()
        Hfj = vec6()
        kinetic = zero
        p_stat = zero
        p_rot = zero
        mass = zero
        first = vec3(zero, zero, zero)
        speed = zero  # max over the nodes of |V| and |Omega| (divergence check of every mode, tethered included)
        for i in range(n_nodes):
            x = S(float(i)) * dX
            if i > 0:
                xa = x - dX
                px = profile_integral(kind_x, params[L.PROFILE, b], params[L.PROFILE + 1, b], xa, x)
                Gp, eta, zeta = elementary_translation(GR, Gp, eta, zeta, half * dX)
                if kind_y != L.PROFILE_NONE or kind_z != L.PROFILE_NONE:
                    py = profile_integral(kind_y, params[L.PROFILE + 2, b], params[L.PROFILE + 3, b], xa, x)
                    pz = profile_integral(kind_z, params[L.PROFILE + 4, b], params[L.PROFILE + 5, b], xa, x)
                    GR, eta, zeta = elementary_rotation(GR, eta, zeta, 0, half * px * hx[0], half * px * hx[1], half * px * hx[2])
                    GR, eta, zeta = elementary_rotation(GR, eta, zeta, 1, half * py * hy[0], half * py * hy[1], half * py * hy[2])
                    GR, eta, zeta = elementary_rotation(GR, eta, zeta, 2, pz * hz[0], pz * hz[1], pz * hz[2])
                    GR, eta, zeta = elementary_rotation(GR, eta, zeta, 1, half * py * hy[0], half * py * hy[1], half * py * hy[2])
                    GR, eta, zeta = elementary_rotation(GR, eta, zeta, 0, half * px * hx[0], half * px * hx[1], half * px * hx[2])
                elif kind_x != L.PROFILE_NONE:
                    # torsion alone: the two half rotations about s are one exp(q_x A_s) (same one-parameter subgroup)
                    GR, eta, zeta = elementary_rotation(GR, eta, zeta, 0, px * hx[0], px * hx[1], px * hx[2])
                Gp, eta, zeta = elementary_translation(GR, Gp, eta, zeta, half * dX)
            speed = wp.max(speed, wp.max(wp.length(sp.lin(eta)), wp.length(sp.ang(eta))))
            if not wp.isfinite(wp.length(eta)):
                speed = big
            weight = dX
            if i == 0 or i == n_nodes - 1:
                weight = half * dX
            c = chord(chord_shape, cmax, span, x)
            Ms = section_inertia(mu, rle, sigma, c, side)
            Ma = aero.added_mass(aero_terms, rho, c, side)
            Mu = Ms + Ma  # structural + added mass (its eta_dot part enters M_j; its velocity part is in F-bar)
            # external wrench density: gravity (eq 25 integrand) + stationary and rotational aerodynamics (eq 27)
            GRt = wp.transpose(GR)
            g_node = GRt * g_j
            m_u, ms_u = section_mass(mu, sigma, c, side)
            Fgrav = sp.join(m_u * g_node, wp.cross(ms_u, g_node))  # = M_s (g, 0)
            w_l = GRt * wind_j
            fs, fr = aero.section_wrench(aero_terms, coef_model, rho, c, side, x_ac, c_rot, eta, w_l)
            fav = aero.added_mass_velocity_force(Ma, eta, w_l)
            Fbar = Fgrav + fs + fr + fav
            Mj = Mj + weight * sp.congruence_pose(GR, Gp, Mu)
            # F_gyr,j - F_ext,j accumulated together (26) - (25): one transport per node
            Bsum = Bsum + weight * sp.wrench_to_parent(GR, Gp, Mu * zeta - sp.coad(eta, Ms * eta) - Fbar)
            if store == 1:
                h = Ms * eta  # structural momentum
                Hj = Hj + weight * sp.wrench_to_parent(GR, Gp, h)
                # impulse of the fluid (Kirchhoff): M_add times the twist relative to the air
                Hfj = Hfj + weight * sp.wrench_to_parent(GR, Gp, Ma * (eta - sp.join(w_l, vec3(zero, zero, zero))))
                Faero_stat = Faero_stat + weight * sp.wrench_to_parent(GR, Gp, fs)
                Faero_rot = Faero_rot + weight * sp.wrench_to_parent(GR, Gp, fr)
                kinetic = kinetic + weight * half * wp.dot(eta, h)
                p_stat = p_stat + weight * wp.dot(fs, eta)
                p_rot = p_rot + weight * wp.dot(fr, eta)
                node_Ma[b, w, i] = Ma
                node_Fav[b, w, i] = fav
                node_xidot[b, w, i] = vec3(
                    profile_value(kind_x, params[L.PROFILE, b], params[L.PROFILE + 1, b], x) * hx[1],
                    profile_value(kind_y, params[L.PROFILE + 2, b], params[L.PROFILE + 3, b], x) * hy[1],
                    profile_value(kind_z, params[L.PROFILE + 4, b], params[L.PROFILE + 5, b], x) * hz[1])
                mass = mass + weight * m_u
                first = first + weight * (m_u * Gp + GR * ms_u)
                node_R[b, w, i] = GR
                node_p[b, w, i] = Gp
                node_eta[b, w, i] = eta
                node_zeta[b, w, i] = zeta
                node_F[b, w, i] = Fbar
                node_M[b, w, i] = Mu
        # --- transport to the thorax frame, eqs (11)-(12)
        M_plus[b, w] = sp.congruence_pose(R_oj, P_oj, Mj)
        node_speed_max[b, w] = speed
        F_plus[b, w] = sp.wrench_to_parent(R_oj, P_oj, -Bsum - Mj * zeta_j)
        if store == 1:
            M_root[b, w] = Mj
            B_root[b, w] = Bsum
            zeta_root[b, w] = zeta_j
            H_thorax[b, w] = sp.wrench_to_parent(R_oj, P_oj, Hj)
            Hf_thorax[b, w] = sp.wrench_to_parent(R_oj, P_oj, Hfj)
            com = P_oj + R_oj * (first / mass)
            C_thorax[b, w] = vec4(mass, com[0], com[1], com[2])
            aero_root[b, w, 0] = Faero_stat
            aero_root[b, w, 1] = Faero_rot
            wing_energy[b, w] = vec4(kinetic, p_stat, p_rot, pl[1])

    ns = types.SimpleNamespace(wing_forward_sweep=wing_forward_sweep, joint_pose=joint_pose, chord=chord,
                               section_inertia=section_inertia, elementary_rotation=elementary_rotation)
    return ns
