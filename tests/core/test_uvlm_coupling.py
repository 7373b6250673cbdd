"""The vortex lattice as the Simulator's aerodynamics (aerodynamics.model = "uvlm", warpmoth/core/aero_coupling.py):
nothing from the air at rho = 0 and nothing from the quasi-steady terms under "uvlm"; the section wrench the sweeps
take is the lattice's load (total force and moment in world axes, per wing); the quasi-steady path ignores the
section-wrench input; hover lift of the hawkmoth against the quasi-steady model; convergence in dt tethered and in
free flight (a wing in a stream, the lattice's validated regime); batches and float32; what is refused by name."""

import numpy as np
import pytest

import warpmoth
from warpmoth.core.aero_coupling import AeroCoupling, check_memory, memory_bytes
from warpmoth.core.errors import GradientError, ResourceError, SceneError

TINY = {"numerics.nodes": 8, "numerics.steps_per_period": 40, "aerodynamics.uvlm.chordwise_panels": 2}
HOVER = {**TINY, "thorax.mode": "tethered"}
UVLM = {"aerodynamics.model": "uvlm"}
# a slowly flapping wing at 10 deg incidence in a 5 m/s stream (U dt ~ the panel chord: the lattice's regime)
STREAM = {
    "numerics.nodes": 8, "aerodynamics.uvlm.chordwise_panels": 2, "aerodynamics.model": "uvlm",
    "aerodynamics.uvlm.wake": "prescribed", "aerodynamics.uvlm.wake_periods": 1.0, "environment.wind": [-5.0, 0.0, 0.0],
    "kinematics.flap.amplitude_deg": 10.0,
    "kinematics.torsion.profile": "none", "kinematics.pitch.offset_deg": -80.0, "kinematics.flap.frequency": 10.0,
}  # fmt: skip


def _run(overrides, periods=1, batch=1, params=None, patch=None):
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", overrides), batch=batch, params=params)
    if patch is not None:
        patch(sim)
    return sim, sim.run(periods=periods)


def test_rho_zero_uvlm_contributes_exactly_nothing():
    """At rho = 0 the lattice's loads are exactly zero (dp = rho (...)): the run equals the quasi-steady one at
    rho = 0, tethered (holding wrench) and in free flight (trajectory)."""
    for mode in ("tethered", "free"):
        ov = {**TINY, "thorax.mode": mode, "environment.air_density": 0.0}
        _, q = _run(ov)
        _, u = _run({**ov, **UVLM})
        for k in ("tether_wrench", "joint_torque", "position", "twist", "aero_force", "aero_power"):
            np.testing.assert_array_equal(getattr(u, k), getattr(q, k), err_msg=f"{mode} {k}")
        assert not np.any(u.aero_force)


def test_quasi_steady_terms_are_off_under_uvlm():
    """With the lattice's wrench zeroed after every solve (rho > 0), the aerodynamic force, moment and power are
    exactly zero and the holding wrench is the vacuum one: no stationary, rotational or added-mass term (nor its
    inertia) is left on beside the lattice."""

    def zero_lattice(sim):
        solve = sim.aero.solve

        def solve_then_zero(state):
            solve(state)
            sim.model_data.section_wrench.zero_()

        sim.aero.solve = solve_then_zero

    _, u = _run({**HOVER, **UVLM}, patch=zero_lattice)
    _, vac = _run({**HOVER, "environment.air_density": 0.0})
    assert not np.any(u.aero_force) and not np.any(u.aero_moment) and not np.any(u.aero_power)
    np.testing.assert_array_equal(u.tether_wrench, vac.tether_wrench)


def test_quasi_steady_path_ignores_the_section_wrench_input():
    """Under "quasi_steady" the forward sweep never reads Model.section_wrench: garbage in it changes nothing."""

    def garbage(sim):
        sim.model_data.section_wrench.fill_(1.0e3)

    _, a = _run(HOVER)
    sim, b = _run(HOVER, patch=garbage)
    assert sim.aero is None and sim.model_data.section_wrench.shape == (1, 2, 1)
    np.testing.assert_array_equal(a.tether_wrench, b.tether_wrench)


