"""The fast stage sweep (kernels/forward_sweep.py make_sweep_kernel(store=0), four launches per RK4 step) under
wp.kernel's register and launch options, and with fast math: the forward path's moth-steps/s with each build swapped
in (graph-replayed steps, as bench/throughput_ab.py), on one CUDA device.  Each build compiles in a module of its own.

    python bench/register_probe.py [--batch 262144] [--nodes 32] [--precision float32] [--variants default,r64,...]

Variants: ``default``; ``rNN`` (cuda_max_registers = NN); ``lbNN`` (launch_bounds = NN threads a block); ``fast``
(the module's fast_math: approximate sin/cos/exp, flush to zero); combinations joined by ``+`` (``r96+fast``).
The default build's rate is measured first and last (the machine's drift).
"""

import argparse
import json
import time
import types

import warp as wp
from benchmark import designs  # bench/benchmark.py: the random designs of the throughput figures

import warpmoth
from warpmoth.kernels.forward_sweep import forward_sweep


def build(S, variant: str):
    fk = forward_sweep(S)
    if variant == "default":
        return fk.wing_forward_sweep_stage
    opts, fast = {}, False
    for part in variant.split("+"):
        if part.startswith("r"):
            opts["cuda_max_registers"] = int(part[1:])
        elif part.startswith("lb"):
            opts["launch_bounds"] = int(part[2:])
        elif part == "fast":
            fast = True
        else:
            raise SystemExit(f"variant part {part!r}: rNN, lbNN or fast")
    mod = wp.get_module(f"warpmoth_register_probe_{S.__name__}_{variant.replace('+', '_')}")
    mod.options["enable_backward"] = False
    mod.options["fast_math"] = fast
    return fk.make_sweep_kernel(False, mod, 0, None, **opts)


def rate(sim, kernel, steps: int, reps: int = 3) -> float:
    """Moth-steps/s of graph-replayed steps with ``kernel`` as the stage sweep."""
    ns = types.SimpleNamespace(**vars(sim.forward_kernels))
    ns.wing_forward_sweep_stage = kernel
    sim.forward_kernels = ns
    sim._graph = None  # recapture with this build
    a = sim.initial_state()
    sim.advance(a, 4)
    wp.synchronize_device(sim.device)
    best = 0.0
    for _ in range(reps):
        t0 = time.perf_counter()
        sim.advance(a, steps)
        wp.synchronize_device(sim.device)
        best = max(best, sim.model.batch * steps / (time.perf_counter() - t0))
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--batch", type=int, default=262144)
    ap.add_argument("--nodes", type=int, default=32)
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--variants", default="default,r64,r80,r96,r128,lb128,fast,r96+fast")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    wp.init()
    ov = {"numerics.precision": a.precision, "numerics.nodes": a.nodes}
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", ov), batch=a.batch, device=a.device,
                             params=designs(a.batch))  # fmt: skip
    fk0 = sim.forward_kernels
    rows = []
    variants = a.variants.split(",")
    if variants[-1] != "default":
        variants.append("default")
    for v in variants:
        t0 = time.perf_counter()
        k = build(sim.scalar_type, v)
        wp.load_module(k.module, device=a.device)
        compile_s = time.perf_counter() - t0
        r = rate(sim, k, a.steps)
        sim.forward_kernels = fk0
        rows.append({"variant": v, "moth_steps_per_s": r, "compile_s": compile_s})
        print(f"{v:14s} {r:.4g} moth-steps/s (compile {compile_s:.1f} s)", flush=True)
    print(json.dumps({"device": wp.get_device(a.device).name, "batch": a.batch, "nodes": a.nodes,
                      "precision": a.precision, "rows": rows}))  # fmt: skip
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
