"""Backward spatial sweep tip -> root: internal wrench field Lambda(X) (paper eqs 20-23, sec. VI step 2).

Sign convention.  As printed, (20)-(21) give Lambda(0) = -F_- while (22) gives Lambda(0) = +F_j; they
do not agree.  warpmoth uses one convention throughout:

    Lambda(X) = wrench exerted by the inboard part [0, X] on the outboard part [X, l], in the frame of X,

so that Lambda(0) = F_j (the thorax -> wing wrench of (6)/(7)/(22)) and Lambda(l) = 0 (23).  The balance
of the slice [X, X+dX] then reads

    Lambda' = ad*_xi Lambda - (M eta_dot - ad*_eta(M eta) - F_bar),                    (20, this sign)

i.e. (20) with Lambda -> -Lambda.  It is integrated from the tip with the trapezoidal rule, transporting
with the exact node-to-node transform; with the trapezoidal reductions (24)-(26) of the forward sweep
the closure Lambda(0) = F_j then holds to round-off (a discrete identity), and Lambda(X) converges to
the continuous field at second order in 1/N.  The angular part of Lambda is the torsion (s) and bending
(n, a) torque field.

Actuation power of the strain field.  An imposed strain component K_c(X, t) = alpha_c(X) h_c(t) is driven through
the torque it transmits: P = int Lambda_c K_c_dot dX (trapezoidal, at the nodes).  A passive component
(kernels/generalized_dynamics.py) is driven only through its rest strain alpha(X) h(t), in series with the
Kelvin-Voigt law sigma = k [(K - alpha h) + beta (K_dot - alpha h_dot)]: the actuator of the rest strain gives the
wing -int sigma alpha h_dot dX.  Lambda equals sigma only in the weak sense (int Lambda P_k = int sigma P_k for the
modes P_k), so int Lambda alpha h_dot is that power only when alpha lies in the modes' span.  With K = sum_k P_k q_k
the power is the modal formula (the rest-strain generalized forces of the modes)

    P_rest = -h_dot [rho^T (q + beta q_dot) - c (h + beta h_dot)],   rho_k = int k alpha P_k dX,  c = int k alpha^2 dX,

exact for any rest law (no projection of alpha).  It closes the energy balance of the modal model,
d(T + V_g + E_el)/dt = P_joint + P_pitch + P_rest + P_air - D with E_el = 1/2 int k (K - alpha h)^2 dX
(warpmoth/core/model.py elastic_energy) and D = beta int k (K_dot - alpha h_dot)^2 dX >= 0
(tests/core/test_energy_passive.py).
"""

import functools
import types

import warp as wp

from .aerodynamics import aerodynamics
from .control import control_kernels
from .data import device_types
from .forward_sweep import forward_sweep
from .spatial import kernel_module, spatial
from .strain_modes import MAX_MODES


