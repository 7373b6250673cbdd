"""A kinematic thorax (thorax.mode tethered or prescribed, imposed wings): its RK4 stage rates do not read the stage
sweeps (eta_dot_o = 0 by kernels/thorax_dynamics.py thorax_acceleration, (p_dot, q_dot) from the state itself), so
Simulator.step sweeps once, at the last stage, for the divergence check.  The results must be the bits of the
four-sweep step: records, metrics, the status of an instance flagged as diverged; free flight and passive wings keep
their four sweeps."""

import numpy as np
import pytest
import warp as wp

import warpmoth

PARAMS = {"kinematics.flap.amplitude_deg": np.array([45.0, 60.0, 72.0]),
          "kinematics.torsion.phase_deg": np.array([30.0, 90.0, 120.0])}  # fmt: skip


def scene(mode: str, **extra):
    ov = {"numerics.nodes": 8, "thorax.mode": mode, "kinematics.pitch.amplitude_deg": 8.0,
          "kinematics.bending_z.profile": "uniform", "kinematics.bending_z.alpha1": 2.0, **extra}  # fmt: skip
    if mode == "prescribed":
        ov.update({"initial.twist": [0.3, 0.0, 0.1, 0.0, 2.0, 0.5], "initial.zero_momentum": False})
    return warpmoth.load_scene("hawkmoth", ov)


def both(sc, params, what):
    out = []
    for kinematic in (True, False):
        sim = warpmoth.Simulator(sc, batch=len(next(iter(params.values()))), params=params)
        assert sim._kinematic_thorax
        sim._kinematic_thorax = kinematic
        out.append(what(sim))
    return out


@pytest.mark.parametrize("mode", ["tethered", "prescribed"])
def test_one_sweep_step_gives_the_four_sweep_bits(mode):
    sc = scene(mode)
    new, old = both(sc, PARAMS, lambda s: s.run(periods=1.0, record_every=7).arrays())
    assert set(new) == set(old)
    for k, v in old.items():
        if v is not None:
            np.testing.assert_array_equal(new[k], v, err_msg=k)
    moved = np.abs(old["position"][-1] - old["position"][0]).max()  # [records, B, 3]
    assert moved == 0 if mode == "tethered" else moved > 1e-3  # held, or the screw motion
    new, old = both(sc, PARAMS, lambda s: s.run_metrics(periods=1.0, record_every=3))
    for k, v in old.items():
        np.testing.assert_array_equal(new[k], v, err_msg=k)
    assert np.all(np.asarray(old["mean_lift_N"]) != 0)


def test_divergence_flagged_at_the_same_step():
    """An instance whose wing nodes outrun the divergence limit (flap frequency 1e7 Hz) is flagged and frozen at the
    same step by both steps; its neighbours run on."""
    p = {"kinematics.flap.frequency": np.array([26.0, 1.0e7, 30.0])}
    new, old = both(scene("tethered"), p, lambda s: s.run_metrics(periods=0.5))
    np.testing.assert_array_equal(new["status"], old["status"])
    assert old["status"][1] > 0 and old["status"][0] == 0 and old["status"][2] == 0


def test_free_flight_and_passive_wings_keep_four_sweeps():
    launched = []
    real = wp.launch

    def counting(kernel, *a, **k):
        launched.append(kernel.key)
        return real(kernel, *a, **k)

    for sc, n in ((scene("tethered"), 1), (scene("prescribed"), 1), (scene("free"), 4)):
        sim = warpmoth.Simulator(sc, batch=2)
        a, b = sim.initial_state(), sim.new_state()
        sim.step(a, b)  # compile outside the count
        launched.clear()
        wp.launch = counting
        try:
            sim.step(a, b)
        finally:
            wp.launch = real
        assert sum("wing_forward_sweep" in k for k in launched) == n, (sc["thorax.mode"], launched)
    passive = warpmoth.Simulator(warpmoth.load_scene("hawkmoth-passive", {"numerics.nodes": 6,
                                                                           "thorax.mode": "tethered"}))  # fmt: skip
    assert not passive._kinematic_thorax and not warpmoth.Simulator(scene("free"))._kinematic_thorax
