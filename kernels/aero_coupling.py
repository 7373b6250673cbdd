"""Device side of the coupling of the vortex lattice (kernels/uvlm.py) to the wing sweeps (host side and the design:
warpmoth/core/aero_coupling.py).

- :func:`lattice_surface`: the lattice vertices and their velocities in the world frame from an observation sweep
  (node frames, points and body twists in the joint frame j, kernels/forward_sweep.py), the joint poses ^o g_j (eq 1)
  and the thorax pose: node frame in the world R_w = R_o R_oj R_i, p_w = p_o + R_o (P_oj + R_oj p_i) (eq 17,
  warpmoth/core/frames.py node_world); vertex j of section i is the membrane point viz/usd.py draws,
  X_ij = p_w + R_w r_j with r_j = (0, 0, side c_i j / M) (the chord along side * a, side = -1 right wing, +1 left),
  and its velocity Xdot_ij = R_w (V_i + Omega_i x r_j) (rigid section, eq 2; eta_i = (V_i, Omega_i) is the node's
  body twist relative to the inertial frame, thorax motion included).
- :func:`section_wrench_density`: the lattice's section loads (force f_i and moment m_i about p_w, world axes; each
  panel's load split half and half between its two sections) as the wrench density per unit span that the sweeps add
  to F-bar (kernels/forward_sweep.py, eqs 25-26 with the trapezoid weights w_i = dX, dX/2 at both ends):
  F-bar_i = (R_w^T f_i, R_w^T m_i) / w_i, in node axes, about the node origin P_i.  sum_i w_i F-bar_i transported
  to any point is then the lattice's total wrench.  An instance whose lattice solve failed (kernels/uvlm.py
  FLAG_SINGULAR) gets a non-finite wrench, so the step flags and freezes it (thorax_dynamics.step_ok).
- The added-mass split (passive wings, ``split`` = 1; why: warpmoth/core/aero_coupling.py): the flat-plate
  counterpart of the lattice's added-mass reaction at t_n is subtracted from F-bar_i,
      F_cp,i = F_v,i - M_add,i D(eta_i)_n,   D(x)_n = c0 x_n + c1 x_n-1 + c2 x_n-2,
  the quasi-steady added-mass force F_add = F_v - M_add eta_dot (kernels/aerodynamics.py; M_add,i and the velocity
  part F_v,i = ad*_{eta_r}(M_add eta_r) - M_add (Omega x w, 0) are the observation sweep's node_Ma, node_Fav at t_n)
  with the node acceleration eta_dot replaced by the backward difference of the node twists eta (node axes) at the
  step starts, with the lattice's own dGamma/dt weights (c0, c1, c2) (warpmoth/core/uvlm.py dgamma_dt_weights: the
  same time levels and the same BDF2); eta_n is written to the history for the next steps.
"""

import functools
import types

import warp as wp

from .data import device_types
from .forward_sweep import forward_sweep
from .spatial import spatial


@functools.lru_cache(maxsize=None)
def aero_coupling(S):
    """The coupling kernels of scalar type S (adjoints off; the gradient re-registers lattice_surface and
    section_wrench_density in its differentiable module, kernels/uvlm_grad.py)."""
    sp = spatial(S)
    fsw = forward_sweep(S)
    D = device_types(S)
    Model, ThoraxState, SweepOutput, Observation = D.Model, D.ThoraxState, D.SweepOutput, D.Observation
    vec3, vec6, mat33, mat66 = sp.vec3, sp.vec6, sp.mat33, sp.mat66
    MOD = wp.get_module(f"warpmoth_aero_coupling_{S.__name__}")
    MOD.options["enable_backward"] = False
    zero = S(0.0)
    one = S(1.0)

    @wp.kernel(module=MOD)
    def lattice_surface(
        model: Model,
        state: ThoraxState,
        sweep: SweepOutput,
        obs: Observation,
        M: int,
        X: wp.array2d(dtype=vec3),
        Xdot: wp.array2d(dtype=vec3),
        node_point: wp.array2d(dtype=vec3),
        node_frame: wp.array3d(dtype=mat33),
    ):
        """Vertex g = (w N + i)(M + 1) + j of instance b and its velocity (module docstring); the node's world point
        and frame at j = 0."""
        b, g = wp.tid()
        N = model.nodes
        j = g % (M + 1)
        s = g // (M + 1)
        i = s % N
        w = s // N
        R_o = sp.quat_to_rot(state.q[b])
        R_oj = obs.joint_R[b, w]
        R_w = R_o * R_oj * sweep.node_R[b, w, i]
        p_w = state.p[b] + R_o * (obs.joint_P[b, w] + R_oj * sweep.node_p[b, w, i])
        span = model.span[b]
        x = S(float(i)) * span / S(N - 1)
        c = fsw.chord(model.chord_shape, model.chord_max[b], span, x)
        side = -one
        if w == 1:
            side = one
        r = vec3(zero, zero, side * c * S(float(j)) / S(float(M)))
        eta = sweep.node_eta[b, w, i]
        X[b, g] = p_w + R_w * r
        Xdot[b, g] = R_w * (sp.lin(eta) + wp.cross(sp.ang(eta), r))
        if j == 0:
            node_point[b, s] = p_w
            node_frame[b, w, i] = R_w

    @wp.kernel(module=MOD)
    def section_wrench_density(
        model: Model,
        sec_force: wp.array2d(dtype=vec3),
        sec_moment: wp.array2d(dtype=vec3),
        node_frame: wp.array3d(dtype=mat33),
        flags: wp.array(dtype=int),
        not_a_number: S,
        split: int,
        node_Ma: wp.array3d(dtype=mat66),
        node_Fav: wp.array3d(dtype=vec6),
        node_eta: wp.array3d(dtype=vec6),
        eta_1: wp.array3d(dtype=vec6),
        eta_2: wp.array3d(dtype=vec6),
        c0: S,
        c1: S,
        c2: S,
        out: wp.array3d(dtype=vec6),
        eta_0: wp.array3d(dtype=vec6),
    ):
        """out[b, w, i] = (R_w^T f, R_w^T m) / w_i (module docstring), minus the flat-plate counterpart F_cp when
        ``split`` (eta_0: this step's node twist, written; eta_1, eta_2: those of the two steps before); non-finite
        for a flagged instance."""
        b, w, i = wp.tid()
        N = model.nodes
        dX = model.span[b] / S(N - 1)
        wt = dX
        if i == 0 or i == N - 1:
            wt = S(0.5) * dX
        Rt = wp.transpose(node_frame[b, w, i])
        F = sp.join(Rt * sec_force[b, w * N + i] / wt, Rt * sec_moment[b, w * N + i] / wt)
        if split != 0:
            eta = node_eta[b, w, i]
            acc = c0 * eta + c1 * eta_1[b, w, i] + c2 * eta_2[b, w, i]
            F = F - (node_Fav[b, w, i] - node_Ma[b, w, i] * acc)
            eta_0[b, w, i] = eta
        if flags[b] != 0:
            F = sp.join(vec3(not_a_number, not_a_number, not_a_number), sp.ang(F))
        out[b, w, i] = F

    return types.SimpleNamespace(lattice_surface=lattice_surface, section_wrench_density=section_wrench_density,
                                 module=MOD)  # fmt: skip
