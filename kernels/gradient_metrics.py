"""Differentiable accumulation of the period-mean sums (warpmoth/gradients.py).

The same terms as kernels/metrics.py ``accumulate_metrics`` (one definition: ``add_wing_terms``), added with
``wp.atomic_add`` so that the sums can be taped: an in-place ``a[b] = a[b] + x`` under wp.Tape doubles the adjoint
(the load and the store of the same element both see it), an atomic add leaves the seed adj(a) untouched and gives
adj(x) = adj(a).  No running maxima (the peak metrics are not differentiated).
"""

import functools
import types

import warp as wp

from .data import device_types
from .metrics import metrics
from .spatial import kernel_module, spatial

SUM_FIELDS = ("lift", "force_x", "force_y", "power_air_to_wings", "power_mechanical", "pitching_moment")


@functools.lru_cache(maxsize=None)
def gradient_sums_type(S):
    """The struct of the differentiable sums (one [B] array each, names as in kernels/data.py MetricSums)."""
    fields = {name: wp.array(dtype=S, ndim=1) for name in SUM_FIELDS}
    cls = type(f"GradientSums_{S.__name__}", (), {"__annotations__": fields, "__module__": __name__})
    cls.__qualname__ = cls.__name__
    return wp.struct(cls)


@functools.lru_cache(maxsize=None)
def gradient_metrics(S):
    sp = spatial(S)
    MOD = kernel_module(S, "observe", True)
    met = metrics(S)
    D = device_types(S)
    Sums = gradient_sums_type(S)
    ThoraxState, SweepOutput, Observation, InternalWrench = (
        D.ThoraxState,
        D.SweepOutput,
        D.Observation,
        D.InternalWrench,
    )
    vec3 = sp.vec3
    zero = S(0.0)

    @wp.kernel(module=MOD)
    def accumulate_sums(
        weight: S,
        # state in: the observed state, its sweep, observation and internal wrench
        state: ThoraxState,
        sweep: SweepOutput,
        obs: Observation,
        lam: InternalWrench,
        # output (atomic adds)
        acc: Sums,
    ):
        """acc += w (lift, F_x, F_y, P_air_to_wings, P_mech, pitching moment) at one record."""
        b = wp.tid()
        R_o = sp.quat_to_rot(state.q[b])
        F = vec3(zero, zero, zero)
        M = vec3(zero, zero, zero)
        p_air = zero
        p_mech = zero
        for w in range(2):
            F, p_air, p_mech = met.add_wing_terms(
                R_o, obs.joint_R[b, w], sweep.aero_stationary[b, w], sweep.aero_rotational[b, w],
                lam.added_mass_wrench[b, w], sweep.power_stationary[b, w], sweep.power_rotational[b, w],
                lam.power_added_mass[b, w], obs.joint_torque[b, w], obs.joint_rate[b, w], lam.power_strain[b, w],
                lam.power_pitch[b, w], F, p_air, p_mech,
            )  # fmt: skip
            M = met.add_wing_moment(
                R_o, state.p[b], obs.joint_R[b, w], obs.joint_P[b, w], sweep.aero_stationary[b, w],
                sweep.aero_rotational[b, w], lam.added_mass_wrench[b, w], M,
            )  # fmt: skip
        wp.atomic_add(acc.lift, b, weight * F[2])
        wp.atomic_add(acc.force_x, b, weight * F[0])
        wp.atomic_add(acc.force_y, b, weight * F[1])
        wp.atomic_add(acc.power_air_to_wings, b, weight * p_air)
        wp.atomic_add(acc.power_mechanical, b, weight * p_mech)
        wp.atomic_add(acc.pitching_moment, b, weight * met.pitching_moment(R_o, M, F, obs.com[b]))

    return types.SimpleNamespace(accumulate_sums=accumulate_sums, Sums=Sums)
