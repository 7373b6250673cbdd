"""Passive wings under the vortex lattice (aerodynamics.model = "uvlm"; the added-mass split of
warpmoth/core/aero_coupling.py): the explicit coupling diverges where the split is stable; the split converges in dt
at first order (the order of the held wrench and of the lattice itself) and its coupled load converges to the
lattice's; at rho = 0 it is the quasi-steady run; with the lattice replaced by its flat-plate counterpart (computed
here in NumPy from Lamb's Kirchhoff equations) it gives back the quasi-steady added mass."""

import numpy as np
import pytest

import warpmoth
from warpmoth.core.aero_coupling import memory_bytes
from warpmoth.core.errors import SceneError

# hawkmoth-passive held on the balance, small: N = 8, M = 2, two torsion and two bending modes (the RK4 step check
# asks 87 steps a period with the flat-plate added mass in the modal mass)
SMALL = {"thorax.mode": "tethered", "numerics.nodes": 8, "aerodynamics.uvlm.chordwise_panels": 2,
         "aerodynamics.model": "uvlm", "elasticity.torsion.modes": 2, "elasticity.bending_z.modes": 2}  # fmt: skip


def _sim(overrides=None, explicit=False):
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth-passive", {**SMALL, **(overrides or {})}))
    if explicit:  # the coupling before the split (issue 22): no flat-plate added mass, nothing subtracted
        sim.aero.split = False
        sim.model_data.aero_terms = 0
    return sim


def _qs(overrides):
    """The same wing under the quasi-steady aerodynamics."""
    sc = warpmoth.load_scene("hawkmoth-passive", {**SMALL, "aerodynamics.model": "quasi_steady", **overrides})
    return warpmoth.Simulator(sc)


def _record_lattice_force(sim):
    """Wrap the coupling's solve: the lattice's total force (world axes) at every solve, in order."""
    out, solve = [], sim.aero.solve

    def solve_and_record(state):
        solve(state)
        out.append(sim.aero.loads.total_force.numpy()[0].astype(np.float64))

    sim.aero.solve = solve_and_record
    return out


def test_split_is_stable_where_the_explicit_coupling_diverges():
    """At twice the air density the explicit coupling diverges within a few tens of steps (the model problem of
    warpmoth/core/aero_coupling.py: the lattice's added mass above half the structural one, at any dt), the split
    stays bounded with RK4 and ROS2: its modal amplitude within twice the vacuum run's (the air changes the hawkmoth's
    passive twist by < 10 % and its bending by ~50 % at rho = 1.2, docs/passive.md)."""
    ov = {"environment.air_density": 2.4, "numerics.steps_per_period": 200}
    vac = _qs({**ov, "environment.air_density": 0.0}).run(periods=1)
    bound = 2.0 * np.abs(vac.wing_modes).max()
    explicit = _sim(ov, explicit=True).run(periods=1)
    assert 0 < explicit.status[0] < 100, explicit.status  # flagged and frozen early
    for extra in ({}, {"numerics.integrator": "ros2", "numerics.steps_per_period": 100}):
        r = _sim({**ov, **extra}).run(periods=1)
        assert r.status[0] == 0, extra
        assert np.all(np.isfinite(r.wing_modes)) and np.abs(r.wing_modes).max() < bound, extra


@pytest.fixture(scope="module")
def dt_sweep():
    """Two periods at 200, 400, 800 steps a period (RK4), with the lattice's force at every solve."""
    runs = {}
    for spp in (200, 400, 800):
        sim = _sim({"numerics.steps_per_period": spp})
        lat = _record_lattice_force(sim)
        r = sim.run(periods=2)
        runs[spp] = (r, np.array(lat))
    return runs


def _ratios(values):
    d = [np.abs(a - b).max() for a, b in zip(values, values[1:])]
    return d, [d[0] / d[1]]


