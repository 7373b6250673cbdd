"""Scan throughput: designs/s of Simulator.run_metrics (what `warpmoth scan` runs per batch), one device.

    python bench/scan_throughput.py --device cuda --batch 65536 --periods 3
    python bench/scan_throughput.py --device cuda --batch 1024 --periods 3 --model uvlm   (issue 22: 1024 designs)
Random hawkmoth designs (tethered thorax, as in examples/scan_phase_alpha1.toml but N = 32), metrics accumulated on the
device at every 4th step. Prints one JSON line; needs warp + numpy only.
"""

import argparse
import json
import time

import numpy as np
import warp as wp

import warpmoth


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--periods", type=float, default=3)
    ap.add_argument("--nodes", type=int, default=32)
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--model", default="quasi_steady", choices=["quasi_steady", "uvlm"], help="aerodynamics.model")
    ap.add_argument("--chordwise", type=int, default=4, help="aerodynamics.uvlm.chordwise_panels (uvlm only)")
    ap.add_argument("--wake-periods", type=float, default=1.0, help="aerodynamics.uvlm.wake_periods (uvlm only)")
    ap.add_argument("--fast-math", action="store_true", help="numerics.fast_math (CUDA float32 stage sweep)")
    a = ap.parse_args()
    wp.init()
    rng = np.random.default_rng(0)
    B = a.batch
    params = {
        "kinematics.torsion.phase_deg": rng.uniform(-180, 180, B),
        "kinematics.torsion.alpha1": rng.uniform(0, 30, B),
    }
    ov = {"thorax.mode": "tethered", "numerics.nodes": a.nodes, "numerics.precision": a.precision,
          "numerics.fast_math": a.fast_math}  # fmt: skip
    if a.model == "uvlm":
        ov.update({"aerodynamics.model": "uvlm", "aerodynamics.uvlm.chordwise_panels": a.chordwise,
                   "aerodynamics.uvlm.wake_periods": a.wake_periods})  # fmt: skip
    sc = warpmoth.load_scene("hawkmoth", ov)
    sim = warpmoth.Simulator(sc, batch=B, device=a.device, params=params)
    sim.run_metrics(periods=0.05, record_every=4)  # warm-up (compile, graph capture)
    wp.synchronize_device(a.device)
    t0 = time.perf_counter()
    m = sim.run_metrics(periods=a.periods, record_every=4)
    wp.synchronize_device(a.device)
    dt = time.perf_counter() - t0
    steps = a.periods * sc["numerics.steps_per_period"]
    print(
        json.dumps(
            {
                "device": wp.get_device(a.device).name,
                "batch": B,
                "nodes": a.nodes,
                "precision": a.precision,
                "model": a.model,
                "fast_math": a.fast_math,
                "chordwise": a.chordwise if a.model == "uvlm" else None,
                "wake_periods": a.wake_periods if a.model == "uvlm" else None,
                "periods": a.periods,
                "seconds": dt,
                "designs_per_s": B / dt,
                "moth_steps_per_s": B * steps / dt,
                "ok": int((m["status"] == 0).sum()),
                "max_mean_lift_N": float(np.nanmax(m["mean_lift_N"])),
            }
        )
    )


if __name__ == "__main__":
    main()
