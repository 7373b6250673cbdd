"""warpmoth benchmark: moth-steps per second over batch size, N and precision, on one device.

    python bench/benchmark.py --device cuda --out OUTDIR          # or --device cpu; --quick for a short sweep
Writes OUTDIR/benchmark_<device>.json and OUTDIR/benchmark_<device>.png.  Needs warp + numpy (+ matplotlib for the PNG).

Moth-step: one RK4 step of one instance (4 stages x [forward sweep of 2 wings x N nodes + thorax solve (10)]), the
hawkmoth scene with aerodynamics, random designs per instance.  Steady state: two steps captured as one graph (CUDA
graph, or Warp's CPU graph), replayed after a warm-up; the first-launch (compile / module load) time is measured
separately, in a subprocess with an empty kernel cache.  On the CPU the same step written in vectorised NumPy
(bench/numpy_step.py) is timed side by side at batch 1024, N = 32, float64, after checking that both agree.
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import warpmoth  # noqa: E402

# Hand count from the kernel source (kernels/forward_sweep.py, aerodynamics.py, thorax_dynamics.py), torsion-only
# wing with all aerodynamic terms: a multiply or an add is one flop, a transcendental (sin, cos, exp, sqrt, atan2)
# one flop too.  Per node ~1335 (block congruence 600, wrench sums 230, elementary factors 250, aerodynamics 110,
# section and added-mass inertia 110, rest 35); per wing and stage ~1200 outside the node loop; per stage and
# instance ~400 for the thorax assembly, Cholesky solve and RK4 update.
FLOP_NODE, FLOP_WING, FLOP_THORAX = 1335, 1200, 400


def flops_per_moth_step(n):
    return 4 * (2 * (n * FLOP_NODE + FLOP_WING) + FLOP_THORAX) + 60


PEAK = {  # non-tensor peak FLOP/s (dense, boost clock), vendor data sheets
    "H100": {"float32": 67e12, "float64": 34e12},
    "H200": {"float32": 67e12, "float64": 34e12},
}


def designs(B, seed=1):
    rng = np.random.default_rng(seed)
    return {
        "kinematics.flap.amplitude_deg": rng.uniform(40, 80, B),
        "kinematics.torsion.alpha1": rng.uniform(0, 30, B),
        "kinematics.torsion.phase_deg": rng.uniform(0, 180, B),
        "wing.span": rng.uniform(0.045, 0.06, B),
    }


def array_bytes(obj, seen=None):
    """Bytes of every Warp array reachable from obj (lists, tuples, dicts and warpmoth objects followed)."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, wp.array):
        return obj.capacity
    if isinstance(obj, (list, tuple)):
        return sum(array_bytes(x, seen) for x in obj)
    if isinstance(obj, dict):
        return sum(array_bytes(x, seen) for x in obj.values())
    if hasattr(obj, "__dict__") and type(obj).__module__.startswith("warpmoth"):
        return sum(array_bytes(x, seen) for x in vars(obj).values())
    return 0


def measure(scene, B, device, min_time, params=None):
    """(moth-steps/s, bytes per instance, instances ok) of graph-replayed step pairs after a warm-up (``params``:
    per-instance designs, default :func:`designs`)."""
    sim = warpmoth.Simulator(scene, batch=B, device=device, params=designs(B) if params is None else params)
    a = sim.initial_state()
    sim.advance(a, 2)  # warm-up, captures the graph
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    sim.advance(a, 2)
    wp.synchronize_device(device)
    reps = max(1, min(4096, int(min_time / max(time.perf_counter() - t0, 1e-9))))
    t0 = time.perf_counter()
    sim.advance(a, 2 * reps)
    wp.synchronize_device(device)
    dt = time.perf_counter() - t0
    ok = int((a.status.numpy() == 0).sum())
    return 2 * reps * B / dt, (array_bytes(sim) + array_bytes(a)) / B, ok


def cold_start(device, precision):
    """Seconds to import, build and run the first step with an empty kernel cache, and with a warm one."""
    code = (
        "import time; t=time.perf_counter(); import warpmoth; "
        f"s=warpmoth.Simulator(warpmoth.load_scene('hawkmoth', {{'numerics.precision': '{precision}'}}), batch=4, "
        f"device='{device}'); r=s.run(periods=0.02); print(time.perf_counter()-t)"
    )
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, WARP_CACHE_PATH=d)
        out = []
        for _ in range(2):
            # cwd: a folder without a warpmoth/ source tree (the repository root would shadow the installed package)
            p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=d)
            out.append(float(p.stdout.strip().splitlines()[-1]) if p.returncode == 0 else float("nan"))
    return {"cold_s": out[0], "warm_s": out[1], "compile_s": out[0] - out[1]}


