"""The hawkmoth under the UVLM (issue 22, validation 5 and 6): the free wake stays bounded in hover with the aged
wake cores (and without them blows up and is flagged, not run silently), convergence in the lattice's resolution,
and the impulse of the vortex system (see docs/uvlm.md for the numbers and the figure)."""

import numpy as np
import pytest

import warpmoth
from warpmoth.kernels.uvlm import FLAG_DIVERGED

HOVER_FREE = {"thorax.mode": "tethered", "aerodynamics.model": "uvlm", "aerodynamics.uvlm.wake": "free",
             "numerics.nodes": 8, "aerodynamics.uvlm.chordwise_panels": 2, "numerics.steps_per_period": 80}  # fmt: skip
FIXED_CORES = {"aerodynamics.uvlm.core_growth": 0.0, "aerodynamics.uvlm.wake_core_fraction": 0.0}


def _lift(r):
    """Vertical aerodynamic force history (N), both wings, all terms."""
    return r.aero_force[:, 0].sum(axis=(1, 2))[:, 2]


def _run(ov, periods):
    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", ov))
    return sim, sim.run(periods=periods)


def test_free_wake_hover_is_bounded_with_aged_cores_and_flagged_without():
    """Tethered hawkmoth hover, free wake (N = 8, M = 2, 80 steps a period, 3 periods; 1.5 + 2.5 s).  Default aged
    cores (wake_core_fraction 0.1 of the mean chord, Squire delta = 1): not flagged, the lift of the second and third
    periods stays below 0.2 N (quasi-steady peak ~0.06 N; measured 0.057, 0.060) and their means agree within 5 %
    (a periodic state; measured 0.0211, 0.0214 N).  Fixed cores (the model before): the wake blows up within two
    periods, and the divergence bound (induced speed > 50 x the largest surface speed) flags and freezes the
    instance (measured: flagged at step 99; unflagged, the same blow-up reached lift spikes of +-0.8 N at N = 16)."""
    sim, r = _run(HOVER_FREE, 3)
    L = _lift(r)
    assert r.status[0] == 0 and sim.aero.lattice.flags.numpy()[0] == 0
    p2, p3 = L[80:160], L[160:240]
    assert np.abs(p2).max() < 0.2 and np.abs(p3).max() < 0.2, (np.abs(p2).max(), np.abs(p3).max())
    assert abs(p3.mean() / p2.mean() - 1.0) < 0.05 and p2.mean() > 0, (p2.mean(), p3.mean())
    sim, r = _run({**HOVER_FREE, **FIXED_CORES}, 3)
    assert r.status[0] != 0 and (sim.aero.lattice.flags.numpy()[0] & FLAG_DIVERGED)
    assert sim.aero.lattice.diverged()[0]


@pytest.mark.slow  # ~25 s on 2 shared cores
def test_free_wake_hover_stable_at_the_reported_resolution():
    """The case the coupling's first version went unstable on: N = 16, M = 4, 80 steps a period, 3 periods, free
    wake: not flagged, the lift stays below 0.2 N after the first period and the last two periods' means agree within
    5 % (measured 0.0207, 0.0209 N; max |lift| 0.059, 0.054 N)."""
    sim, r = _run({**HOVER_FREE, "numerics.nodes": 16, "aerodynamics.uvlm.chordwise_panels": 4}, 3)
    L = _lift(r)
    assert r.status[0] == 0 and sim.aero.lattice.flags.numpy()[0] == 0
    p2, p3 = L[80:160], L[160:240]
    assert np.abs(L[80:]).max() < 0.2
    assert abs(p3.mean() / p2.mean() - 1.0) < 0.05 and p2.mean() > 0


def _mean_lift(ov, periods=3):
    return _run({**HOVER_FREE, **ov}, periods)[1].metrics["mean_lift_N"][0]


def test_hawkmoth_mean_lift_converges_in_dt_prescribed_wake():
    """Tethered hover, prescribed near wake (0.25 period), N = 8, M = 2: the mean lift over periods 2-3 at 40, 80,
    160, 320 steps a period: successive differences shrink (measured 3.54e-3, 1.05e-3, 0.56e-3 N,
    bench/uvlm_convergence.py; ~3 s)."""
    lifts = [_mean_lift({"aerodynamics.uvlm.wake": "prescribed", "numerics.steps_per_period": n}) for n in
             (40, 80, 160, 320)]  # fmt: skip
    d = np.abs(np.diff(lifts))
    assert np.all(d[1:] < 0.75 * d[:-1]), (lifts, d)


@pytest.mark.slow  # ~12 s on 2 shared cores
def test_hawkmoth_mean_lift_converges_in_n_and_wake_length_free_wake():
    """Tethered hover, free wake, 80 steps a period: the mean lift over periods 2-3 converges in the spanwise nodes
    (N = 5, 8, 16 at M = 2: differences 2.79e-3, 0.91e-3 N) and in the wake length (0.125, 0.25, 0.5 periods:
    7.2e-4, 6.8e-4 N; 1 period: 4.8e-4 more, bench/uvlm_convergence.py).  Not in M at this dt (docs/uvlm.md)."""
    lifts = [_mean_lift({"numerics.nodes": n}) for n in (5, 8, 16)]
    d = np.abs(np.diff(lifts))
    assert d[1] < 0.5 * d[0], (lifts, d)
    lifts = [_mean_lift({"aerodynamics.uvlm.wake_periods": w}) for w in (0.125, 0.25, 0.5)]
    d = np.abs(np.diff(lifts))
    assert d[1] < d[0] and d[1] < 0.05 * abs(lifts[-1]), (lifts, d)


