"""`warpmoth optimize` on a pool of worker processes against one process: what ``workers = K`` gains on this CPU.

    python bench/optimize_pool.py [SPEC.toml] [--workers 2] [--repeat 1] [--max-evaluations 0] [--gradient G]
                                  [--pairs 10] [--out DIR]

The same optimisation (default examples/optimize_hawkmoth.toml: 8 starts, 4 variables, the adjoint of 2 metrics;
``--gradient finite_difference`` for the differences; ``--max-evaluations N`` caps the run) into fresh folders with
workers = 1 (in this process) and workers = K, interleaved ``--repeat`` times, after one short warm-up that loads the
kernels into the cache.  Per run: wall time; CPU seconds of this process (``resource.getrusage``: the optimisers,
the files, and with workers = 1 the simulation) and of each worker (their own clocks, sent with every reply);
the split used.  On a shared machine the wall times depend on the other load (recorded: the load average); the CPU
figures give what the pool would take on an idle machine, ``this process's CPU + the busiest worker's CPU`` (the
workers run in parallel, this process waits while they do): ``ideal_speedup_from_cpu``.  Checks that the two runs'
optimize.json (but the wall time) and iterates.npz are bitwise equal.

Then ``--pairs`` interleaved single evaluations of the same designs (the spec's starts), in this process and on the
pool, both engines built beforehand (no start-up inside), alternating: the median ratio of adjacent pairs is the
per-evaluation speedup, robust to the slow drift of a shared machine's speed that separate whole runs are not.
Writes DIR/optimize_pool_cpu.json.
"""

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from warpmoth.analysis import optimize_pool as op
from warpmoth.analysis.optimize import OptimizeSpec, run_optimize

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "optimize_hawkmoth.toml"


def self_cpu() -> float:
    s = resource.getrusage(resource.RUSAGE_SELF)
    return s.ru_utime + s.ru_stime


def interleaved(spec, workers: int, pairs: int) -> dict:
    """Single evaluations alternating in this process and on the pool (module doc); wall seconds per pair."""
    from scipy.stats import qmc

    scene = spec.scene_obj()
    keys = list(spec.variables)
    metrics = [spec.objective["metric"]] + [c["metric"] for c in spec.constraints
                                            if c["metric"] != spec.objective["metric"]]  # fmt: skip
    u = qmc.LatinHypercube(d=len(keys), seed=spec.seed).random(spec.starts)
    params = spec.from_unit(u)[0]
    one = op.make_engine(spec, scene, params, metrics, workers=1)
    many = op.make_engine(spec, scene, params, metrics, workers=workers)
    rows = []
    try:
        for eng in (one, many):  # first calls: the pool's start, first-touch of the buffers
            eng.set_params(params)
            eng.gradients(metrics, keys, periods=spec.periods)
        prof = {"in_process": [], "pool": []}
        for _ in range(pairs):
            t = []
            for eng, where in ((one, "in_process"), (many, "pool")):
                t0 = time.perf_counter()
                eng.set_params(params)
                G = eng.gradients(metrics, keys, periods=spec.periods)
                t.append(time.perf_counter() - t0)
                prof[where].append(profile(G, t[-1]))
            rows.append([round(t[0], 4), round(t[1], 4), round(t[0] / t[1], 3), os.getloadavg()[0]])
    finally:
        many.close()
    r = [x[2] for x in rows]
    med = {w: {k: round(float(np.median([p[k] for p in ps])), 4) for k in ps[0]} for w, ps in prof.items()}
    return {"pairs": rows, "processes": many.workers, "median_in_process_s": float(np.median([x[0] for x in rows])),
            "median_pool_s": float(np.median([x[1] for x in rows])), "speedup_per_evaluation_median": float(
            np.median(r)), "speedup_per_evaluation_range": [min(r), max(r)], "profile_median_s": med}  # fmt: skip


