"""Free-flying hawkmoth, no gravity, free wake kept whole (no truncation over the run), UVLM (issue 22, validation 6):
the body's linear momentum P (structural, Result.momentum) plus the fluid impulse of the vortex system
I = rho sum_k Gamma_k A_k (bound and wake rings, A_k the ring's vector area 1/2 (p2 - p0) x (p3 - p1), corners in
the ring's circulation order; Saffman, Vortex Dynamics, eq. 3.2.4 for a closed vortex filament) over the first half
period, at several dt.  The lattice's loads at t_n are held over [t_n, t_n+1], so P_n+1 - P_n = dt F_n: the sum
conserved by a force F = -dI/dt is P_n+1 + I_n.  Prints its drift (max over the run of |P_n+1 + I_n - P_1 - I_0|)
per component and against the fluid impulse's own scale.

Second table (the lattice alone, tests/core/test_uvlm_impulse.py): the lattice obeys F + dI/dt = R + O(dt), R the
discrete self-force of its vortex system (rho sum Gamma_seg u_ind x l over the bound segments at their midpoints,
as the Kutta-Joukowski loads take them, and the wake segments with the mean of their end vertices' velocities, as
the explicit convection moves them; the trailing-edge line with its vertices).  R vanishes for the exact vortex sheet
(a vortex system exerts no net force on itself), not for the lattice: it is a spatial error.  The table gives
max_n |I_n + dt sum_(m <= n) F_m| / max |I| (I = 0 before the first step: the lattice starts from rest) and the same
with R subtracted, per component: the first is what issue 22 asks to be conserved, the second is the time error.
Usage: python bench/uvlm_impulse.py [N M periods [bernoulli|kutta_joukowski]]."""

import os
import sys

import numpy as np

import warpmoth
from warpmoth.core.uvlm import UVLMState


def vector_area(c0, c1, c2, c3):
    return 0.5 * np.cross(c2 - c0, c3 - c1)


def _corners(g):
    return [g[:, :-1, :-1], g[:, 1:, :-1], g[:, 1:, 1:], g[:, :-1, 1:]]


def self_force(lat, s_in, s_out, ring, gb, wk, gw, nw):
    """R of the module docstring (per unit density), instance 0: ring (W, N, M+1, 3), gb (W, N-1, M) this step's
    bound rings; wk (W, N, nw+1, 3) (row 0 = this step's trailing edge), gw (W, N-1, nw) the wake of s_in."""
    M = lat.M
    snap = UVLMState(gamma=s_out.gamma, gamma_prev=s_out.gamma_prev, wake_points=s_in.wake_points,
                     wake_gamma=s_in.wake_gamma, n_wake=nw)  # fmt: skip

    def vel(p):
        q = np.zeros((lat.B,) + p.reshape(-1, 3).shape)
        q[0] = p.reshape(-1, 3)
        return lat.induced_velocity(snap, q)[0].reshape(p.shape)

    c = _corners(ring)
    a, b = np.stack(c), np.stack([c[(q + 1) % 4] for q in range(4)])
    u = vel(0.5 * (a + b))
    te = np.zeros(a.shape[:-1], bool)
    te[2, :, :, M - 1] = True  # the trailing-edge line moves with its vertices (the wake's row 0)
    u[te] = 0.5 * (vel(a[te]) + vel(b[te]))
    R = np.einsum("wij,qwijc->c", gb, np.cross(u, b - a))
    if nw and lat.free_wake:
        cw, cu = _corners(wk), _corners(vel(wk))
        for q in range(4):
            R += np.einsum("wij,wijc->c", gw, np.cross(0.5 * (cu[q] + cu[(q + 1) % 4]), cw[(q + 1) % 4] - cw[q]))
    return R


def run(N, M, spp, periods, loads="bernoulli", lattice=False):
    """Drift of P + I (per component), max |I| (per component), the run's status and the lattice's flags; with
    lattice=True also the lattice-alone drifts of the module docstring (without R, with R subtracted)."""
    ov = {"thorax.mode": "free", "environment.gravity": [0.0, 0.0, 0.0], "aerodynamics.model": "uvlm",
          "aerodynamics.uvlm.wake": "free", "aerodynamics.uvlm.wake_periods": periods + 0.5, "numerics.nodes": N,
          "aerodynamics.uvlm.chordwise_panels": M, "numerics.steps_per_period": spp,
          "aerodynamics.uvlm.loads": loads}  # fmt: skip
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", ov))
    lat = sim.aero.lattice
    rho = float(sim.model.arrays["air_density"][0])
    W, L = 2, lat.L
    imp, force, selfF = [], [], []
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
        if lattice:
            s_out, s_in2 = sim.aero.states
            force.append(sim.aero.loads.total_force.numpy()[0].astype(np.float64).copy())
            selfF.append(rho * self_force(lat, s_in2, s_out, ring, gb, wk[:, :, :nw + 1], gw[:, :, :nw], nw))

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
    out = drift, np.abs(imp).max(axis=0), int(r.status[0]), lat.flags.numpy()[0]
    if not lattice:
        return out
    dt = float(sim.model.arrays["dt"][0])
    F, R, scale = np.array(force), np.array(selfF), np.abs(imp).max(axis=0)
    q0 = np.abs(imp + dt * np.cumsum(F, axis=0)).max(axis=0) / scale
    q = np.abs(imp + dt * np.cumsum(F - R, axis=0)).max(axis=0) / scale
    return out + (q0, q, np.linalg.norm(R[4:], axis=1).max() / np.linalg.norm(F[4:], axis=1).max())


if __name__ == "__main__":
    N, M = (int(a) for a in sys.argv[1:3]) if len(sys.argv) > 2 else (8, 2)
    periods = float(sys.argv[3]) if len(sys.argv) > 3 else 0.5
    loads = sys.argv[4] if len(sys.argv) > 4 else "bernoulli"
    print(f"device: CPU ({os.cpu_count()} cores, shared), load average {os.getloadavg()}; N = {N}, M = {M}, "
          f"{periods} periods, free wake kept whole, no gravity, free thorax, loads {loads}")  # fmt: skip
    rows = []
    print("| steps a period | drift x, y, z (kg m/s) | max |I| x, y, z (kg m/s) | drift / max |I| | status |")
    print("|---|---|---|---|---|")
    for spp in (20, 40, 80, 160):
        d, s, st, fl, q0, q, rf = run(N, M, spp, periods, loads, lattice=True)
        rows.append((spp, q0, q, rf))
        print(f"| {spp} | {d[0]:.3e}, {d[1]:.3e}, {d[2]:.3e} | {s[0]:.3e}, {s[1]:.3e}, {s[2]:.3e} | "
              f"{np.array2string(d / s, precision=3)} | {st} (flags {fl}) |", flush=True)  # fmt: skip
    print("\nThe lattice alone (x, z; y = 0 by symmetry): max |I + dt sum F| / max |I|, the same minus dt sum R, "
          "max |R| / max |F| (after the start's first 4 steps)")
    print("| steps a period | I + dt sum F | I + dt sum (F - R) | max |R| / max |F| |")
    print("|---|---|---|---|")
    for spp, q0, q, rf in rows:
        print(f"| {spp} | {q0[0]:.3f}, {q0[2]:.3f} | {q[0]:.3f}, {q[2]:.3f} | {rf:.3f} |")