def test_section_wrench_is_the_lattice_load_in_world_axes():
    """After a step, the observation's aerodynamic force per wing (the sweeps' F-bar summed with the trapezoid weights
    and carried to world axes, frames.aero_world) equals the lattice's force on that wing's panels, and the moment
    about the thorax centre (the world origin here) equals the lattice's moment about the origin: the frame and the
    weights of the conversion (a transposed R, a missing weight or moment point fail)."""
    sc = warpmoth.load_scene("hawkmoth", {**HOVER, **UVLM, "initial.euler_deg": [10.0, -20.0, 30.0]})
    sim = warpmoth.Simulator(sc)
    st, pong = sim.initial_state(), sim.new_state()
    for _ in range(7):
        sim.step(st, pong)
        st.assign(pong)
    o = sim.observe(st, internal_wrench=True)
    assert sim.aero.time == float(st.t.numpy()[0]) and sim.aero.solves == 8  # loads of the observed time, no lag
    loads = sim.aero.loads
    K = loads.panel_force.shape[1] // 2
    pf = loads.panel_force.numpy().reshape(2, K, 3)
    pp = loads.panel_point.numpy().reshape(2, K, 3)
    F_obs = o.aero_force[0, :, 0]  # stationary slot holds the lattice's load; the others are zero
    assert not np.any(o.aero_force[0, :, 1:])
    scale = np.abs(pf.sum(axis=1)).max()
    assert scale > 1e-4
    np.testing.assert_allclose(F_obs, pf.sum(axis=1), rtol=0, atol=1e-11 * scale)
    M_lat = np.cross(pp, pf).sum(axis=1)
    np.testing.assert_allclose(o.aero_moment[0, :, 0], M_lat, rtol=0, atol=1e-11 * np.abs(M_lat).max())


def test_lattice_surface_is_the_drawn_membrane():
    """The lattice vertices are the membrane points viz/usd.py draws from the node frames (leading edge + j/M of the
    chord along side * a) and their velocities the rigid-section velocities of the node twists (the UVLM module's
    host twin surface_from_sections), in world axes."""
    from warpmoth.core.model import chord_at
    from warpmoth.core.uvlm import surface_from_sections

    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**TINY, **UVLM, "initial.euler_deg": [5.0, 10.0, -15.0]}))
    st = sim.initial_state()
    kin = sim.node_kinematics(st)  # observes st: the lattice is solved at st
    g = sim.aero.geometry()
    c = chord_at("elliptic", sim.model.arrays["chord_max"], sim.model.arrays["span"], kin["x"])
    X, Xd = surface_from_sections(kin["R"], kin["p"], kin["eta"], c[:, None, :], [-1.0, 1.0], sim.aero.M)
    np.testing.assert_allclose(g["X"], X, rtol=0, atol=1e-14)
    np.testing.assert_allclose(g["Xdot"], Xd, rtol=0, atol=1e-12 * np.abs(Xd).max())


def test_hover_lift_positive_and_near_quasi_steady():
    """Tethered hawkmoth (N = 8, M = 2, 40 steps a period, the default prescribed near wake of 0.25 periods): the UVLM
    mean lift and aerodynamic power over the second period are positive and within a factor 2 of the quasi-steady
    ones (measured 0.0231 N vs 0.0218 N, 0.324 W vs 0.270 W)."""
    _, q = _run(HOVER, periods=2)
    _, u = _run({**HOVER, **UVLM}, periods=2)
    lq, lu = q.metrics["mean_lift_N"][0], u.metrics["mean_lift_N"][0]
    assert lu > 0 and 0.5 < lu / lq < 2.0, (lu, lq)
    assert u.scene["aerodynamics.uvlm.wake"] == "prescribed" and u.scene["aerodynamics.uvlm.wake_periods"] == 0.25
    pq, pu = q.metrics["mean_aerodynamic_power_W"][0], u.metrics["mean_aerodynamic_power_W"][0]
    assert 0.5 < pu / pq < 2.0, (pu, pq)


