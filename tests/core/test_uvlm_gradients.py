"""Reverse-mode gradients through the vortex lattice (kernels/uvlm_grad.py, warpmoth/core/uvlm_gradients.py) against
independent references: numpy's dense solve and its finite differences (the solve's adjoint), central finite
differences of the lattice step (a tiny flapping plate) and of Simulator.run_metrics (the hawkmoth under uvlm), and
the forward path itself (warpmoth/core/uvlm.py VortexLattice.step: the differentiable build gives its numbers)."""

import numpy as np
import pytest
import warp as wp

from warpmoth.core.uvlm import VortexLattice, rectangular_wing
from warpmoth.core.uvlm_gradients import LatticeTape

S, NPD, DEV = wp.float64, np.float64, "cpu"


@wp.kernel
def _weighted_sum(g: wp.array2d(dtype=wp.float64), w: wp.array2d(dtype=wp.float64), out: wp.array(dtype=wp.float64)):
    b, k = wp.tid()
    wp.atomic_add(out, 0, g[b, k] * w[b, k])


@wp.kernel
def _lift_sum(f: wp.array(dtype=wp.vec3d), m: wp.array2d(dtype=wp.vec3d), wf: float, out: wp.array(dtype=wp.float64)):
    """out += wf * F_z + sum_s m_s . (1, 2, 3) / 10 (the total lift and a section-moment term)."""
    b, s = wp.tid()
    mm = m[b, s]
    v = (mm[0] + wp.float64(2.0) * mm[1] + wp.float64(3.0) * mm[2]) * wp.float64(0.1)
    if s == 0:
        v = v + wp.float64(wf) * f[b][2]
    wp.atomic_add(out, 0, v)


