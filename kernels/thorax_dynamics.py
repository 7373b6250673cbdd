"""Thorax dynamics: assembly of M0+ (11) and F0+ (12), solve of (10), RK4 time integration of the
thorax pose (position + unit quaternion, renormalised each step) and twist, observation of the
reaction wrenches (6)/(7)/(22), joint torques and the total momentum.  One thread per instance.
"""


import functools
import types

import warp as wp

from . import layout as L
from .forward_sweep import forward_sweep
from .spatial import kernel_module, spatial

DIVERGENCE_TWIST = 1.0e6  # |eta_o| or a node's |V| or |Omega| beyond this (m/s, rad/s) flags an instance as diverged
DIVERGENCE_POSITION = 1.0e6  # |p_o| beyond this (m) flags an instance as diverged


@functools.lru_cache(maxsize=None)
def thorax_dynamics(S):
    sp = spatial(S)
    MOD = kernel_module(S)
    fsw = forward_sweep(S)
    vec3, vec4, vec6, mat33, mat66 = sp.vec3, sp.vec4, sp.vec6, sp.mat33, sp.mat66
    zero = S(0.0)

    @wp.func
    def thorax_inertia(params: wp.array2d(dtype=S), b: int) -> mat66:
        """6x6 inertia (8) of the solid ellipsoid S0 about its centre: I = m/5 diag(b2+c2, a2+c2, a2+b2)."""
        m = params[L.THORAX_MASS, b]
        a2 = params[L.THORAX_AX, b] * params[L.THORAX_AX, b]
        b2 = params[L.THORAX_AX + 1, b] * params[L.THORAX_AX + 1, b]
        c2 = params[L.THORAX_AX + 2, b] * params[L.THORAX_AX + 2, b]
        k = m / S(5.0)
        I = mat33(k * (b2 + c2), zero, zero, zero, k * (a2 + c2), zero, zero, zero, k * (a2 + b2))
        return sp.rigid_inertia(m, vec3(zero, zero, zero), I)

    @wp.func
    def assemble_thorax(params: wp.array2d(dtype=S), b: int, q: vec4, eta: vec6, Mp0: mat66, Mp1: mat66, Fp0: vec6, Fp1: vec6):
        """M0+ (11) and F0+ (12) with F_gyr,o (9) = -ad*_eta(M_o eta) and gravity F_ext,o = M_o (R^T g, 0)."""
        Mo = thorax_inertia(params, b)
        R = sp.quat_to_rot(q)
        g = vec3(params[L.GRAVITY_X, b], params[L.GRAVITY_X + 1, b], params[L.GRAVITY_X + 2, b])
        F_ext = Mo * sp.join(wp.transpose(R) * g, vec3(zero, zero, zero))
        F_gyr = -sp.coad(eta, Mo * eta)
        return Mo + Mp0 + Mp1, F_ext - F_gyr + Fp0 + Fp1

    @wp.func
    def thorax_acceleration(M0p: mat66, F0p: vec6, mode: int) -> vec6:
        """eta_dot_o from (10); zero when the thorax is tethered."""
        if mode == L.MODE_FREE:
            return sp.spd_solve6(M0p, F0p)
        return vec6()

    @wp.func
    def state_rate(q: vec4, eta: vec6):
        """(p_dot, q_dot) = (R V, q (x) (0, Omega) / 2): kinematics of g_o from its body twist (eq 14)."""
        return sp.quat_to_rot(q) * sp.lin(eta), sp.quat_rate(q, sp.ang(eta))

    @wp.kernel(module=MOD)
    def rk4_stage(
        params: wp.array2d(dtype=S), mode: int,
        p0: wp.array(dtype=vec3), q0: wp.array(dtype=vec4), eta0: wp.array(dtype=vec6), t0: wp.array(dtype=S),
        q_s: wp.array(dtype=vec4), eta_s: wp.array(dtype=vec6),
        M_plus: wp.array2d(dtype=mat66), F_plus: wp.array2d(dtype=vec6), c_next: S,
        k_p: wp.array(dtype=vec3), k_q: wp.array(dtype=vec4), k_eta: wp.array(dtype=vec6),
        p_n: wp.array(dtype=vec3), q_n: wp.array(dtype=vec4), eta_n: wp.array(dtype=vec6), t_n: wp.array(dtype=S),
    ):
        """One RK4 stage: derivative at the stage state via (10), and the next stage state y0 + c h k."""
        b = wp.tid()
        h = params[L.DT, b]
        q = q_s[b]
        eta = eta_s[b]
        M0p, F0p = assemble_thorax(params, b, q, eta, M_plus[b, 0], M_plus[b, 1], F_plus[b, 0], F_plus[b, 1])
        ed = thorax_acceleration(M0p, F0p, mode)
        pd, qd = state_rate(q, eta)
        k_p[b] = pd
        k_q[b] = qd
        k_eta[b] = ed
        ch = c_next * h
        p_n[b] = p0[b] + ch * pd
        q_n[b] = q0[b] + ch * qd
        eta_n[b] = eta0[b] + ch * ed
        t_n[b] = t0[b] + ch

    @wp.kernel(module=MOD)
    def rk4_finish(
        params: wp.array2d(dtype=S), mode: int,
        p0: wp.array(dtype=vec3), q0: wp.array(dtype=vec4), eta0: wp.array(dtype=vec6), t0: wp.array(dtype=S),
        step0: wp.array(dtype=int), status0: wp.array(dtype=int),
        q_s: wp.array(dtype=vec4), eta_s: wp.array(dtype=vec6),
        M_plus: wp.array2d(dtype=mat66), F_plus: wp.array2d(dtype=vec6), node_speed_max: wp.array2d(dtype=S),
        k1_p: wp.array(dtype=vec3), k1_q: wp.array(dtype=vec4), k1_eta: wp.array(dtype=vec6),
        k2_p: wp.array(dtype=vec3), k2_q: wp.array(dtype=vec4), k2_eta: wp.array(dtype=vec6),
        k3_p: wp.array(dtype=vec3), k3_q: wp.array(dtype=vec4), k3_eta: wp.array(dtype=vec6),
        p1: wp.array(dtype=vec3), q1: wp.array(dtype=vec4), eta1: wp.array(dtype=vec6), t1: wp.array(dtype=S),
        step1: wp.array(dtype=int), status1: wp.array(dtype=int),
    ):
        """Last RK4 stage and the step y1 = y0 + h/6 (k1 + 2 k2 + 2 k3 + k4); flags non-finite or blown-up instances
        (status = step number at detection, 1-based) and freezes them at their last good state.  Checked in every mode
        (tethered too, whose thorax state never moves): the thorax state, the wing wrenches of the last stage and the
        node speeds |V|, |Omega| of both wings (< DIVERGENCE_TWIST)."""
        b = wp.tid()
        h = params[L.DT, b]
        if status0[b] != 0:
            p1[b] = p0[b]
            q1[b] = q0[b]
            eta1[b] = eta0[b]
            t1[b] = t0[b]
            step1[b] = step0[b]
            status1[b] = status0[b]
            return
        q = q_s[b]
        eta = eta_s[b]
        M0p, F0p = assemble_thorax(params, b, q, eta, M_plus[b, 0], M_plus[b, 1], F_plus[b, 0], F_plus[b, 1])
        ed = thorax_acceleration(M0p, F0p, mode)
        pd, qd = state_rate(q, eta)
        s6 = h / S(6.0)
        two = S(2.0)
        pn = p0[b] + s6 * (k1_p[b] + two * k2_p[b] + two * k3_p[b] + pd)
        qn = q0[b] + s6 * (k1_q[b] + two * k2_q[b] + two * k3_q[b] + qd)
        en = eta0[b] + s6 * (k1_eta[b] + two * k2_eta[b] + two * k3_eta[b] + ed)
        qnorm = wp.length(qn)
        ok = wp.isfinite(qnorm) and wp.isfinite(wp.length(pn)) and wp.isfinite(wp.length(en))
        ok = ok and wp.isfinite(wp.length(F_plus[b, 0])) and wp.isfinite(wp.length(F_plus[b, 1]))
        if ok:
            ok = wp.length(en) < S(DIVERGENCE_TWIST) and wp.length(pn) < S(DIVERGENCE_POSITION) and qnorm > S(0.5)
            ok = ok and wp.max(node_speed_max[b, 0], node_speed_max[b, 1]) < S(DIVERGENCE_TWIST)
        if ok:
            p1[b] = pn
            q1[b] = qn / qnorm
            eta1[b] = en
            t1[b] = t0[b] + h
            step1[b] = step0[b] + 1
            status1[b] = 0
        else:
            p1[b] = p0[b]
            q1[b] = q0[b]
            eta1[b] = eta0[b]
            t1[b] = t0[b]
            step1[b] = step0[b]
            status1[b] = step0[b] + 1

    @wp.kernel(module=MOD)
    def observe(
        params: wp.array2d(dtype=S), mode: int,
        p_o: wp.array(dtype=vec3), q_o: wp.array(dtype=vec4), eta_o: wp.array(dtype=vec6),
        M_plus: wp.array2d(dtype=mat66), F_plus: wp.array2d(dtype=vec6),
        M_root: wp.array2d(dtype=mat66), B_root: wp.array2d(dtype=vec6), zeta_root: wp.array2d(dtype=vec6),
        H_thorax: wp.array2d(dtype=vec6), Hf_thorax: wp.array2d(dtype=vec6), C_thorax: wp.array2d(dtype=vec4),
        time: wp.array(dtype=S),
        wing_energy: wp.array2d(dtype=vec4), prescribed: wp.array(dtype=vec6),
        etadot_o: wp.array(dtype=vec6), tether: wp.array(dtype=vec6),
        F_joint: wp.array2d(dtype=vec6), etadot_joint: wp.array2d(dtype=vec6), joint: wp.array2d(dtype=vec4),
        momentum: wp.array(dtype=vec6), impulse: wp.array(dtype=vec6), com: wp.array(dtype=vec4),
        joint_R: wp.array2d(dtype=mat33), joint_P: wp.array2d(dtype=vec3), kinetic: wp.array(dtype=S),
    ):
        """eta_dot_o (10), holding wrench, F_j (6)/(7)/(22) = M_j eta_dot_j + F_gyr,j - F_ext,j, joint torque A_j^T F_j,
        structural momentum and total impulse (structure + added-mass impulse of the air) about the world origin (world
        axes), centre of mass."""
        b = wp.tid()
        q = q_o[b]
        eta = eta_o[b]
        M0p, F0p = assemble_thorax(params, b, q, eta, M_plus[b, 0], M_plus[b, 1], F_plus[b, 0], F_plus[b, 1])
        ed = thorax_acceleration(M0p, F0p, mode)
        if mode == L.MODE_PRESCRIBED:
            ed = prescribed[b]
        etadot_o[b] = ed
        tether[b] = M0p * ed - F0p  # wrench the support exerts on the thorax (thorax frame); ~0 in free flight
        R = sp.quat_to_rot(q)
        p = p_o[b]
        Mo = thorax_inertia(params, b)
        Htot = sp.wrench_to_parent(R, p, Mo * eta)
        Hfluid = vec6()
        mt = params[L.THORAX_MASS, b]
        first = mt * p
        omega = params[L.OMEGA, b]
        rl = sp.harmonic_law(params, L.LAW_FLAP, b, omega, time[b])
        for w in range(2):
            R_oj, P_oj = fsw.joint_pose(params, b, w, rl[0])
            edj = sp.twist_to_child(R_oj, P_oj, ed) + zeta_root[b, w]
            Fj = M_root[b, w] * edj + B_root[b, w]
            etadot_joint[b, w] = edj
            joint_R[b, w] = R_oj
            joint_P[b, w] = P_oj
            F_joint[b, w] = Fj
            joint[b, w] = vec4(rl[0], rl[1], rl[2], Fj[5])  # r, r_dot, r_ddot, tau = A_j^T F_j
            Htot = Htot + sp.wrench_to_parent(R, p, H_thorax[b, w])
            Hfluid = Hfluid + sp.wrench_to_parent(R, p, Hf_thorax[b, w])
            cw = C_thorax[b, w]
            mt = mt + cw[0]
            first = first + cw[0] * (p + R * vec3(cw[1], cw[2], cw[3]))
        momentum[b] = Htot
        impulse[b] = Htot + Hfluid
        kinetic[b] = S(0.5) * wp.dot(eta, Mo * eta) + wing_energy[b, 0][0] + wing_energy[b, 1][0]
        c = first / mt
        com[b] = vec4(mt, c[0], c[1], c[2])

    @wp.kernel(module=MOD)
    def zero_impulse_twist(
        params: wp.array2d(dtype=S), M_plus: wp.array2d(dtype=mat66), H_thorax: wp.array2d(dtype=vec6),
        Hf_thorax: wp.array2d(dtype=vec6), eta_o: wp.array(dtype=vec6),
    ):
        """Thorax twist making the total impulse of body + fluid zero.  The impulse in the thorax frame is linear in
        eta_o: I(eta_o) = M0+ eta_o + sum_j (H_j + H_fluid,j)(eta_o = 0), where M0+ (11) holds the structural and the
        added mass (the same M_s + M_add whose products with the node twists give H_j + H_fluid,j), so solving
        M0+ eta_o = -sum_j (H_j + H_fluid,j)(0) with the sweep run at eta_o = 0 zeroes it exactly (in vacuum: the total
        momentum)."""
        b = wp.tid()
        M0p = thorax_inertia(params, b) + M_plus[b, 0] + M_plus[b, 1]
        eta_o[b] = -sp.spd_solve6(M0p, H_thorax[b, 0] + H_thorax[b, 1] + Hf_thorax[b, 0] + Hf_thorax[b, 1])

    return types.SimpleNamespace(rk4_stage=rk4_stage, rk4_finish=rk4_finish, observe=observe,
                                 zero_impulse_twist=zero_impulse_twist, thorax_inertia=thorax_inertia)