@functools.lru_cache(maxsize=None)
def backward_sweep(S, grad: bool = False):
    """``grad``: the differentiable build (kernels/spatial.py kernel_module): the loop reloads its carried values from
    the node storage and the field it writes (kernels/forward_sweep.py)."""
    sp = spatial(S)
    MOD = kernel_module(S, "observe", grad)
    aero = aerodynamics(S)
    ctl = control_kernels(S)
    node_inertias = forward_sweep(S).node_inertias
    D = device_types(S)
    Model, ThoraxState = D.Model, D.ThoraxState
    SweepOutput, Observation, InternalWrench = D.SweepOutput, D.Observation, D.InternalWrench
    vec3, vec6 = sp.vec3, sp.vec6
    zero = S(0.0)
    one = S(1.0)
    half = S(0.5)

    inertial_minus_external = forward_sweep(S).inertial_minus_external  # the source of (20) (one definition)

    @wp.func
    def rest_strain_power(
        rest: wp.array2d(dtype=S),
        damping: wp.array2d(dtype=S),
        rest_energy: wp.array2d(dtype=S),
        q: wp.array3d(dtype=S),
        qd: wp.array3d(dtype=S),
        b: int,
        w: int,
        c: int,
        offset: int,
        count: int,
        h: vec3,
    ) -> S:
        """-h_dot [rho^T (q + beta q_dot) - c (h + beta h_dot)]: the power the rest strain alpha(X) h(t) of passive
        component c (modes offset .. offset + count - 1, h = (h, h_dot, h_ddot) of wing w) gives the wing (module
        docstring); 0 for a component without modes.  Constant loop range (the differentiable build)."""
        s = zero
        for k in range(MAX_MODES):
            if k < count:
                j = offset + k
                s = s + rest[b, j] * (q[b, w, j] + damping[b, j] * qd[b, w, j])
        p = zero
        if count > 0:
            p = h[1] * (rest_energy[b, c] * (h[0] + damping[b, offset] * h[1]) - s)
        return p

    def make_internal_wrench_kernel(module, recompute: bool):
        """The Lambda sweep kernel, two builds of one source: ``recompute`` = the sections' constant inertias
        M_s + M_add and M_add recomputed from the design (kernels/forward_sweep.py node_inertias: what the CUDA
        observation sweep, which does not store them, needs; on an H200 it halved the observation); otherwise read
        from the observation sweep's node storage (the CPU, where the reads are cheaper than the recomputation;
        the differentiable build)."""
        RECOMPUTE = recompute and not grad

        def wing_internal_wrench(
            # model and control input (the rest laws of passive strains)
            model: Model,
            control: ctl.ControlState,
            # state in: the observed state (modal coordinates), the observation sweep (node storage) and the observation
            # (eta_dot_j)
            state: ThoraxState,
            sweep: SweepOutput,
            obs: Observation,
            # output
            out: InternalWrench,
        ):
            """Lambda at every node (eq 20 with Lambda(l) = 0, eq 23) and Lambda(0) carried to the joint frame j
            (eq 22); added-mass wrench of the wing (frame j), its power, and the actuation power of the strain field
            (imposed components: int Lambda K_dot; passive components: the rest-strain power of the module docstring)
            and root pitch."""
            b, w = wp.tid()
            mx = model.modes_x
            my = model.modes_y
            mz = model.modes_z
            # the node sum of int Lambda K_dot keeps the imposed components only (node_strain_rate holds alpha h_dot of
            # a passive component: its power is the modal formula below)
            kx = one
            ky = one
            kz = one
            if mx > 0:
                kx = zero
            if my > 0:
                ky = zero
            if mz > 0:
                kz = zero
            keep = vec3(kx, ky, kz)
            passive = mx + my + mz > 0
            n_nodes = model.nodes
            dX = model.span[b] / S(n_nodes - 1)
            edj = obs.joint_acceleration[b, w]
            node_R = sweep.node_R
            node_p = sweep.node_p
            node_eta = sweep.node_eta
            node_zeta = sweep.node_zeta
            node_F = sweep.node_F
            node_M = sweep.node_M  # read unless RECOMPUTE (node_inertias)
            node_Ma = sweep.node_Ma
            node_Fav = sweep.node_Fav
            side = -one  # as the forward sweep: the membrane along -a (right wing) / +a (left wing)
            if w == 1:
                side = one
            span = model.span[b]
            mw = model.wing_mass[b]
            lef = model.leading_edge_mass_fraction[b]
            area = model.membrane_area[b]
            rle = model.leading_edge_radius[b]
            cmax = model.chord_max[b]
            rho = model.air_density[b]
            node_xidot = sweep.node_strain_rate
            Lam = out.field
            last = n_nodes - 1
            # tip node (names of their own: the differentiable build needs the inputs of the code before the loop not to
            # be reassigned in the loop, see kernels/forward_sweep.py)
            R_tip = node_R[b, w, last]
            p_tip = node_p[b, w, last]
            ed_tip = sp.twist_to_child(R_tip, p_tip, edj) + node_zeta[b, w, last]
            if wp.static(not RECOMPUTE):
                Mu_tip = node_M[b, w, last]
                Ma_tip = node_Ma[b, w, last]
            else:
                Mu_tip, Ma_tip = node_inertias(mw, lef, area, rle, cmax, span, rho, model.chord_shape, model.aero_terms,
                                               side, S(float(last)) * dX)  # fmt: skip
            f_next = inertial_minus_external(Mu_tip, Ma_tip, node_eta[b, w, last], ed_tip, node_F[b, w, last])
            lam = vec6()
            Lam[b, w, last] = lam
            fa_tip = aero.added_mass_force(Ma_tip, ed_tip, node_Fav[b, w, last])
            h = half * dX
            F_add = h * sp.wrench_to_parent(R_tip, p_tip, fa_tip)
            p_add = h * wp.dot(fa_tip, node_eta[b, w, last])
            Rn = R_tip
            pn = p_tip
            p_strain = zero  # Lambda(l) = 0
            pk = vec3(zero, zero, zero)  # the maxima of the torsion and bending torques over the span (Lambda(l) = 0)
            for k in range(last):
                i = last - 1 - k
                if wp.static(grad):  # the carried values of node i + 1, reloaded (forward_sweep's factory doc)
                    Rn = node_R[b, w, i + 1]
                    pn = node_p[b, w, i + 1]
                    lam = Lam[b, w, i + 1]
                    ed_n = sp.twist_to_child(Rn, pn, edj) + node_zeta[b, w, i + 1]
                    f_next = inertial_minus_external(
                        node_M[b, w, i + 1], node_Ma[b, w, i + 1], node_eta[b, w, i + 1], ed_n, node_F[b, w, i + 1]
                    )
                Ri = node_R[b, w, i]
                pi = node_p[b, w, i]
                ed = sp.twist_to_child(Ri, pi, edj) + node_zeta[b, w, i]
                if wp.static(not RECOMPUTE):
                    Mu_i = node_M[b, w, i]
                    Ma_i = node_Ma[b, w, i]
                else:
                    Mu_i, Ma_i = node_inertias(mw, lef, area, rle, cmax, span, rho, model.chord_shape, model.aero_terms,
                                               side, S(float(i)) * dX)  # fmt: skip
                f_i = inertial_minus_external(Mu_i, Ma_i, node_eta[b, w, i], ed, node_F[b, w, i])
                fa = aero.added_mass_force(Ma_i, ed, node_Fav[b, w, i])
                # pose of node i+1 in node i: T = g_i^-1 g_i+1
                Rt = wp.transpose(Ri)
                RT = Rt * Rn
                pT = Rt * (pn - pi)
                lam = sp.wrench_to_parent(RT, pT, lam + half * dX * f_next) + half * dX * f_i
                Lam[b, w, i] = lam
                if wp.static(not grad):  # diagnostics (the scan metrics' maxima), not differentiated
                    pk = sp.peak_torques(pk, lam)
                wt = dX
                if i == 0:
                    wt = half * dX
                F_add = F_add + wt * sp.wrench_to_parent(Ri, pi, fa)
                p_add = p_add + wt * wp.dot(fa, node_eta[b, w, i])
                xidot = node_xidot[b, w, i]
                if passive:
                    xidot = wp.cw_mul(keep, xidot)
                p_strain = p_strain + wt * wp.dot(sp.ang(lam), xidot)
                Rn = Ri
                pn = pi
                f_next = f_i
            if wp.static(grad):  # after the loop, from the field it wrote
                lam = Lam[b, w, 0]
            out.root[b, w] = sp.wrench_to_parent(node_R[b, w, 0], node_p[b, w, 0], lam)
            out.added_mass_wrench[b, w] = F_add
            out.power_added_mass[b, w] = p_add
            if passive:  # the rest laws as the sweeps see them (kernels/control.py; the left wing mirrored: K_X, K_Y)
                rl, beta, hx, hy, hz, pl = ctl.wing_laws(
                    control, model.flap[b], model.pitch[b], model.torsion[b], model.bend_y[b], model.bend_z[b], b, w,
                    state.t[b],
                )  # fmt: skip
                mirror = one
                if w == 1:
                    mirror = -one
                p_strain = (
                    p_strain
                    + rest_strain_power(
                        model.modal_rest, model.modal_damping, model.modal_rest_energy, state.wing_q, state.wing_qd,
                        b, w, 0, 0, mx, hx * mirror,
                    )  # fmt: skip
                    + rest_strain_power(
                        model.modal_rest, model.modal_damping, model.modal_rest_energy, state.wing_q, state.wing_qd,
                        b, w, 1, mx, my, hy * mirror,
                    )  # fmt: skip
                    + rest_strain_power(
                        model.modal_rest, model.modal_damping, model.modal_rest_energy, state.wing_q, state.wing_qd,
                        b, w, 2, mx + my, mz, hz,
                    )  # fmt: skip
                )
            out.power_strain[b, w] = p_strain
            out.power_pitch[b, w] = lam[3] * sweep.pitch_rate[b, w]
            if wp.static(not grad):
                out.peak[b, w] = pk

        return wp.kernel(wing_internal_wrench, module=module)

    wing_internal_wrench = make_internal_wrench_kernel(MOD, False)
    # CUDA (warpmoth/core/simulator.py): with the observation build of the forward sweep, in its module
    wing_internal_wrench_recompute = (wing_internal_wrench if grad else
                                      make_internal_wrench_kernel(kernel_module(S, "sweep_store"), True))
    return types.SimpleNamespace(wing_internal_wrench=wing_internal_wrench,
                                 wing_internal_wrench_recompute=wing_internal_wrench_recompute)
