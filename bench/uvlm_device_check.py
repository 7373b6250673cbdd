"""The vortex lattice on CUDA against the CPU (the GPU machines have no CPU compiler, so the CPU side is a stored
reference): a few short hawkmoth runs under aerodynamics.model = "uvlm" (normal-force and Kutta-Joukowski loads,
prescribed and free wake, passive wings with the added-mass split; float64, batch 3 of varied designs; the CUDA side
uses the column-parallel solve, the CPU the per-instance one), compared array by array.

    python bench/uvlm_device_check.py save bench/results_uvlm/device_reference_cpu.npz     (on the CPU)
    python bench/uvlm_device_check.py compare bench/results_uvlm/device_reference_cpu.npz  (on a GPU machine)
Needs warp + numpy only."""

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import warpmoth  # noqa: E402

TINY = {"numerics.nodes": 8, "numerics.steps_per_period": 40, "aerodynamics.model": "uvlm",
        "aerodynamics.uvlm.chordwise_panels": 2, "numerics.precision": "float64"}  # fmt: skip
CASES = {
    "tethered_bernoulli": ("hawkmoth", {"thorax.mode": "tethered"}),
    "tethered_kutta_joukowski": ("hawkmoth", {"thorax.mode": "tethered", "aerodynamics.uvlm.loads": "kutta_joukowski"}),
    "free_free_wake": ("hawkmoth", {"thorax.mode": "free", "aerodynamics.uvlm.wake": "free"}),
    "passive_split": ("hawkmoth-passive", {"thorax.mode": "tethered", "numerics.integrator": "ros2",
                                           "numerics.steps_per_period": 60}),
}  # fmt: skip
KEYS = ("position", "aero_force", "joint_torque", "tether_wrench")
PARAMS = {"kinematics.flap.amplitude_deg": np.array([50.0, 60.0, 70.0]), "wing.span": np.array([0.05, 0.055, 0.058])}


def run_all(device):
    out = {}
    for name, (scene, ov) in CASES.items():
        sim = warpmoth.Simulator(warpmoth.load_scene(scene, {**TINY, **ov}), batch=3, device=device, params=PARAMS)
        r = sim.run(periods=0.5)
        for k in KEYS:
            a = getattr(r, k, None)
            if a is not None:
                out[f"{name}/{k}"] = np.asarray(a, dtype=np.float64)
        out[f"{name}/status"] = np.asarray(r.status)
    return out


def main():
    mode, path = sys.argv[1], sys.argv[2]
    if mode == "save":
        np.savez(path, **run_all("cpu"))
        print("wrote", path)
        return
    ref = np.load(path)
    got = run_all("cuda:0")
    rows = {}
    for k in ref.files:
        a, b = ref[k], got[k]
        if a.shape != b.shape:
            rows[k] = f"shape {a.shape} vs {b.shape}"
        elif np.abs(a).max() < 1e-12:  # e.g. the free thorax's tether wrench: round-off on both sides
            rows[k] = f"round-off (max |ref| {np.abs(a).max():.1e}, max |cuda| {np.abs(b).max():.1e})"
        else:
            rows[k] = float(np.abs(a - b).max() / np.abs(a).max())
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
