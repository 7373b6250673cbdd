"""Resuming an interrupted run under aerodynamics.model = "uvlm" (warpmoth/core/aero_coupling.py state_dict /
load_state_dict, stored in every checkpoint chunk: warpmoth/core/checkpoint.py): a run interrupted at a checkpoint
(the test hook ``_stop_after_records``, as in tests/core/test_checkpoint.py) and resumed equals the uninterrupted run
bitwise, every result array and the lattice's whole state at the end, tethered and in free flight, with a prescribed
and a free wake, with passive wings (the added-mass split's history, ROS2) and with two designs in float32; a
checkpoint whose lattice part is missing, of another shape, dtype or version, or whose bookkeeping was forged is
refused by name."""

import hashlib
import io
import json
import shutil

import numpy as np
import pytest

import warpmoth
from warpmoth.core.errors import CheckpointError
from warpmoth.core.simulator import RunInterrupted

TINY = {"numerics.nodes": 6, "aerodynamics.uvlm.chordwise_panels": 2, "numerics.steps_per_period": 40,
        "aerodynamics.model": "uvlm"}  # fmt: skip
CASES = {
    "tethered-prescribed": ("hawkmoth", {"thorax.mode": "tethered", "aerodynamics.uvlm.wake": "prescribed"}),
    "free-free_wake": ("hawkmoth", {"thorax.mode": "free", "aerodynamics.uvlm.wake": "free"}),
    "passive-ros2": ("hawkmoth-passive", {"numerics.integrator": "ros2"}),
    # two designs (per-instance cores) in float32
    "free-float32-batch2": ("hawkmoth", {"thorax.mode": "free", "numerics.precision": "float32"}),
}
PARAMS = {"free-float32-batch2": {"wing.chord.max": [0.025, 0.030]}}
PERIODS, EVERY, STOP = 1, 8, 17  # 41 records; chunks after records 8, 16 and the interruption at 17 (step 16)


def _sim(case):
    scene, ov = CASES[case]
    params = PARAMS.get(case)
    batch = 1 if params is None else len(next(iter(params.values())))
    return warpmoth.Simulator(warpmoth.load_scene(scene, {**TINY, **ov}), batch=batch, params=params)


def _interrupted(case, ck):
    with pytest.raises(RunInterrupted):
        _sim(case).run(periods=PERIODS, checkpoint=ck, checkpoint_every=EVERY, _stop_after_records=STOP)


@pytest.mark.parametrize("case", list(CASES))
def test_interrupted_uvlm_run_resumes_bitwise(case, tmp_path):
    """The resumed run goes on from step 16 (a full wake: 10 rows kept at 0.25 periods of 40 steps, so rows have
    already dropped off the end) and ends with every result array and the lattice's state equal to the uninterrupted
    run's, bit for bit."""
    ref_sim = _sim(case)
    ref = ref_sim.run(periods=PERIODS)
    ck = tmp_path / "ck"
    _interrupted(case, ck)
    sim = _sim(case)
    res = sim.run(periods=PERIODS, checkpoint=ck, checkpoint_every=EVERY)
    assert sim.resumed_from_step == STOP - 1 and not ck.exists()
    assert sim.aero.solves == ref_sim.aero.solves == 41
    assert np.all(res.status == 0) and np.isfinite(res.aero_force).all() and np.abs(res.aero_force).max() > 0
    a, b = res.arrays(), ref.arrays()
    assert sorted(a) == sorted(b)
    for k, v in b.items():
        np.testing.assert_array_equal(a[k], v, err_msg=f"{case}: {k}")
    sa, sb = sim.aero.state_dict(), ref_sim.aero.state_dict()
    assert sorted(sa) == sorted(sb) and int(sb["n_wake"]) == ref_sim.aero.wake_rows == 10
    assert len(set(sb["lattice_core"].tolist())) == ref_sim.model.batch  # each design its own core radius
    for k, v in sb.items():
        np.testing.assert_array_equal(sa[k], v, err_msg=f"{case}: lattice state {k}")


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    ck = tmp_path_factory.mktemp("ckuvlm") / "ck"
    _interrupted("tethered-prescribed", ck)
    return ck


def _forge(src, dst, change):
    """Copy checkpoint ``src`` to ``dst`` with ``change(arrays)`` applied to every chunk and the checksums in the
    index recomputed (a re-forged checkpoint: only the content checks can refuse it)."""
    shutil.copytree(src, dst)
    meta = json.loads((dst / "meta.json").read_text())
    for c in meta["chunks"]:
        with np.load(dst / c["file"]) as d:
            arrays = {n: d[n] for n in d.files}
        change(arrays)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        (dst / c["file"]).write_bytes(buf.getvalue())
        c["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    (dst / "meta.json").write_text(json.dumps(meta))
    return dst


def _drop_lattice(a):
    for k in [k for k in a if k.startswith("uvlm:")]:
        del a[k]


def _set(key, value):
    def change(a):
        a[key] = np.array(value, dtype=a[key].dtype)

    return change


FORGERIES = {
    "missing": (_drop_lattice, "holds no vortex-lattice state"),
    "one entry missing": (lambda a: a.pop("uvlm:eta_hist1"), r"lacks the array\(s\) \['uvlm:eta_hist1'\]"),
    "shape": (lambda a: a.update({"uvlm:wake_points": a["uvlm:wake_points"][:, :-1]}),
              r"'uvlm:wake_points' has shape \(1, 131, 3\), this run's is \(1, 132, 3\)"),
    "dtype": (lambda a: a.update({"uvlm:gamma": a["uvlm:gamma"].astype(np.float32)}), "'uvlm:gamma' has dtype float32"),
    "version": (_set("uvlm:version", 2), "version = 2, this warpmoth reads version 1"),
    "n_wake": (_set("uvlm:n_wake", 10**6), "n_wake = 1000000: must be min"),
    "solves": (_set("uvlm:solves", 3), "solves = 3, steps = 17: must be equal"),
    "time": (_set("uvlm:time", 1.0), "the vortex lattice is at t = 1.0 s"),
}  # fmt: skip


@pytest.mark.parametrize("what", list(FORGERIES))
def test_checkpoint_with_a_wrong_lattice_part_is_refused_by_name(what, pristine, tmp_path):
    change, message = FORGERIES[what]
    ck = _forge(pristine, tmp_path / "ck", change)
    with pytest.raises(CheckpointError, match=message) as e:
        _sim("tethered-prescribed").run(periods=PERIODS, checkpoint=ck, checkpoint_every=EVERY)
    assert e.value.corrupt  # the CLI moves it aside and starts afresh


def test_pristine_copy_resumes(pristine, tmp_path):
    """The forgeries' source itself resumes (what the refusals above refuse is the forgery, not the checkpoint)."""
    ck = _forge(pristine, tmp_path / "ck", lambda a: None)
    sim = _sim("tethered-prescribed")
    sim.run(periods=PERIODS, checkpoint=ck, checkpoint_every=EVERY)
    assert sim.resumed_from_step == STOP - 1
