"""UVLM throughput: Biot-Savart segment evaluations per second and lattice steps per second, on one device.

    python bench/uvlm_throughput.py [--device cuda] [--batch 16] [--chordwise 4] [--sections 17] [--wings 2]
                                    [--wake-rows 32] [--precision float64] [--free-wake] [--steps 5] [--out FILE]

The lattice: B instances of two flapping rectangular wings (span 0.05 m, chord 0.02 m, 26 Hz: hawkmoth-sized; the
geometry does not change the cost), W wings x (N - 1) x M rings, K = W (N-1) M unknowns, a wake of L rows (filled
before timing: every timed step sees the full wake, K_w = W (N-1) L rings, S_w = W [(L + 1)(N - 1) + L N] wake
segments, each shared segment evaluated once).  Segment evaluations per step and instance: influence 4 K^2, wake
right-hand side K S_w, free wake (4 K + S_w) W N (L + 1).

Reported (each the fastest of --repeat timed runs after a warm-up, wp.synchronize_device around each):
- ``bs_raw``: the Biot-Savart kernel alone (segment_velocity_sums: every point against every segment), evals/s;
- ``influence``: the influence-matrix kernel (4 K^2 per instance), evals/s;
- ``wake_rhs``: the wake right-hand-side kernel (K S_w per instance), evals/s;
- ``solve``: the dense LU (one thread per instance), solves/s;
- ``step``: whole VortexLattice.step (vertex inputs already on the device; wind, rho, origin copied per step),
  instance-steps/s and steps/s.
Writes a JSON record to --out when given.  On a shared machine (other processes on the cores) the numbers are
lower bounds; say so with them.
"""

import argparse
import json
import os
import platform
import sys
import time

import numpy as np
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from warpmoth.core.uvlm import VortexLattice, rectangular_wing  # noqa: E402


def flapping_frames(B, N, M, steps, dt, freq=26.0, amp=1.0):
    """(positions, velocities) per step of two mirrored rectangular wings flapping about the x axis."""
    R = rectangular_wing(B, 0.05, 0.02, N, M, 0.2, y0=0.005)[:, 0]
    out = []
    for n in range(steps):
        t = n * dt
        w = 2 * np.pi * freq
        phi, dphi = amp * np.sin(w * t), amp * w * np.cos(w * t)
        c, s = np.cos(phi), np.sin(phi)
        X = R.copy()
        X[..., 1], X[..., 2] = c * R[..., 1] - s * R[..., 2], s * R[..., 1] + c * R[..., 2]
        V = np.zeros_like(X)
        V[..., 1], V[..., 2] = -dphi * X[..., 2], dphi * X[..., 1]
        Xl, Vl = X.copy(), V.copy()
        Xl[..., 1] *= -1
        Vl[..., 1] *= -1
        out.append((np.stack([X, Xl], 1), np.stack([V, Vl], 1)))
    return out


