"""The analyses accept aerodynamics.model = "uvlm" (issue 22, "done when"): tethered trim and design scans (imposed
and passive wings) checked against plain Simulator runs of the same designs, and the hover analysis's Floquet
linearisation against the free moth's symmetries (the lattice's own checks: tests/kernels/test_uvlm.py,
tests/core/test_uvlm_*.py; optimise: tests/analysis/test_optimize_fd.py)."""

import sys
from pathlib import Path

import numpy as np

import warpmoth
from warpmoth.analysis.trim import COMPONENTS, trim_tethered
from warpmoth.scan.run import run_scan
from warpmoth.scan.spec import ScanSpec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_trim import host_residual  # noqa: E402  (the host's evaluation of a run's support wrench)

TINY_UVLM = {"aerodynamics.model": "uvlm", "numerics.nodes": 6, "numerics.steps_per_period": 40,
             "aerodynamics.uvlm.chordwise_panels": 2}  # fmt: skip


def test_tethered_trim_under_uvlm_balances_and_a_plain_run_reproduces_it():
    """Trim the tethered hawkmoth's vertical force and pitch moment by flap amplitude and offset for two spans under
    the lattice; the trimmed scenes, run alone and evaluated on the host from their records, give the trim's residual
    (below its tolerance 1e-6), and the untrimmed designs were far from balance (> 1e-3)."""
    sc = warpmoth.load_scene("hawkmoth", TINY_UVLM)
    spans = np.array([0.050, 0.058])
    vary = ("kinematics.flap.amplitude_deg", "kinematics.flap.offset_deg")
    tr = trim_tethered(sc, vary, {"wing.span": spans}, tol=1e-6)
    assert tr.converged.all(), tr.reason
    sel = [COMPONENTS.index(c) for c in ("fz", "my")]
    assert np.abs(tr.residual[:, sel]).max() < 1e-6
    assert tr.values[0, 0] > tr.values[1, 0]  # the longer wing needs less amplitude
    for d, scn in enumerate(tr.scenes):  # the balanced support wrench from a plain run's records, on the host
        r = host_residual(warpmoth.Simulator(scn.with_overrides({"thorax.mode": "tethered"})).run(periods=1),
                          spans[d])[0]  # fmt: skip
        np.testing.assert_allclose(r, tr.residual[d], rtol=0, atol=1e-12)
        assert np.abs(r[sel]).max() < 1e-6
    r0 = host_residual(warpmoth.Simulator(sc.with_overrides({"thorax.mode": "tethered"}), batch=2,
                                          params={"wing.span": spans}).run(periods=1), spans)  # fmt: skip
    assert (np.abs(r0[:, sel]) > 1e-3).all(), r0


def test_scan_under_uvlm_equals_individual_runs_imposed_and_passive(tmp_path):
    """A grid scan under the lattice (4 designs, batch 2: two lattices of two instances) stores the metrics of plain
    single-design runs to round-off; the same with passive wings (the added-mass split) and two stiffnesses."""
    base = {"scene": "hawkmoth", "periods": 1, "sampling": "grid", "batch": 2,
            "set": {"thorax.mode": "tethered", **TINY_UVLM}}  # fmt: skip
    spec = ScanSpec.from_dict({**base, "parameters": {"kinematics.torsion.phase_deg": {"values": [60.0, 90.0]},
                                                      "wing.span": {"values": [0.05, 0.055]}}})  # fmt: skip
    ds = run_scan(spec, tmp_path / "imposed.zarr")
    assert ds["done"].values.all() and (ds["status"].values == 0).all()
    sc = warpmoth.load_scene("hawkmoth", base["set"])
    for i in range(ds.sizes["design"]):
        ov = {k: float(ds[k][i]) for k in ("kinematics.torsion.phase_deg", "wing.span")}
        m = warpmoth.Simulator(sc.with_overrides(ov)).run_metrics(periods=1)
        np.testing.assert_allclose(float(ds["mean_lift_N"][i]), m["mean_lift_N"][0], rtol=1e-12, atol=1e-15)
    pset = {"thorax.mode": "tethered", **TINY_UVLM, "numerics.integrator": "ros2", "numerics.steps_per_period": 60}
    pbase = {**base, "scene": "hawkmoth-passive", "set": pset}
    pspec = ScanSpec.from_dict({**pbase, "parameters": {"elasticity.torsion.stiffness": {"values": [2e-5, 6e-5]}}})
    pds = run_scan(pspec, tmp_path / "passive.zarr")
    assert pds["done"].values.all() and (pds["status"].values == 0).all()
    psc = warpmoth.load_scene("hawkmoth-passive", pset)
    lifts = []
    for i in range(pds.sizes["design"]):
        k = float(pds["elasticity.torsion.stiffness"][i])
        m = warpmoth.Simulator(psc.with_overrides({"elasticity.torsion.stiffness": k})).run_metrics(periods=1)
        np.testing.assert_allclose(float(pds["mean_lift_N"][i]), m["mean_lift_N"][0], rtol=1e-12, atol=1e-15)
        lifts.append(m["mean_lift_N"][0])
    assert abs(lifts[0] - lifts[1]) > 1e-6 * abs(lifts[0])  # the stiffness matters


def test_floquet_linearisation_under_uvlm_has_the_symmetry_multipliers():
    """The hover analysis's period map under the lattice (floquet.PeriodMap: a lead-in develops the wake from x, then
    one period; 25 instances in one lattice batch): the free moth's dynamics do not depend on where it is or which way
    it heads, so dPhi/d(position) is the identity and four multipliers are exactly 1 (three translations and the yaw
    about gravity): measured 1 +- 2e-6 at a 1e-6 central-difference step (the noise of differencing a map computed
    in float64 over ~1e5 operations), asserted within 1e-5; the other eight are not 1 (the moth's own modes:
    measured 1.81, 1.29 (pair), 0.78 (pair), 0.60 (pair), 0.014).  The map is deterministic: run twice from the same
    state (the lattice restarted from rest each time) it gives bitwise the same state."""
    from warpmoth.analysis.floquet import PeriodMap, linearise, state_of_scene

    sc = warpmoth.load_scene("hawkmoth", {**TINY_UVLM, "thorax.mode": "free"})
    sim = warpmoth.Simulator(sc, batch=25)
    x = {k: np.asarray(v)[0] for k, v in state_of_scene(sim).items()}
    fl = linearise(sim, x)
    np.testing.assert_allclose(fl.A[:, :3], np.eye(12)[:, :3], rtol=0, atol=1e-6)
    mods = np.sort(np.abs(fl.multipliers))
    near_one = np.abs(mods - 1) < 1e-5
    assert near_one.sum() == 4, mods
    assert np.all(np.abs(mods[~near_one] - 1) > 0.05), mods
    pm = PeriodMap(sim)
    xb = {k: np.repeat(v[None], 25, axis=0) for k, v in x.items()}
    a, b = pm(xb), pm(xb)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