def _orders(values):
    d = np.abs(np.diff(np.asarray(values, dtype=np.float64), axis=0)).reshape(len(values) - 1, -1).max(axis=1)
    return np.log2(d[:-1] / d[1:])


def test_tethered_lift_converges_in_dt():
    """A wing in a stream, tethered: the mean lift of the second period at 20, 40, 80, 160 steps a period converges:
    successive differences shrink, at a mean order >= 0.9 over the last two halvings (measured with the default aged
    wake cores: differences 2.34e-5, 1.44e-5, 0.44e-5 N, orders 0.70, 1.71, mean 1.2; fixed cores (core_growth = 0,
    wake_core_fraction = 0): 3.8e-5, 1.4e-5, 0.47e-5, the lattice's first-order wake shedding; the coupling adds no
    error here, the wing motion does not depend on the loads)."""
    lifts = [_run({**STREAM, "thorax.mode": "tethered", "numerics.steps_per_period": n}, periods=2)[1]
             .metrics["mean_lift_N"][0] for n in (20, 40, 80, 160)]  # fmt: skip
    assert all(v > 0 for v in lifts)
    d = np.abs(np.diff(lifts))
    assert np.all(d[1:] < d[:-1]), (lifts, d)
    assert np.log2(d[0] / d[2]) / 2 > 0.9, (lifts, _orders(lifts))


def test_free_flight_is_stable_and_converges_in_dt():
    """The same wing in free flight (loads held over each RK4 step, the lattice's added mass explicit): every run
    stays finite and the thorax position after two periods converges at order >= 0.9 (measured 1.19, 1.28: the held
    loads are first order)."""
    pos = []
    for n in (10, 20, 40, 80):
        _, r = _run({**STREAM, "thorax.mode": "free", "numerics.steps_per_period": n}, periods=2)
        assert r.status[0] == 0 and np.all(np.isfinite(r.position))
        pos.append(r.position[-1, 0])
    assert np.all(_orders(pos) > 0.9), _orders(pos)


def test_hover_free_flight_stays_finite():
    """Free-flying hawkmoth in hover under the UVLM (two periods; prescribed near wake and free wake): no divergence,
    finite records."""
    for wake in ("prescribed", "free"):
        _, r = _run({**TINY, **UVLM, "aerodynamics.uvlm.wake": wake}, periods=2)
        assert r.status[0] == 0 and np.all(np.isfinite(r.position)) and np.all(np.isfinite(r.aero_force)), wake


@pytest.mark.slow
def test_batch_instances_equal_single_runs_and_float32_close():
    """A batch of two designs gives each instance's single run (the lattices are independent per instance), and a
    float32 run is within 1e-3 of float64 in mean lift (a wing in a stream)."""
    chords = np.array([0.026, 0.032])
    _, b = _run({**HOVER, **UVLM}, batch=2, params={"wing.chord.max": chords})
    for i, c in enumerate(chords):
        _, s = _run({**HOVER, **UVLM, "wing.chord.max": float(c)})
        np.testing.assert_allclose(b.tether_wrench[:, i], s.tether_wrench[:, 0], rtol=0,
                                   atol=1e-12 * np.abs(s.tether_wrench).max())  # fmt: skip
    # float32: on the well-conditioned stream case (the hover free wake rolls up and amplifies round-off: 1.5 % in
    # the first period's mean lift)
    ov = {**STREAM, "thorax.mode": "tethered", "numerics.steps_per_period": 20}
    _, d = _run(ov, periods=2)
    _, f = _run({**ov, "numerics.precision": "float32"}, periods=2)
    np.testing.assert_allclose(f.metrics["mean_lift_N"][0], d.metrics["mean_lift_N"][0], rtol=1e-3)