def timed(fn, repeat, device, before=None):
    """Fastest of ``repeat`` timed calls of fn (``before`` runs untimed ahead of each): on a shared machine the
    fastest run is the least disturbed one."""
    ts = []
    for _ in range(repeat):
        if before is not None:
            before()
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        ts.append(time.perf_counter() - t0)
    return float(np.min(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--chordwise", type=int, default=4)
    ap.add_argument("--sections", type=int, default=17)
    ap.add_argument("--wings", type=int, default=2, choices=[2])
    ap.add_argument("--wake-rows", type=int, default=32)
    ap.add_argument("--precision", default="float64", choices=["float64", "float32"])
    ap.add_argument("--free-wake", action="store_true")
    ap.add_argument("--solver", default="auto", choices=["auto", "instance", "columns"])
    ap.add_argument("--steps", type=int, default=5, help="timed full steps per repeat")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument("--fast-math", action="store_true",
                    help="CUDA: compile the lattice module with fast math (approximate float32 division and sqrt)")
    ap.add_argument("--synthetic-wake", action="store_true",
                    help="fill the wake by writing L rows (trailing edge convected by the wind, decaying circulation) "
                         "instead of stepping L times: the cost at a full wake without the fill's minutes")
    a = ap.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    dev = a.device
    B, N, M, L = a.batch, a.sections, a.chordwise, a.wake_rows
    lat = VortexLattice(B, N, M, wings=2, wake_rows=L, free_wake=a.free_wake, precision=a.precision, device=dev,
                        solver=a.solver, fast_math=a.fast_math)
    K, Kw = lat.K, lat.Kw
    dt = 1.0 / (26.0 * 40)
    period = 40  # steps per flapping period (dt = 1 / (26 Hz x 40)): one period of frames, cycled (periodic motion)
    frames = [
        (wp.array(X.reshape(B, -1, 3).astype(lat.np_dtype), dtype=lat.k.vec3, device=dev),
         wp.array(V.reshape(B, -1, 3).astype(lat.np_dtype), dtype=lat.k.vec3, device=dev))
        for X, V in flapping_frames(B, N, M, period, dt)
    ]  # on the device before timing: the timed steps copy no host arrays
    s0, s1 = lat.new_state(), lat.new_state()
    t0 = time.perf_counter()
    for n in range(2 if a.synthetic_wake else L + 1):  # fill the wake (and compile)
        X, V = frames[n % period]
        lat.step(s0, s1, X, V, wind=(0.5, 0.0, 0.0), rho=1.2, dt=dt)
        s0, s1 = s1, s0
    n = 2 if a.synthetic_wake else L + 1
    if a.synthetic_wake:  # row r: the trailing edge r steps downstream at the wind speed; circulation decaying in r
        te = lat._ring.numpy().astype(np.float64).reshape(B, 2, N, M + 1, 3)[:, :, :, M]
        r = np.arange(L + 1)
        wk = te[:, :, :, None, :] + (0.5 * dt * r)[None, None, None, :, None] * np.array([1.0, 0.0, 0.0])
        g0 = s0.gamma.numpy().astype(np.float64).reshape(B, 2, N - 1, M)[..., M - 1]
        gw = g0[..., None] * np.exp(-r[:L] / 40.0)
        s0.wake_points.assign(wk.reshape(B, -1, 3).astype(lat.np_dtype))
        s0.wake_gamma.assign(gw.reshape(B, -1).astype(lat.np_dtype))
        s0.n_wake = L
    wp.synchronize_device(dev)
    fill_s = time.perf_counter() - t0
    assert s0.n_wake == L
    k = lat.k
    S = lat.S
    res = {"device": wp.get_device(dev).name, "alias": dev, "host": platform.node(), "cpu": platform.processor(),
           "precision": a.precision, "B": B, "N": N, "M": M, "W": 2, "L": L, "K": K, "K_w": Kw,
           "free_wake": a.free_wake, "solver": lat.solver, "fill_s_incl_compile": fill_s,
           "fast_math": a.fast_math, "synthetic_wake": a.synthetic_wake,
           "load_average_1min_at_start": os.getloadavg()[0], "cpu_count": os.cpu_count()}

    # raw Biot-Savart: 4 K segments (the bound rings of instance 0) against K * B points
    ring = lat._ring.numpy().astype(np.float64)[0].reshape(2, N, M + 1, 3)
    segs_a, segs_b = [], []
    for w in range(2):
        for i in range(N - 1):
            for j in range(M):
                c = [ring[w, i, j], ring[w, i + 1, j], ring[w, i + 1, j + 1], ring[w, i, j + 1]]
                for q in range(4):
                    segs_a.append(c[q])
                    segs_b.append(c[(q + 1) % 4])
    npd = lat.np_dtype
    A_ = wp.array(np.array(segs_a, dtype=npd), dtype=k.vec3, device=dev)
    B_ = wp.array(np.array(segs_b, dtype=npd), dtype=k.vec3, device=dev)
    G_ = wp.array(np.ones(len(segs_a), dtype=npd), dtype=S, device=dev)
    P_ = wp.array(lat._colloc.numpy().reshape(-1, 3), dtype=k.vec3, device=dev)
    out = wp.zeros(P_.shape[0], dtype=k.vec3, device=dev)
    rc = S(float(lat._core.numpy()[0]))

    def raw():
        wp.launch(k.segment_velocity_sums, dim=P_.shape[0], inputs=[A_, B_, G_, rc, len(segs_a), P_], outputs=[out],
                  device=dev)

    raw()
    t = timed(raw, a.repeat, dev)
    res["bs_raw_evals_per_s"] = P_.shape[0] * len(segs_a) / t

    def infl():
        lat.launch_influence_matrix()

    t = timed(infl, a.repeat, dev)
    res["influence_s"] = t
    res["influence_evals_per_s"] = B * 4 * K * K / t

    def rhs():
        lat.launch_wake_rhs(s0)

    t = timed(rhs, a.repeat, dev)
    res["wake_rhs_s"] = t
    Sw = 2 * ((L + 1) * (N - 1) + L * N)
    res["S_w"] = Sw
    res["wake_rhs_evals_per_s"] = B * K * Sw / t

    def assemble():
        infl()
        rhs()

    def solve():
        lat.launch_solve(s1.gamma)

    t_solve = timed(solve, a.repeat, dev, before=assemble)
    res["solve_s"] = t_solve
    res["solves_per_s"] = B / max(t_solve, 1e-12)

    state = {"s0": s0, "s1": s1, "n": n}

    def steps():
        for _ in range(a.steps):
            X, V = frames[state["n"] % period]
            lat.step(state["s0"], state["s1"], X, V, wind=(0.5, 0.0, 0.0), rho=1.2, dt=dt)
            state["s0"], state["s1"] = state["s1"], state["s0"]
            state["n"] += 1

    t = timed(steps, a.repeat, dev) / a.steps
    res["step_s"] = t
    res["steps_per_s"] = 1.0 / t
    res["instance_steps_per_s"] = B / t
    evals = 4 * K * K + K * Sw + ((4 * K + Sw) * 2 * N * (L + 1) if a.free_wake else 0)
    res["segment_evals_per_step_and_instance"] = evals
    res["step_evals_per_s"] = B * evals / t
    res["load_average_1min_at_end"] = os.getloadavg()[0]
    # a fingerprint of the last solve (instance 0) to compare builds (fast math, precision): |Gamma|, total force
    res["gamma_norm_instance0"] = float(np.linalg.norm(state["s0"].gamma.numpy()[0].astype(np.float64)))
    res["total_force_instance0"] = [float(x) for x in lat._tot_f.numpy()[0]]
    for key, v in res.items():
        print(f"{key:40s} {v:.4g}" if isinstance(v, float) else f"{key:40s} {v}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(res, f, indent=1)
    return res


if __name__ == "__main__":
    main()
