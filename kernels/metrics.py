"""Device-side accumulation of scan metrics at the recorded steps (no host copy per record).

One thread per instance: adds w_k x_k for the period means (lift, horizontal force, aerodynamic and mechanical
power, pitching moment about the centre of mass; w_k = the quadrature weight of record k) and keeps running maxima
of |tau_j| and |Lambda_s|.
Diagnostics only (accumulates in place; not part of the differentiable step).
"""

import functools
import types

import warp as wp

from .data import device_types
from .spatial import kernel_module, spatial


@functools.lru_cache(maxsize=None)
def metrics(S):
    sp = spatial(S)
    MOD = kernel_module(S, "observe")
    vec3 = sp.vec3
    zero = S(0.0)
    one = S(1.0)
    D = device_types(S)
    Model, ThoraxState, SweepOutput, Observation, InternalWrench, MetricSums = (
        D.Model,
        D.ThoraxState,
        D.SweepOutput,
        D.Observation,
        D.InternalWrench,
        D.MetricSums,
    )

    max_keep_nonfinite = sp.max_keep_nonfinite

    @wp.func
    def add_wing_terms(
        R_o: sp.mat33, joint_R: sp.mat33, f_stat: sp.vec6, f_rot: sp.vec6, f_add: sp.vec6, p_stat: S, p_rot: S,
        p_add: S, tau: S, rate: S, p_strain: S, p_pitch: S, F: vec3, p_air: S, p_mech: S,
    ):  # fmt: skip
        """Adds one wing's terms of the period means at a record: its aerodynamic force in world axes (stationary +
        rotational + added mass, wrenches in frame j), the power the air gives it and its actuation power (flap joint
        torque x rate, strain field, root pitch).  The one definition, also of the differentiable sums
        (kernels/gradient_metrics.py)."""
        f_j = sp.lin(f_stat) + sp.lin(f_rot) + sp.lin(f_add)
        return F + R_o * (joint_R * f_j), p_air + p_stat + p_rot + p_add, p_mech + tau * rate + p_strain + p_pitch

    @wp.func
    def add_wing_moment(
        R_o: sp.mat33, p_o: vec3, joint_R: sp.mat33, joint_P: vec3, f_stat: sp.vec6, f_rot: sp.vec6, f_add: sp.vec6,
        M: vec3,
    ):  # fmt: skip
        """Adds one wing's aerodynamic moment about the world origin, world axes: its wrench (stationary + rotational
        + added mass) in frame j about the joint, moved to the thorax frame (Ad*_{g_j^-1}, eq 11) and to the world
        (Ad*_{g_o^-1})."""
        f_o = sp.wrench_to_parent(joint_R, joint_P, f_stat + f_rot + f_add)
        return M + sp.ang(sp.wrench_to_parent(R_o, p_o, f_o))

    @wp.func
    def pitching_moment(R_o: sp.mat33, M: vec3, F: vec3, com: vec3) -> S:
        """Nose-up aerodynamic pitching moment about the centre of mass: -(M_O - c x F) . y_b, y_b = R_o e_y the
        thorax's lateral axis (left) in world axes (x forward: a moment about -y_b raises the nose)."""
        return -wp.dot(R_o * vec3(zero, one, zero), M - wp.cross(com, F))

    @wp.kernel(module=MOD)
    def accumulate_metrics(
        # model
        model: Model,
        weight: S,
        # state in: the observed state, its sweep, observation and internal wrench
        state: ThoraxState,
        sweep: SweepOutput,
        obs: Observation,
        lam: InternalWrench,
        # output (accumulated in place: diagnostics, not part of the differentiable step)
        acc: MetricSums,
    ):
        """acc += w (1, lift, F_x, F_y, P_air_to_wings, P_mech, pitching moment); running maxima of |tau_j|,
        |Lambda_s, n, a|."""
        b = wp.tid()
        R_o = sp.quat_to_rot(state.q[b])
        F = vec3(zero, zero, zero)
        M = vec3(zero, zero, zero)
        p_air = zero
        p_mech = zero
        tau = zero
        lam_s = zero
        lam_n = zero
        lam_a = zero
        for w in range(2):
            F, p_air, p_mech = add_wing_terms(
                R_o, obs.joint_R[b, w], sweep.aero_stationary[b, w], sweep.aero_rotational[b, w],
                lam.added_mass_wrench[b, w], sweep.power_stationary[b, w], sweep.power_rotational[b, w],
                lam.power_added_mass[b, w], obs.joint_torque[b, w], obs.joint_rate[b, w], lam.power_strain[b, w],
                lam.power_pitch[b, w], F, p_air, p_mech,
            )  # fmt: skip
            M = add_wing_moment(
                R_o, state.p[b], obs.joint_R[b, w], obs.joint_P[b, w], sweep.aero_stationary[b, w],
                sweep.aero_rotational[b, w], lam.added_mass_wrench[b, w], M,
            )  # fmt: skip
            tau = max_keep_nonfinite(tau, wp.abs(obs.joint_torque[b, w]))
            pk = lam.peak[b, w]  # the wing's maxima over the span (the Lambda sweeps)
            lam_s = max_keep_nonfinite(lam_s, pk[0])
            lam_n = max_keep_nonfinite(lam_n, pk[1])
            lam_a = max_keep_nonfinite(lam_a, pk[2])
        acc.weight[b] = acc.weight[b] + weight
        acc.lift[b] = acc.lift[b] + weight * F[2]
        acc.force_x[b] = acc.force_x[b] + weight * F[0]
        acc.force_y[b] = acc.force_y[b] + weight * F[1]
        acc.power_air_to_wings[b] = acc.power_air_to_wings[b] + weight * p_air
        acc.power_mechanical[b] = acc.power_mechanical[b] + weight * p_mech
        acc.pitching_moment[b] = acc.pitching_moment[b] + weight * pitching_moment(R_o, M, F, obs.com[b])
        acc.peak_flapping_torque[b] = max_keep_nonfinite(acc.peak_flapping_torque[b], tau)
        acc.peak_torsion_torque[b] = max_keep_nonfinite(acc.peak_torsion_torque[b], lam_s)
        acc.peak_bending_n_torque[b] = max_keep_nonfinite(acc.peak_bending_n_torque[b], lam_n)
        acc.peak_bending_a_torque[b] = max_keep_nonfinite(acc.peak_bending_a_torque[b], lam_a)

    return types.SimpleNamespace(
        accumulate_metrics=accumulate_metrics,
        add_wing_terms=add_wing_terms,
        add_wing_moment=add_wing_moment,
        pitching_moment=pitching_moment,
    )
