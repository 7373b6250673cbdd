"""Passive elastic wings (kernels/generalized_dynamics.py): each check against an independent reference.

- statics: clamped uniform leading edge under its own weight, q l^4 / (8 EI) for a small load and the planar elastica
  (scipy solve_bvp) for a large one; the root bending moment q l^2 / 2 from the backward sweep;
- dynamics: the clamped-free beam's first two bending frequencies (1.875, 4.694)^2 sqrt(EI / (mu l^4)) / 2 pi and the
  shaft's torsion frequencies (2n - 1) pi / (2 l) sqrt(GJ / I_p), from the linearised modal accelerations, and their
  convergence with the number of modes; the period of a free vibration in time;
- conservation: energy (kinetic + elastic + gravity, minus the flapping joints' work) and momentum of a free moth in
  vacuum, to the integrator's order;
- stiff limit: passive torsion with GJ -> infinity toward the imposed law reproduces the imposed-strain model.
"""

import numpy as np
import pytest

import warpmoth
from warpmoth.core.errors import SceneError

L_SPAN = 0.05
M_WING = 1.0e-3


def beam_scene(**over):
    """A uniform leading edge without membrane (mass fraction 1), clamped (tethered thorax, no flapping), in vacuum."""
    base = {
        "thorax.mode": "tethered",
        "environment.air_density": 0.0,
        "kinematics.flap.amplitude_deg": 0.0,
        "kinematics.flap.frequency": 1.0,
        "kinematics.torsion.profile": "none",
        "wing.span": L_SPAN,
        "wing.mass": M_WING,
        "wing.leading_edge.mass_fraction": 1.0,
        "wing.leading_edge.radius": 1.0e-5,
        "wing.chord.shape": "uniform",
        "numerics.nodes": 64,
    }
    base.update(over)
    return warpmoth.load_scene("hawkmoth", base)


def static_tip(scene, steps=80):
    """Tip position relative to the root (world) at the static equilibrium, reached by ROS2 steps much longer than
    the beam's periods (L-stable: the transient is damped out in a few steps)."""
    sim = warpmoth.Simulator(scene.with_overrides({"numerics.integrator": "ros2", "numerics.steps_per_period": 10}))
    st = sim.initial_state()
    sim.advance(st, steps, use_graph=False)
    p = sim.node_kinematics(st)["p"][0, 0]
    obs = sim.observe(st, internal_wrench=True)
    return p[-1] - p[0], obs, sim, st


def test_static_cantilever_small_load_is_beam_theory():
    """q l^4 / (8 EI) (Euler-Bernoulli, small load: deflection 3e-3 l) with second-order convergence in the nodes;
    the curvature q (l - X)^2 / (2 EI) is quadratic, so 3 Legendre modes hold it exactly."""
    EI, g = 1.0e-3, 9.81
    q = M_WING / L_SPAN * g
    exact = q * L_SPAN**4 / (8 * EI)
    errs = []
    for n in (16, 32, 64):
        sc = beam_scene(
            **{
                "numerics.nodes": n,
                "elasticity.bending_y.model": "passive",
                "elasticity.bending_y.modes": 3,
                "elasticity.bending_y.stiffness": EI,
            }
        )
        d, obs, _, _ = static_tip(sc)
        assert abs(d[0]) < 1e-12 and d[2] < 0  # sags along -z (gravity), in the plane of the load
        errs.append(abs(-d[2] / exact - 1.0))
    assert errs[-1] < 2e-4, errs
    assert errs[0] / errs[1] > 3.5 and errs[1] / errs[2] > 3.5, errs  # O(1/N^2): lumped masses, Strang segments
    # root bending moment from the backward sweep (eq 20): the weight q l at lever l/2, about n (-x) axis of frame j
    lam0 = obs.internal_wrench[0, 0, 0]
    assert abs(np.hypot(lam0[3], lam0[4]) - q * L_SPAN**2 / 2) < 2e-3 * q * L_SPAN**2 / 2
    assert abs(np.linalg.norm(lam0[:3]) - q * L_SPAN) < 1e-9 * q * L_SPAN  # shear = the weight of the wing


