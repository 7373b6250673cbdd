"""Hawkmoth, tethered, imposed wings, hover (no wind), UVLM (issue 22, validation 6): convergence of the mean lift
and aerodynamic power (periods 2 to the last, the first period holds the impulsive start) in the time step, the
chordwise panels M, the spanwise nodes N and the wake length, one parameter at a time about a base case.
Usage: python bench/uvlm_convergence.py [wake] [periods] [joint]  (wake: free (default) or prescribed; joint: only the
refinement of M together with dt).  Prints a markdown
table; the device (CPU, shared) and the load average are named."""

import os
import sys
import time

import warpmoth

BASE = {"numerics.nodes": 8, "aerodynamics.uvlm.chordwise_panels": 2, "numerics.steps_per_period": 80,
        "aerodynamics.uvlm.wake_periods": 0.25}  # fmt: skip
SWEEPS = [("numerics.steps_per_period", (40, 80, 160, 320)), ("aerodynamics.uvlm.chordwise_panels", (1, 2, 4, 8)),
          ("numerics.nodes", (5, 8, 16, 32)), ("aerodynamics.uvlm.wake_periods", (0.125, 0.25, 0.5, 1.0))]  # fmt: skip
# M refined together with the step (U dt ~ c / M, the regime of Katz & Plotkin 13.12: at a fixed dt the wake rings
# grow long against the panel chord as M grows): M = 1, 2, 4, 8 at 40 M steps a period
JOINT = ("chordwise_panels with steps_per_period = 40 M",
         [{"aerodynamics.uvlm.chordwise_panels": m, "numerics.steps_per_period": 40 * m} for m in (1, 2, 4, 8)])


def mean_lift_power(ov, wake, periods):
    scene = warpmoth.load_scene("hawkmoth", {"thorax.mode": "tethered", "aerodynamics.model": "uvlm",
                                             "aerodynamics.uvlm.wake": wake, **BASE, **ov})  # fmt: skip
    r = warpmoth.Simulator(scene).run(periods=periods)
    return r.metrics["mean_lift_N"][0], r.metrics["mean_aerodynamic_power_W"][0], r.status[0]


if __name__ == "__main__":
    wake = sys.argv[1] if len(sys.argv) > 1 else "free"
    periods = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    print(f"device: CPU ({os.cpu_count()} cores, shared), load average {os.getloadavg()}; wake = {wake}, "
          f"{periods} periods, base {BASE}")  # fmt: skip
    print("| parameter | value | mean lift (N) | change | mean aero power (W) | change | status | wall (s) |")
    print("|---|---|---|---|---|---|---|---|")
    sweeps = [(k, [{k: v} for v in vals]) for k, vals in SWEEPS] + [JOINT]
    if len(sys.argv) > 3 and sys.argv[3] == "joint":
        sweeps = [JOINT]
    for key, values in sweeps:
        prev = None
        for ov in values:
            v = ", ".join(f"{k.split('.')[-1]} {x}" for k, x in ov.items()) if len(ov) > 1 else next(iter(ov.values()))
            t0 = time.perf_counter()
            lift, power, status = mean_lift_power(ov, wake, periods)
            dl = "" if prev is None else f"{lift - prev[0]:+.2e}"
            dp = "" if prev is None else f"{power - prev[1]:+.2e}"
            print(f"| {key} | {v} | {lift:.5f} | {dl} | {power:.4f} | {dp} | {status} | "
                  f"{time.perf_counter() - t0:.1f} |", flush=True)  # fmt: skip
            prev = (lift, power)
