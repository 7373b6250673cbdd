"""Device-side accumulation of scan metrics at the recorded steps (no host copy per record).

One thread per instance: adds w_k x_k for the period means (lift, horizontal force, aerodynamic and mechanical
power; w_k = the quadrature weight of record k) and keeps running maxima of |tau_j| and |Lambda_s|.
Diagnostics only (accumulates in place; not part of the differentiable step).
"""

import functools
import types

import warp as wp

from .spatial import kernel_module, spatial

N_ACC = 10  # sum w, lift, F_x, F_y, P_air_to_wing, P_mech, max |tau|, max |Lambda_s|, max |Lambda_n|, max |Lambda_a|


@functools.lru_cache(maxsize=None)
def metrics(S):
    sp = spatial(S)
    MOD = kernel_module(S)
    vec3, vec4, vec6, mat33 = sp.vec3, sp.vec4, sp.vec6, sp.mat33
    zero = S(0.0)

    @wp.func
    def max_keep_nonfinite(a: S, x: S) -> S:
        """max(a, x) that keeps a NaN or inf of either argument (wp.max drops NaN: a NaN design would report 0)."""
        if not wp.isfinite(a):
            return a
        if not wp.isfinite(x):
            return x
        return wp.max(a, x)

    @wp.kernel(module=MOD)
    def accumulate_metrics(
        n_nodes: int, weight: S,
        q_o: wp.array(dtype=vec4), joint_R: wp.array2d(dtype=mat33), joint: wp.array2d(dtype=vec4),
        aero_root: wp.array3d(dtype=vec6), add_root: wp.array2d(dtype=vec6), wing_energy: wp.array2d(dtype=vec4),
        power_root: wp.array2d(dtype=vec4), Lam: wp.array3d(dtype=vec6), acc: wp.array2d(dtype=S),
    ):
        """acc[b] += w (1, lift, F_x, F_y, P_aero, P_mech); acc[b, 6..9] = running max of |tau_j|, |Lambda_s, n, a|."""
        b = wp.tid()
        R_o = sp.quat_to_rot(q_o[b])
        F = vec3(zero, zero, zero)
        p_air = zero
        p_mech = zero
        tau = zero
        lam = zero
        lam_n = zero
        lam_a = zero
        for w in range(2):
            f_j = sp.lin(aero_root[b, w, 0]) + sp.lin(aero_root[b, w, 1]) + sp.lin(add_root[b, w])
            F = F + R_o * (joint_R[b, w] * f_j)
            we = wing_energy[b, w]
            pr = power_root[b, w]
            jt = joint[b, w]
            p_air = p_air + we[1] + we[2] + pr[0]
            p_mech = p_mech + jt[3] * jt[1] + pr[1] + pr[2]
            tau = max_keep_nonfinite(tau, wp.abs(jt[3]))
            for i in range(n_nodes):
                L6 = Lam[b, w, i]
                lam = max_keep_nonfinite(lam, wp.abs(L6[3]))
                lam_n = max_keep_nonfinite(lam_n, wp.abs(L6[4]))
                lam_a = max_keep_nonfinite(lam_a, wp.abs(L6[5]))
        acc[b, 0] = acc[b, 0] + weight
        acc[b, 1] = acc[b, 1] + weight * F[2]
        acc[b, 2] = acc[b, 2] + weight * F[0]
        acc[b, 3] = acc[b, 3] + weight * F[1]
        acc[b, 4] = acc[b, 4] + weight * p_air
        acc[b, 5] = acc[b, 5] + weight * p_mech
        acc[b, 6] = max_keep_nonfinite(acc[b, 6], tau)
        acc[b, 7] = max_keep_nonfinite(acc[b, 7], lam)
        acc[b, 8] = max_keep_nonfinite(acc[b, 8], lam_n)
        acc[b, 9] = max_keep_nonfinite(acc[b, 9], lam_a)

    return types.SimpleNamespace(accumulate_metrics=accumulate_metrics)