def elastica_tip(load: float) -> float:
    """Tip deflection / l of the planar elastica of a clamped uniform rod under its own weight, load = q l^3 / EI:
    theta'' = -load (1 - s) cos theta, theta(0) = 0, theta'(1) = 0 (s = X / l), deflection = int sin theta ds."""
    from scipy.integrate import solve_bvp

    s = np.linspace(0.0, 1.0, 201)

    def f(x, y):
        return np.vstack([y[1], -load * (1.0 - x) * np.cos(y[0]), np.sin(y[0])])

    def bc(ya, yb):
        return np.array([ya[0], yb[1], ya[2]])

    y0 = np.vstack([0.3 * s, 0.3 * (1 - s), 0.1 * s**2])
    sol = solve_bvp(f, bc, s, y0, tol=1e-10, max_nodes=100000)
    assert sol.success
    return float(sol.sol(1.0)[2])


def test_static_cantilever_large_load_is_the_elastica():
    """q l^3 / EI = 3: the tip drops by 0.30 l (linear theory would say 0.375 l); 6 modes, 64 nodes."""
    g = 9.81
    q = M_WING / L_SPAN * g
    EI = q * L_SPAN**3 / 3.0
    ref = elastica_tip(3.0)
    assert 0.25 < ref < 0.36  # well beyond the linear 3/8
    sc = beam_scene(
        **{
            "elasticity.bending_y.model": "passive",
            "elasticity.bending_y.modes": 6,
            "elasticity.bending_y.stiffness": EI,
        }
    )
    d, _, _, _ = static_tip(sc, steps=150)
    assert abs(-d[2] / L_SPAN - ref) < 2e-3 * ref, (-d[2] / L_SPAN, ref)


def linearised_frequencies(scene, eps=1e-6, vectors=False):
    """Natural frequencies (Hz) of the clamped wing about its rest state: eigenvalues of -d q_ddot / d q from central
    differences of the coupled modal solve, one instance per perturbed mode (wing 0)."""
    probe = warpmoth.Simulator(scene)
    nq = probe.model.n_modes
    sim = warpmoth.Simulator(scene, batch=2 * nq)
    st = sim.initial_state()
    q = st.wing_q.numpy()
    for k in range(nq):
        q[2 * k, 0, k] += eps
        q[2 * k + 1, 0, k] -= eps
    st.wing_q.assign(q)
    a = sim.modal_acceleration(st)[:, 0, :]
    A = np.stack([(a[2 * k] - a[2 * k + 1]) / (2 * eps) for k in range(nq)], axis=1)
    w2, V = np.linalg.eig(-A)
    order = np.argsort(w2.real)
    f = np.sqrt(w2.real[order]) / (2 * np.pi)
    return (f, V.real[:, order]) if vectors else f


def test_bending_frequencies_are_euler_bernoulli_and_converge_with_modes():
    EI = 1.0e-4
    mu = M_WING / L_SPAN
    exact = np.array([1.875104069, 4.694091133]) ** 2 * np.sqrt(EI / (mu * L_SPAN**4)) / (2 * np.pi)
    errs = {}
    for m in (3, 6):
        sc = beam_scene(
            **{
                "environment.gravity": [0.0, 0.0, 0.0],
                "numerics.nodes": 128,
                "elasticity.bending_y.model": "passive",
                "elasticity.bending_y.modes": m,
                "elasticity.bending_y.stiffness": EI,
            }
        )
        f = linearised_frequencies(sc)
        errs[m] = np.abs(f[:2] / exact - 1.0)
    assert errs[6][0] < 1e-4 and errs[6][1] < 1e-3, errs
    assert errs[3][1] > 3 * errs[6][1]  # the second frequency needs the higher modes (Rayleigh-Ritz: from above)


