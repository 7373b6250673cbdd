"""Steady-state moth-steps/s of whatever ``warpmoth`` is importable (for A/B comparisons of two source trees on the
same machine: PYTHONPATH=TREE python bench/throughput_ab.py cuda float32 32 262144 [min_time] [fast_math 0/1]).
Same designs and timing as bench/benchmark.py: graph-replayed step pairs after a warm-up, at least min_time seconds."""

import sys
import time

import numpy as np
import warp as wp

import warpmoth


def main(device="cuda", precision="float32", nodes=32, batch=262144, min_time=1.0, fast_math=0):
    min_time = float(min_time)
    ov = {"numerics.precision": precision, "numerics.nodes": int(nodes)}
    if int(fast_math):  # numerics.fast_math (a tree without the key is run without it)
        ov["numerics.fast_math"] = True
    sc = warpmoth.load_scene("hawkmoth", ov)
    B = int(batch)
    rng = np.random.default_rng(0)
    p = {"kinematics.flap.amplitude_deg": rng.uniform(40, 80, B), "kinematics.torsion.alpha1": rng.uniform(0, 30, B)}
    sim = warpmoth.Simulator(sc, batch=B, device=device, params=p)
    a = sim.initial_state()
    sim.advance(a, 2)
    wp.synchronize_device(device)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_time:
        sim.advance(a, 20)
        n += 20
    wp.synchronize_device(device)
    rate = n * B / (time.perf_counter() - t0)
    fm = int(fast_math)
    print(f"{warpmoth.__file__} {device} {precision} N={nodes} B={B} fast_math={fm}: {rate:.4g} moth-steps/s")


if __name__ == "__main__":
    main(*sys.argv[1:])
