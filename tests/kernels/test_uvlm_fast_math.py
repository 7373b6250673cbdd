"""aerodynamics.uvlm.fast_math: the lattice's kernels in a module of their own compiled with CUDA fast math
(kernels/uvlm.py uvlm_module).  On the CPU Warp ignores the option, so the fast build must give the IEEE build's
bits; on CUDA (float32) the approximate division and square root must stay within float32 round-off of the IEEE
build, far below the lattice's discretisation error, against a float64 reference."""

import numpy as np
import pytest

import warpmoth
from warpmoth.core.scene import SceneError
from warpmoth.core.uvlm import VortexLattice, rectangular_wing


def _flap(device, precision, fast_math, steps=12):
    """Total force history of two mirrored rectangular wings flapping in a wind (prescribed wake)."""
    B, N, M = 3, 9, 3
    lat = VortexLattice(B, N, M, wings=2, wake_rows=16, precision=precision, device=device, fast_math=fast_math)
    R = rectangular_wing(B, 0.05, 0.02, N, M, 0.15, y0=0.005)[:, 0]  # (B, N, M + 1, 3), right wing
    dt, f = 1.0 / (26.0 * 40), 26.0
    s0, s1 = lat.new_state(), lat.new_state()
    out = []
    for n in range(steps):
        t = n * dt
        phi, dphi = 1.0 * np.sin(2 * np.pi * f * t), 2 * np.pi * f * np.cos(2 * np.pi * f * t)
        c, s = np.cos(phi), np.sin(phi)
        Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        dRx = dphi * np.array([[0, 0, 0], [0, -s, -c], [0, c, -s]])
        X = np.stack([R @ Rx.T, (R * [1, -1, 1]) @ Rx.T], axis=1)  # (B, 2, N, M + 1, 3)
        V = np.stack([R @ dRx.T, (R * [1, -1, 1]) @ dRx.T], axis=1)
        loads = lat.step(s0, s1, X, V, wind=(0.5, 0.0, 0.0), rho=1.2, dt=dt)
        out.append(loads.total_force.numpy().astype(np.float64))
        s0, s1 = s1, s0
    return np.array(out), lat


def test_fast_math_build_is_a_module_of_its_own_and_the_cpu_ignores_it():
    ieee, lat0 = _flap("cpu", "float32", False, steps=4)
    fast, lat1 = _flap("cpu", "float32", True, steps=4)
    assert lat0.k.module is not lat1.k.module and lat1.k.module.options["fast_math"] is True
    assert lat0.k.module.options["fast_math"] is False
    np.testing.assert_array_equal(fast, ieee)


def test_fast_math_on_cuda_stays_within_float32_round_off(device):
    if not device.startswith("cuda"):
        pytest.skip("fast math is a CUDA compile option (the CPU ignores it: the test above)")
    ref, _ = _flap(device, "float64", False)
    ieee, _ = _flap(device, "float32", False)
    fast, _ = _flap(device, "float32", True)
    scale = np.abs(ref).max()
    err_ieee = np.abs(ieee - ref).max() / scale
    err_fast = np.abs(fast - ref).max() / scale
    assert err_ieee < 1e-4, err_ieee  # float32 itself
    assert err_fast < 1e-4, err_fast  # fast math: the same order as float32's own error, not more
    assert err_fast < 20 * max(err_ieee, 1e-7), (err_fast, err_ieee)


def test_scene_key_reaches_the_lattice_and_is_validated():
    ov = {"aerodynamics.model": "uvlm", "numerics.nodes": 5, "aerodynamics.uvlm.chordwise_panels": 1,
          "aerodynamics.uvlm.fast_math": True}  # fmt: skip
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", ov))
    assert sim.aero.lattice.fast_math and sim.aero.lattice.k.module.options["fast_math"] is True
    with pytest.raises(SceneError) as e:
        warpmoth.load_scene("hawkmoth", {**ov, "aerodynamics.uvlm.fast_math": "fast"})
    assert "aerodynamics.uvlm.fast_math" in str(e.value) and "true or false" in str(e.value)