def test_torsion_frequencies_are_the_clamped_free_shaft():
    """I_p = sigma c^3 / 3 + mu r^2 / 2 about the leading edge (membrane strip + rod); GJ uniform."""
    GJ, c, frac, r = 2.0e-5, 0.02, 0.4, 2.0e-4
    sc = beam_scene(
        **{
            "environment.gravity": [0.0, 0.0, 0.0],
            "wing.leading_edge.mass_fraction": frac,
            "wing.leading_edge.radius": r,
            "wing.chord.max": c,
            "elasticity.torsion.model": "passive",
            "elasticity.torsion.modes": 6,
            "elasticity.torsion.stiffness": GJ,
        }
    )
    sigma = M_WING * (1 - frac) / (c * L_SPAN)
    mu = M_WING * frac / L_SPAN
    Ip = sigma * c**3 / 3 + mu * r * r / 2
    exact = np.array([1, 3]) * np.pi / (2 * L_SPAN) * np.sqrt(GJ / Ip) / (2 * np.pi)
    f = linearised_frequencies(sc)
    assert np.all(np.abs(f[:2] / exact - 1.0) < np.array([1e-3, 3e-3])), (f[:2], exact)


def test_free_vibration_period_in_time():
    """RK4 in time: a small initial bend in the first mode shape oscillates at the first beam frequency (zero
    crossings over 6 periods), and its energy (kinetic + elastic) stays constant without damping."""
    EI = 1.0e-4
    mu = M_WING / L_SPAN
    f1 = 1.875104069**2 * np.sqrt(EI / (mu * L_SPAN**4)) / (2 * np.pi)
    steps_per_vib = 100
    sc = beam_scene(
        **{
            "environment.gravity": [0.0, 0.0, 0.0],
            "numerics.nodes": 48,
            "kinematics.flap.frequency": f1 / 6.0,  # one flapping 'period' (no flapping) = 6 vibrations
            "numerics.steps_per_period": 6 * steps_per_vib,
            "elasticity.bending_y.model": "passive",
            "elasticity.bending_y.modes": 3,
            "elasticity.bending_y.stiffness": EI,
        }
    )
    _, V = linearised_frequencies(sc, vectors=True)
    sim = warpmoth.Simulator(sc)
    st = sim.initial_state()
    q = st.wing_q.numpy()
    q[0, 0] = 0.1 * V[:, 0] / np.abs(V[:, 0]).max()  # a small bend in the first mode shape (rad/m)
    st.wing_q.assign(q)
    e0 = sim.elastic_energy(st)[0] + sim.observe(st).kinetic_energy[0]
    tip, t = [], []
    for _ in range(6 * steps_per_vib):
        sim.advance(st, 1, use_graph=False)
        tip.append(st.wing_q.numpy()[0, 0].copy())
        t.append(st.t.numpy()[0])
    e1 = sim.elastic_energy(st)[0] + sim.observe(st).kinetic_energy[0]
    assert abs(e1 / e0 - 1) < 1e-5
    y = np.array(tip) @ V[:, 0]
    zc = np.flatnonzero(np.diff(np.sign(y)) != 0)
    tz = [t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i]) for i in zc]  # linear interpolation of the crossings
    period = 2 * (tz[-1] - tz[0]) / (len(tz) - 1)
    assert abs(period * f1 - 1) < 5e-3, period * f1