def numpy_comparison(scene, B=1024):
    from numpy_step import NumpyMoth, check_against_warp

    diff = check_against_warp(scene, batch=8, steps=5, params={k: v[:8] for k, v in designs(8).items()})
    model = warpmoth.Model(scene, B, designs(B))
    ref = NumpyMoth(model)
    p, q, e, t = np.zeros((B, 3)), np.tile([1.0, 0, 0, 0], (B, 1)), np.zeros((B, 6)), np.zeros(B)
    p, q, e, t = ref.step(p, q, e, t)
    t0 = time.perf_counter()
    n = 3
    for _ in range(n):
        p, q, e, t = ref.step(p, q, e, t)
    numpy_rate = n * B / (time.perf_counter() - t0)
    warp_rate, _, _ = measure(scene, B, "cpu", 1.0)
    return {
        "batch": B,
        "nodes": scene["numerics.nodes"],
        "precision": scene["numerics.precision"],
        "numpy_moth_steps_per_s": numpy_rate,
        "warp_cpu_graph_moth_steps_per_s": warp_rate,
        "ratio": warp_rate / numpy_rate,
        "max_rel_diff_after_5_steps": diff,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    ap.add_argument("--out", default=".")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--min-time", type=float, default=0.3)
    ap.add_argument("--cold-only", action="store_true", help="only the cold-start measurement")
    ap.add_argument("--batches", default="", help="comma list of batch sizes (default: the full sweep)")
    ap.add_argument("--nodes", default="16,32,64")
    ap.add_argument("--precisions", default="float32,float64")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold-start measurement")
    args = ap.parse_args()
    if args.cold_only:
        print(json.dumps({p: cold_start(args.device, p) for p in ("float32", "float64")}))
        return
    wp.init()
    dev = args.device
    name = wp.get_device(dev).name
    gpu = dev.startswith("cuda")
    batches = [1, 16, 256, 1024, 4096, 16384, 65536, 262144] if gpu else [1, 16, 256, 1024, 4096]
    if args.quick:
        batches = [1, 1024, 16384] if gpu else [1, 256]
    if args.batches:
        batches = [int(x) for x in args.batches.split(",")]
    info = {
        "device": dev,
        "device_name": name,
        "host": platform.node(),
        "cpu": platform.processor(),
        "warp": wp.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "command": " ".join(sys.argv),
        "flop_per_moth_step": {n: flops_per_moth_step(n) for n in (16, 32, 64)},
        "runs": [],
    }
    peak = next((v for k, v in PEAK.items() if k in name), None)
    base = warpmoth.load_scene("hawkmoth")
    for prec in args.precisions.split(","):
        for n in [int(x) for x in args.nodes.split(",")]:
            sc = base.with_overrides({"numerics.precision": prec, "numerics.nodes": n})
            for B in batches:
                if not gpu and B * n > 4096 * 32:
                    continue
                rate, mem, ok = measure(sc, B, dev, args.min_time)
                row = {
                    "precision": prec,
                    "nodes": n,
                    "batch": B,
                    "moth_steps_per_s": rate,
                    "bytes_per_instance": mem,
                    "ok": ok,
                    "flop_per_s": rate * flops_per_moth_step(n),
                }
                if peak:
                    row["fraction_of_peak"] = row["flop_per_s"] / peak[prec]
                info["runs"].append(row)
                print(f"{name} {prec} N={n} B={B}: {rate:.3e} moth-steps/s, {mem / 1024:.1f} KiB/instance", flush=True)
    if not args.no_cold:
        info["cold_start"] = {p: cold_start(dev, p) for p in ("float32", "float64")}
    if not gpu:
        info["numpy"] = numpy_comparison(base)
        print(json.dumps(info["numpy"], indent=1))
    os.makedirs(args.out, exist_ok=True)
    tag = "cuda" if gpu else "cpu"
    with open(os.path.join(args.out, f"benchmark_{tag}.json"), "w") as f:
        json.dump(info, f, indent=1)
    print(json.dumps(info.get("cold_start")))
    try:
        plot(info, os.path.join(args.out, f"benchmark_{tag}.png"))
    except ImportError:
        print("matplotlib not available: no plot")
    except Exception as e:  # noqa: BLE001 -- the JSON above is the result; a plot never loses it
        print(f"no plot: {type(e).__name__}: {e}")


def plot(info, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = info["runs"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for prec, ls in (("float32", "-"), ("float64", "--")):
        for n in (16, 32, 64):
            r = sorted((x for x in runs if x["precision"] == prec and x["nodes"] == n), key=lambda x: x["batch"])
            if not r:
                continue
            B = np.array([x["batch"] for x in r])
            v = np.array([x["moth_steps_per_s"] for x in r])
            axes[0].loglog(B, v, ls, marker="o", label=f"{prec} N={n}")
            axes[1].loglog(B, 1e9 / v, ls, marker="o", label=f"{prec} N={n}")
        if not any(x["precision"] == prec for x in runs):
            continue
        big = max(x["batch"] for x in runs if x["precision"] == prec)
        r = sorted((x for x in runs if x["precision"] == prec and x["batch"] == big), key=lambda x: x["nodes"])
        axes[2].plot(
            [x["nodes"] for x in r],
            [1e9 / x["moth_steps_per_s"] for x in r],
            ls,
            marker="o",
            label=f"{prec}, batch {big}",
        )
    axes[0].set(xlabel="batch (instances)", ylabel="moth-steps / s", title=f"throughput, {info['device_name']}")
    axes[1].set(xlabel="batch (instances)", ylabel="ns per moth-step", title="time per instance-step")
    axes[2].set(xlabel="nodes N per wing", ylabel="ns per moth-step", title="cost vs N (largest batch)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
