"""The fast forward sweep's compile-time builds (kernels/forward_sweep.py make_sweep_kernel(store=0 / 1), what CUDA
devices launch: the stage sweep without the observation code, the observation sweep, which leaves the sections'
constant inertias to the Lambda sweep) against the one build whose ``store_nodes`` argument decides at run time (what
the CPU launches), and the Lambda sweep that recomputes the inertias (kernels/backward_sweep.py, CUDA) against the one
that reads them: the same outputs, bitwise, field by field (the Lambda sweeps on CUDA: to 1 ulp, see the test)."""

import numpy as np
import warp as wp

import warpmoth
from warpmoth.core.state import allocate, struct_numpy


def test_static_stage_and_store_builds_equal_the_runtime_build(device):
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {"numerics.nodes": 7}), batch=3, device=device,
                             params={"kinematics.flap.amplitude_deg": np.array([45.0, 55.0, 70.0])})  # fmt: skip
    a = sim.initial_state()
    sim.advance(a, 5)  # a state off the rest position
    fk = sim.forward_kernels
    for store, static in ((0, fk.wing_forward_sweep_stage), (1, fk.wing_forward_sweep_store)):
        outs = []
        for kernel, arg in ((fk.wing_forward_sweep, store), (static, 1 - store)):  # the static build ignores arg
            out = allocate(sim.structs.SweepOutput, sim.device, 3, sim.model.nodes, **sim._modal_shapes)
            buf = sim.observation_buffers  # the metrics pass's arguments (unused by these builds)
            wp.launch(kernel, dim=(3, 2), device=sim.device,
                      inputs=[sim.model_data, arg, sim.control.data, a.data, sim._qdd, buf.observation],
                      outputs=[out, buf.internal_wrench])  # fmt: skip
            outs.append(struct_numpy(out))
        runtime, fixed = outs
        for name in runtime:
            if store and name in ("node_M", "node_Ma"):  # left to the recomputing Lambda sweep (the test below)
                continue
            np.testing.assert_array_equal(fixed[name], runtime[name], err_msg=f"store {store}: {name}")
        assert np.abs(runtime["M_plus"]).max() > 0
        if store:
            assert np.abs(runtime["node_R"]).max() > 0  # the observation build wrote its node storage
            assert np.abs(fixed["node_M"]).max() == 0 and np.abs(runtime["node_M"]).max() > 0  # not stored by it


def test_recomputing_lambda_sweep_equals_the_reading_one(device):
    """The observation on CUDA (store build + recomputing Lambda sweep) against the CPU's (run-time build + reading
    Lambda sweep), both launched here on the same state: internal wrench field, root wrench, added-mass wrench and
    powers bitwise equal on the CPU; on CUDA to round-off (4e-16 of each field's scale), because NVRTC contracts the
    recomputed inertias into FMAs otherwise than the forward sweep that stored them does, kernel by kernel."""
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {"numerics.nodes": 7}), batch=3, device=device,
                             params={"wing.chord.max": np.array([0.025, 0.03, 0.035])})  # fmt: skip
    a = sim.initial_state()
    sim.advance(a, 5)
    fk, bk = sim.forward_kernels, sim.backward_kernels
    res = []
    for fwd, lam in ((fk.wing_forward_sweep, bk.wing_internal_wrench),
                     (fk.wing_forward_sweep_store, bk.wing_internal_wrench_recompute)):
        sweep = allocate(sim.structs.SweepOutput, sim.device, 3, sim.model.nodes, **sim._modal_shapes)
        obs = allocate(sim.structs.Observation, sim.device, 3)
        iw = allocate(sim.structs.InternalWrench, sim.device, 3, sim.model.nodes)
        wp.launch(fwd, dim=(3, 2), device=sim.device,
                  inputs=[sim.model_data, 1, sim.control.data, a.data, sim._qdd, obs],
                  outputs=[sweep, iw])  # fmt: skip
        wp.launch(sim.thorax_kernels.observe, dim=3, device=sim.device,
                  inputs=[sim.model_data, int(sim.model.mode), sim.control.data, a.data, sweep, sim._prescribed],
                  outputs=[obs])  # fmt: skip
        wp.launch(lam, dim=(3, 2), device=sim.device,
                  inputs=[sim.model_data, sim.control.data, a.data, sweep, obs], outputs=[iw])  # fmt: skip
        res.append(struct_numpy(iw))
    for name in res[0]:
        if device == "cpu":
            np.testing.assert_array_equal(res[1][name], res[0][name], err_msg=name)
        else:  # NVRTC contracts the recomputed inertias into FMAs otherwise than the forward sweep (one H200: 1 ulp)
            np.testing.assert_allclose(res[1][name], res[0][name], rtol=0, atol=4e-16 * np.abs(res[0][name]).max() + 1e-300,
                                       err_msg=name)  # fmt: skip
    assert np.abs(res[0]["field"]).max() > 0 and np.abs(res[0]["added_mass_wrench"]).max() > 0
