"""The metrics observation (kernels/forward_sweep.py make_sweep_kernel store = 2 and 3; Simulator._metrics_observation,
what CUDA's run_metrics launches) against the observation with node storage and the tip -> root Lambda sweep
(kernels/backward_sweep.py, the recursion of eq 20 as written): the prefix identity W_i = F_j - sum_{k<i} w_k F_k -
h F_i gives the same internal wrench to round-off, so every per-wing output and every scan metric agrees; and the
metrics path writes no node storage."""

import numpy as np
import pytest

import warpmoth
from warpmoth.core.state import struct_numpy

# every strain component and the root pitch (the pitch and strain powers), a per-instance design
SCENE = {
    "numerics.nodes": 9,
    "kinematics.pitch.amplitude_deg": 10.0,
    "kinematics.bending_z.profile": "uniform",
    "kinematics.bending_z.alpha1": 2.0,
    "kinematics.bending_y.profile": "uniform",
    "kinematics.bending_y.alpha1": 1.5,
}
PARAMS = {
    "kinematics.flap.amplitude_deg": np.array([45.0, 60.0, 72.0]),
    "kinematics.torsion.phase_deg": np.array([30.0, 90.0, 120.0]),
    "wing.chord.max": np.array([0.02, 0.025, 0.03]),
}
PER_WING = ("root", "added_mass_wrench", "power_added_mass", "power_strain", "power_pitch", "peak")


def simulator(mode: str, precision: str = "float64", metrics_pass: bool | None = False, device: str = "cpu"):
    """``metrics_pass``: set the Simulator's switch (None: its device's default)."""
    sc = warpmoth.load_scene("hawkmoth", {**SCENE, "thorax.mode": mode, "numerics.precision": precision})
    sim = warpmoth.Simulator(sc, batch=3, params=PARAMS, device=device)
    if metrics_pass is not None:
        sim._metrics_pass = metrics_pass
    return sim


def internal_wrench_outputs(sim, state, metrics_only: bool) -> dict:
    sim.observe_on_device(state, internal_wrench=True, metrics_only=metrics_only)
    iw = struct_numpy(sim.observation_buffers.internal_wrench)
    return {k: iw[k].astype(np.float64) for k in (*PER_WING, "field")}


def close(a, b, rtol):
    """|a - b| <= rtol max|b| (the scale of the quantity: near the tip Lambda -> 0)."""
    scale = np.abs(b).max()
    assert scale > 0
    return np.abs(a - b).max() <= rtol * scale


@pytest.mark.parametrize("mode", ["free", "tethered"])
def test_prefix_pass_equals_the_lambda_sweep(mode, device):
    sim = simulator(mode, metrics_pass=True, device=device)
    a = sim.initial_state()
    sim.advance(a, 17)  # off the rest state: every term of the source of (20) nonzero
    ref = internal_wrench_outputs(sim, a, metrics_only=False)  # node storage + tip -> root recursion
    # the maxima the recursion's kernel keeps are those of its field
    field = ref["field"]
    np.testing.assert_array_equal(ref["peak"], np.abs(field[..., 3:]).max(axis=2))
    sim.observation_buffers.sweep.node_R.zero_()
    sim.observation_buffers.internal_wrench.field.zero_()
    new = internal_wrench_outputs(sim, a, metrics_only=True)
    for k in PER_WING:
        assert close(new[k], ref[k], 1e-12), (k, np.abs(new[k] - ref[k]).max(), np.abs(ref[k]).max())
    # the peaks sit inside the span (not the root's value alone): a bending torque that is not the root's
    assert np.abs(ref["power_strain"]).min() > 0 and np.abs(ref["power_pitch"]).min() > 0
    # the metrics path wrote neither node storage nor the field
    assert np.abs(sim.observation_buffers.sweep.node_R.numpy()).max() == 0
    assert np.abs(sim.observation_buffers.internal_wrench.field.numpy()).max() == 0


