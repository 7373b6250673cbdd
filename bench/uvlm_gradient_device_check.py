"""The lattice's adjoint (warpmoth/core/uvlm_gradients.py) on CUDA against the CPU: d(mean lift, mean aerodynamic
power)/d(flap amplitude, torsion phase, chord) of the small hawkmoth of tests/core/test_uvlm_gradients.py (N = 6,
M = 2, 40 steps a period, half a period, tethered and free), float64, batch 3 (three designs).

    python bench/uvlm_gradient_device_check.py save FILE.json      # on the CPU (the stored reference)
    python bench/uvlm_gradient_device_check.py compare FILE.json [--device cuda:0]

``compare`` prints the largest relative difference per case and exits 1 above 1e-9.
"""

import json
import sys

import numpy as np

import warpmoth
from warpmoth.core.gradients import GradientEngine

KEYS = ["kinematics.flap.amplitude_deg", "kinematics.torsion.phase_deg", "wing.chord.max"]
METRICS = ["mean_lift_N", "mean_aerodynamic_power_W"]
SMALL = {"aerodynamics.model": "uvlm", "numerics.nodes": 6, "aerodynamics.uvlm.chordwise_panels": 2,
         "numerics.steps_per_period": 40}  # fmt: skip


def gradients(device):
    out = {}
    for mode in ("tethered", "free"):
        sc = warpmoth.load_scene("hawkmoth", {**SMALL, "thorax.mode": mode})
        params = {"kinematics.flap.amplitude_deg": np.array([50.0, 57.0, 64.0])}
        eng = GradientEngine(warpmoth.Simulator(sc, batch=3, device=device, params=params))
        g = eng.gradients(METRICS, KEYS, periods=0.5)
        for m in METRICS:
            out[f"{mode}:{m}:value"] = np.asarray(g[m].value, dtype=float).tolist()
            for k in KEYS:
                out[f"{mode}:{m}:{k}"] = np.asarray(g[m][k], dtype=float).tolist()
    return out


def main():
    what, path = sys.argv[1], sys.argv[2]
    device = sys.argv[sys.argv.index("--device") + 1] if "--device" in sys.argv else "cpu"
    got = gradients(device)
    if what == "save":
        with open(path, "w") as f:
            json.dump(got, f, indent=1)
        print(f"saved {len(got)} arrays to {path}")
        return
    ref = json.load(open(path))
    worst = 0.0
    for k, v in ref.items():
        a, b = np.asarray(got[k]), np.asarray(v)
        rel = float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))
        worst = max(worst, rel)
        print(f"{k:60s} {rel:.2e}")
    print(f"largest relative difference {worst:.2e} ({device} against the stored CPU reference)")
    sys.exit(0 if worst < 1e-9 else 1)


if __name__ == "__main__":
    main()