def profile(G, wall: float) -> dict:
    """Where one evaluation's wall time went (the engines' own timings, wall seconds): in this process the forward
    pass and each metric's backward pass; on the pool the slowest worker's forward + backward passes and the rest
    (requests, replies, this process's assembly)."""
    ms = list(G)
    info = G[ms[0]].info
    if "per_worker" not in info:  # in this process: one forward, a backward per metric (finite differences: none)
        out = {"wall": wall, "forward": info["forward_s"]}
        out.update({f"backward:{m}": G[m].info["backward_s"] for m in ms})
        return out
    gm, gs = info["split"]  # adjoint pool: worker g gs + s, the forward of slice s, the backward of metrics j % gm = g
    busy = {}
    for j, m in enumerate(ms):
        for s, i in enumerate(G[m].info["per_worker"]):
            w = (j % gm) * gs + s
            busy[w] = busy.get(w, i["forward_s"]) + i["backward_s"]
    return {"wall": wall, "busiest_worker": max(busy.values()), "rest": wall - max(busy.values())}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("spec", nargs="?", default=str(EXAMPLE))
    ap.add_argument("--workers", type=int, default=op.cpu_cores())
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--max-evaluations", type=int, default=0, help="per start (0: the spec's)")
    ap.add_argument("--gradient", default=None, choices=["adjoint", "finite_difference"])
    ap.add_argument("--pairs", type=int, default=10, help="interleaved single evaluations (0: none)")
    ap.add_argument("--out", default=".")
    a = ap.parse_args()
    spec = OptimizeSpec.from_toml(a.spec)
    if a.max_evaluations:
        spec.max_evaluations = a.max_evaluations
    if a.gradient:
        spec.gradient = a.gradient
    spec.validate()
    engines = []
    make = op.make_engine

    def recording(*args, **kw):  # the engine of each run: its workers' CPU clocks
        eng = make(*args, **kw)
        engines.append(eng)
        return eng

    op.make_engine = recording
    info = {"device": "cpu", "cores": op.cpu_cores(), "spec": a.spec, "starts": spec.starts,
            "variables": len(spec.variables), "gradient": spec.gradient_method(), "workers": a.workers,
            "max_evaluations": spec.max_evaluations or 3 * spec.max_iter, "date": time.strftime("%Y-%m-%d %H:%M"),
            "loadavg_before": os.getloadavg(), "runs": []}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        warm = OptimizeSpec(**{**spec.__dict__, "max_iter": 1, "max_evaluations": 1})
        run_optimize(warm, Path(tmp) / "warm", progress=False, workers=1)  # the kernels compiled / loaded once
        docs = {}
        for r in range(a.repeat):
            for w in (1, a.workers):
                out = Path(tmp) / f"o{r}_{w}"
                c0, t0, l0 = self_cpu(), time.perf_counter(), os.getloadavg()[0]
                doc = run_optimize(spec, out, progress=False, workers=w)
                wall, cpu = time.perf_counter() - t0, self_cpu() - c0
                eng = engines[-1]
                pool = getattr(eng, "pool", None) or getattr(getattr(eng, "engine", None), "runner", None)
                pool = getattr(pool, "pool", pool)
                wcpu = list(pool.cpu_s) if pool is not None and hasattr(pool, "cpu_s") else []
                E = doc["batched_evaluations"]
                row = {"workers": w, "processes": eng.workers, "wall_s": round(wall, 2), "this_process_cpu_s":
                       round(cpu, 2), "worker_cpu_s": [round(c, 2) for c in wcpu], "evaluations": E,
                       "wall_per_evaluation_s": round(wall / E, 4),
                       "idle_machine_estimate_s": round(cpu + max(wcpu, default=0.0), 2),
                       "split": [eng.gm, eng.gs] if hasattr(eng, "gm") else None,
                       "loadavg_1min_start": l0, "loadavg_1min_end": os.getloadavg()[0]}  # fmt: skip
                info["runs"].append(row)
                print(json.dumps(row), flush=True)
                docs.setdefault(w, []).append(out)
        one, many = docs[1][0], docs[a.workers][0]
        ja, jb = (json.loads((d / "optimize.json").read_text()) for d in (one, many))
        ja.pop("wall_time_s"), jb.pop("wall_time_s")
        x, y = np.load(one / "iterates.npz"), np.load(many / "iterates.npz")
        info["bitwise_equal"] = ja == jb and x.files == y.files and all(np.array_equal(x[k], y[k]) for k in x.files)
    if a.pairs:
        info["interleaved"] = interleaved(spec, a.workers, a.pairs)
    info["loadavg_after"] = os.getloadavg()
    by = {w: [r for r in info["runs"] if r["workers"] == w] for w in (1, a.workers)}
    best = {w: min(r["wall_s"] for r in rs) for w, rs in by.items()}
    ideal = {w: min(r["idle_machine_estimate_s"] for r in rs) for w, rs in by.items()}
    info["speedup_wall_best"] = round(best[1] / best[a.workers], 3)
    info["ideal_speedup_from_cpu"] = round(ideal[1] / ideal[a.workers], 3)
    keys = ("speedup_wall_best", "ideal_speedup_from_cpu", "bitwise_equal", "loadavg_before", "loadavg_after")
    print(json.dumps({k: info[k] for k in keys}))
    if a.pairs:
        print(json.dumps({k: v for k, v in info["interleaved"].items() if k != "pairs"}))
    out = Path(a.out) / "optimize_pool_cpu.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(info, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