# ------------------------------------------------------------------------------------------------ stage 1: the solve
@pytest.mark.parametrize("solver", ["instance", "columns"])
def test_solve_adjoint_against_numpy(solver):
    """Gamma = A^-1 rhs on a random well-conditioned system (B = 2, K = 4): the taped solve's A_bar, rhs_bar of
    L = w . Gamma equal the closed form (-A^-T w Gamma^T, A^-T w by numpy) and central finite differences of numpy's
    solve; with the per-instance solve (the CPU default) and the column-parallel one (the CUDA default)."""
    lt = LatticeTape(2, 3, 2, 1, 1, S, DEV, solver=solver)  # K = (3 - 1) 2 = 4
    assert lt.solver == solver
    B, K = lt.B, lt.K
    rng = np.random.default_rng(3)
    A = rng.normal(size=(B, K, K)) + 4.0 * np.eye(K)
    rhs = rng.normal(size=(B, K))
    w = rng.normal(size=(B, K))
    lt.A.assign(A.reshape(-1))
    lt.rhs.assign(rhs)
    gamma = wp.zeros((B, K), dtype=S, device=DEV, requires_grad=True)
    wa = wp.array(w, dtype=S, device=DEV)
    out = wp.zeros(1, dtype=S, device=DEV, requires_grad=True)
    tape = wp.Tape()
    with tape:
        lt._solve(gamma)
        wp.launch(_weighted_sum, dim=(B, K), inputs=[gamma, wa], outputs=[out], device=DEV)
    tape.backward(loss=out)
    np.testing.assert_allclose(gamma.numpy(), np.linalg.solve(A, rhs[..., None])[..., 0], rtol=1e-13)
    lam = np.linalg.solve(np.transpose(A, (0, 2, 1)), w[..., None])[..., 0]
    g = np.linalg.solve(A, rhs[..., None])[..., 0]
    A_bar = lt.A.grad.numpy().reshape(B, K, K)
    np.testing.assert_allclose(lt.rhs.grad.numpy(), lam, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(A_bar, -lam[:, :, None] * g[:, None, :], rtol=1e-12, atol=1e-14)

    def loss(A_, r_):
        return float(np.sum(w * np.linalg.solve(A_, r_[..., None])[..., 0]))

    h = 1e-6
    for b, i, j in ((0, 0, 0), (0, 1, 3), (1, 3, 2)):
        dA = np.zeros_like(A)
        dA[b, i, j] = h
        fd = (loss(A + dA, rhs) - loss(A - dA, rhs)) / (2 * h)
        assert abs(A_bar[b, i, j] - fd) <= 1e-7 * max(1.0, abs(fd))
    dr = np.zeros_like(rhs)
    dr[1, 2] = h
    fd = (loss(A, rhs + dr) - loss(A, rhs - dr)) / (2 * h)
    assert abs(lt.rhs.grad.numpy()[1, 2] - fd) <= 1e-7 * max(1.0, abs(fd))


def test_core_vertex_gradient_against_finite_differences():
    """The cores' derivative in the first step's vertices (core_vertex_gradient) against central differences of
    warpmoth/core/uvlm.py smallest_panel_size and mean_chord on two randomly distorted two-wing lattices."""
    from warpmoth.core.uvlm import mean_chord, smallest_panel_size
    from warpmoth.core.uvlm_gradients import core_vertex_gradient

    rng = np.random.default_rng(5)
    X = np.concatenate([rectangular_wing(2, 0.05, 0.02, 5, 2), rectangular_wing(2, 0.05, 0.02, 5, 2, mirror=True)], 1)
    X = X + 1e-3 * rng.normal(size=X.shape)
    cb, wb, rb, frac = np.array([1.3, -0.7]), np.array([0.4, 2.0]), np.array([-3.0, 5.0]), 0.25

    def f(Y):
        rw = 0.1 * mean_chord(Y)
        return np.sum(cb * 0.1 * smallest_panel_size(Y) + wb * rw + rb * rw * rw * frac)

    g = core_vertex_gradient(X, 0.1, 0.1, frac, cb, wb, rb)
    for _ in range(3):
        d = rng.normal(size=X.shape)
        h = 1e-7
        fd = (f(X + h * d) - f(X - h * d)) / (2 * h)
        assert abs(np.sum(g * d) - fd) < 1e-6 * abs(fd), (np.sum(g * d), fd)


# ------------------------------------------------------------------------------------------------ stage 2: one step
N_, M_, L_, STEPS, DT = 4, 2, 3, 4, 0.02


def _plate_motion(n):
    """Vertices and velocities (B = 1, P, 3) of a 0.3 x 1 plate heaving h = 0.05 sin(w t) and pitching
    a = 0.1 + 0.2 sin(w t) about its leading edge, w = 2 pi 2.5, in a wind (-1, 0, 0) (the plate moves at +x)."""
    X0 = rectangular_wing(1, 1.0, 0.3, N_, M_)[0, 0]  # (N, M+1, 3)
    w, t = 2 * np.pi * 2.5, n * DT
    a, ad = 0.1 + 0.2 * np.sin(w * t), 0.2 * w * np.cos(w * t)
    h, hd = 0.05 * np.sin(w * t), 0.05 * w * np.cos(w * t)
    x, y = X0[..., 0], X0[..., 1]
    X = np.stack([np.cos(a) * x, y, -np.sin(a) * x + h], axis=-1)
    V = np.stack([-np.sin(a) * x * ad, 0 * y, -np.cos(a) * x * ad + hd], axis=-1)
    return X.reshape(1, -1, 3), V.reshape(1, -1, 3)


class _Plate:
    """STEPS lattice steps of the plate, one LatticeTape per step (all on one tape)."""

    def __init__(self):
        self.steps = [LatticeTape(1, N_, M_, 1, L_, S, DEV) for _ in range(STEPS)]
        X0, _ = _plate_motion(0)
        for lt in self.steps:
            lt.set_cores(X0, 0.1, 0.1, 1.0, 1.5e-5, 0.04, DT)
        self.wind = wp.array(np.array([[-1.0, 0.0, 0.0]]), dtype=wp.vec3d, device=DEV)
        self.rho = wp.array(np.array([1.2]), dtype=S, device=DEV)
        mo = self.steps[0]
        self.inputs = {}
        for n in range(STEPS):
            X, V = _plate_motion(n)
            self.inputs[f"X{n}"] = X
            self.inputs[f"V{n}"] = V
            self.inputs[f"P{n}"] = X.reshape(1, N_, M_ + 1, 3)[:, :, 0] + 0.01  # moment points near the LE
        self.states = [mo.new_state() for _ in range(STEPS + 1)]
        self.arrays = {k: wp.array(v.reshape(1, -1, 3), dtype=wp.vec3d, device=DEV, requires_grad=True)
                       for k, v in self.inputs.items()}  # fmt: skip

    def run(self, inputs, s0, tape=None):
        """The loss sum_n (1 + n) F_z(n) + moment terms; s0: the initial state (dict of host arrays)."""
        for k, v in inputs.items():
            self.arrays[k].assign(v.reshape(1, -1, 3))
        st = self.states[0]
        for f in ("gamma", "gamma_prev", "wake_points", "wake_gamma"):
            getattr(st, f).assign(s0[f])
        st.n_wake, st.steps, st.dt = s0["n_wake"], s0["steps"], DT
        out = wp.zeros(1, dtype=S, device=DEV, requires_grad=True)

        def body():
            for n, lt in enumerate(self.steps):
                a = self.arrays
                f, m = lt.step(self.states[n], self.states[n + 1], a[f"X{n}"], a[f"V{n}"], self.wind, self.rho, DT,
                               a[f"P{n}"])  # fmt: skip
                wp.launch(_lift_sum, dim=(1, N_), inputs=[lt.tot_f, m, float(1 + n)], outputs=[out], device=DEV)

        if tape is None:
            body()
        else:
            with tape:
                body()
        return out


def _initial_state():
    """A state with circulation and two rows of wake: two steps of the forward lattice from rest."""
    lat = VortexLattice(1, N_, M_, 1, wake_rows=L_, core_fraction=0.1, wake_core_fraction=0.1, core_growth=1.0,
                        wake_core_ramp_time=0.04)  # fmt: skip
    a, b = lat.new_state(), lat.new_state()
    for n in (-2, -1):
        X, V = _plate_motion(n)
        lat.step(a, b, X, V, wind=(-1.0, 0.0, 0.0), rho=1.2, dt=DT)
        a, b = b, a
    return {"gamma": a.gamma.numpy(), "gamma_prev": a.gamma_prev.numpy(), "wake_points": a.wake_points.numpy(),
            "wake_gamma": a.wake_gamma.numpy(), "n_wake": a.n_wake, "steps": a.steps}  # fmt: skip


def test_lattice_step_matches_forward_path():
    """The differentiable step's circulation, section loads and wake equal VortexLattice.step's (the forward path)
    over four steps from a state with a wake."""
    s0 = _initial_state()
    p = _Plate()
    p.run(p.inputs, s0)
    lat = VortexLattice(1, N_, M_, 1, wake_rows=L_, core_fraction=0.1, wake_core_fraction=0.1, core_growth=1.0,
                        wake_core_ramp_time=0.04)  # fmt: skip
    lat.set_core_radius(p.steps[0].core.numpy())
    lat.set_wake_core_radius(p.steps[0].wake_core.numpy())
    a, b = lat.new_state(), lat.new_state()
    for f in ("gamma", "gamma_prev", "wake_points", "wake_gamma"):
        getattr(a, f).assign(s0[f])
    a.n_wake, a.steps, a.dt = s0["n_wake"], s0["steps"], DT
    for n in range(STEPS):
        loads = lat.step(a, b, p.inputs[f"X{n}"], p.inputs[f"V{n}"], wind=(-1.0, 0.0, 0.0), rho=1.2, dt=DT,
                         moment_points=p.inputs[f"P{n}"])  # fmt: skip
        a, b = b, a
        mine = p.states[n + 1]
        np.testing.assert_allclose(mine.gamma.numpy(), a.gamma.numpy(), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(mine.wake_points.numpy(), a.wake_points.numpy(), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(mine.wake_gamma.numpy(), a.wake_gamma.numpy(), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(p.steps[n].sec_m.numpy(), loads.section_moment.numpy(), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(p.steps[n].tot_f.numpy(), loads.total_force.numpy(), rtol=1e-12, atol=1e-15)
    assert np.abs(a.gamma.numpy()).max() > 1e-3  # a lifting plate


def test_lattice_step_gradient_against_finite_differences():
    """d(loss)/d(vertices, velocities, moment points of every step) and d/d(initial state: gamma, gamma_prev, wake
    points and strengths) after four steps, along three random directions, against central differences (float64):
    relative error < 1e-6 (the difference step halving shows the FD error is below that)."""
    s0 = _initial_state()
    p = _Plate()
    tape = wp.Tape()
    out = p.run(p.inputs, s0, tape)
    tape.backward(loss=out)
    grads = {k: a.grad.numpy().reshape(p.inputs[k].shape).copy() for k, a in p.arrays.items()}
    st = p.states[0]
    gs = {f: getattr(st, f).grad.numpy().copy() for f in ("gamma", "gamma_prev", "wake_points", "wake_gamma")}
    rng = np.random.default_rng(7)
    for _ in range(3):
        d_in = {k: rng.normal(size=v.shape) for k, v in p.inputs.items()}
        d_st = {f: rng.normal(size=np.shape(s0[f])) for f in gs}
        for f in d_st:  # wake rows in use only (row 0 is re-read from the trailing edge, unused rows carry nothing)
            if f == "wake_points":
                d_st[f] = d_st[f].reshape(1, -1, L_ + 1, 3)
                d_st[f][:, :, 0] = 0.0
                d_st[f][:, :, s0["n_wake"] + 1:] = 0.0
                d_st[f] = d_st[f].reshape(np.shape(s0[f]))
        ad = sum(np.sum(grads[k] * d_in[k]) for k in d_in) + sum(np.sum(gs[f] * d_st[f]) for f in d_st)

        def f_at(e):
            ins = {k: v + e * d_in[k] for k, v in p.inputs.items()}
            s = dict(s0, **{f: s0[f] + e * d_st[f] for f in d_st})
            return float(p.run(ins, s).numpy()[0])

        fd = {h: (f_at(h) - f_at(-h)) / (2 * h) for h in (2e-6, 1e-6)}
        assert abs(fd[2e-6] - fd[1e-6]) < 1e-7 * abs(ad)  # the FD error is below the tolerance
        assert abs(ad - fd[1e-6]) < 1e-6 * abs(ad), (ad, fd)


# ------------------------------------------------------------------------------------------------ stage 3: the engine
KEYS = ("kinematics.flap.amplitude_deg", "kinematics.torsion.phase_deg")
SMALL = {"aerodynamics.model": "uvlm", "numerics.nodes": 6, "aerodynamics.uvlm.chordwise_panels": 2,
         "numerics.steps_per_period": 40}  # fmt: skip


def _fd(scene, periods, metrics, rel, keys=KEYS):
    """Central differences of Simulator.run_metrics (the forward path: AeroCoupling, VortexLattice) in ``keys``
    (steps rel deg for the angles, rel / 10 x |value| for the others), one batch of 2 len(keys) instances."""
    import warpmoth

    base = np.array([scene[k] for k in keys], dtype=float)
    h = np.where(np.array([k.endswith("_deg") for k in keys]), rel, 0.1 * rel * np.abs(base))
    n = len(keys)
    vals = np.tile(base, (2 * n, 1))
    for i in range(n):
        vals[2 * i, i] += h[i]
        vals[2 * i + 1, i] -= h[i]
    m = warpmoth.Simulator(scene, batch=2 * n, params={k: vals[:, i] for i, k in enumerate(keys)}).run_metrics(periods)
    return {mt: {k: (m[mt][2 * i] - m[mt][2 * i + 1]) / (2 * h[i]) for i, k in enumerate(keys)} for mt in metrics}


@pytest.mark.parametrize("mode, periods", [("tethered", 0.5), ("free", 1.0)])
def test_engine_gradient_against_run_metrics(mode, periods):
    """d(mean lift, mean aerodynamic power)/d(flap amplitude, torsion phase) of the hawkmoth under uvlm (N = 6,
    M = 2, 40 steps a period, prescribed wake of 10 rows; tethered and free flight with the zero-momentum start)
    against central differences of Simulator.run_metrics: relative difference < 1e-6 (issue 22 asks < 1e-4); halving
    the difference step changes the differences by < 1e-7 relative (their own error is below the tolerance)."""
    import warpmoth
    from warpmoth.core.gradients import GradientEngine
    from warpmoth.core.uvlm_gradients import UVLMGradientEngine

    scene = warpmoth.load_scene("hawkmoth", {**SMALL, "thorax.mode": mode})
    sim = warpmoth.Simulator(scene)
    eng = GradientEngine(sim)
    assert isinstance(eng, UVLMGradientEngine)
    metrics = ["mean_lift_N", "mean_aerodynamic_power_W"]
    keys = (*KEYS, "wing.chord.max") if mode == "tethered" else KEYS  # the chord re-sizes the cores too
    g = eng.gradients(metrics, list(keys), periods=periods)
    ref = sim.run_metrics(periods)
    fd1, fd2 = _fd(scene, periods, metrics, 1e-3, keys), _fd(scene, periods, metrics, 5e-4, keys)
    for mt in metrics:
        np.testing.assert_allclose(g[mt].value, ref[mt], rtol=1e-12)
        for key in keys:
            a, f1, f2 = g[mt][key][0], fd1[mt][key], fd2[mt][key]
            assert abs(f1 - f2) < 1e-7 * abs(f2), (mt, key, f1, f2)
            assert abs(a - f2) < 1e-6 * abs(f2), (mt, key, a, f2)


def test_engine_batch_and_checkpoints():
    """Per-instance gradients of a batch of two designs equal the single-instance gradients, and recomputing the
    steps from checkpoints every 3 steps gives the gradients of storing every state (to round-off)."""
    import warpmoth
    from warpmoth.core.gradients import GradientEngine

    scene = warpmoth.load_scene("hawkmoth", {**SMALL, "thorax.mode": "tethered"})
    amps = np.array([50.0, 65.0])
    sim = warpmoth.Simulator(scene, batch=2, params={KEYS[0]: amps})
    eng = GradientEngine(sim)
    g1 = eng.gradients("mean_lift_N", list(KEYS), periods=0.5, checkpoint_every=1)
    g3 = eng.gradients("mean_lift_N", list(KEYS), periods=0.5, checkpoint_every=3)
    assert g1.info["checkpoint_every"] == 1 and g3.info["checkpoint_every"] == 3
    for key in KEYS:
        np.testing.assert_allclose(g3[key], g1[key], rtol=1e-12)
    for b, a in enumerate(amps):
        one = warpmoth.Simulator(scene.with_overrides({KEYS[0]: float(a)}))
        g = GradientEngine(one).gradients("mean_lift_N", list(KEYS), periods=0.5)
        for key in KEYS:
            np.testing.assert_allclose(g1[key][b], g[key][0], rtol=1e-12)
    assert abs(g1[KEYS[0]][0] - g1[KEYS[0]][1]) > 1e-3 * abs(g1[KEYS[0]][0])  # the designs differ


@pytest.mark.parametrize("key, value", [("aerodynamics.uvlm.wake", "free"),
                                        ("aerodynamics.uvlm.loads", "kutta_joukowski")])  # fmt: skip
def test_engine_refuses_what_it_does_not_differentiate(key, value):
    import warpmoth
    from warpmoth.core.errors import GradientError
    from warpmoth.core.gradients import GradientEngine

    sim = warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**SMALL, key: value}))
    with pytest.raises(GradientError, match=f"{key} = '{value}'"):
        GradientEngine(sim)


def test_engine_refuses_passive_wings():
    import warpmoth
    from warpmoth.core.errors import GradientError
    from warpmoth.core.gradients import GradientEngine

    sc = warpmoth.load_scene("hawkmoth-passive", {**SMALL, "numerics.steps_per_period": 1000})
    key = next(f"{e}.model" for e in ("elasticity.torsion", "elasticity.bending_y", "elasticity.bending_z")
               if sc[f"{e}.model"] == "passive")  # fmt: skip
    with pytest.raises(GradientError, match=f"{key} = 'passive'"):
        GradientEngine(warpmoth.Simulator(sc))


# ------------------------------------------------------------------------------------------------ stage 4: optimize
_SPEC = """
scene = "hawkmoth"
periods = 1
starts = 2
gradient = "adjoint"

[set]
"thorax.mode" = "tethered"
"numerics.nodes" = 6
"numerics.steps_per_period" = 20
"aerodynamics.model" = "uvlm"
"aerodynamics.uvlm.chordwise_panels" = 2
{extra}

[objective]
metric = "mean_mechanical_power_W"

[variables]
"kinematics.flap.amplitude_deg" = [40.0, 80.0]
{variable} = [5.0, 18.0]
"""


@pytest.mark.parametrize("extra, variable, words", [
    ("", '"kinematics.torsion.alpha1"', None),
    ('"aerodynamics.uvlm.wake" = "free"', '"kinematics.torsion.alpha1"', ["aerodynamics.uvlm.wake = 'free'",
                                                                          "'finite_difference'"]),
    ('"aerodynamics.uvlm.loads" = "kutta_joukowski"', '"kinematics.torsion.alpha1"',
     ["aerodynamics.uvlm.loads = 'kutta_joukowski'"]),
    ("", '"kinematics.flap.frequency"', ["kinematics.flap.frequency", "uvlm", "time step"]),
])  # fmt: skip
def test_optimize_spec_uvlm_adjoint(tmp_path, extra, variable, words):
    """An optimize spec with uvlm + gradient = "adjoint" validates for imposed wings with the prescribed wake and the
    Bernoulli loads; the free wake, the Kutta-Joukowski loads and a frequency variable are refused by name."""
    from warpmoth.analysis.optimize_spec import OptimizeSpec, OptimizeSpecError

    p = tmp_path / "spec.toml"
    p.write_text(_SPEC.format(extra=extra, variable=variable))
    if words is None:
        assert OptimizeSpec.from_toml(p).gradient_method() == "adjoint"
        return
    with pytest.raises(OptimizeSpecError) as e:
        OptimizeSpec.from_toml(p)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_engine_refuses_lattice_states_that_do_not_fit(monkeypatch):
    """Stored lattice states beyond the available memory are refused before they are allocated, naming the wake."""
    import warpmoth
    from warpmoth.core import resources
    from warpmoth.core.errors import ResourceError
    from warpmoth.core.gradients import GradientEngine

    eng = GradientEngine(warpmoth.Simulator(warpmoth.load_scene("hawkmoth", {**SMALL, "thorax.mode": "tethered"})))
    one = eng.lat.state_bytes(eng.L_adj)
    monkeypatch.setattr(resources, "check_gradient", lambda *a: None)  # the thorax states' own check: not this one
    monkeypatch.setattr(resources, "device_free", lambda *a: None)
    monkeypatch.setattr(resources, "host_available", lambda: 10 * one)  # 20 steps, every state stored: 21 + 2 states
    with pytest.raises(ResourceError, match="aerodynamics.uvlm.wake_periods = 0.25"):
        eng.gradients("mean_lift_N", [KEYS[0]], periods=0.5, checkpoint_every=1)
    assert eng.gradients("mean_lift_N", [KEYS[0]], periods=0.5, checkpoint_every=5).info["checkpoint_every"] == 5


def test_engine_column_solve_equals_the_per_instance_solve():
    """The engine's forward and transposed solves column by column (the CUDA default) give the per-instance solve's
    gradients to round-off (the CPU runs both)."""
    import warpmoth
    from warpmoth.core.gradients import GradientEngine

    scene = warpmoth.load_scene("hawkmoth", {**SMALL, "thorax.mode": "tethered"})
    eng = GradientEngine(warpmoth.Simulator(scene))
    assert eng.lat.solver == "instance"
    g1 = eng.gradients("mean_lift_N", list(KEYS), periods=0.25)
    eng.lat.solver = "columns"
    g2 = eng.gradients("mean_lift_N", list(KEYS), periods=0.25)
    for key in KEYS:
        np.testing.assert_allclose(g2[key], g1[key], rtol=1e-11)
        assert np.all(np.abs(g1[key]) > 0)
