"""Per-kernel device time of one step and of one scan observation (issue 25: B = 1, scan observation cost).

    python bench/kernel_profile.py --device cuda --batches 1,64,65536 [--precision float32] [--nodes 32]
        [--mode tethered] [--out FILE.json]

For each batch: a hawkmoth Simulator (random designs), warmed up; then, inside ``wp.timing_begin(TIMING_KERNEL)``
/ ``wp.timing_end()`` (CUDA: CUPTI kernel activity; the device's own execution time of each launch), ``reps`` plain
launches of one RK4 step (``Simulator.step``) and of one scan observation (``observe_on_device`` with the internal
wrench, then ``MetricAccumulator.add``; and the metrics observation, ``metrics_only``: what ``run_metrics`` does at
every record).  Prints, per kernel, the mean
device time per call, and the sums per step and per observation; then the wall time per step of graph-replayed step
pairs (``advance``) and of ``run_metrics`` (one observation per step), so that the gap between device time and wall
time (launch latency, host work) is on the same line.  On the CPU only the wall times are measured.
"""

import argparse
import json
import time
from collections import defaultdict

import warp as wp
from benchmark import designs  # bench/benchmark.py: the random designs of the throughput figures

import warpmoth
from warpmoth.core.runner import MetricAccumulator


def kernel_times(fn, reps, device):
    """{kernel name: (calls, total device seconds)} of ``reps`` calls of fn (CUDA only)."""
    wp.synchronize_device(device)
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    for _ in range(reps):
        fn()
    res = wp.timing_end()
    out = defaultdict(lambda: [0, 0.0])
    for r in res:
        name = r.name.split("_cuda_kernel_forward")[0].replace("forward kernel ", "")
        out[name][0] += 1
        out[name][1] += r.elapsed * 1e-3  # ms -> s
    return {k: (v[0] / reps, v[1] / reps) for k, v in out.items()}


def wall_per_call(fn, reps, device):
    fn()
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    wp.synchronize_device(device)
    return (time.perf_counter() - t0) / reps


def profile(B, device, precision, nodes, mode, reps):
    ov = {"numerics.precision": precision, "numerics.nodes": nodes, "thorax.mode": mode}
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", ov), batch=B, device=device, params=designs(B))
    a = sim.initial_state()
    b = sim.new_state()
    acc = MetricAccumulator(sim)
    sim.advance(a, 4)  # warm-up: modules loaded, graph captured

    def step():
        sim.step(a, b)

    def observe():
        sim.observe_on_device(a, internal_wrench=True)
        acc.add(a, 1.0)

    def observe_metrics():  # what run_metrics observes (CUDA: the metrics path, Simulator._metrics_observation)
        sim.observe_on_device(a, internal_wrench=True, metrics_only=True)
        acc.add(a, 1.0)

    out = {"batch": B, "device": device, "precision": precision, "nodes": nodes, "mode": mode}
    if wp.get_device(device).is_cuda:
        for what, fn in (("step", step), ("observation", observe), ("metrics_observation", observe_metrics)):
            step()  # the kernels' first launches before timing
            observe()
            kt = kernel_times(fn, reps, device)
            out[f"{what}_kernels"] = {k: {"calls": c, "device_s": t} for k, (c, t) in kt.items()}
            out[f"{what}_device_s"] = sum(t for _, t in kt.values())
            out[f"{what}_launches"] = sum(c for c, _ in kt.values())
    out["step_wall_s_plain"] = wall_per_call(step, reps, device)
    out["observation_wall_s_plain"] = wall_per_call(observe, reps, device)
    out["metrics_observation_wall_s_plain"] = wall_per_call(observe_metrics, reps, device)
    n = max(2, 2 * (reps // 2))
    out["step_wall_s_graph"] = wall_per_call(lambda: sim.advance(a, n), 3, device) / n
    sim.run_metrics(periods=0.05)  # warm-up of the run loop
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    r = sim.run_metrics(periods=0.5)
    out["run_metrics_wall_s_per_step"] = (time.perf_counter() - t0) / (0.5 * sim.model.steps_per_period)
    out["run_metrics_ok"] = int((r["status"] == 0).sum())
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", default="1,64,65536")
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--nodes", type=int, default=32)
    ap.add_argument("--mode", default="tethered")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    wp.init()
    rows = []
    for B in (int(x) for x in args.batches.split(",")):
        r = profile(B, args.device, args.precision, args.nodes, args.mode, args.reps)
        rows.append(r)
        print(f"B = {B} ({args.device}, {args.precision}, N = {args.nodes}, {args.mode})")
        for what in ("step", "observation", "metrics_observation"):
            if f"{what}_kernels" in r:
                print(f"  {what}: {r[f'{what}_launches']:.0f} launches, device {r[f'{what}_device_s'] * 1e6:.1f} us")
                for k, v in sorted(r[f"{what}_kernels"].items(), key=lambda kv: -kv[1]["device_s"]):
                    print(f"    {k:48s} x{v['calls']:.0f}  {v['device_s'] * 1e6:10.1f} us")
        print(f"  wall per step: plain {r['step_wall_s_plain'] * 1e6:.1f} us, "
              f"graph {r['step_wall_s_graph'] * 1e6:.1f} us;"
              f" observation plain {r['observation_wall_s_plain'] * 1e6:.1f} us, metrics observation"
              f" {r['metrics_observation_wall_s_plain'] * 1e6:.1f} us; run_metrics "
              f"{r['run_metrics_wall_s_per_step'] * 1e6:.1f} us a step ({B / r['run_metrics_wall_s_per_step']:.4g}"
              f" moth-steps/s, graph {B / r['step_wall_s_graph']:.4g})", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
