"""The fast forward sweep's compile-time builds (kernels/forward_sweep.py make_sweep_kernel(store=0 / 1), what CUDA
devices launch: the stage sweep without the observation code, the observation sweep) against the one build whose
``store_nodes`` argument decides at run time (what the CPU launches): the same outputs, bitwise, field by field."""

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
            wp.launch(kernel, dim=(3, 2), device=sim.device,
                      inputs=[sim.model_data, arg, sim.control.data, a.data, sim._qdd], outputs=[out])  # fmt: skip
            outs.append(struct_numpy(out))
        runtime, fixed = outs
        for name in runtime:
            np.testing.assert_array_equal(fixed[name], runtime[name], err_msg=f"store {store}: {name}")
        assert np.abs(runtime["M_plus"]).max() > 0
        if store:
            assert np.abs(runtime["node_R"]).max() > 0  # the observation build wrote its node storage