def test_converges_in_dt_at_first_order(dt_sweep):
    """Mean lift of the second period and the modal coordinates at t = k T/8 over both periods: the differences
    between 200, 400 and 800 steps a period shrink by the factor 2 of first order (asserted 1.8-2.8, orders
    0.85-1.5): the wrench is held over each step (a first-order splitting) and the lattice itself converges at
    first order in dt (one wake row per step: imposed wings tethered, where the coupling adds no error, 4.4e-4,
    2.0e-4, 0.95e-4 N per halving, warpmoth/core/aero_coupling.py); RK4's fourth order is the structure's alone."""
    spps = sorted(dt_sweep)
    for r, _ in dt_sweep.values():
        assert r.status[0] == 0
    lift = [dt_sweep[s][0].period_mean(dt_sweep[s][0].lift)[0] for s in spps]
    q = [dt_sweep[s][0].wing_modes[:: s // 8, 0] for s in spps]  # t = k T / 8, k = 0..16
    assert all(x.shape == q[0].shape for x in q)
    for name, vals in (("mean lift", lift), ("modal coordinates", q)):
        d, (ratio,) = _ratios(vals)
        assert 1.8 <= ratio <= 2.8, (name, d, ratio)


def test_coupled_load_converges_to_the_lattice_load(dt_sweep):
    """Nothing counted twice: the load an observation reports at t_n (stationary slot F_lat - F_cp plus the
    flat-plate added mass at the solved acceleration) minus the lattice's own force at t_n is the split's bracket
    M_add (D(eta) - eta_dot), which vanishes at first order in dt after the start (RMS over t >= T/4 shrinks by
    >= 1.8 per halving) and is small against the flat-plate added-mass force itself (what counting it twice or
    dropping it would leave): < 10 % of its RMS at 800 steps a period."""
    rms = []
    for spp in sorted(dt_sweep):
        r, lat = dt_sweep[spp]
        obs = r.aero_force[:, 0].sum(axis=(1, 2))  # both wings, all slots, world axes
        assert lat.shape == obs.shape  # one solve per record: the observation at t_n shares the step's solve
        late = slice(spp // 4, None)
        err = np.sqrt(np.mean(np.sum((obs - lat)[late] ** 2, axis=1)))
        f_add = np.sqrt(np.mean(np.sum(r.aero_force[late, 0, :, 2].sum(axis=1) ** 2, axis=1)))
        rms.append((err, f_add))
    for (e0, _), (e1, _) in zip(rms, rms[1:]):
        assert e0 / e1 >= 1.8, rms
    assert rms[-1][0] < 0.1 * rms[-1][1], rms


def test_rho_zero_equals_the_quasi_steady_run():
    """At rho = 0 the lattice's loads, the flat-plate added mass and its counterpart are all exactly zero: passive
    wings under "uvlm" give the quasi-steady run at rho = 0, array for array."""
    ov = {"environment.air_density": 0.0, "numerics.steps_per_period": 200}
    u = _sim(ov).run(periods=1)
    q = _qs(ov).run(periods=1)
    for k in ("tether_wrench", "joint_torque", "wing_modes", "aero_force", "aero_power", "elastic_energy",
              "kinetic_energy", "joint_power"):  # fmt: skip
        np.testing.assert_array_equal(getattr(u, k), getattr(q, k), err_msg=k)
    assert not np.any(u.aero_force) and np.any(u.wing_modes)


def _weight_lattice(sim):
    """Replace the lattice's section loads by the wing's own weight per section (world axes; moment about the node
    origin): leading edge mu = f m / l, membrane sigma = (1 - f) m / A, whose chord has the first moment
    sigma c^2 / 2 along side a (node axes (s, n, a))."""
    m = sim.model
    N, span, cmax = m.nodes, m.arrays["span"][0], m.arrays["chord_max"][0]
    mw, f, area = m.arrays["wing_mass"][0], m.arrays["leading_edge_mass_fraction"][0], m.arrays["membrane_area"][0]
    g = m.arrays["gravity"][0]
    x = np.arange(N) * span / (N - 1)
    c = cmax * np.sqrt(np.maximum(1.0 - (2.0 * x / span - 1.0) ** 2, 0.0))
    mu, sigma = f * mw / span, (1.0 - f) * mw / area
    weights = np.full(N, span / (N - 1))
    weights[[0, -1]] *= 0.5
    step = sim.aero.lattice.step

    def weight_step(*args, **kwargs):
        loads = step(*args, **kwargs)
        R = sim.aero.node_frame.numpy()[0].astype(np.float64)  # [2, N, 3, 3] node axes in the world
        force = np.zeros((2, N, 3))
        moment = np.zeros((2, N, 3))
        for w, side in ((0, -1.0), (1, 1.0)):
            for i in range(N):
                first = np.array([0.0, 0.0, side * sigma * c[i] ** 2 / 2.0])
                force[w, i] = weights[i] * (mu + sigma * c[i]) * g
                moment[w, i] = weights[i] * R[w, i] @ np.cross(first, R[w, i].T @ g)
        loads.section_force.assign(force.reshape(1, 2 * N, 3))
        loads.section_moment.assign(moment.reshape(1, 2 * N, 3))
        return loads

    sim.aero.lattice.step = weight_step
    return g


def test_the_held_wrench_loads_the_modal_dynamics():
    """The lattice's section wrench is a distributed load on the passive wing's modes (kernels/generalized_dynamics.py
    takes Model.section_wrench as kernels/forward_sweep.py does): at rho = 0, a "lattice" whose section loads are the
    wing's own weight (:func:`_weight_lattice`) gives the vacuum run with gravity doubled, up to the hold (the weight
    held in node axes over each step while the wing rotates: first order, the difference halves per halved step) and
    far closer than the run with gravity once (< 2 % of the weight's effect at 400 steps a period)."""
    diffs = []
    for spp in (200, 400):
        ov = {"environment.air_density": 0.0, "numerics.steps_per_period": spp}
        sim = _sim(ov)
        g = _weight_lattice(sim)
        u = sim.run(periods=0.5)
        once = _qs(ov).run(periods=0.5)
        twice = _qs({**ov, "environment.gravity": list(2.0 * g)}).run(periods=0.5)
        effect = np.abs(twice.wing_modes - once.wing_modes).max()
        diffs.append(np.abs(u.wing_modes - twice.wing_modes)[:: spp // 8].max())
        assert effect > 1e-3 * np.abs(once.wing_modes).max()  # gravity shows in the modes
    assert diffs[0] / diffs[1] >= 1.8 and diffs[1] < 0.02 * effect, (diffs, effect)


def _flat_plate_counterpart(sim, history, wind):
    """F_cp = F_v - M_add D(eta) per node (node axes, per unit span) in NumPy, independently of the kernels: the 2-D
    flat-plate added mass per unit span (Newman, Marine Hydrodynamics, sec. 4.13: m22 = rho pi c^2 / 4 for the
    normal velocity of the mid-chord, m66 = rho pi c^4 / 128 for the pitch rate about it), transported to the leading
    edge; Kirchhoff's equations for the force of the fluid on the body (Lamb, Hydrodynamics, sec. 124) in body axes,
    P = M_add eta_r, eta_r = (v - R^T w, Omega): F = -(dP_f/dt + Omega x P_f), M = -(dP_m/dt + Omega x P_m +
    v_r x P_f), dP/dt = M_add (eta_dot + (Omega x R^T w, 0)); eta_dot by BDF2 (3 x_n - 4 x_n-1 + x_n-2) / (2 dt),
    Euler at the second solve, none at the first."""
    m = sim.model
    rho, cmax, span = m.arrays["air_density"][0], m.arrays["chord_max"][0], m.arrays["span"][0]
    N, dt = m.nodes, sim.aero.dt
    x = np.arange(N) * span / (N - 1)
    c = cmax * np.sqrt(np.maximum(1.0 - (2.0 * x / span - 1.0) ** 2, 0.0))  # the elliptic chord
    eta, R = history[-1]
    if len(history) == 1:
        acc = np.zeros_like(eta)
    elif len(history) == 2:
        acc = (eta - history[-2][0]) / dt
    else:
        acc = (3.0 * eta - 4.0 * history[-2][0] + history[-3][0]) / (2.0 * dt)
    F = np.zeros((2, N, 6))
    for w, side in ((0, -1.0), (1, 1.0)):
        for i in range(N):
            b = np.array([0.0, 1.0, 0.0, -side * c[i] / 2.0, 0.0, 0.0])  # b.eta: normal velocity of the mid-chord
            e = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
            Ma = rho * np.pi * c[i] ** 2 / 4.0 * np.outer(b, b) + rho * np.pi * c[i] ** 4 / 128.0 * np.outer(e, e)
            wl = R[w, i].T @ wind
            v, om = eta[w, i, :3], eta[w, i, 3:]
            er = np.concatenate([v - wl, om])
            P = Ma @ er
            dP = Ma @ (acc[w, i] + np.concatenate([np.cross(om, wl), np.zeros(3)]))
            F[w, i, :3] = -(dP[:3] + np.cross(om, P[:3]))
            F[w, i, 3:] = -(dP[3:] + np.cross(om, P[3:]) + np.cross(er[:3], P[:3]))
    return F


def test_flat_plate_lattice_gives_back_the_quasi_steady_added_mass():
    """Replace the lattice's section loads by the flat-plate counterpart itself (NumPy, :func:`_flat_plate_counterpart`,
    in a wind so that the relative-velocity terms count): the held difference is then zero and the run is the
    quasi-steady run with the added-mass term alone (stationary and rotational off), to round-off.  A counterpart in
    the kernel other than the independent one (a sign, a velocity term, the BDF2 weights, the history's order) leaves
    a wrench and the runs part."""
    wind = np.array([-1.0, 0.0, 0.5])
    ov = {"environment.wind": wind.tolist(), "numerics.steps_per_period": 200}
    sim = _sim(ov)
    N = sim.model.nodes
    weights = np.full(N, sim.model.arrays["span"][0] / (N - 1))
    weights[[0, -1]] *= 0.5
    history = []
    step = sim.aero.lattice.step

    def flat_plate_step(*args, **kwargs):
        loads = step(*args, **kwargs)
        a = sim.aero
        if a.solves == 0:
            history.clear()  # a run restarts the lattice from rest
        eta = a.sweep.node_eta.numpy()[0].astype(np.float64)
        R = a.node_frame.numpy()[0].astype(np.float64)
        history.append((eta, R))
        F = _flat_plate_counterpart(sim, history, wind)  # node axes, per unit span, about the node origin
        f = np.einsum("wiab,wib->wia", R, F[..., :3]) * weights[None, :, None]  # world axes, per section
        mom = np.einsum("wiab,wib->wia", R, F[..., 3:]) * weights[None, :, None]
        loads.section_force.assign(f.reshape(1, 2 * N, 3))
        loads.section_moment.assign(mom.reshape(1, 2 * N, 3))
        return loads

    sim.aero.lattice.step = flat_plate_step
    u = sim.run(periods=0.5)
    q = _qs({**ov, "aerodynamics.stationary": False, "aerodynamics.rotational": False}).run(periods=0.5)
    assert np.abs(q.aero_force[:, 0, :, 2]).max() > 1e-3  # the added-mass force is there (N)
    for k in ("tether_wrench", "wing_modes"):
        a, b = getattr(u, k), getattr(q, k)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max(), err_msg=k)
    # the observation's total aerodynamic force is the quasi-steady added-mass force
    np.testing.assert_allclose(u.aero_force.sum(axis=3), q.aero_force.sum(axis=3), rtol=0,
                               atol=1e-9 * np.abs(q.aero_force).max())  # fmt: skip


def test_uvlm_passive_refuses_a_too_coarse_rk4_step_before_solving():
    """An RK4 step too coarse for the passive modes is refused by the step check (as under the quasi-steady model:
    the same modal mass, M_add included) before the lattice solves once, naming numerics.steps_per_period and ros2;
    the split is on for passive wings only, and the memory estimate made before allocating counts its buffers."""
    coarse = _sim({"numerics.steps_per_period": 40})
    with pytest.raises(SceneError, match="numerics.steps_per_period.*ros2"):
        coarse.run(periods=0.1)
    assert coarse.aero.solves == 0
    qs = _qs({"numerics.steps_per_period": 40})
    np.testing.assert_array_equal(coarse.min_steps_per_period(), qs.min_steps_per_period())
    sim = _sim({"numerics.steps_per_period": 200})
    assert sim.aero.split and sim.model.added_mass_split
    # the estimate the resource check uses counts the split's history (3 steps x 2 wings x N nodes x 6 scalars)
    assert memory_bytes(sim.scene, 1) == sim.aero.memory_bytes()
    imposed_scene = warpmoth.load_scene("hawkmoth", {**SMALL, "numerics.steps_per_period": 200})
    assert memory_bytes(sim.scene, 1) - memory_bytes(imposed_scene, 1) == 3 * 2 * sim.model.nodes * 6 * 8
    imposed = warpmoth.Simulator(imposed_scene)
    assert not imposed.aero.split and imposed.model.aero_terms == 0
