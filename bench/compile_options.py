"""Cold start against throughput under Warp's compile options (issue 25: a first run in seconds without slower runs).

    python bench/compile_options.py --device cuda [--levels default,2,1] [--batch 65536] [--precision float32]
        [--cpu-flags default,native] [--out FILE.json]

Each setting runs in a fresh Python process with its own empty kernel cache (WARP_CACHE_PATH): the cold API start
(import warpmoth, a hawkmoth Simulator of batch 4, its first steps: bench/cold_start.py's ``api``) timed in wall and
CPU time, then, in the same process on the now compiled modules, the forward throughput of graph-replayed step pairs
at ``--batch`` (random designs of bench/benchmark.py) and the position of instance 0 after 20 steps (the builds
must agree to round-off).  ``--levels``: ``wp.config.optimization_level`` (``default``: Warp's, -O3 on CUDA, -O2 on
the CPU).  ``--cpu-flags``: ``default`` (Warp's, with its inlining thresholds) or ``native`` (``-march=native``
only).  Prints one JSON line per setting.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, os, sys, time, resource
t0 = time.perf_counter()
import warp as wp
wp.config.log_level = wp.LOG_WARNING
level, flags, dev, prec, B = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])
if level != "default":
    wp.config.optimization_level = int(level)
if flags == "native":
    wp.config.cpu_compiler_flags = "-march=native"
wp.init()
sys.path.insert(0, os.path.join(os.getcwd(), "bench"))
import warpmoth
from benchmark import designs
sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {"numerics.precision": prec}), batch=4, device=dev)
sim.run(periods=0.02)
wp.synchronize_device(dev)
cold = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_SELF)
cold_cpu = ru.ru_utime + ru.ru_stime
sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {"numerics.precision": prec}), batch=B, device=dev,
                         params=designs(B))
a = sim.initial_state()
sim.advance(a, 20)
p20 = a.p.numpy()[0].tolist()
wp.synchronize_device(dev)
t = time.perf_counter()
reps = 2
while True:
    sim.advance(a, 2 * reps)
    wp.synchronize_device(dev)
    el = time.perf_counter() - t
    if el > 1.0 or reps > 4096:
        break
    reps *= 2
    t = time.perf_counter()
rate = 2 * reps * B / el
print(json.dumps({"level": level, "cpu_flags": flags, "device": dev, "precision": prec, "cold_wall_s": round(cold, 3),
                  "cold_cpu_s": round(cold_cpu, 3), "batch": B, "moth_steps_per_s": rate,
                  "ok": int((a.status.numpy() == 0).sum()), "p_after_20_steps": p20}))
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--levels", default="default,2,1")
    ap.add_argument("--cpu-flags", default="default")
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--precision", default="float32")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = []
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for flags in args.cpu_flags.split(","):
        for level in args.levels.split(","):
            env = dict(os.environ, WARP_CACHE_PATH=tempfile.mkdtemp(prefix="wpcache_"))
            argv = [sys.executable, "-c", CHILD, level, flags, args.device, args.precision, str(args.batch)]
            r = subprocess.run(argv, capture_output=True, text=True, cwd=root, env=env)
            line = [x for x in r.stdout.splitlines() if x.startswith("{")]
            if r.returncode != 0 or not line:
                print(json.dumps({"level": level, "cpu_flags": flags, "error": r.stderr[-1500:]}), flush=True)
                continue
            rows.append(json.loads(line[-1]))
            print(line[-1], flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