def test_what_uvlm_refuses_by_name(tmp_path):
    sc = warpmoth.load_scene("hawkmoth", {**HOVER, **UVLM})
    # passive wings run under "uvlm" (the added-mass split, tests/core/test_uvlm_passive.py); at TINY's 40 steps a
    # period the RK4 step check refuses the run, as under the quasi-steady model
    with pytest.raises(SceneError, match="numerics.steps_per_period"):
        warpmoth.Simulator(warpmoth.load_scene("hawkmoth-passive", {**TINY, **UVLM})).run(periods=0.1)
    with pytest.raises(SceneError, match="kinematics.flap.frequency"):
        warpmoth.Simulator(sc, batch=2, params={"kinematics.flap.frequency": np.array([25.0, 26.0])})
    # the lattice's adjoint covers the prescribed wake and Bernoulli loads (tests/core/test_uvlm_gradients.py); the
    # free wake is refused by key and value before anything compiles
    free = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**HOVER, **UVLM, "aerodynamics.uvlm.wake": "free"}))
    with pytest.raises(GradientError, match="aerodynamics.uvlm.wake = 'free'"):
        free.gradients("mean_lift_N", ["wing.span"], periods=0.1)
    sim = warpmoth.Simulator(sc)
    s0, s1, s2, s3 = sim.initial_state(), sim.new_state(), sim.new_state(), sim.new_state()
    sim.step(s0, s1)
    sim.step(s1, s2)
    sim.step(s2, s3)
    with pytest.raises(SceneError, match="one step"):  # re-stepping from an earlier state is refused, not wrong
        sim.step(s1, s0)
    pong = sim.new_state()
    sim.step(sim.initial_state(), pong)  # a state at the start time starts a new trajectory from rest
    assert sim.aero.solves == 1
    with pytest.raises(SceneError, match="wake_periods"):
        warpmoth.load_scene("hawkmoth", {"aerodynamics.uvlm.wake_periods": 0.0})
    with pytest.raises(SceneError, match="chordwise_panels"):
        warpmoth.load_scene("hawkmoth", {"aerodynamics.uvlm.chordwise_panels": 0})
    # a checkpointed run finishes, and an interrupted one resumes (bitwise: tests/core/test_uvlm_resume.py)
    with pytest.raises(warpmoth.core.runner.RunInterrupted):
        warpmoth.Simulator(sc).run(periods=1, checkpoint=tmp_path / "ck", checkpoint_every=5, _stop_after_records=10)
    sim = warpmoth.Simulator(sc)
    r = sim.run(periods=1, checkpoint=tmp_path / "ck", checkpoint_every=5)
    assert sim.resumed_from_step == 9 and r.status[0] == 0


def test_memory_per_instance_is_bounded_by_the_wake_length():
    """Memory grows linearly with the kept wake rows (wake_periods x steps_per_period), not with the run's length."""
    sims = [warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**TINY, **UVLM, "aerodynamics.uvlm.wake_periods": p}))
            for p in (1.0, 2.0, 3.0)]  # fmt: skip
    m = [s.aero.memory_bytes() for s in sims]
    assert [s.aero.wake_rows for s in sims] == [40, 80, 120]
    assert warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**TINY, **UVLM})).aero.wake_rows == 10  # 0.25 x 40
    assert m[1] - m[0] == m[2] - m[1] > 0
    assert isinstance(sims[0].aero, AeroCoupling)
    # the estimate the resource check uses before allocating is the allocated lattice's own count
    assert [memory_bytes(s.scene, 1) for s in sims] == m
    with pytest.raises(ResourceError, match="wake_periods"):
        check_memory(sims[0].scene, 10**9, "cpu")


def test_cli_run_with_uvlm(tmp_path):
    """`warpmoth run hawkmoth --set aerodynamics.model=uvlm` runs (tiny mesh) and writes its summary."""
    pytest.importorskip("click")
    import json

    from warpmoth.cli import main

    rc = main(["run", "hawkmoth", "--periods", "1", "--out", str(tmp_path / "o"), "--set", "aerodynamics.model=uvlm",
               "--set", "numerics.nodes=8", "--set", "numerics.steps_per_period=40", "--set",
               "aerodynamics.uvlm.chordwise_panels=2", "--quiet"])  # fmt: skip
    assert rc in (0, None)
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["tethered"]["mean_lift_N"] > 0