@pytest.mark.parametrize("mode", ["free", "tethered"])
def test_run_metrics_by_the_metrics_path_equals_the_lambda_sweep(mode, device):
    ref = simulator(mode, device=device).run_metrics(periods=1.5, record_every=3)
    new = simulator(mode, metrics_pass=True, device=device).run_metrics(periods=1.5, record_every=3)
    assert set(new) == set(ref)
    for k, v in ref.items():
        v = np.asarray(v, dtype=np.float64)
        if k == "status":
            np.testing.assert_array_equal(new[k], v)
            continue
        assert np.all(np.isfinite(v)), k
        scale = max(np.abs(v).max(), 1e-300)
        assert np.abs(np.asarray(new[k]) - v).max() <= 1e-10 * scale, (k, new[k], v)


def test_metrics_path_float32_is_within_float32_round_off_of_float64():
    """In float32 the identity subtracts a prefix from F_j (cancellation towards the tip, where Lambda -> 0): the
    metrics stay within float32 round-off of the float64 recursion, as the float32 recursion does."""
    ref = simulator("tethered").run_metrics(periods=1.0, record_every=2)
    old32 = simulator("tethered", "float32").run_metrics(periods=1.0, record_every=2)
    new32 = simulator("tethered", "float32", metrics_pass=True).run_metrics(periods=1.0, record_every=2)
    for k in ("mean_lift_N", "mean_aerodynamic_power_W", "mean_mechanical_power_W", "mean_pitching_moment_Nm",
              "peak_flapping_torque_Nm", "peak_torsion_torque_Nm"):  # fmt: skip
        r = np.asarray(ref[k], dtype=np.float64)
        scale = np.abs(ref["peak_flapping_torque_Nm" if k == "mean_pitching_moment_Nm" else k]).max()  # a moment's
        assert scale > 0, k
        for got in (old32[k], new32[k]):
            assert np.abs(np.asarray(got, dtype=np.float64) - r).max() <= 1e-4 * scale, (k, got, r)


def test_metrics_path_is_not_taken_where_it_does_not_apply():
    """A recording observation, a prescribed acceleration, a control input and passive wings keep the node storage
    and the Lambda sweep."""
    sim = simulator("free", metrics_pass=True)
    assert sim._metrics_observation(True, True, None)
    assert not sim._metrics_observation(True, False, None)
    assert not sim._metrics_observation(False, True, None)
    assert not sim._metrics_observation(True, True, np.zeros(6))
    sim.set_control(sim.initial_state(), flap_amplitude_deg=55.0)
    assert not sim._metrics_observation(True, True, None)
    assert not simulator("free", metrics_pass=None)._metrics_pass  # the CPU default: the Lambda sweep


@pytest.mark.cuda
def test_metrics_path_is_cuda_default(device):
    if not device.startswith("cuda"):
        pytest.skip("CUDA only")
    assert simulator("free", metrics_pass=None, device=device)._metrics_pass


def test_prescribed_twist_by_the_metrics_path_equals_the_lambda_sweep():
    """A moving kinematic thorax (prescribed screw motion): the metrics path as the recursion."""
    ov = {"initial.twist": [0.3, 0.0, 0.1, 0.0, 2.0, 0.5], "initial.zero_momentum": False}
    runs = []
    for mp in (True, False):
        sc = warpmoth.load_scene("hawkmoth", {**SCENE, "thorax.mode": "prescribed", **ov})
        sim = warpmoth.Simulator(sc, batch=3, params=PARAMS)
        sim._metrics_pass = mp
        runs.append(sim.run_metrics(periods=1.0, record_every=3))
    for k, v in runs[1].items():
        v = np.asarray(v, dtype=np.float64)
        assert np.abs(np.asarray(runs[0][k]) - v).max() <= 1e-10 * max(np.abs(v).max(), 1e-300), k