def _momentum_step_mismatch(spp):
    ov = {"thorax.mode": "free", "environment.gravity": [0.0, 0.0, 0.0], "aerodynamics.model": "uvlm",
          "aerodynamics.uvlm.wake": "free", "numerics.nodes": 8, "aerodynamics.uvlm.chordwise_panels": 2,
          "numerics.steps_per_period": spp}  # fmt: skip
    sim, r = _run(ov, 0.5)
    assert r.status[0] == 0
    P = np.asarray(r.momentum)[:, 0, :3]
    F = r.aero_force[:, 0].sum(axis=(1, 2))
    dP, FdT = np.diff(P, axis=0), sim.aero.dt * F[:-1]
    return np.abs(dP - FdT).max() / np.abs(FdT).max()


@pytest.mark.slow  # ~7-11 s on 2 shared cores
def test_free_flight_momentum_changes_by_the_held_lattice_force():
    """Free thorax, no gravity, free wake: the only external force is the lattice's, so the body's linear momentum
    (Result.momentum, from the state) changes over step n by dt F_n, F_n the lattice's total force at t_n
    (Result.aero_force), up to the rotation of the wing over the step: the wrench is held in node axes, so the world
    force turns with the wing, a per-step error O(dt^2) against dt F_n: first order relative to it.  Measured at 40,
    80, 160 steps a period: relative mismatch 1.98e-2, 1.02e-2, 0.51e-2 (orders 0.96, 0.99); asserted order > 0.8
    and < 1 % at 160 steps, so no other term (a quasi-steady force or the added mass left on would leave an O(1)
    mismatch).  The sum of the body's momentum and the fluid impulse of the vortex system is NOT conserved
    (bench/uvlm_impulse.py, docs/uvlm.md; test_kutta_joukowski_loads_cut_the_impulse_drift)."""
    e = [_momentum_step_mismatch(n) for n in (40, 80, 160)]
    orders = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    assert np.all(orders > 0.8) and e[-1] < 0.01, (e, orders)


def test_kutta_joukowski_loads_add_the_leading_edge_suction_on_the_hawkmoth():
    """Tethered hover, N = 8, M = 2, 40 steps a period, prescribed wake: the full leading-edge suction
    (aerodynamics.uvlm.loads = "kutta_joukowski") more than doubles the mean lift of the normal-force loads and lowers
    the mechanical power (measured 0.0574 vs 0.0233 N, 0.233 vs 0.327 W; at N = 16, M = 4, 80 steps 0.0601 vs
    0.0246 N, docs/uvlm.md): at the hovering wing's ~45 deg the suction, along the chord towards the leading edge,
    points up and forward against the stroke.  The kernels' checks of the suction itself are in
    tests/kernels/test_uvlm.py (induced drag, impulse theorem)."""
    ov = {"thorax.mode": "tethered", "numerics.nodes": 8, "numerics.steps_per_period": 40,
          "aerodynamics.model": "uvlm", "aerodynamics.uvlm.chordwise_panels": 2}  # fmt: skip
    m = {}
    for loads in ("bernoulli", "kutta_joukowski"):
        sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**ov, "aerodynamics.uvlm.loads": loads}))
        assert sim.aero.lattice.loads == loads
        m[loads] = sim.run_metrics(periods=2)
    lift = {k: float(v["mean_lift_N"][0]) for k, v in m.items()}
    power = {k: float(v["mean_mechanical_power_W"][0]) for k, v in m.items()}
    assert 2.0 < lift["kutta_joukowski"] / lift["bernoulli"] < 3.0, lift
    assert power["kutta_joukowski"] < 0.9 * power["bernoulli"], power


@pytest.mark.slow  # ~15 s on 2 shared cores
def test_kutta_joukowski_loads_cut_the_impulse_drift():
    """bench/uvlm_impulse.py's free-flight case (free wake kept whole, no gravity, N = 8, M = 2, half a period, 40
    steps a period): the drift of body momentum + fluid impulse in z, relative to max |I_z|, is 0.54 with the
    normal-force loads and 0.09 with the Kutta-Joukowski loads (measured): asserted > 0.4 and < 0.15, i.e. the
    missing suction is the main part of the normal-force loads' non-conservation.  Conservation itself (drift -> 0
    with dt) is not reached: docs/uvlm.md."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
    import uvlm_impulse

    rel = {}
    for loads in ("bernoulli", "kutta_joukowski"):
        drift, scale, status, flags = uvlm_impulse.run(8, 2, 40, 0.5, loads)
        assert status == 0 and flags == 0
        rel[loads] = drift[2] / scale[2]
    assert rel["bernoulli"] > 0.4 and rel["kutta_joukowski"] < 0.15, rel
