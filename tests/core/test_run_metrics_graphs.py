"""run_metrics replays captured graphs of two records at a time (core/runner.py RecordPairGraphs): the metrics must
be bitwise those of the plain launches, for every record spacing and weight pattern, and stay so when the graphs are
reused by a later run after ``set_params`` or a change of ``record_every``."""

import numpy as np
import pytest

import warpmoth


def _equal(a, b):
    assert set(a) == set(b)
    bad = [k for k in a if not np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True)]
    assert not bad, bad


SCENES = [
    ("hawkmoth", {"thorax.mode": "tethered"}),
    ("hawkmoth", {"thorax.mode": "free"}),
    ("hawkmoth-passive", {"numerics.integrator": "ros2"}),
]


@pytest.mark.parametrize("scene,overrides", SCENES, ids=["tethered", "free", "passive"])
def test_graph_replayed_records_equal_the_plain_launches(scene, overrides, device):
    """Spacings 1 (Simpson 4, 2 pairs inside the window), 3 (trapezoid: 40 / 3 is not whole: the window's records are
    non-uniform) and 4 (10 records a period); 1.5 periods so that the weight-0 records before the window pair too.
    On CUDA the pairs are CUDA graphs, on the CPU Warp's CPU graphs."""
    ov = {"numerics.nodes": 6, "numerics.steps_per_period": 40, **overrides}
    sim = warpmoth.Simulator(warpmoth.load_scene(scene, ov), batch=2, device=device)
    for rec in (1, 3, 4):
        plain = sim.run_metrics(periods=1.5, record_every=rec, use_graph=False)
        graph = sim.run_metrics(periods=1.5, record_every=rec)
        _equal(plain, graph)
        assert np.all(graph["status"] == 0)
    assert sim._record_pairs is not None and len(sim._record_pairs.graphs) >= 2  # the graphs were used


def test_reused_graphs_after_set_params_equal_a_fresh_simulator(device):
    ov = {"numerics.nodes": 6, "numerics.steps_per_period": 40, "thorax.mode": "tethered"}
    scene = warpmoth.load_scene("hawkmoth", ov)
    p1 = {"kinematics.flap.amplitude_deg": np.array([50.0, 60.0])}
    p2 = {"kinematics.flap.amplitude_deg": np.array([55.0, 65.0])}
    sim = warpmoth.Simulator(scene, batch=2, params=p1, device=device)
    first = sim.run_metrics(periods=2)
    n = len(sim._record_pairs.graphs)
    sim.set_params(p2)
    second = sim.run_metrics(periods=2)
    assert len(sim._record_pairs.graphs) == n  # replayed, not captured again
    _equal(second, warpmoth.Simulator(scene, batch=2, params=p2, device=device).run_metrics(periods=2, use_graph=False))
    assert not np.allclose(first["mean_lift_N"], second["mean_lift_N"])  # the new designs were run
    sim.set_params(p1)
    _equal(first, sim.run_metrics(periods=2))  # and the sums were zeroed between the runs
