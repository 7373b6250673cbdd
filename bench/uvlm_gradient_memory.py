"""Memory and cost of the gradient through the vortex lattice (warpmoth/core/uvlm_gradients.py) against the
quasi-steady gradient, on the hawkmoth at a small size (issue 22: "the memory cost of the wake on the tape").

    python bench/uvlm_gradient_memory.py [--nodes 6] [--chordwise 2] [--steps 40] [--periods 1] [--batch 1]

Bytes per instance are summed from the engines' allocated device arrays (GradientEngine.state_bytes: capacities of
the arrays and their adjoints): one step's tape buffers, the checkpoints and one segment's states; the lattice's
part (its state: bound circulation of two steps, wake vertices and strengths, stored with every thorax state) is
listed apart.  Times: median of 3 after one warm-up, the gradient (forward + backward pass, one metric) against
Simulator.run_metrics over the same periods (the forward path), on ``--device``.
"""

import argparse
import time

import numpy as np

import warpmoth
from warpmoth.core.gradients import GradientEngine

KEYS = ["kinematics.flap.amplitude_deg", "kinematics.torsion.phase_deg"]


def _median_time(f, n=3):
    f()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def measure(model, wake_periods, args):
    ov = {"aerodynamics.model": model, "numerics.nodes": args.nodes, "numerics.steps_per_period": args.steps,
          "aerodynamics.uvlm.chordwise_panels": args.chordwise, "aerodynamics.uvlm.wake_periods": wake_periods,
          "thorax.mode": "tethered"}  # fmt: skip
    sc = warpmoth.load_scene("hawkmoth", ov)
    sim = warpmoth.Simulator(sc, batch=args.batch, device=args.device)
    eng = GradientEngine(sim)
    g = eng.gradients("mean_lift_N", KEYS, periods=args.periods)
    grad_t = _median_time(lambda: eng.gradients("mean_lift_N", KEYS, periods=args.periods))
    fwd_t = _median_time(lambda: sim.run_metrics(args.periods))
    b = {k: v / args.batch for k, v in g.info["bytes"].items()}
    total = b["tape_buffers"] + b["checkpoints"] + b["segment_states"]
    return {"model": model, "wake_periods": wake_periods, "steps": g.info["steps"], "k": g.info["checkpoint_every"],
            "bytes": b, "total": total, "grad_s": grad_t, "forward_s": fwd_t}  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nodes", type=int, default=6)
    ap.add_argument("--chordwise", type=int, default=2)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--periods", type=float, default=1.0)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    rows = [measure("quasi_steady", 0.25, args)] + [measure("uvlm", w, args) for w in (0.25, 0.5, 1.0)]
    print(f"hawkmoth tethered, N = {args.nodes}, M = {args.chordwise}, {args.steps} steps a period, "
          f"{args.periods} periods, batch {args.batch}, {args.device}; bytes per instance")  # fmt: skip
    print(f"{'model':>12} {'wake':>5} {'k':>3} {'tape':>9} {'ckpts':>9} {'segment':>9} {'total':>9} "
          f"{'lat.state':>9} {'lat.ckpt':>9} {'grad s':>8} {'fwd s':>8} {'ratio':>6}")  # fmt: skip
    for r in rows:
        b = r["bytes"]
        print(f"{r['model']:>12} {r['wake_periods']:>5} {r['k']:>3} {b['tape_buffers']:>9.0f} {b['checkpoints']:>9.0f} "
              f"{b['segment_states']:>9.0f} {r['total']:>9.0f} {b.get('lattice_state', 0):>9.0f} "
              f"{b.get('lattice_checkpoints', 0):>9.0f} {r['grad_s']:>8.4f} {r['forward_s']:>8.4f} "
              f"{r['grad_s'] / r['forward_s']:>6.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
