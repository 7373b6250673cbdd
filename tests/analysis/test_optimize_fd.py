"""Finite-difference gradients for ``warpmoth optimize`` (warpmoth/analysis/fd_gradients.py, issue 22): against the
adjoint on the quasi-steady hawkmoth, their convergence order, and an optimisation under the vortex lattice (uvlm),
its resume and its refusals."""

import json

import numpy as np
import pytest

import warpmoth
from warpmoth.analysis.fd_gradients import FiniteDifferenceGradients
from warpmoth.analysis.optimize import OptimizeInterrupted, OptimizeSpec, grid_best, run_optimize
from warpmoth.analysis.optimize_spec import OptimizeSpecError
from warpmoth.core.errors import SceneError
from warpmoth.core.gradients import GradientEngine

AMP, A1 = "kinematics.flap.amplitude_deg", "kinematics.torsion.alpha1"
KEYS = [AMP, A1]
BOUNDS = {AMP: (40.0, 80.0), A1: (5.0, 30.0)}
# design 0 inside the box (central differences), design 1 on the upper amplitude and lower alpha1 bounds (one-sided)
DESIGNS = {AMP: np.array([50.0, 80.0]), A1: np.array([12.0, 5.0])}
METRICS = ["mean_lift_N", "mean_mechanical_power_W", "lift_per_power_N_per_W", "mean_aerodynamic_power_W"]
# the smooth fits: the metrics are analytic in the keys (the Dickinson fits' sampled means have steps, docs/optimize.md)
QS = {"thorax.mode": "tethered", "numerics.nodes": 8, "numerics.steps_per_period": 40,
      "aerodynamics.coefficients": "sinusoidal"}  # fmt: skip
UVLM = {"thorax.mode": "tethered", "numerics.nodes": 6, "numerics.steps_per_period": 20, "aerodynamics.model": "uvlm",
        "aerodynamics.uvlm.chordwise_panels": 2}  # fmt: skip


def _fd(scene, rel_step, designs=DESIGNS, metrics=METRICS):
    fd = FiniteDifferenceGradients(scene, BOUNDS, batch=2, rel_step=rel_step, params=designs)
    return fd, fd.gradients(metrics, KEYS, periods=1)


def test_fd_gradients_match_the_adjoint_quasi_steady():
    """Values equal the adjoint's (both the period means of run_metrics' definitions) and the derivatives agree to
    1e-5 relative at rel_step = 1e-3 (h = 0.04 deg, 0.025 rad/m).  Why 1e-5: the central difference errs by
    h^2 f''' / 6, the one-sided second-order one by h^2 f''' / 3 (Taylor).  The blade-element metrics scale like powers
    A^p of the amplitude (lift p = 2, power p = 3, lift per power p = -1), for which f''' / f' = (p - 1)(p - 2) / A^2:
    relative error <= (h^2 / 3) 6 / A^2 = 2e-6 at A >= 40 deg (one-sided, p = -1; central half that); the torsion
    enters through trigonometric functions of the twist (0.045 rad per rad/m at the tip), f''' / f' ~ 0.045^2 m^2:
    (h^2 / 3) 0.045^2 = 4e-7 at h = 0.025 rad/m.  1e-5 leaves a factor 5 for what is not a power law; rounding
    (eps |f| / h ~ 1e-13 relative in float64) does not enter."""
    scene = warpmoth.load_scene("hawkmoth", QS)
    sim = warpmoth.Simulator(scene, batch=2, params=DESIGNS)
    G = GradientEngine(sim).gradients(METRICS, KEYS, periods=1)
    fd, F = _fd(scene, 1e-3)
    assert fd.kind.tolist() == [[0, 0], [-1, 1]]  # central inside; backward at the upper, forward at the lower bound
    P = fd.points
    assert (P[:, 0] >= 40.0).all() and (P[:, 0] <= 80.0).all() and (P[:, 1] >= 5.0).all() and (P[:, 1] <= 30.0).all()
    for m in METRICS:
        np.testing.assert_allclose(F[m].value, G[m].value, rtol=1e-12, err_msg=m)
        for k in KEYS:
            g = np.asarray(G[m][k])
            assert (np.abs(g) * (BOUNDS[k][1] - BOUNDS[k][0]) > 1e-3 * np.abs(G[m].value)).all(), (m, k, g)
            np.testing.assert_allclose(F[m][k], g, rtol=1e-5, atol=0, err_msg=f"{m} / {k}")


