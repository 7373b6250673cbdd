"""Where the time of a batched gradient goes on a CUDA device: per-kernel totals (Warp's CUDA activity timing) of
``Simulator.gradients`` against a forward ``run_metrics`` of the same batch.

    python bench/gradient_profile.py --batch 65536 --steps 20 --out DIR
"""

import argparse
import json
import os
import sys
from collections import defaultdict

import numpy as np
import warp as wp

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from gradient_cost import KEYS  # noqa: E402

import warpmoth  # noqa: E402


def profile(fn):
    wp.synchronize()
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_GRAPH)
    fn()
    wp.synchronize()
    res = wp.timing_end()
    tot = defaultdict(float)
    n = defaultdict(int)
    for r in res:
        tot[r.name] += r.elapsed
        n[r.name] += 1
    return {k: {"ms": tot[k], "launches": n[k]} for k in sorted(tot, key=lambda k: -tot[k])}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=65536)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--nodes", type=int, default=16)
    ap.add_argument("--out", default=".")
    ap.add_argument("--device", default="cuda")
    a = ap.parse_args()
    sc = warpmoth.load_scene("hawkmoth", {"numerics.nodes": a.nodes, "numerics.steps_per_period": 100})
    B = a.batch
    sim = warpmoth.Simulator(sc, batch=B, device=a.device, params={KEYS[0]: np.linspace(50, 70, B)})
    periods = a.steps / 100
    sim.run_metrics(periods=periods)
    sim.gradients("mean_mechanical_power_W", KEYS, periods=periods)  # compile + warm
    fwd = profile(lambda: sim.run_metrics(periods=periods))
    grad = profile(lambda: sim.gradients("mean_mechanical_power_W", KEYS, periods=periods))
    out = {"device": wp.get_device(a.device).name, "batch": B, "steps": a.steps, "forward": fwd, "gradient": grad}
    for name, d in (("forward", fwd), ("gradient", grad)):
        total = sum(v["ms"] for v in d.values())
        print(f"--- {name}: {total:.1f} ms in kernels/graphs")
        for k, v in list(d.items())[:15]:
            print(f"{v['ms']:10.1f} ms {v['launches']:6d}  {k}")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "gradient_profile.json"), "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
