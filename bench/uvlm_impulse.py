"""Free-flying hawkmoth, no gravity, free wake kept whole (no truncation over the run), UVLM (issue 22, validation 6):
the body's linear momentum P (structural, Result.momentum) plus the fluid impulse of the vortex system
I = rho sum_k Gamma_k A_k (bound and wake rings, A_k the ring's vector area 1/2 (p2 - p0) x (p3 - p1), corners in
the ring's circulation order; Saffman, Vortex Dynamics, eq. 3.2.4 for a closed vortex filament) over the first half
period, at several dt.  The lattice's loads at t_n are held over [t_n, t_n+1], so P_n+1 - P_n = dt F_n: the sum
conserved by a force F = -dI/dt is P_n+1 + I_n.  Prints its drift (max over the run of |P_n+1 + I_n - P_1 - I_0|)
per component and against the fluid impulse's own scale.
Usage: python bench/uvlm_impulse.py [N M periods [bernoulli|kutta_joukowski]]."""

import os
import sys

import numpy as np

import warpmoth


def vector_area(c0, c1, c2, c3):
    return 0.5 * np.cross(c2 - c0, c3 - c1)


def run(N, M, spp, periods, loads="bernoulli"):
    ov = {"thorax.mode": "free", "environment.gravity": [0.0, 0.0, 0.0], "aerodynamics.model": "uvlm",
          "aerodynamics.uvlm.wake": "free", "aerodynamics.uvlm.wake_periods": periods + 0.5, "numerics.nodes": N,
          "aerodynamics.uvlm.chordwise_panels": M, "numerics.steps_per_period": spp,
          "aerodynamics.uvlm.loads": loads}  # fmt: skip
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", ov))
    lat = sim.aero.lattice
    rho = float(sim.model.arrays["air_density"][0])
    W, L = 2, lat.L
    imp = []
    solve = sim.aero.solve

    def solve_and_impulse(state):
        s_in = sim.aero.states[0]
        nw = s_in.n_wake
        wk = s_in.wake_points.numpy()[0].reshape(W, N, L + 1, 3).astype(np.float64).copy()
        gw = s_in.wake_gamma.numpy()[0].reshape(W, N - 1, L).astype(np.float64)
        solve(state)
        ring = lat.geometry()["ring_points"][0].reshape(W, N, M + 1, 3).astype(np.float64)
        gb = sim.aero.states[0].gamma.numpy()[0].reshape(W, N - 1, M).astype(np.float64)
        wk[:, :, 0] = ring[:, :, M]
        A = vector_area(ring[:, :-1, :-1], ring[:, 1:, :-1], ring[:, 1:, 1:], ring[:, :-1, 1:])
        I = rho * (gb[..., None] * A).sum(axis=(0, 1, 2))
        if nw > 0:
            Aw = vector_area(wk[:, :-1, :nw], wk[:, 1:, :nw], wk[:, 1:, 1:nw + 1], wk[:, :-1, 1:nw + 1])
            I = I + rho * (gw[:, :, :nw, None] * Aw).sum(axis=(0, 1, 2))
        imp.append(I)

    sim.aero.solve = solve_and_impulse
    r = sim.run(periods=periods)
    P = np.asarray(r.momentum)[:, 0, :3]
    imp = np.array(imp)
    n = min(len(imp), len(P) - 1)
    total = P[1:n + 1] + imp[:n]
    drift = np.abs(total - total[0]).max(axis=0)
    if os.environ.get("UVLM_IMPULSE_SERIES"):
        k = max(1, n // 8)
        print("P_z - P_1:", np.array2string(P[1:n + 1:k, 2] - P[1, 2], precision=3))
        print("I_z - I_0:", np.array2string(imp[:n:k, 2] - imp[0, 2], precision=3))
    return drift, np.abs(imp).max(axis=0), int(r.status[0]), lat.flags.numpy()[0]


if __name__ == "__main__":
    N, M = (int(a) for a in sys.argv[1:3]) if len(sys.argv) > 2 else (8, 2)
    periods = float(sys.argv[3]) if len(sys.argv) > 3 else 0.5
    loads = sys.argv[4] if len(sys.argv) > 4 else "bernoulli"
    print(f"device: CPU ({os.cpu_count()} cores, shared), load average {os.getloadavg()}; N = {N}, M = {M}, "
          f"{periods} periods, free wake kept whole, no gravity, free thorax, loads {loads}")  # fmt: skip
    print("| steps a period | drift x, y, z (kg m/s) | max |I| x, y, z (kg m/s) | drift / max |I| | status |")
    print("|---|---|---|---|---|")
    prev = None
    for spp in (20, 40, 80, 160):
        d, s, st, fl = run(N, M, spp, periods, loads)
        print(f"| {spp} | {d[0]:.3e}, {d[1]:.3e}, {d[2]:.3e} | {s[0]:.3e}, {s[1]:.3e}, {s[2]:.3e} | "
              f"{np.array2string(d / s, precision=3)} | {st} (flags {fl}) |", flush=True)  # fmt: skip
