"""``workers`` of ``warpmoth optimize`` (warpmoth/analysis/optimize_pool.py, issue 25): the batched evaluations split
over worker processes give the bits of the in-process engines (adjoint by metric and by starts, finite differences
by instances under uvlm), a whole optimisation interrupted and resumed on the pool ends with the in-process run's
files, a worker that ends or fails is named, Ctrl-C stops the workers, and the option's refusals."""

import json
import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

import warpmoth
from warpmoth.analysis import optimize_pool as op
from warpmoth.analysis.fd_gradients import FiniteDifferenceGradients
from warpmoth.analysis.optimize import OptimizeInterrupted, OptimizeSpec, run_optimize
from warpmoth.analysis.optimize_spec import OptimizeSpecError, spec_fingerprint
from warpmoth.core.gradients import GradientEngine

AMP, A1 = "kinematics.flap.amplitude_deg", "kinematics.torsion.alpha1"
METRICS = ["mean_mechanical_power_W", "lift_to_weight"]
SPEC = """
scene = "hawkmoth"
periods = 1
starts = {starts}
seed = 1
max_iter = 6
tol = 1e-10
{extra}

[set]
"thorax.mode" = "tethered"
"numerics.nodes" = {nodes}
"numerics.steps_per_period" = 20
{set}

[objective]
metric = "mean_mechanical_power_W"

[variables]
"kinematics.flap.amplitude_deg" = [40.0, 70.0]
"kinematics.torsion.alpha1" = [5.0, 25.0]

[[constraints]]
metric = "lift_to_weight"
min = 1.0
"""
EXAMPLE = Path(__file__).parents[2] / "examples" / "optimize_hawkmoth.toml"
UVLM = '"aerodynamics.model" = "uvlm"\n"aerodynamics.uvlm.chordwise_panels" = 2'


def _spec(tmp_path, starts=3, nodes=5, extra="", set_=""):
    p = tmp_path / "spec.toml"
    p.write_text(SPEC.format(starts=starts, nodes=nodes, extra=extra, set=set_))
    return OptimizeSpec.from_toml(p)


def _designs(n, shift=0.0):
    return {AMP: np.linspace(42.0, 68.0, n) + shift, A1: np.linspace(24.0, 6.0, n) - shift / 10}


def _equal(G, H, keys):
    for m in G:
        np.testing.assert_array_equal(G[m].value, H[m].value, err_msg=m)
        for k in keys:
            np.testing.assert_array_equal(G[m][k], H[m][k], err_msg=f"{m} / {k}")


def test_adjoint_pool_split_by_metric_and_by_starts_is_bitwise_and_names_a_failing_worker(tmp_path):
    """4 workers, 3 starts, 2 metrics: the plan is 2 metric groups x 2 start slices (0..0, 1..2); each worker runs a
    forward pass of its slice and one backward pass.  Two successive design sets give the bits of one in-process
    GradientEngine of all 3 starts; a worker sent SIGINT (a terminal's Ctrl-C reaches the process group) ignores it;
    a request that fails in a worker (a design outside the scene rule) is raised here naming the worker and the
    error, and ends the pool."""
    spec = _spec(tmp_path)
    scene = spec.scene_obj()
    keys = [AMP, A1]
    assert op.plan(4, 3, 2, fd=False) == (2, 2)
    ref = GradientEngine(warpmoth.Simulator(scene, batch=3, params=_designs(3)))
    eng = op.make_engine(spec, scene, _designs(3), METRICS, workers=4)
    try:
        assert eng.workers == 4 and eng.ranges == [(0, 1), (1, 3)]
        for shift in (0.0, 1.5):
            ref.set_params(_designs(3, shift))
            eng.set_params(_designs(3, shift))
            _equal(ref.gradients(METRICS, keys, periods=1), eng.gradients(METRICS, keys, periods=1), keys)
        os.kill(eng.pool.procs[1].pid, signal.SIGINT)
        _equal(ref.gradients(METRICS, keys, periods=1), eng.gradients(METRICS, keys, periods=1), keys)
        assert all(p.is_alive() for p in eng.pool.procs)
        eng.set_params({AMP: np.array([50.0, 50.0, 500.0]), A1: np.full(3, 10.0)})  # 500 deg: outside [-180, 180]
        with pytest.raises(op.OptimizePoolError, match=r"warpmoth-optimize-worker-\d.*starts 1\.\.2.*SceneError"):
            eng.gradients(METRICS, keys, periods=1)
        assert not any(p.is_alive() for p in eng.pool.procs)
    finally:
        eng.close()


def test_fd_pool_split_by_instances_under_uvlm_is_bitwise_and_names_a_killed_worker(tmp_path):
    """Finite differences under uvlm (a new Simulator per design set), 2 designs x (2 d + 1) = 10 instances in two
    slices of 5 (cutting a stencil block): the gradients are the in-process engine's bits for two design sets; a
    worker killed (SIGKILL) is reported by name and signal instead of waited for, and the others end."""
    spec = _spec(tmp_path, starts=2, nodes=6, set_=UVLM)
    scene = spec.scene_obj()
    keys, lo, hi = spec.box()
    bounds = dict(zip(keys, zip(lo, hi)))
    ref = FiniteDifferenceGradients(scene, bounds, 2, params=_designs(2))
    eng = op.make_engine(spec, scene, _designs(2), METRICS, workers=2)
    try:
        assert eng.workers == 2 and eng.engine.runner.ranges == [(0, 5), (5, 10)]
        for shift in (0.0, 2.0):
            ref.set_params(_designs(2, shift))
            eng.set_params(_designs(2, shift))
            _equal(ref.gradients(METRICS, keys, periods=1), eng.gradients(METRICS, keys, periods=1), keys)
        pool = eng.engine.runner.pool
        os.kill(pool.procs[1].pid, signal.SIGKILL)
        with pytest.raises(op.OptimizePoolError, match=r"'warpmoth-optimize-worker-1'.*instances 5\.\.9.*SIGKILL"):
            eng.gradients(METRICS, keys, periods=1)
        assert not any(p.is_alive() for p in pool.procs)
    finally:
        eng.close()