@pytest.mark.slow
def test_energy_balance_with_flapping_and_momentum_in_vacuum():
    """Passive torsion + out-of-plane bending, no air, no damping, 10 flapping periods.  Tethered: kinetic + elastic +
    gravity energy changes by the work of the flapping joints (Simpson on the records of every step) -- the largest
    residual over the run falls like RK4's order when the step halves.  Free, no gravity: total momentum conserved."""
    over = {
        "environment.air_density": 0.0,
        "kinematics.torsion.profile": "none",
        "elasticity.torsion.model": "passive",
        "elasticity.torsion.stiffness": 1.0e-4,
        "elasticity.bending_z.model": "passive",
        "elasticity.bending_z.stiffness": 2.0e-4,
        "numerics.nodes": 16,
        "kinematics.flap.amplitude_deg": 30.0,
    }

    def balance(spp):
        sc = warpmoth.load_scene("hawkmoth", {**over, "thorax.mode": "tethered", "numerics.steps_per_period": spp})
        res = warpmoth.Simulator(sc).run(periods=10, record_every=1)
        g = res.gravity[0]
        E = res.kinetic_energy[:, 0] + res.elastic_energy[:, 0] - res.total_mass[0] * res.com[:, 0] @ g
        P = res.joint_power[:, 0].sum(axis=1)
        h = 1.0 / (25.0 * spp)
        # Simpson's rule over every pair of steps: the work at the even records
        W = np.concatenate([[0.0], np.cumsum(h / 3 * (P[0:-2:2] + 4 * P[1:-1:2] + P[2::2]))])
        resid = np.abs(E[::2] - E[0] - W).max()
        return resid / np.abs(P).max() / (10 / 25.0), np.ptp(E)

    r1, swing = balance(400)
    r2, _ = balance(800)
    assert r1 < 1e-5 and r2 < r1 / 8, (r1, r2)
    assert swing > 1e-4  # the energy does change: the joints work on the wings
    drift = []
    for spp in (400, 800):  # free, no gravity: the total momentum (zero at release) drifts at RK4's order
        sc = warpmoth.load_scene(
            "hawkmoth",
            {**over, "thorax.mode": "free", "environment.gravity": [0.0, 0.0, 0.0], "numerics.steps_per_period": spp},
        )
        res = warpmoth.Simulator(sc).run(periods=2, record_every=spp // 20)
        H = res.momentum[:, 0]
        drift.append(np.abs(H - H[0]).max())
    scale = 0.09e-3 * 0.055 * 2 * np.pi * 25.0 * 0.5  # m_wing l w r0: the momentum scale of the flapping wing
    assert drift[0] < 1e-8 * scale and drift[1] < drift[0] / 8, (drift, scale)


def test_stiff_torsion_tends_to_the_imposed_strain_model():
    """Passive torsion with a uniform rest law (one mode holds it exactly), damped so the start transient dies: the
    second period's holding wrench and flapping torque approach the imposed-strain run like 1/GJ (the lag of a stiff
    spring driven below its resonance is ~ (f / f_torsion)^2).  RK4 with steps resolving the torsion mode."""
    base = {
        "thorax.mode": "tethered",
        "numerics.nodes": 16,
        "kinematics.torsion.profile": "uniform",
        "kinematics.torsion.alpha1": 8.0,
    }
    ref = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", base)).run(periods=2, record_every=10)
    sl = slice(len(ref.time) // 2, None)
    errs = []
    for GJ in (1e-3, 1e-2):
        sc = warpmoth.load_scene(
            "hawkmoth",
            {
                **base,
                "elasticity.torsion.model": "passive",
                "elasticity.torsion.modes": 2,
                "elasticity.torsion.stiffness": GJ,
                "elasticity.torsion.damping": 2.0e-4 * np.sqrt(1e-3 / GJ),  # the same damping ratio
                "numerics.steps_per_period": 3200,
            },
        )
        r = warpmoth.Simulator(sc).run(periods=2, record_every=160)
        assert r.status[0] == 0
        e = max(
            np.abs(r.tether_wrench[sl, 0] - ref.tether_wrench[sl, 0]).max() / np.abs(ref.tether_wrench[sl, 0]).max(),
            np.abs(r.joint_torque[sl, 0] - ref.joint_torque[sl, 0]).max() / np.abs(ref.joint_torque[sl, 0]).max(),
        )
        errs.append(e)
    assert errs[0] > 6 * errs[1], errs
    assert errs[1] < 5e-3, errs


def test_passive_keys_are_validated():
    with pytest.raises(SceneError, match="elasticity.torsion.stiffness_tip_ratio"):
        warpmoth.load_scene("hawkmoth", {"elasticity.torsion.stiffness_tip_ratio": 0.5})
    with pytest.raises(SceneError, match="numerics.nodes"):
        warpmoth.Simulator(
            warpmoth.load_scene(
                "hawkmoth", {"elasticity.torsion.model": "passive", "elasticity.torsion.modes": 6, "numerics.nodes": 5}
            )
        )
    with pytest.raises(SceneError, match="elasticity.bending_z.stiffness"):
        warpmoth.load_scene("hawkmoth", {"elasticity.bending_z.stiffness": 0.0})
    sc = warpmoth.load_scene("hawkmoth", {"elasticity.torsion.model": "passive", "numerics.nodes": 8})
    with pytest.raises(SceneError, match="stiffness_tip_ratio"):
        warpmoth.Simulator(sc, batch=2, params={"elasticity.torsion.stiffness_tip_ratio": [1.0, 0.5]})


def test_ros2_is_second_order_and_stable_where_rk4_is_not():
    """ROS2 (linearly implicit in the elastic forces): errors of the modal state after 2 ms of a free bending
    vibration fall 4x per halved step (order 2, against RK4 with 8x smaller steps); a stiff wing (GJ = 0.1 N m^2,
    first torsion mode ~60x the flapping frequency) that RK4 flags as diverged at 800 steps per period runs with
    ROS2 at 200 (and the RK4 run is refused before it starts)."""
    EI = 1.0e-4

    def state(integ, spp):
        sc = beam_scene(
            **{
                "numerics.nodes": 16,
                "environment.gravity": [0.0, 0.0, 0.0],
                "kinematics.flap.frequency": 500.0,  # one 'period' = 2 ms (no flapping)
                "numerics.steps_per_period": spp,
                "elasticity.bending_y.model": "passive",
                "elasticity.bending_y.modes": 2,
                "elasticity.bending_y.stiffness": EI,
                "numerics.integrator": integ,
            }
        )
        sim = warpmoth.Simulator(sc)
        st = sim.initial_state()
        q = st.wing_q.numpy()
        q[0, 0] = [0.3, 0.1]
        st.wing_q.assign(q)
        sim.advance(st, spp, use_graph=False)
        return np.concatenate([st.wing_q.numpy()[0, 0], st.wing_qd.numpy()[0, 0] * 1e-3])

    ref = state("rk4", 640)
    e = [np.abs(state("ros2", n) - ref).max() for n in (20, 40, 80)]
    assert 3.3 < e[0] / e[1] < 5 and 3.3 < e[1] / e[2] < 5, e
    stiff = {
        "thorax.mode": "tethered",
        "numerics.nodes": 16,
        "elasticity.torsion.model": "passive",
        "elasticity.torsion.modes": 2,
        "elasticity.torsion.stiffness": 0.1,
        "elasticity.torsion.damping": 2e-5,
    }
    rk4 = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**stiff, "numerics.steps_per_period": 800}))
    with pytest.raises(SceneError, match="numerics.integrator = 'ros2'"):
        rk4.run(periods=1)  # refused before it starts (check_step_size) ...
    rk4.check_step_size = lambda *a, **k: None
    assert rk4.run(periods=1).status[0] > 0  # ... because it would diverge
    sc = warpmoth.load_scene("hawkmoth", {**stiff, "numerics.steps_per_period": 200, "numerics.integrator": "ros2"})
    r = warpmoth.Simulator(sc).run(periods=1)
    assert r.status[0] == 0 and np.isfinite(r.joint_torque).all()