def test_fd_gradients_converge_at_second_order():
    """Halving h divides the change of the estimate by 4 (the error is C h^2 + O(h^3) for the central and for the
    one-sided second-order stencil): r = (E(h) - E(h/2)) / (E(h/2) - E(h/4)) = 4 (1 + O(h^2)) central (design 0, at
    rel_step 0.04, 0.02, 0.01: within 2 %), 4 (1 + O(h)) one-sided, whose h^3 term has no symmetry to cancel it
    (design 1 on two bounds, its points span 2h: at 0.01, 0.005, 0.0025 within 5 %).  Metrics with a third derivative
    (the powers and lift per power; the lift is near quadratic in the amplitude, its differences are at rounding)."""
    scene = warpmoth.load_scene("hawkmoth", QS)
    ms = ["mean_mechanical_power_W", "lift_per_power_N_per_W"]
    for design, steps, rtol in ((0, (0.04, 0.02, 0.01), 0.02), (1, (0.01, 0.005, 0.0025), 0.05)):
        E = [_fd(scene, h, metrics=ms)[1] for h in steps]
        for m in ms:
            for k in KEYS:
                d1, d2 = E[0][m][k] - E[1][m][k], E[1][m][k] - E[2][m][k]
                np.testing.assert_allclose(d1[design] / d2[design], 4.0, rtol=rtol, err_msg=f"{design}: {m} / {k}")


def test_fd_gradients_under_uvlm_converge_at_second_order():
    """The lattice's metrics are smooth at an interior design: the central differences' changes fall by 4 per
    halving of h (order 2), so the optimiser gets a derivative, not noise."""
    scene = warpmoth.load_scene("hawkmoth", UVLM)
    inside = {AMP: np.array([50.0, 65.0]), A1: np.array([12.0, 20.0])}
    ms = ["mean_lift_N", "mean_mechanical_power_W"]
    E = [_fd(scene, h, designs=inside, metrics=ms)[1] for h in (0.04, 0.02, 0.01)]
    for m in ms:
        for k in KEYS:
            d1, d2 = E[0][m][k] - E[1][m][k], E[1][m][k] - E[2][m][k]
            np.testing.assert_allclose(d1 / d2, 4.0, rtol=0.05, err_msg=f"{m} / {k}")


SPEC = """
scene = "hawkmoth"
periods = 1
starts = 2
seed = 1
max_iter = 4
tol = 1e-9
{extra}

[set]
"thorax.mode" = "tethered"
"numerics.nodes" = 6
"numerics.steps_per_period" = 20
"aerodynamics.model" = "{model}"
"aerodynamics.uvlm.chordwise_panels" = 2

[objective]
metric = "mean_mechanical_power_W"

[variables]
"kinematics.flap.amplitude_deg" = [40.0, 80.0]
{variable} = [5.0, 18.0]

[[constraints]]
metric = "lift_to_weight"
min = 0.7
"""


def _spec(tmp_path, extra="", model="uvlm", variable='"kinematics.torsion.alpha1"'):
    p = tmp_path / "spec.toml"
    p.write_text(SPEC.format(extra=extra, model=model, variable=variable))
    return p


