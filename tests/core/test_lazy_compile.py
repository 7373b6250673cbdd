"""Cold start (issue 25): a Simulator loads only the kernel modules of its scene's path (kernels/spatial.py
path_parts), each module is compiled once (no kernel added to a loaded module, which would recompile all of it), and
the other paths still compile on demand in the same process: imposed, then passive wings, a control transition, a
ROS2 step and a gradient, then the imposed run again with bitwise the same result.

Runs in a subprocess (a fresh registry of loaded modules; Warp's kernel cache is the user's, warm after the first
run), counting the module loads by wrapping warp's Module.load."""

import json
import subprocess
import sys

import pytest

from warpmoth.kernels.spatial import MODULE_PARTS, kernel_module, path_parts

CHILD = r"""
import collections, json
import numpy as np
import warp as wp
from warp._src.context import Module

loads = collections.Counter()
_load = Module.load


def counting_load(self, *a, **k):
    before = list(self.execs.values())
    r = _load(self, *a, **k)
    if r is not None and all(r is not e for e in before):  # a new executable: built, or read from the cache
        loads[self.name] += 1
    return r


Module.load = counting_load
import warpmoth

out = {}
sc = warpmoth.load_scene("hawkmoth")
sim = warpmoth.Simulator(sc, batch=2)
out["init"] = sorted(loads)
r1 = sim.run(periods=0.1)
out["imposed_run"] = dict(loads)
pa = warpmoth.load_scene("hawkmoth-passive", {"numerics.nodes": 8, "numerics.steps_per_period": 1000})
rp = warpmoth.Simulator(pa, batch=1).run(periods=0.02)
out["passive_finite"] = bool(np.isfinite(rp.arrays()["position"]).all())
out["passive_init"] = sorted(k for k in loads if k not in out["imposed_run"])
st = sim.initial_state()
sim.advance(st, 4)
sim.set_control(st, flap_amplitude_deg=[55.0, 65.0], duration=0.002)
sim.advance(st, 4)
out["control_finite"] = bool(np.isfinite(st.numpy()["p"]).all())
b = sc.with_overrides({"numerics.nodes": 16})
g = warpmoth.Simulator(b, batch=2).gradients(["mean_lift_N"], ["wing.span"], periods=0.05)
out["gradient_finite"] = bool(np.isfinite(np.asarray(g["mean_lift_N"]["wing.span"])).all())
r2 = warpmoth.Simulator(sc, batch=2).run(periods=0.1)
a1, a2 = r1.arrays(), r2.arrays()
out["rerun_bitwise"] = all(np.array_equal(a1[k], a2[k], equal_nan=True) for k in a1 if a1[k] is not None)
out["loads"] = dict(loads)
print(json.dumps(out))
"""


def test_path_parts():
    assert path_parts(False) == MODULE_PARTS
    assert path_parts(False, "ros2") == MODULE_PARTS + ("thorax_modal",)
    assert path_parts(True) == MODULE_PARTS + ("thorax_modal", "sweep_general")
    # CUDA: the fast sweep's stage (or fast-math stage), observation and metrics-observation builds instead of "sweep"
    cuda = tuple(p for p in MODULE_PARTS if p != "sweep")
    assert sorted(path_parts(False, cuda=True)) == sorted(cuda + ("sweep_stage", "sweep_store", "sweep_metrics"))
    assert sorted(path_parts(False, cuda=True, fast_math=True)) == sorted(
        cuda + ("sweep_stage_fast", "sweep_store", "sweep_metrics")
    )
    with pytest.raises(ValueError, match="part = 'thorax_ros3'"):
        kernel_module(None, "thorax_ros3")


def test_scene_path_modules_only_then_every_path_on_demand():
    p = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    # an imposed float64 RK4 scene loads its three modules up front, and nothing of float32, passive wings, ROS2,
    # the control input, gradients or the vortex lattice
    assert out["init"] == [f"warpmoth_{p}_float64" for p in sorted(MODULE_PARTS)]
    # its run needs nothing more (the scan metrics' kernel was built before the load: observe is not recompiled)
    assert out["imposed_run"] == {f"warpmoth_{p}_float64": 1 for p in MODULE_PARTS}
    assert "warpmoth_thorax_modal_float64" in out["passive_init"]
    assert any(k.startswith("warpmoth_modal_") for k in out["passive_init"])
    assert out["passive_finite"] and out["control_finite"] and out["gradient_finite"]
    assert any(k.endswith("_grad") for k in out["loads"])
    assert "warpmoth_control_float64" in out["loads"]  # the control input compiled on demand
    # every module compiled (or loaded) once in the whole process
    assert set(out["loads"].values()) == {1}, out["loads"]
    assert out["rerun_bitwise"]