def test_modal_frequencies_and_the_rk4_step_check():
    """Simulator.modal_frequencies (generalized eigenproblem of the kernel's M_qq and K, with the Kelvin-Voigt damping)
    against the eigenvalues of the first-order Jacobian of the coupled modal solve by central differences (hawkmoth-
    passive, root held, vacuum); the largest, an overdamped high mode, sets RK4's step: a run with fewer steps than
    min_steps_per_period is refused before it starts, naming the key."""
    sc = warpmoth.load_scene(
        "hawkmoth-passive", {"thorax.mode": "tethered", "environment.air_density": 0.0, "numerics.nodes": 16}
    )
    sim = warpmoth.Simulator(sc)
    nq = sim.model.n_modes
    lam = sim.modal_frequencies()["eigenvalues"][0, 0]
    fd = warpmoth.Simulator(sc, batch=4 * nq)
    st = fd.initial_state()
    q, qd, eps = st.wing_q.numpy(), st.wing_qd.numpy(), 1e-6
    for k in range(nq):
        q[4 * k, 0, k] += eps
        q[4 * k + 1, 0, k] -= eps
        qd[4 * k + 2, 0, k] += eps
        qd[4 * k + 3, 0, k] -= eps
    st.wing_q.assign(q)
    st.wing_qd.assign(qd)
    a = fd.modal_acceleration(st)[:, 0, :]
    Aq = np.stack([(a[4 * k] - a[4 * k + 1]) / (2 * eps) for k in range(nq)], axis=1)
    Av = np.stack([(a[4 * k + 2] - a[4 * k + 3]) / (2 * eps) for k in range(nq)], axis=1)
    ev = np.linalg.eigvals(np.block([[np.zeros((nq, nq)), np.eye(nq)], [Aq, Av]]))
    assert abs(np.abs(ev).max() / np.abs(lam).max() - 1) < 0.02  # geometric terms (rest twist) are left out
    need = int(sim.min_steps_per_period()[0])
    assert 100 < need < 2000
    with pytest.raises(SceneError, match=r"numerics.steps_per_period = .*>= " + str(need)):
        warpmoth.Simulator(sc.with_overrides({"numerics.steps_per_period": need - 10})).run(periods=0.1)
    r = warpmoth.Simulator(sc.with_overrides({"numerics.steps_per_period": need})).run(periods=0.1)
    assert r.status[0] == 0
    r = warpmoth.Simulator(sc.with_overrides({"numerics.steps_per_period": 200, "numerics.integrator": "ros2"}))
    r.run(periods=0.1)  # ROS2 is not limited by the elastic modes


