"""Forward spatial sweep root -> tip of one wing (paper sec. IV-B and VI step 1).

One thread per (instance, wing).  It evaluates
- the joint kinematics (1)-(4): ^o g_j(r), eta_j, zeta_j;
- the continuous kinematics (17)-(19) on the N nodes X_i = i l/(N-1), split as
  eta_dot(X) = Ad_{g(X)^-1 g(0)} eta_dot_j + zeta(X)   (zeta: the part free of the root acceleration);
- the reductions to the root (24) M_j, (26) F_gyr,j, (25) F_ext,j with trapezoidal weights,
  and their transport to the thorax frame for (11)-(12).
Under aerodynamics.model = "uvlm" (Model.aero_model = 1) the quasi-steady terms are off and F-bar takes the vortex
lattice's wrench density Model.section_wrench[b, w, i] (node axes, about the node origin; held over a step by
warpmoth/core/aero_coupling.py), reported in the stationary slot.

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

from .aerodynamics import aerodynamics
from .control import control_kernels
from .data import ChordShape, Profile, device_types
from .spatial import kernel_module, spatial
from .strain_modes import strain_modes


def forward_sweep(S, grad: bool = False, fast_math: bool = False):
    """The builds of the forward sweep (:func:`_forward_sweep`), one namespace per (S, grad, fast_math) however the
    arguments are passed (an lru_cache keys ``f(S)`` and ``f(S, False)`` apart: the kernels would be built twice)."""
    return _forward_sweep(S, bool(grad), bool(fast_math))


@functools.lru_cache(maxsize=None)
def _forward_sweep(S, grad: bool, fast_math: bool):
    """``grad``: the differentiable build (kernels/spatial.py kernel_module, warpmoth/gradients.py): the smooth lift
    ties of kernels/aerodynamics.py; and, because Warp's adjoint kernel does not run a dynamic loop forward (each
    reverse iteration replays its body from the current values of the loop-carried variables, and the code after
    the loop sees their values from before it), the node loop reloads its carried frame and twists from the node
    storage (written by every sweep of this build) and the code after it reloads the running sums it uses
    nonlinearly from arrays the loop writes.  The differentiable build is the general one (control input, modal
    segments).  ``fast_math`` (numerics.fast_math): the same builds, but the stage sweep of the fast path
    (``wing_forward_sweep_stage``) compiled with CUDA fast math, in a module of its own (``sweep_stage_fast``)."""
    if fast_math:
        if grad:
            raise ValueError("forward_sweep: fast_math has no differentiable build")
        ns = types.SimpleNamespace(**vars(forward_sweep(S)))
        ns.wing_forward_sweep_stage = ns.make_sweep_kernel(False, kernel_module(S, "sweep_stage_fast"), 0)
        return ns
    sp = spatial(S)
    MOD = kernel_module(S, "sweep", grad)
    aero = aerodynamics(S, smooth_ties=grad)
    modes = strain_modes(S)
    modal_segment = modes.modal_segment  # constant loop ranges (also the differentiable build)
    ctl = control_kernels(S)  # control input (kernels/control.py)
    D = device_types(S)
    Model, ThoraxState, SweepOutput, HarmonicLaw = D.Model, D.ThoraxState, D.SweepOutput, D.HarmonicLaw
    Observation, InternalWrench = D.Observation, D.InternalWrench
    CHORD_ELLIPTIC = int(ChordShape.ELLIPTIC)
    PROFILE_NONE, PROFILE_EXP, PROFILE_UNIFORM = int(Profile.NONE), int(Profile.EXP_SATURATING), int(Profile.UNIFORM)
    vec3, vec6, mat33, mat66 = sp.vec3, sp.vec6, sp.mat33, sp.mat66
    zero = S(0.0)
    one = S(1.0)
    half = S(0.5)

    @wp.func
    def harmonic_law(law: HarmonicLaw, w: S, t: S) -> vec3:
        """(value, d/dt, d2/dt2) of offset + sum_n cos_n cos(n w t) + sin_n sin(n w t), n = 1..3 (the scene's
        offset + sum_n A_n sin(n w t - phi_n))."""
        v = law.offset
        dv = zero
        ddv = zero
        for n in range(1, 4):
            an = law.cos[n - 1]
            bn = law.sin[n - 1]
            nw = S(float(n)) * w
            cs = wp.cos(nw * t)
            sn = wp.sin(nw * t)
            v = v + an * cs + bn * sn
            dv = dv + nw * (bn * cs - an * sn)
            ddv = ddv - nw * nw * (an * cs + bn * sn)
        return vec3(v, dv, ddv)

    @wp.func
    def rotate_twists(Et: mat33, eta: vec6, zeta: vec6, axis: int, qd: S, qdd: S):
        """Twist and acceleration through the factor exp(q A), A = (0, e_axis), Et = exp(q A)^T:
        eta <- Ad eta + qd A, zeta <- Ad zeta + ad_eta(qd A) + qdd A (eqs 2-4)."""
        A = sp.join(vec3(zero, zero, zero), sp.unit_axis(axis))
        eta_n = sp.join(Et * sp.lin(eta), Et * sp.ang(eta)) + qd * A
        zeta_n = sp.join(Et * sp.lin(zeta), Et * sp.ang(zeta)) + sp.ad(eta_n, qd * A) + qdd * A
        return eta_n, zeta_n

    @wp.func
    def elementary_rotation(GR: mat33, eta: vec6, zeta: vec6, axis: int, q: S, qd: S, qdd: S):
        """Compose with exp(q A), A = (0, e_axis): the frame GR <- GR exp(q A) and :func:`rotate_twists`."""
        E = sp.rot_axis(axis, q)
        eta_n, zeta_n = rotate_twists(wp.transpose(E), eta, zeta, axis, qd, qdd)
        return GR * E, eta_n, zeta_n

    @wp.func
    def elementary_translation(GR: mat33, Gp: vec3, eta: vec6, zeta: vec6, d: S):
        """Compose with a translation d along the local s axis (Gamma = (1, 0, 0), inextensible): Ad_{T^-1} with R =
        1."""
        off = vec3(d, zero, zero)
        return (
            Gp + GR * off,
            sp.join(sp.lin(eta) - wp.cross(off, sp.ang(eta)), sp.ang(eta)),
            sp.join(sp.lin(zeta) - wp.cross(off, sp.ang(zeta)), sp.ang(zeta)),
        )

    @wp.func
    def profile_integral(kind: int, a1: S, a2: S, xa: S, xb: S) -> S:
        """Integral over [xa, xb] of the strain profile alpha(X) (sec. VII: alpha1 (1 - exp(-alpha2 X)))."""
        if kind == PROFILE_EXP:
            return a1 * ((xb - xa) + (wp.exp(-a2 * xb) - wp.exp(-a2 * xa)) / a2)
        if kind == PROFILE_UNIFORM:
            return a1 * (xb - xa)
        return zero

    @wp.func
    def profile_value(kind: int, a1: S, a2: S, x: S) -> S:
        """Strain profile alpha(X) itself (for the strain rates of the joint power)."""
        if kind == PROFILE_EXP:
            return a1 * (one - wp.exp(-a2 * x))
        if kind == PROFILE_UNIFORM:
            return a1
        return zero

    @wp.func
    def chord(shape: int, cmax: S, span: S, x: S) -> S:
        """Chord c(X): elliptic c_max sqrt(1 - (2X/l - 1)^2) or uniform c_max."""
        if shape == CHORD_ELLIPTIC:
            u = S(2.0) * x / span - one
            return cmax * wp.sqrt(wp.max(one - u * u, zero))
        return cmax

    @wp.func
    def section_mass(mu: S, sigma: S, c: S, side: S):
        """Mass m and first moment ms (about P) per unit length of a cross-section: rod + membrane strip along
        side*a."""
        return mu + sigma * c, vec3(zero, zero, side * sigma * c * c * half)

    @wp.func
    def section_inertia(mu: S, rle: S, sigma: S, c: S, side: S) -> mat66:
        """Per-unit-length 6x6 inertia M(X) of a cross-section (eq 8): leading-edge rod + rigid membrane strip of
        chord c along side*a from the leading edge (areal density sigma)."""
        m, ms = section_mass(mu, sigma, c, side)
        r2 = rle * rle
        strip = sigma * c * c * c / S(3.0)
        I = mat33(
            mu * r2 * half + strip, zero, zero, zero, mu * r2 * S(0.25) + strip, zero, zero, zero, mu * r2 * S(0.25)
        )
        return sp.rigid_inertia(m, ms, I)

    @wp.func
    def section_loads(
        aero_terms: int,
        coefficients: int,
        chord_shape: int,
        mu: S,
        rle: S,
        sigma: S,
        cmax: S,
        span: S,
        rho: S,
        x_ac: S,
        c_rot: S,
        side: S,
        x: S,
        GR: mat33,
        g_j: vec3,
        wind_j: vec3,
        eta: vec6,
    ):
        """Inertia and external wrench density of the cross-section at X (node frame GR in frame j, twist eta):
        M_s (8), M_add, the velocity-dependent loads F_bar = gravity (25) + stationary + rotational aerodynamics (27) +
        the added-mass velocity force; also the parts (fs, fr, fav), the mass m, first moment ms and the wind in the
        node frame."""
        c = chord(chord_shape, cmax, span, x)
        Ms = section_inertia(mu, rle, sigma, c, side)
        Ma = aero.added_mass(aero_terms, rho, c, side)
        GRt = wp.transpose(GR)
        g_node = GRt * g_j
        m_u, ms_u = section_mass(mu, sigma, c, side)
        Fgrav = sp.join(m_u * g_node, wp.cross(ms_u, g_node))  # = M_s (g, 0)
        w_l = GRt * wind_j
        fs, fr = aero.section_wrench(aero_terms, coefficients, rho, c, side, x_ac, c_rot, eta, w_l)
        fav = aero.added_mass_velocity_force(Ma, eta, w_l)
        Fbar = Fgrav + fs + fr + fav
        return Ms, Ma, Fbar, fs, fr, fav, m_u, ms_u, w_l

    @wp.func
    def inertial_minus_external(M: mat66, Ma: mat66, eta: vec6, etadot: vec6, F: vec6) -> vec6:
        """M eta_dot - ad*_eta(M_s eta) - F_bar: the source of the internal wrench's balance (20) per unit length
        (M = M_s + M_add; the added mass's velocity part is inside F_bar; kernels/backward_sweep.py)."""
        return M * etadot - sp.coad(eta, (M - Ma) * eta) - F

    @wp.func
    def wing_mount(w: int, beta: S) -> mat33:
        """Fixed rotation thorax -> wing frame at r = 0: columns (s, n, a); right: (-y, x, z), left: (y, x, -z),
        tilted by beta about y."""
        Ry = sp.rot_axis(1, beta)
        if w == 0:
            return Ry * mat33(zero, one, zero, -one, zero, zero, zero, zero, one)
        return Ry * mat33(zero, one, zero, one, zero, zero, zero, zero, -one)

    @wp.func
    def joint_pose(stroke_plane: S, root_position: vec3, w: int, r: S):
        """^o g_j(r_j) of eq (1): mount rotation times rotation r about the joint axis a_j, root position P_j (the
        right wing's root, mirrored for the left).  (Values, not the Model struct: a struct argument of a wp.func is
        copied by value.)"""
        mirror = one
        if w == 1:
            mirror = -one
        R = wing_mount(w, stroke_plane) * sp.rot_axis(2, r)
        P = vec3(root_position[0], mirror * root_position[1], root_position[2])
        return R, P

    @wp.func
    def scene_laws(
        flap: HarmonicLaw, pitch: HarmonicLaw, torsion: HarmonicLaw, bend_y: HarmonicLaw, bend_z: HarmonicLaw,
        omega: S, t: S,
    ):  # fmt: skip
        """The scene's kinematic laws at t (no control input engaged): flap r (eq 1), the strain factors h of torsion
        and the two bendings (eq 16's K = profile x h), root pitch; each (value, rate, acceleration)."""
        rl = harmonic_law(flap, omega, t)
        hx = harmonic_law(torsion, omega, t)
        hy = harmonic_law(bend_y, omega, t)
        hz = harmonic_law(bend_z, omega, t)
        pl = harmonic_law(pitch, omega, t)
        return rl, hx, hy, hz, pl

    @wp.func
    def wing_densities(wing_mass: S, leading_edge_fraction: S, span: S, membrane_area: S):
        """Leading-edge mass per unit length mu and membrane mass per unit area sigma (paper section II: the wing
        mass split between the rod and the membrane strips)."""
        mu = wing_mass * leading_edge_fraction / span
        sigma = wing_mass * (one - leading_edge_fraction) / membrane_area
        return mu, sigma

    @wp.func
    def node_inertias(
        wing_mass: S, leading_edge_fraction: S, membrane_area: S, rle: S, cmax: S, span: S, rho: S, chord_shape: int,
        aero_terms: int, side: S, x: S,
    ):
        """(M_s + M_add, M_add) of the cross-section at X, node axes: the constant inertias of section_loads (eq 8 and
        the flat-plate added mass), from the design alone.  The Lambda sweep (kernels/backward_sweep.py) recomputes
        them instead of reading them from the observation sweep's node storage (72 of its 117 scalars a node: the
        writes that made an observation cost several steps at large batches, bench/kernel_profile.py)."""
        mu, sigma = wing_densities(wing_mass, leading_edge_fraction, span, membrane_area)
        c = chord(chord_shape, cmax, span, x)
        Ms = section_inertia(mu, rle, sigma, c, side)
        Ma = aero.added_mass(aero_terms, rho, c, side)
        return Ms + Ma, Ma

    def make_sweep_kernel(general: bool, module, store: int = -1, name: str | None = None, **options):
        """The forward-sweep kernel, builds of one source: ``general`` = with the control input
        (kernels/control.py) and the modal segments of passive strains; otherwise the scene's laws and imposed strains
        only (the fast path: fewer registers; compile-time branches, wp.static).  ``store``: -1, the launch's
        ``store_nodes`` decides (one kernel for the stages and the observations: the CPU); 0 or 1, fixed at compile
        time, the argument ignored (CUDA: the stage kernel without the observation code, 1.22x the forward rate on
        an H200; bench/RESULTS.md session 7).

        The metrics observation's two passes (CUDA run_metrics, which wants the metric sums, never the node fields):
        ``store = 2``, the observation sweep's per-wing sums without node storage; ``store = 3``, after ``observe``
        (``obs``: eta_dot_j, F_j), the sweep again, writing the internal wrench's per-wing outputs (``lam_out``: root,
        added mass, powers, span maxima; not the field) by the prefix identity: the tip -> root trapezoidal recursion
        of kernels/backward_sweep.py unrolls in frame j (W_i = Ad*_{g_i^-1} Lambda_i, F_k = Ad*_{g_k^-1} f_k, w_k the
        trapezoid weights, h = dX/2) to W_0 = sum_k w_k F_k = F_j (eq 22) and W_i = F_j - sum_{k<i} w_k F_k - h F_i
        for 0 < i < last: one pass root -> tip, equal to the recursion to round-off
        (tests/kernels/test_metrics_observation.py).

        ``options``: wp.kernel's (launch_bounds, cuda_max_registers: bench/register_probe.py).
        """
        GENERAL = general
        STORE = store

        def wing_forward_sweep(
            # model
            model: Model,
            store_nodes: int,
            control: ctl.ControlState,
            # state in (and, for passive wings, the modal accelerations [B, 2, NQ] from the modal solve; the
            # observation, read by the metrics pass store = 3 only: eta_dot_j, F_j)
            state: ThoraxState,
            modal_acc: wp.array3d(dtype=S),
            obs: Observation,
            # outputs (lam_out: written by the metrics pass store = 3 only)
            out: SweepOutput,
            lam_out: InternalWrench,
        ):
            """Eqs (1)-(4), (17)-(19), (24)-(26) for one wing; transports M_j and F_j-terms to the thorax for (11)-(12).
            Passive strain components take their segment integrals from the modal state (strain_modes.py) with the given
            modal accelerations: the imposed-strain algorithm then evaluates a passive wing whose accelerations are
            known (observation sweeps)."""
            b, w = wp.tid()
            stored = store_nodes
            if wp.static(STORE == 0):
                stored = 0
            if wp.static(STORE == 1 or STORE == 2):
                stored = 1
            if wp.static(STORE == 3):
                stored = 0
            t = state.t[b]
            n_nodes = model.nodes
            kind_x = model.torsion_profile
            kind_y = model.bend_y_profile
            kind_z = model.bend_z_profile
            mx = model.modes_x
            my = model.modes_y
            mz = model.modes_z
            has_x = kind_x != PROFILE_NONE or mx > 0
            has_yz = kind_y != PROFILE_NONE or kind_z != PROFILE_NONE or my > 0 or mz > 0
            mirror = one
            side = -one  # membrane along -a (right wing) / +a (left wing): both hang below the leading edge at rest
            if w == 1:
                mirror = -one
                side = one
            # --- joint, eqs (1)-(4)
            if wp.static(GENERAL):
                # controlled kinematic laws (kernels/control.py): flap r, stroke-plane tilt beta, strains, root pitch
                rl, beta, hx, hy, hz, pl = ctl.wing_laws(
                    control, model.flap[b], model.pitch[b], model.torsion[b], model.bend_y[b], model.bend_z[b], b, w, t
                )
                R_oj, P_oj = joint_pose(beta[0], model.root_position[b], w, rl[0])
                eta_j, zeta_j = ctl.joint_twist(R_oj, P_oj, state.eta[b], rl, beta)
            else:  # the scene's laws (no control input engaged): eqs (1)-(4) directly
                rl, hx, hy, hz, pl = scene_laws(
                    model.flap[b], model.pitch[b], model.torsion[b], model.bend_y[b], model.bend_z[b],
                    model.omega[b], t,
                )  # fmt: skip
                R_oj, P_oj = joint_pose(model.stroke_plane[b], model.root_position[b], w, rl[0])
                eta_j, zeta_j = ctl.joint_twist_about_axis(R_oj, P_oj, state.eta[b], rl)
            R_o = sp.quat_to_rot(state.q[b])
            R_wj = R_o * R_oj
            g_j = wp.transpose(R_wj) * model.gravity[b]  # gravity in frame j
            # --- wing geometry
            span = model.span[b]
            dX = span / S(n_nodes - 1)
            mw = model.wing_mass[b]
            mu, sigma = wing_densities(mw, model.leading_edge_mass_fraction[b], span, model.membrane_area[b])
            rle = model.leading_edge_radius[b]
            cmax = model.chord_max[b]
            rho = model.air_density[b]
            x_ac = model.center_chord_fraction[b]
            c_rot = model.rotational_coefficient[b]
            wind_j = wp.transpose(R_wj) * model.wind[b]  # wind in frame j
            ax1 = model.torsion_alpha1[b]
            ax2 = model.torsion_alpha2[b]
            ay1 = model.bend_y_alpha1[b]
            ay2 = model.bend_y_alpha2[b]
            az1 = model.bend_z_alpha1[b]
            az2 = model.bend_z_alpha2[b]
            hx = hx * mirror
            hy = hy * mirror
            # --- root pitch (feathering) factor, then node 0
            pl = pl * mirror
            GR = mat33(one, zero, zero, zero, one, zero, zero, zero, one)
            Gp = vec3(zero, zero, zero)
            eta = eta_j
            zeta = vec6()
            GR, eta, zeta = elementary_rotation(GR, eta, zeta, 0, pl[0], pl[1], pl[2])
            if wp.static(grad):
                GR_root = GR
                eta_root = eta
                zeta_root = zeta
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
            speed2 = (
                zero  # max over the nodes of |V|^2 and |Omega|^2 (divergence check of every mode, tethered included)
            )
            if wp.static(STORE == 3):  # the metrics pass (the factory's doc: prefix identity)
                edj = obs.joint_acceleration[b, w]
                F_j = obs.reaction_wrench[b, w]
                prefix = vec6()  # sum_{k<i} w_k F_k
                F_add = vec6()
                p_add = zero
                p_strain = zero
                peak = vec3(zero, zero, zero)
                lam_0 = vec6()
            for i in range(n_nodes):
                x = S(float(i)) * dX
                if wp.static(grad):  # the carried frame of node i - 1, from the node storage (see the factory's doc)
                    if i == 0:
                        GR = GR_root
                        Gp = vec3(zero, zero, zero)
                        eta = eta_root
                        zeta = zeta_root
                    else:
                        GR = out.node_R[b, w, i - 1]
                        Gp = out.node_p[b, w, i - 1]
                        eta = out.node_eta[b, w, i - 1]
                        zeta = out.node_zeta[b, w, i - 1]
                if i > 0:
                    xa = x - dX
                    # segment integral of each strain: imposed = profile integral x h(t); passive = sum_k I_k q_k with
                    # the modal accelerations given (observation sweeps of passive wings, after the modal solve)
                    px = profile_integral(kind_x, ax1, ax2, xa, x)
                    sx = hx
                    if wp.static(GENERAL) and mx > 0:
                        px = one
                        sx = modal_segment(0, mx, span, xa, x, state.wing_q, state.wing_qd, modal_acc, b, w)
                    Gp, eta, zeta = elementary_translation(GR, Gp, eta, zeta, half * dX)
                    if has_yz:
                        py = profile_integral(kind_y, ay1, ay2, xa, x)
                        pz = profile_integral(kind_z, az1, az2, xa, x)
                        sy = hy
                        sz = hz
                        if wp.static(GENERAL) and my > 0:
                            py = one
                            sy = modal_segment(mx, my, span, xa, x, state.wing_q, state.wing_qd, modal_acc, b, w)
                        if wp.static(GENERAL) and mz > 0:
                            pz = one
                            sz = modal_segment(mx + my, mz, span, xa, x, state.wing_q, state.wing_qd, modal_acc, b, w)
                        GR, eta, zeta = elementary_rotation(
                            GR, eta, zeta, 0, half * px * sx[0], half * px * sx[1], half * px * sx[2]
                        )
                        GR, eta, zeta = elementary_rotation(
                            GR, eta, zeta, 1, half * py * sy[0], half * py * sy[1], half * py * sy[2]
                        )
                        GR, eta, zeta = elementary_rotation(GR, eta, zeta, 2, pz * sz[0], pz * sz[1], pz * sz[2])
                        GR, eta, zeta = elementary_rotation(
                            GR, eta, zeta, 1, half * py * sy[0], half * py * sy[1], half * py * sy[2]
                        )
                        GR, eta, zeta = elementary_rotation(
                            GR, eta, zeta, 0, half * px * sx[0], half * px * sx[1], half * px * sx[2]
                        )
                    elif has_x:
                        # torsion alone: the two half rotations about s are one exp(q_x A_s) (one-parameter subgroup)
                        GR, eta, zeta = elementary_rotation(GR, eta, zeta, 0, px * sx[0], px * sx[1], px * sx[2])
                    Gp, eta, zeta = elementary_translation(GR, Gp, eta, zeta, half * dX)
                v2 = wp.max(wp.length_sq(sp.lin(eta)), wp.length_sq(sp.ang(eta)))
                if v2 > speed2 or not wp.isfinite(v2):  # a NaN/inf is kept (isfinite: no reliance on NaN comparisons)
                    speed2 = v2
                weight = dX
                if i == 0 or i == n_nodes - 1:
                    weight = half * dX
                Ms, Ma, Fbar, fs, fr, fav, m_u, ms_u, w_l = section_loads(
                    model.aero_terms, model.coefficients, model.chord_shape, mu, rle, sigma, cmax, span, rho, x_ac,
                    c_rot, side, x, GR, g_j, wind_j, eta,
                )  # fmt: skip
                if model.aero_model != 0:
                    # aerodynamics.model = "uvlm": the vortex lattice's section wrench (warpmoth/core/aero_coupling.py;
                    # the quasi-steady terms are off, so fs, fr, fav and Ma are zero); reported in the stationary slot
                    fs = model.section_wrench[b, w, i]
                    Fbar = Fbar + fs
                Mu = Ms + Ma  # structural + added mass (its eta_dot part enters M_j; its velocity part is in F-bar)
                if wp.static(STORE == 3):
                    ed = sp.twist_to_child(GR, Gp, edj) + zeta  # eta_dot at the node (17-19)
                    Fk = sp.wrench_to_parent(GR, Gp, inertial_minus_external(Mu, Ma, eta, ed, Fbar))
                    lam = vec6()  # Lambda(l) = 0 (23)
                    if i == 0:
                        lam = sp.wrench_to_child(GR, Gp, F_j)
                        lam_0 = lam
                    elif i < n_nodes - 1:
                        lam = sp.wrench_to_child(GR, Gp, F_j - prefix - half * dX * Fk)
                    prefix = prefix + weight * Fk
                    fa = aero.added_mass_force(Ma, ed, fav)
                    F_add = F_add + weight * sp.wrench_to_parent(GR, Gp, fa)
                    p_add = p_add + weight * wp.dot(fa, eta)
                    xidot = vec3(
                        profile_value(kind_x, ax1, ax2, x) * hx[1],
                        profile_value(kind_y, ay1, ay2, x) * hy[1],
                        profile_value(kind_z, az1, az2, x) * hz[1],
                    )
                    p_strain = p_strain + weight * wp.dot(sp.ang(lam), xidot)  # int Lambda K_dot (imposed strains)
                    peak = sp.peak_torques(peak, lam)
                Mj = Mj + weight * sp.congruence_pose(GR, Gp, Mu)
                # F_gyr,j - F_ext,j accumulated together (26) - (25): one transport per node
                Bsum = Bsum + weight * sp.wrench_to_parent(GR, Gp, Mu * zeta - sp.coad(eta, Ms * eta) - Fbar)
                if stored == 1:
                    h = Ms * eta  # structural momentum
                    Hj = Hj + weight * sp.wrench_to_parent(GR, Gp, h)
                    # impulse of the fluid (Kirchhoff): M_add times the twist relative to the air
                    Hfj = Hfj + weight * sp.wrench_to_parent(GR, Gp, Ma * (eta - sp.join(w_l, vec3(zero, zero, zero))))
                    Faero_stat = Faero_stat + weight * sp.wrench_to_parent(GR, Gp, fs)
                    Faero_rot = Faero_rot + weight * sp.wrench_to_parent(GR, Gp, fr)
                    kinetic = kinetic + weight * half * wp.dot(eta, h)
                    p_stat = p_stat + weight * wp.dot(fs, eta)
                    p_rot = p_rot + weight * wp.dot(fr, eta)
                    mass = mass + weight * m_u
                    first = first + weight * (m_u * Gp + GR * ms_u)
                    if wp.static(STORE != 2):  # the node storage (not the metrics observation's sums-only pass)
                        # the CUDA observation build leaves the constant inertias to the Lambda sweep's recomputation
                        # (kernels/backward_sweep.py); M_add still under uvlm, whose added-mass split reads it
                        if wp.static(STORE != 1) or model.aero_model != 0:
                            out.node_Ma[b, w, i] = Ma
                        out.node_Fav[b, w, i] = fav
                        out.node_aero[b, w, i] = fs + fr
                        out.node_strain_rate[b, w, i] = vec3(
                            profile_value(kind_x, ax1, ax2, x) * hx[1],
                            profile_value(kind_y, ay1, ay2, x) * hy[1],
                            profile_value(kind_z, az1, az2, x) * hz[1],
                        )
                        out.node_R[b, w, i] = GR
                        out.node_p[b, w, i] = Gp
                        out.node_eta[b, w, i] = eta
                        out.node_zeta[b, w, i] = zeta
                        out.node_F[b, w, i] = Fbar
                        if wp.static(STORE != 1):
                            out.node_M[b, w, i] = Mu
                if wp.static(grad):
                    if stored == 0:  # the carried frame, for the next node
                        out.node_R[b, w, i] = GR
                        out.node_p[b, w, i] = Gp
                        out.node_eta[b, w, i] = eta
                        out.node_zeta[b, w, i] = zeta
                    out.M_root[b, w] = Mj  # the running sums, for the code after the loop
                    out.B_root[b, w] = Bsum
                    if stored == 1:
                        out.carry_momentum[b, w] = Hj
                        out.carry_fluid_impulse[b, w] = Hfj
                        out.carry_first[b, w] = first
                        out.mass[b, w] = mass
            if wp.static(grad):  # the running sums after the loop, from the arrays it wrote (see the factory's doc)
                Mj = out.M_root[b, w]
                Bsum = out.B_root[b, w]
                if stored == 1:
                    Hj = out.carry_momentum[b, w]
                    Hfj = out.carry_fluid_impulse[b, w]
                    first = out.carry_first[b, w]
                    mass = out.mass[b, w]
            if wp.static(STORE == 3):  # the metrics pass: the internal wrench's outputs only
                lam_out.root[b, w] = F_j  # Lambda(0) in frame j (the identity's W_0)
                lam_out.added_mass_wrench[b, w] = F_add
                lam_out.power_added_mass[b, w] = p_add
                lam_out.power_strain[b, w] = p_strain
                lam_out.power_pitch[b, w] = lam_0[3] * pl[1]
                lam_out.peak[b, w] = peak
                return
            # --- transport to the thorax frame, eqs (11)-(12)
            out.M_plus[b, w] = sp.congruence_pose(R_oj, P_oj, Mj)
            out.node_speed_sq_max[b, w] = speed2
            out.F_plus[b, w] = sp.wrench_to_parent(R_oj, P_oj, -Bsum - Mj * zeta_j)
            if stored == 1:
                out.M_root[b, w] = Mj
                out.B_root[b, w] = Bsum
                out.zeta_root[b, w] = zeta_j
                out.momentum[b, w] = sp.wrench_to_parent(R_oj, P_oj, Hj)
                out.fluid_impulse[b, w] = sp.wrench_to_parent(R_oj, P_oj, Hfj)
                out.mass[b, w] = mass
                out.com[b, w] = P_oj + R_oj * (first / mass)
                out.aero_stationary[b, w] = Faero_stat
                out.aero_rotational[b, w] = Faero_rot
                out.kinetic_energy[b, w] = kinetic
                out.power_stationary[b, w] = p_stat
                out.power_rotational[b, w] = p_rot
                out.pitch_rate[b, w] = pl[1]

        return wp.kernel(wing_forward_sweep, module=module, name=name, **options)

    if grad:  # the differentiable build: the general variant only (the control input carries law gradients)
        wing_forward_sweep = wing_forward_sweep_general = make_sweep_kernel(True, MOD)
    else:
        wing_forward_sweep = make_sweep_kernel(False, MOD)
        wing_forward_sweep_general = make_sweep_kernel(True, kernel_module(S, "sweep_general"))
        # CUDA: the fast path's stage and observation sweeps as two compile-time builds, in modules of their own
        # (loaded instead of the "sweep" module on CUDA devices: kernels/spatial.py path_parts)
        wing_forward_sweep_stage = make_sweep_kernel(False, kernel_module(S, "sweep_stage"), 0)
        wing_forward_sweep_store = make_sweep_kernel(False, kernel_module(S, "sweep_store"), 1)
        # CUDA, run_metrics: the metrics observation's two passes (the factory's doc), compiled on first use
        metrics_module = kernel_module(S, "sweep_metrics")
        wing_forward_sweep_sums = make_sweep_kernel(False, metrics_module, 2, "wing_forward_sweep_sums")
        wing_internal_wrench_prefix = make_sweep_kernel(False, metrics_module, 3, "wing_internal_wrench_prefix")

    if grad:
        wing_forward_sweep_stage = wing_forward_sweep_store = wing_forward_sweep
        wing_forward_sweep_sums = wing_internal_wrench_prefix = None
    ns = types.SimpleNamespace(
        wing_forward_sweep=wing_forward_sweep,
        wing_forward_sweep_stage=wing_forward_sweep_stage,
        wing_forward_sweep_store=wing_forward_sweep_store,
        wing_forward_sweep_general=wing_forward_sweep_general,
        wing_forward_sweep_sums=wing_forward_sweep_sums,
        wing_internal_wrench_prefix=wing_internal_wrench_prefix,
        inertial_minus_external=inertial_minus_external,
        make_sweep_kernel=make_sweep_kernel,  # (bench/register_probe.py: builds with wp.kernel options)
        joint_pose=joint_pose,
        chord=chord,
        section_inertia=section_inertia,
        node_inertias=node_inertias,
        elementary_rotation=elementary_rotation,
        elementary_translation=elementary_translation,
        rotate_twists=rotate_twists,
        harmonic_law=harmonic_law,
        scene_laws=scene_laws,
        wing_densities=wing_densities,
        section_loads=section_loads,
        profile_integral=profile_integral,
        wing_mount=wing_mount,
    )
    return ns
