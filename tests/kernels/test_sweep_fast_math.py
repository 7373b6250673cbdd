"""numerics.fast_math: the fast path's stage sweep (kernels/forward_sweep.py forward_sweep(S, fast_math=True)) in a
module of its own compiled with CUDA fast math, used by CUDA float32 Simulators.  On the CPU Warp ignores the option,
so that build must give the IEEE build's bits; on CUDA (float32) the approximate sin, cos, exp, division and square
root must keep the scan metrics within float32 round-off of a float64 reference, as the IEEE float32 build does."""

import numpy as np
import pytest
import warp as wp

import warpmoth
from warpmoth.core.scene import SceneError
from warpmoth.kernels.forward_sweep import forward_sweep

PARAMS = {"kinematics.flap.amplitude_deg": np.array([45.0, 60.0, 72.0]), "wing.span": np.array([0.045, 0.05, 0.055])}
METRICS = ("mean_lift_N", "mean_aerodynamic_power_W", "mean_mechanical_power_W", "mean_pitching_moment_Nm",
           "peak_flapping_torque_Nm", "peak_torsion_torque_Nm")  # fmt: skip


def run(device, precision, fast_math, periods=2.0):
    # free flight: a tethered thorax's steps do not use the stage sweeps' results (warpmoth/core/simulator.py
    # _kinematic_thorax), so there fast math changes the speed alone
    ov = {"numerics.nodes": 12, "thorax.mode": "free", "numerics.precision": precision,
          "numerics.fast_math": fast_math}  # fmt: skip
    sc = warpmoth.load_scene("hawkmoth", ov)
    sim = warpmoth.Simulator(sc, batch=3, params=PARAMS, device=device)
    return sim, sim.run_metrics(periods=periods, record_every=2)


def test_fast_stage_build_is_a_module_of_its_own_and_the_cpu_ignores_it():
    fast, ieee = forward_sweep(wp.float32, fast_math=True), forward_sweep(wp.float32)
    assert fast.wing_forward_sweep_stage.module is not ieee.wing_forward_sweep_stage.module
    assert fast.wing_forward_sweep_stage.module.options["fast_math"] is True
    assert ieee.wing_forward_sweep_stage.module.options.get("fast_math", False) is False
    assert fast.wing_forward_sweep_store is ieee.wing_forward_sweep_store  # the observations stay IEEE
    # the CPU: the key is accepted and ignored (no fast build loaded, the IEEE results)
    sim, m = run("cpu", "float32", True, periods=0.5)
    assert sim.fast_math is False and sim.forward_kernels is ieee
    _, ref = run("cpu", "float32", False, periods=0.5)
    for k in METRICS:
        np.testing.assert_array_equal(m[k], ref[k], err_msg=k)
    # and the fast build, launched on the CPU, is the stage build's source: the same bits
    a = sim.initial_state()
    sim.advance(a, 3)
    outs = []
    for kernel in (fast.wing_forward_sweep_stage, ieee.wing_forward_sweep_stage):
        out = warpmoth.core.state.allocate(sim.structs.SweepOutput, "cpu", 3, sim.model.nodes, **sim._modal_shapes)
        buf = sim.observation_buffers
        wp.launch(kernel, dim=(3, 2), device="cpu",
                  inputs=[sim.model_data, 0, sim.control.data, a.data, sim._qdd, buf.observation],
                  outputs=[out, buf.internal_wrench])  # fmt: skip
        outs.append((out.M_plus.numpy(), out.F_plus.numpy()))
    for x, y in zip(*outs):
        np.testing.assert_array_equal(x, y)
    assert np.abs(outs[0][1]).max() > 0


def test_fast_math_on_cuda_stays_within_float32_round_off(device):
    if not device.startswith("cuda"):
        pytest.skip("fast math is a CUDA compile option (the CPU ignores it: the test above)")
    _, ref = run(device, "float64", False)
    _, ieee = run(device, "float32", False)
    sim, fast = run(device, "float32", True)
    assert sim.fast_math and sim.forward_kernels.wing_forward_sweep_stage.module.options["fast_math"]
    differs = False
    for k in METRICS:
        r = np.asarray(ref[k], dtype=np.float64)
        # the scale of the quantity (a mean pitching moment can cancel to round-off: a moment's scale is the
        # flapping torque's)
        scale = np.abs(ref["peak_flapping_torque_Nm" if k == "mean_pitching_moment_Nm" else k]).max()
        err_ieee = np.abs(np.asarray(ieee[k], dtype=np.float64) - r).max() / scale
        err_fast = np.abs(np.asarray(fast[k], dtype=np.float64) - r).max() / scale
        # float32 over 400 free-flight steps: eps * steps = 2.4e-5, times the dynamics' amplification (CPU: 1.5e-4 on
        # the lift); fast math: float32's order, not more
        assert err_ieee < 1e-3, (k, err_ieee)
        assert err_fast < 1e-3 and err_fast < 5 * err_ieee + 1e-6, (k, err_fast, err_ieee)
        differs = differs or not np.array_equal(fast[k], ieee[k])
    assert differs  # the fast build ran (its bits are not the IEEE build's)


def test_scene_key_is_validated():
    with pytest.raises(SceneError, match=r"numerics.fast_math.*true or false"):
        warpmoth.load_scene("hawkmoth", {"numerics.fast_math": "yes"})


def test_passive_modal_sweep_fast_build_on_cuda(device):
    """Passive wings under numerics.fast_math: the scene-law modal sweep's fast-math module (CUDA float32); on the CPU
    the key changes nothing."""
    from warpmoth.kernels.generalized_dynamics import generalized_dynamics

    ov = {"numerics.nodes": 8, "numerics.precision": "float32", "numerics.fast_math": True}
    sc = warpmoth.load_scene("hawkmoth-passive", ov)
    sim = warpmoth.Simulator(sc, batch=2, device=device)
    fast = generalized_dynamics(wp.float32, sim.model.modes, fast_math=True)
    assert fast.module.options["fast_math"] is True and fast.module is not generalized_dynamics(wp.float32,
                                                                                                  sim.model.modes).module
    if not device.startswith("cuda"):
        assert sim.modal_kernels is generalized_dynamics(wp.float32, sim.model.modes)
        return
    assert sim.modal_kernels is fast
    ref = warpmoth.Simulator(sc.with_overrides({"numerics.precision": "float64", "numerics.fast_math": False}),
                             batch=2, device=device).run_metrics(periods=1.0)  # fmt: skip
    got = sim.run_metrics(periods=1.0)
    for k in METRICS:
        scale = np.abs(ref["peak_flapping_torque_Nm" if k == "mean_pitching_moment_Nm" else k]).max()
        assert np.abs(np.asarray(got[k], dtype=np.float64) - ref[k]).max() <= 1e-3 * scale, k
