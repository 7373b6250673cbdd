"""Reliability: no silently wrong results, no lost work, no unsafe input (fault-injection regressions).

Scans: reordered parameters, damaged/missing/swapped chunks, concurrent writers, crafted stores.  Runs: checkpoint kept
until every output is written, atomic outputs, corrupt/forged checkpoints, early validation, strict JSON.  Input:
duplicate scene keys, booleans, nested lists, wrong initial states, secrets in error messages."""

import json
import os
import pickle
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import warpmoth
from warpmoth.cli import main
from warpmoth.scene import SceneError

xr = pytest.importorskip("xarray")
zarr = pytest.importorskip("zarr")

from warpmoth.scan import ScanInterrupted, ScanSpec, ScanStore, run_scan  # noqa: E402

OVR = {"thorax.mode": "tethered", "numerics.nodes": 8, "numerics.steps_per_period": 40}
PHASE = ("kinematics.torsion.phase_deg", {"values": [60.0, 90.0, 120.0]})
ALPHA = ("kinematics.torsion.alpha1", {"min": 10.0, "max": 20.0, "count": 2})


def spec(params=(PHASE, ALPHA), batch=2, **kw):
    return ScanSpec.from_dict({"scene": "hawkmoth", "periods": 1, "sampling": "grid", "batch": batch,
                               "metrics": ["mean_lift_N", "peak_flapping_torque_Nm"], "overrides": dict(OVR),
                               "parameters": dict(params), **kw})


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted 6-design scan (3 batches of 2) and its store path (copied by the tests that damage it)."""
    path = tmp_path_factory.mktemp("ref") / "ref.zarr"
    return path, run_scan(spec(), path)


def _by_design(ds):
    """{(phase, alpha1): (lift, torque, status)}: what each parameter point got, whatever the design order."""
    return {(float(p), float(a)): (float(m), float(t), int(s)) for p, a, m, t, s in zip(
        ds[PHASE[0]].values, ds[ALPHA[0]].values, ds["mean_lift_N"].values, ds["peak_flapping_torque_Nm"].values,
        ds["status"].values)}


def _equal(a, b):
    for v in a.data_vars:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    for c in a.coords:
        np.testing.assert_array_equal(a[c].values, b[c].values, err_msg=c)


def _copy(reference, tmp_path):
    dst = tmp_path / "s.zarr"
    shutil.copytree(reference[0], dst)
    return dst


def _counting():
    n = []
    return n, (lambda k, total: n.append(k))


# ----------------------------------------------------------------------------------------------------------- A1
def test_duplicate_scene_key_is_refused(tmp_path):
    p = tmp_path / "dup.toml"
    p.write_text('"wing.span" = 0.9\n[wing]\nspan = 0.05\n')
    with pytest.raises(SceneError, match="'wing.span' is given twice"):
        warpmoth.load_scene(p)


@pytest.mark.parametrize("values", [[True, False], np.array([True, False]), [0.3, True]])
def test_api_params_refuse_booleans(hawkmoth, values):
    with pytest.raises(SceneError, match="wing.leading_edge.mass_fraction"):
        warpmoth.Simulator(hawkmoth, batch=2, params={"wing.leading_edge.mass_fraction": values})


def _stopped_run(tmp_path, **kw):
    from warpmoth.simulator import RunInterrupted

    sc = warpmoth.load_scene("hawkmoth", OVR)
    ck = tmp_path / "checkpoint.npz"
    with pytest.raises(RunInterrupted):
        warpmoth.Simulator(sc).run(periods=1, record_every=5, checkpoint=ck, checkpoint_every=2, _stop_after_records=3)
    return sc, ck


RUN = ["run", "hawkmoth", "--periods", "1", "--record-every", "5", "--quiet", "--set", "numerics.nodes=8",
       "--set", "numerics.steps_per_period=40"]


def test_unknown_key_message_names_the_key_not_the_value(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("api_token = 's3cr3t-value'\n")
    with pytest.raises(SceneError, match="unknown scene key 'api_token'") as e:
        warpmoth.load_scene(p)
    assert "s3cr3t" not in str(e.value)


# ----------------------------------------------------------------------------------------------------------- C
class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