def test_optimize_under_uvlm_finishes_improves_and_resumes(tmp_path, monkeypatch):
    """An optimisation under uvlm (finite differences by default) finishes, writes its files, improves on the scene's
    design (start 0, feasible) and is at least as good as every feasible design of a 9 x 9 grid (independent forward
    runs); best.toml reproduces the reported metrics with a fresh batch-1 run (1e-12: a design's metrics must not
    depend on the designs evaluated before it).  Interrupted after 2 evaluations, the same call replays them (no
    simulation) and ends with the uninterrupted run's iterates, bitwise."""
    spec_path = _spec(tmp_path)
    spec = OptimizeSpec.from_toml(spec_path)
    assert spec.gradient_method() == "finite_difference"
    ref = tmp_path / "ref"
    doc = run_optimize(spec, ref, progress=False)
    assert doc["status"] == "finished" and doc["gradient"] == "finite_difference"
    for name in ("optimize.json", "best.toml", "iterates.npz", "convergence.png"):
        assert (ref / name).stat().st_size > 0, name
    b = doc["best"]
    p0, p1 = b["metrics_before"]["mean_mechanical_power_W"], b["metrics_after"]["mean_mechanical_power_W"]
    assert b["metrics_before"]["lift_to_weight"] >= 0.7 and p1 < p0 and b["evaluation"] > 0, (p0, p1)
    assert p1 <= grid_best(spec, 9)["best_value"] * (1 + 1e-9)
    assert b["metrics_after"]["lift_to_weight"] >= 0.7 - 1e-6
    m = warpmoth.Simulator(warpmoth.load_scene(str(ref / "best.toml")), batch=1).run_metrics(periods=1)
    it = np.load(ref / "iterates.npz")
    e, s = b["evaluation"], b["start"]
    assert abs(m["mean_mechanical_power_W"][0] - it["value:mean_mechanical_power_W"][e, s]) <= 1e-12 * p1
    E = doc["batched_evaluations"]
    assert it["X"].shape == (E, 2, 2) and E >= 3

    real, calls = FiniteDifferenceGradients.gradients, {"n": 0, "stop": True}

    def counting(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3 and calls["stop"]:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(FiniteDifferenceGradients, "gradients", counting)
    out = tmp_path / "out"
    with pytest.raises(OptimizeInterrupted, match="after 2 batched evaluations"):
        run_optimize(spec, out, progress=False)
    assert json.loads((out / "optimize.json").read_text())["status"] == "running"
    calls.update(n=0, stop=False)
    doc2 = run_optimize(spec, out, progress=False)
    assert calls["n"] == E - 2  # the 2 kept evaluations replayed, not simulated
    assert doc2["best"] == doc["best"]
    a, c = np.load(ref / "iterates.npz"), np.load(out / "iterates.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], c[k], err_msg=k)


def test_adjoint_specs_keep_their_fingerprint_and_fd_specs_differ(tmp_path):
    """The resume fingerprint of an adjoint spec has no gradient fields (what runs stored before them hold), given
    or by default; a finite-difference spec's names the method and its step."""
    from warpmoth.analysis.optimize_spec import spec_fingerprint

    qs = spec_fingerprint(OptimizeSpec.from_toml(_spec(tmp_path, model="quasi_steady")))
    given = spec_fingerprint(OptimizeSpec.from_toml(_spec(tmp_path, 'gradient = "adjoint"', "quasi_steady")))
    assert qs == given and "gradient" not in qs and "fd_step" not in qs
    fd = spec_fingerprint(OptimizeSpec.from_toml(_spec(tmp_path, "fd_step = 0.01")))
    assert fd["gradient"] == "finite_difference" and fd["fd_step"] == 0.01


@pytest.mark.parametrize(
    "extra, model, variable, words",
    [
        ('gradient = "adjoint"', "uvlm", '"kinematics.flap.frequency"', ["kinematics.flap.frequency", "uvlm",
                                                                          "time step"]),
        ("", "uvlm", '"kinematics.flap.frequency"', ["kinematics.flap.frequency", "uvlm", "time step"]),
        ('gradient = "fd"', "quasi_steady", '"kinematics.torsion.alpha1"', ["gradient", "'fd'", "'adjoint'",
                                                                             "'finite_difference'"]),
        ("fd_step = 0.5", "uvlm", '"kinematics.torsion.alpha1"', ["fd_step", "0.5", "(0, 0.1]"]),
        ("fd_step = 1e-3", "quasi_steady", '"kinematics.torsion.alpha1"', ["fd_step", "0.001", "'adjoint'"]),
    ],
)  # fmt: skip
def test_gradient_option_refusals_name_key_value_and_allowed(tmp_path, extra, model, variable, words):
    with pytest.raises(OptimizeSpecError) as e:
        OptimizeSpec.from_toml(_spec(tmp_path, extra, model, variable))
    for w in words:
        assert w in str(e.value), str(e.value)


def test_fd_engine_refuses_frequency_under_uvlm_and_a_bad_step():
    scene = warpmoth.load_scene("hawkmoth", UVLM)
    with pytest.raises(SceneError, match="kinematics.flap.frequency.*uvlm"):
        FiniteDifferenceGradients(scene, {"kinematics.flap.frequency": (20.0, 30.0)}, batch=1)
    with pytest.raises(SceneError, match=r"rel_step = 0\.2: .*\(0, 0\.1\]"):
        FiniteDifferenceGradients(scene, BOUNDS, batch=1, rel_step=0.2)


def test_adjoint_with_ros2_is_refused_up_front_and_finite_differences_accept_it():
    """The adjoint differentiates RK4 only (GradientEngine refuses ROS2 when built): refused at the spec, before any
    run, naming the integrator; finite differences of the forward build accept it."""
    kw = {"set": {**QS, "numerics.integrator": "ros2"}, "objective": {"metric": "mean_mechanical_power_W"},
          "variables": {AMP: [40.0, 80.0]}}  # fmt: skip
    with pytest.raises(OptimizeSpecError, match=r"gradient = 'adjoint' with numerics.integrator = 'ros2'.*'rk4'"):
        OptimizeSpec(**kw).validate()
    OptimizeSpec(**kw, gradient="finite_difference").validate()