def test_every_run_restarts_the_lattice_and_run_metrics_agrees():
    """A second run of the same Simulator equals the first (each run starts the lattice from rest), and run_metrics
    (scans) gives run's metrics."""
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**HOVER, **UVLM}))
    a, b = sim.run(periods=1), sim.run(periods=1)
    np.testing.assert_array_equal(a.tether_wrench, b.tether_wrench)
    m = sim.run_metrics(periods=1)
    for k in ("mean_lift_N", "mean_aerodynamic_power_W"):
        np.testing.assert_array_equal(m[k], a.metrics[k], err_msg=k)


def test_set_params_gives_the_metrics_of_a_fresh_simulator():
    """Under "uvlm" the vortex cores are sized from each instance's first-step geometry: after Simulator.set_params
    (other designs, another flap frequency) a run must size them for the new designs, so its metrics equal those of
    a fresh Simulator built with the new designs, bitwise (they did not: 4e-6 relative, the old designs' cores)."""
    sc = warpmoth.load_scene("hawkmoth", {**HOVER, **UVLM})
    p0 = {"wing.span": np.array([0.05, 0.06]), "kinematics.flap.frequency": np.array([20.0, 20.0])}
    p1 = {"wing.span": np.array([0.045, 0.058]), "kinematics.flap.frequency": np.array([24.0, 24.0])}
    sim = warpmoth.Simulator(sc, batch=2, params=p0)
    sim.run_metrics(periods=1)
    sim.set_params(p1)
    m = sim.run_metrics(periods=1)
    fresh = warpmoth.Simulator(sc, batch=2, params=p1).run_metrics(periods=1)
    for k in ("mean_lift_N", "mean_mechanical_power_W"):
        np.testing.assert_array_equal(m[k], fresh[k], err_msg=k)


def test_ros2_steps_the_lattice_like_rk4_tethered():
    """numerics.integrator = "ros2" also solves the lattice once per step: tethered with imposed wings nothing depends
    on the integrator, so the holding wrench equals RK4's."""
    _, a = _run({**HOVER, **UVLM})
    _, b = _run({**HOVER, **UVLM, "numerics.integrator": "ros2"})
    np.testing.assert_allclose(b.tether_wrench, a.tether_wrench, rtol=0, atol=1e-12 * np.abs(a.tether_wrench).max())


def test_a_failed_lattice_solve_flags_and_freezes_only_its_instance():
    """An instance whose lattice solve is flagged singular (kernels/uvlm.py FLAG_SINGULAR) gets a non-finite section
    wrench, so the step flags and freezes it; the other instance of the batch runs on as alone."""
    from warpmoth.kernels.uvlm import FLAG_SINGULAR

    def fail_instance_1_after_step_5(sim):
        step = sim.aero.lattice.step

        def failing_step(*a, **k):
            loads = step(*a, **k)
            if sim.aero.solves >= 5:
                f = sim.aero.lattice.flags.numpy()
                f[1] |= FLAG_SINGULAR
                sim.aero.lattice.flags.assign(f)
            return loads

        sim.aero.lattice.step = failing_step

    _, b = _run({**TINY, **UVLM}, batch=2, patch=fail_instance_1_after_step_5)
    _, s = _run({**TINY, **UVLM})
    assert b.status[0] == 0 and b.status[1] == 6, b.status
    np.testing.assert_allclose(b.position[:, 0], s.position[:, 0], rtol=0, atol=1e-15)
    assert np.all(np.isfinite(b.position[:, 1]))  # frozen at its last good state


def test_per_instance_air_density_and_wind():
    """rho and the wind are per instance in the lattice too: in a batch with rho = (0, 1.2) and two winds, instance 0
    has no aerodynamic force at all and instance 1 equals its single run."""
    params = {"environment.air_density": np.array([0.0, 1.2]),
              "environment.wind": np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.5]])}  # fmt: skip
    _, b = _run({**HOVER, **UVLM}, batch=2, params=params)
    _, s = _run({**HOVER, **UVLM, "environment.wind": [-1.0, 0.0, 0.5]})
    assert not np.any(b.aero_force[:, 0])
    np.testing.assert_allclose(b.aero_force[:, 1], s.aero_force[:, 0], rtol=0, atol=1e-13 * np.abs(s.aero_force).max())