def test_float32_and_a_diverging_instance_in_a_passive_batch():
    """float32 follows float64 (hawkmoth-passive, one period, relative 1e-3 on the modal state and the lift); an
    instance made to diverge (a stiffness far beyond the step, the step check bypassed) is flagged with its step and
    leaves the others equal to their own runs."""
    over = {"thorax.mode": "tethered", "numerics.nodes": 12}
    sc = warpmoth.load_scene("hawkmoth-passive", over)
    r64 = warpmoth.Simulator(sc).run(periods=1, record_every=40)
    r32 = warpmoth.Simulator(sc.with_overrides({"numerics.precision": "float32"})).run(periods=1, record_every=40)
    q64, q32 = r64.wing_modes[-1], r32.wing_modes[-1]
    assert np.abs(q32 - q64).max() < 1e-3 * np.abs(q64).max()
    assert abs(r32.summary()["mean_lift_N"] / r64.summary()["mean_lift_N"] - 1) < 1e-3
    gj = np.array([3e-4, 30.0, 1e-4])
    sim = warpmoth.Simulator(sc, batch=3, params={"elasticity.torsion.stiffness": gj})
    sim.check_step_size = lambda *a, **k: None
    r = sim.run(periods=1, record_every=40)
    assert r.status[0] == 0 and r.status[2] == 0 and r.status[1] > 0
    for i in (0, 2):
        one = warpmoth.Simulator(sc.with_overrides({"elasticity.torsion.stiffness": float(gj[i])})).run(
            periods=1, record_every=40
        )
        np.testing.assert_allclose(r.wing_modes[:, i], one.wing_modes[:, 0], rtol=0, atol=1e-12)
    assert np.isnan(r.summary(squeeze=False)["mean_lift_N"][1])
