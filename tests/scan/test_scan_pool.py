"""CPU scans on a local process pool (issue 25, warpmoth/scan/run.py): the store of a pool scan equals the in-process
scan's bitwise (also with its automatic batch split over the workers), workers = 1 stays in this process, the default
is one worker per core only for scans big enough to gain, bad settings are named, and a scan killed mid-run (with its
pool) resumes to the same store."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for_designs

import warpmoth.scan.run as scan_run
from warpmoth.core.errors import ScanSpecError
from warpmoth.scan import ScanSpec, ScanStore, run_scan

pytest.importorskip("xarray")
pytest.importorskip("zarr")

SET = {"thorax.mode": "tethered", "numerics.nodes": 8, "numerics.steps_per_period": 40}


def spec(batch="auto", count=3):
    return ScanSpec.from_dict({
        "scene": "hawkmoth", "periods": 1, "sampling": "grid", "batch": batch, "set": dict(SET),
        "parameters": {
            "kinematics.torsion.phase_deg": {"values": [60.0, 90.0, 120.0]},
            "kinematics.flap.amplitude_deg": {"min": 50.0, "max": 70.0, "count": count},
        },
    })  # fmt: skip


def _bitwise(a, b):
    assert sorted(a.data_vars) == sorted(b.data_vars)
    for v in a.data_vars:
        x, y = a[v].values, b[v].values
        assert x.dtype == y.dtype and x.shape == y.shape, v
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), v
    for c in a.coords:
        assert np.array_equal(a[c].values, b[c].values), c


def test_pool_store_is_bitwise_the_in_process_store(tmp_path, monkeypatch):
    local = run_scan(spec(), tmp_path / "local.zarr", workers=1)  # one batch of 9
    pooled = run_scan(spec(), tmp_path / "pool.zarr", workers=2)  # auto batch split: 5 + 4, on two processes
    assert ScanStore(tmp_path / "local.zarr").open().sizes["design"] == 9
    assert (pooled["status"].values == 0).all() and pooled["done"].values.all()
    _bitwise(local, pooled)
    # the same explicit batches, in-process and on the pool
    a = run_scan(spec(batch=2), tmp_path / "a.zarr", workers=1)
    b = run_scan(spec(batch=2), tmp_path / "b.zarr", workers=2)
    _bitwise(a, b)
    _bitwise(local, a)


def test_workers_1_and_small_scans_stay_in_process(tmp_path, monkeypatch):
    class NoPool:
        def __init__(self, *a, **k):
            raise AssertionError("a process pool was started")

    monkeypatch.setattr(scan_run.cf, "ProcessPoolExecutor", NoPool)
    run_scan(spec(batch=2), tmp_path / "one.zarr", workers=1)
    run_scan(spec(batch=2), tmp_path / "default.zarr")  # 9 designs x 40 steps x 8 nodes: not worth a pool
    with pytest.raises(AssertionError, match="a process pool was started"):
        run_scan(spec(batch=2), tmp_path / "two.zarr", workers=2)


def test_default_workers_one_per_core_for_big_cpu_scans(monkeypatch):
    monkeypatch.setattr(scan_run, "cpu_cores", lambda: 6)
    s = spec()
    small = scan_run.POOL_MIN_NODE_STEPS / (40 * 8)  # designs at the threshold (1 period of 40 steps, 8 nodes)
    assert scan_run.default_workers(s, int(small) - 1, "cpu") == 1
    assert scan_run.default_workers(s, int(small) + 1, "cpu") == 6
    assert scan_run.default_workers(s, int(small) + 1, "cuda:0") == 1
    assert scan_run.default_workers(s, int(small) + 1, ["cpu", "cpu"]) == 1


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"workers": 0}, "workers = 0: must be an integer >= 1"),
        ({"workers": True}, "workers = True: must be an integer >= 1"),
        ({"workers": 2.0}, "workers = 2.0: must be an integer >= 1"),
        ({"workers": 2, "devices": ["cpu", "cpu"]}, "workers = 2: a local process pool is not combined"),
        ({"workers": 2, "device": "cuda"}, "workers = 2 with device = 'cuda': the local process pool runs CPU"),
    ],
)
def test_bad_workers_are_named(tmp_path, kw, needle):
    with pytest.raises(ScanSpecError, match=needle.replace("(", r"\(")):
        run_scan(spec(), tmp_path / "s.zarr", **kw)
    assert not (tmp_path / "s.zarr").exists()


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


@pytest.mark.slow
def test_sigkill_of_a_pool_scan_then_rerun(tmp_path):
    """SIGKILL of `warpmoth scan --workers 2` mid-run: its pool workers exit, the rerun resumes to the in-process
    store."""
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text(
        'scene = "hawkmoth"\nperiods = 1\nbatch = 1\n[set]\n"thorax.mode" = "tethered"\n'
        '"numerics.nodes" = 8\n"numerics.steps_per_period" = 200\n[parameters]\n'
        '"kinematics.torsion.phase_deg" = { min = 0.0, max = 180.0, count = 40 }\n'
    )
    store = tmp_path / "k.zarr"
    cmd = [sys.executable, "-m", "warpmoth.cli", "scan", str(spec_file), "--out", str(store), "--quiet"]
    proc = subprocess.Popen(cmd + ["--workers", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path)
    wait_for_designs(proc, store, 3)
    workers = [p for p in _children(proc.pid) if "python" in Path(f"/proc/{p}/cmdline").read_text(errors="ignore")]
    assert len(workers) >= 2, workers  # the spawned pool (and its resource tracker)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = int(ScanStore(store).done().sum())
    assert 3 <= n_before < 40
    t0 = time.time()
    while any(Path(f"/proc/{p}").exists() for p in workers) and time.time() - t0 < 10:
        time.sleep(0.1)
    alive = [p for p in workers if Path(f"/proc/{p}").exists()]
    for p in alive:  # not left running on the machine, whatever the assertion says
        os.kill(p, signal.SIGKILL)
    assert not alive, "pool workers outlived the killed scan"
    r = subprocess.run(cmd + ["--workers", "2"], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "of 40 designs computed" in r.stdout
    ref = run_scan(ScanSpec.from_toml(spec_file), tmp_path / "ref.zarr", workers=1)
    _bitwise(ref, ScanStore(store).open())


def test_pool_workers_fork_on_a_linux_cpu_and_spawn_for_cuda():
    """Forked CPU workers start with the parent's imports and loaded kernels (no Python start, no module loads:
    bench/scan_pool.py); a CUDA context does not survive a fork."""
    import sys

    from warpmoth.scan.run import _pool_start_method

    assert _pool_start_method("cuda:0") == "spawn"
    assert _pool_start_method("cpu") == ("fork" if sys.platform.startswith("linux") else "spawn")