def test_optimize_on_the_pool_interrupted_and_resumed_ends_with_the_in_process_files(tmp_path, monkeypatch, request):
    """The whole optimisation with workers = 2 (one backward pass per worker), stopped by a SIGINT to this process
    during its third batched evaluation (the workers end with it), then resumed with workers = 2, ends with the
    optimize.json (but its wall time) and iterates.npz of the run with workers = 1, bitwise."""
    # Python's Ctrl-C handler, whatever this process inherited (a job started in the background by a
    # non-interactive shell ignores SIGINT, and the interrupt below would then never arrive)
    old_handler = signal.signal(signal.SIGINT, signal.default_int_handler)
    request.addfinalizer(lambda: signal.signal(signal.SIGINT, old_handler))
    spec = _spec(tmp_path)
    ref = run_optimize(spec, tmp_path / "ref", progress=False, workers=1)
    pools, real = [], op._Pool._wait

    def wait(self, idx):
        if self not in pools:
            pools.append(self)
            self.asked = 0
        if isinstance(idx, dict):  # the replies to a batched evaluation's requests (not the workers' start)
            self.asked += 1
            if len(pools) == 1 and self.asked == 3:  # Ctrl-C while the workers compute it
                signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
        return real(self, idx)

    monkeypatch.setattr(op._Pool, "_wait", wait)
    out = tmp_path / "pool"
    with pytest.raises(OptimizeInterrupted, match="after 2 batched evaluations"):
        run_optimize(spec, out, progress=False, workers=2)
    assert not any(p.is_alive() for p in pools[0].procs)
    doc = run_optimize(spec, out, progress=False, workers=2)
    assert len(pools) == 2 and pools[1].asked == ref["batched_evaluations"] - 2  # two replayed, the rest computed
    a, b = json.loads((tmp_path / "ref" / "optimize.json").read_text()), json.loads((out / "optimize.json").read_text())
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b and doc["best"] == ref["best"]
    x, y = np.load(tmp_path / "ref" / "iterates.npz"), np.load(out / "iterates.npz")
    assert x.files == y.files
    for k in x.files:
        np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_plan_follows_the_measured_costs():
    """The measured example (8 starts, 2 metrics, 2 cores: forward 0.13 s, backward 0.79 s per metric, 4 starts
    0.09 s and 0.50 s): one backward pass per worker (0.92 s) beats half the starts each (1.09 s); one metric: the
    starts; more workers than metrics: both; finite differences: instances, never more workers than instances."""
    assert op.plan(2, 8, 2, fd=False) == (2, 1)
    assert op.plan(2, 8, 1, fd=False) == (1, 2)
    assert op.plan(4, 8, 2, fd=False) == (2, 2)
    assert op.plan(2, 1, 1, fd=False) == (1, 1)
    assert op.plan(8, 2, 1, fd=True, stride=3) == (1, 6)
    assert op.slices(10, 3) == [(0, 3), (3, 6), (6, 10)]


def test_workers_default_key_fingerprint_and_refusals(tmp_path, monkeypatch):
    """Default: one per core on the CPU for a run worth the start, 1 on one core, on a GPU or for a small run; the
    spec key is read and is not part of the resume fingerprint; bad values are refused naming key, value, rule."""
    big = OptimizeSpec.from_toml(EXAMPLE)  # 60 evaluations x 8 starts x 13 passes x 200 steps x 16 nodes = 2e7
    monkeypatch.setattr(op, "cpu_cores", lambda: 2)
    assert op.default_workers(big, big.scene_obj(), 2) == 2
    assert op.default_workers(_spec(tmp_path), _spec(tmp_path).scene_obj(), 2) == 1  # ~1e5 updates: in-process
    big.device = "cuda:0"
    assert op.default_workers(big, big.scene_obj(), 2) == 1
    monkeypatch.setattr(op, "cpu_cores", lambda: 1)
    big.device = "cpu"
    assert op.default_workers(big, big.scene_obj(), 2) == 1
    keyed = _spec(tmp_path, extra="workers = 2")
    assert keyed.workers == 2 and spec_fingerprint(keyed) == spec_fingerprint(_spec(tmp_path))
    for extra, words in (("workers = 0", ["workers = 0", ">= 1"]), ('workers = "2"', ["workers = '2'", "integer"]),
                         ("workers = true", ["workers = True", "integer"]),
                         ('workers = 2\ndevice = "cuda"', ["workers = 2", "device = 'cuda'", "CPU"])):  # fmt: skip
        with pytest.raises(OptimizeSpecError) as e:
            _spec(tmp_path, extra=extra)
        for w in words:
            assert w in str(e.value), str(e.value)
    with pytest.raises(OptimizeSpecError, match=r"workers = -1: must be an integer >= 1"):
        run_optimize(_spec(tmp_path), tmp_path / "never", progress=False, workers=-1)
    assert not (tmp_path / "never").exists()
