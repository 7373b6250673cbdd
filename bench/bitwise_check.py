"""Bitwise regression check for restructurings (not physics changes): runs the hawkmoth scene (free flight with a
Lambda snapshot, tethered, a mixed batch with per-instance designs, scan metrics) on the CPU and saves or compares
every output array exactly.

    python bench/bitwise_check.py save BEFORE.npz     # on the old code
    python bench/bitwise_check.py compare BEFORE.npz  # on the new code: exit 1 unless every array is bitwise equal
"""

import sys

import numpy as np

import warpmoth


def outputs() -> dict[str, np.ndarray]:
    out = {}
    sc = warpmoth.load_scene("hawkmoth")
    r = warpmoth.Simulator(sc).run(periods=2, snapshots=3)
    out.update({f"free/{k}": v for k, v in r.arrays().items() if v is not None})
    r = warpmoth.Simulator(sc.with_overrides({"thorax.mode": "tethered"})).run(periods=2)
    out.update({f"tethered/{k}": v for k, v in r.arrays().items() if v is not None})
    params = {
        "kinematics.flap.amplitude_deg": np.array([45.0, 60.0, 75.0]),
        "kinematics.torsion.phase_deg": np.array([30.0, 90.0, 120.0]),
        "wing.span": np.array([0.05, 0.055, 0.06]),
    }
    b = sc.with_overrides(
        {
            "kinematics.pitch.amplitude_deg": 10.0,
            "kinematics.bending_z.profile": "uniform",
            "kinematics.bending_z.alpha1": 2.0,
            "numerics.nodes": 16,
        }
    )
    r = warpmoth.Simulator(b, batch=3, params=params).run(periods=2, record_every=5)
    out.update({f"batch/{k}": v for k, v in r.arrays().items() if v is not None})
    m = warpmoth.Simulator(b, batch=3, params=params).run_metrics(periods=2, record_every=4)
    out.update({f"metrics/{k}": np.asarray(v) for k, v in m.items()})
    # passive wings (the modal sweep), a control transition (the general forward build), a gradient (the
    # differentiable build)
    pa = warpmoth.load_scene("hawkmoth-passive", {"numerics.nodes": 8, "numerics.steps_per_period": 1000})
    r = warpmoth.Simulator(pa, batch=2, params={"wing.span": np.array([0.05, 0.056])}).run(periods=0.3, record_every=8)
    out.update({f"passive/{k}": v for k, v in r.arrays().items() if v is not None})
    sim = warpmoth.Simulator(sc, batch=2)
    st = sim.initial_state()
    sim.advance(st, 20)
    sim.set_control(st, flap_amplitude_deg=[55.0, 65.0], torsion_phase_deg=80.0, duration=0.02)
    sim.advance(st, 60)
    out.update({f"control/{k}": v for k, v in st.numpy().items()})
    g = warpmoth.Simulator(b, batch=3, params=params).gradients(
        ["mean_lift_N", "mean_pitching_moment_Nm"], ["wing.span", "kinematics.torsion.phase_deg"], periods=0.3
    )
    out.update({f"gradient/{m}/{k}": np.asarray(g[m][k]) for m in g for k in g[m]})
    return out


if __name__ == "__main__":
    mode, path = sys.argv[1], sys.argv[2]
    new = outputs()
    if mode == "save":
        np.savez(path, **new)
        print(f"saved {len(new)} arrays to {path}")
    else:
        old = dict(np.load(path))
        bad = [
            k
            for k in old
            if k not in new or old[k].shape != new[k].shape or not np.array_equal(old[k], new[k], equal_nan=True)
        ]
        missing = sorted(set(old) ^ set(new))
        print(f"{len(old)} arrays compared, {len(bad)} differ: {bad[:10]}; not in both: {missing}")
        sys.exit(1 if bad else 0)
