"""Run (or resume) a scan into its store: the batches not yet done, in-process, on a local pool of worker processes
(CPU scans: Warp's CPU kernels run on one thread, so one process per core), or as Dask tasks (one per batch; a local
cluster of one worker per device where asked), with the store's writer lock held throughout."""

from __future__ import annotations

import concurrent.futures as cf
import logging
import math
import multiprocessing
import os
import sys
import threading
import time
from typing import Callable

import numpy as np
import warp as wp

from warpmoth.core import resources
from warpmoth.core.errors import DeviceError, ScanSpecError
from warpmoth.core.scene import short_repr
from warpmoth.core.simulator import Simulator, _check_device
from warpmoth.scan.spec import ScanSpec
from warpmoth.scan.store import ScanStore, design_checksums
from warpmoth.scan.worker import run_designs


class ScanInterrupted(RuntimeError):
    """Raised by the test hook ``stop_after_batches`` (simulates a killed run)."""


# a CPU scan runs on the local process pool by default only when its work is worth the workers' start (forked on
# Linux; a spawned worker imports warp and loads the kernels, ~2-3 s of CPU): designs x time steps x nodes
# at or above this, about 3 s of one core at the CPU's ~7e5 node-steps/s (bench/RESULTS.md, float64, N = 32)
POOL_MIN_NODE_STEPS = 2.0e6


def cpu_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it, else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def default_workers(spec: ScanSpec, n_designs: int, device) -> int:
    """Worker processes of a local CPU scan when none are asked: one per core (:func:`cpu_cores`) when the device is
    the CPU and the scan's work (designs x steps x nodes) reaches :data:`POOL_MIN_NODE_STEPS`; else 1 (in-process).
    A GPU scan is one process per device (``devices``), never a CPU pool."""
    if not (isinstance(device, str) and device.split(":")[0] == "cpu"):
        return 1
    base = spec._base
    work = n_designs * float(spec.periods) * base["numerics.steps_per_period"] * base["numerics.nodes"]
    return cpu_cores() if work >= POOL_MIN_NODE_STEPS else 1



def auto_batch(spec: ScanSpec, n_designs: int, device: str) -> int:
    """Instances per batch: all designs if they fit, else what a quarter of the free device memory holds (the bytes
    per instance measured on a probe Simulator, :func:`warpmoth.core.resources.layout`).  A device not present here (the
    workers of a remote scheduler) is measured on the CPU (same buffers) against the host memory."""
    try:
        device = _check_device(device)
        free = resources.device_free(device)
    except DeviceError:
        device, free = "cpu", None
    per = resources.layout(spec._base, device).device
    if free is None:
        cap = 4096  # one CPU thread: larger batches only add latency between checkpoints
        return int(max(1, min(n_designs, cap, resources.host_available() // (4 * per))))
    return int(max(1, min(n_designs, 262144, free // (4 * per))))


def run_scan(
    spec: ScanSpec,
    store,
    batch: int | None = None,
    device: str | None = None,
    client=None,
    progress: bool | Callable[[int, int], None] = False,
    stop_after_batches: int | None = None,
    devices: list[str] | None = None,
    on_verify: Callable[[dict], None] | None = None,
    workers: int | None = None,
):
    """Run (or resume) a scan into ``store``; returns the xarray Dataset.  ``client``: a dask.distributed Client
    (one batch per task); default: in-process.  ``devices``: one Dask worker per entry (e.g. ["cuda:0", "cuda:1"]),
    each pinned to its device — on a LocalCluster started here unless ``client`` is given (then worker k uses
    devices[k % len]).  On a resume every design marked done is verified (checksum, coordinates) and what fails is
    recomputed; ``on_verify(report)`` receives :meth:`ScanStore.verify`'s report, before any batch runs, with
    ``to_compute``: the number of designs this call computes (whole batches: those not done or failing the check;
    0: the store was complete and intact, nothing is written) and ``batches_to_compute``.  The whole scan holds the
    store's writer lock.  ``stop_after_batches``: test hook, raise ScanInterrupted after k batches.

    ``workers``: worker processes of a local pool for a CPU scan (forked on Linux, :func:`_pool_start_method`; one
    batch per task, the results written here as they finish; the store is bitwise the in-process one).  Default
    (None): one per core when the device is the CPU and the scan is big enough to gain (:func:`default_workers`), else
    in-process; 1: always in-process.  A batch size left automatic is then split so that every worker has a batch.
    Not with ``client`` or ``devices`` (their workers are Dask's)."""
    if not isinstance(spec, ScanSpec):
        raise ScanSpecError(f"spec = {short_repr(spec)}: must be a ScanSpec (ScanSpec.from_toml / from_dict)")
    if batch is not None and (not isinstance(batch, (int, np.integer)) or isinstance(batch, bool) or batch < 1):
        raise ScanSpecError(f"batch = {short_repr(batch)}: must be an integer >= 1 (or None: the spec's)")
    device = device or spec.device
    if not isinstance(device, (str, list)) or (
        isinstance(device, list) and not all(isinstance(d, str) for d in device)
    ):
        raise ScanSpecError(f"device = {short_repr(device)}: must be a device name (cpu, cuda, cuda:N)")
    if devices is not None and (not devices or not all(isinstance(d, str) for d in devices)):
        raise ScanSpecError(f"devices = {short_repr(devices)}: must be a non-empty list of device names")
    if workers is not None and (
        not isinstance(workers, (int, np.integer)) or isinstance(workers, (bool, np.bool_)) or workers < 1
    ):
        raise ScanSpecError(f"workers = {short_repr(workers)}: must be an integer >= 1 (or None: one per core)")
    if workers is not None and workers > 1:
        if client is not None or devices:
            raise ScanSpecError(
                f"workers = {workers}: a local process pool is not combined with a Dask scheduler or --devices "
                "(their workers run the batches): leave workers unset or 1"
            )
        if not (isinstance(device, str) and device.split(":")[0] == "cpu"):
            raise ScanSpecError(
                f"workers = {workers} with device = {short_repr(device)}: the local process pool runs CPU batches "
                "(one process per core); a GPU scan is one process per device (devices / --devices)"
            )
    names, values = spec.designs()
    n = len(values)
    st = ScanStore(store)
    if client is not None or devices:
        workers = 1
    elif workers is None:
        workers = default_workers(spec, n, device)
    with st.lock():
        if batch is None:
            first = device[0] if isinstance(device, list) else (devices[0] if devices else device)
            batch = spec.batch if spec.batch != "auto" else auto_batch(spec, n, first)
            if spec.batch == "auto" and workers > 1:  # a batch for every worker
                batch = min(batch, math.ceil(n / workers))
        batch = max(1, min(int(batch), n))  # a batch beyond the designs is all of them (and one zarr chunk)
        if isinstance(device, str) and not devices and client is None:
            _check_batch_fits(spec, batch, device)  # in-process: the device must be here, the batch must fit it
        index_repaired = st.path.is_dir() and st.repair_index()
        where = ",".join(map(str, devices)) if devices else (",".join(device) if isinstance(device, list) else device)
        batch = st.create_or_open(spec, names, values, int(batch), device=where)
        rep = st.verify(spec, names, values, repair=True)
        if index_repaired:
            rep["coords_repaired"] = sorted(set(rep["coords_repaired"]) | {"design"})
        good = rep["good"]
        todo = [(a, min(a + batch, n)) for a in range(0, n, batch) if not good[a : min(a + batch, n)].all()]
        n_good = n - sum(b - a for a, b in todo)
        rep["to_compute"], rep["batches_to_compute"] = n - n_good, len(todo)
        if on_verify is not None:
            on_verify(rep)
        _compute(spec, st, names, values, todo, batch, n, n_good, device, client, devices, progress, stop_after_batches,
                 min(workers, len(todo)))  # fmt: skip
        return st.open()


def scan_summary(store, ds, report: dict, seconds: float) -> str:
    """The line that ends ``warpmoth scan``: what this call computed (``report``: :func:`run_scan`'s verify report,
    with ``to_compute``), the designs that are ok and, for a ``[trim]`` scan, how many can hover.  A store that was
    already complete says so ("nothing computed"), not "wrote"."""
    n = ds.sizes["design"]
    n_ok = int((ds["status"].values == 0).sum())
    hover = f", {int((ds['trim_status'].values == 0).sum())} can hover" if "trim_status" in ds else ""
    k = int(report["to_compute"])
    if k == 0:
        return f"{store}: all {n} designs were already done and intact ({n_ok} ok{hover}); nothing computed " + (
            f"({seconds:.1f} s)"
        )
    what = f"{n} designs" if k == n else f"{k} of {n} designs computed"
    return f"wrote {store}: {what} ({n_ok} ok{hover}) in {seconds:.1f} s"


def _check_batch_fits(spec: ScanSpec, batch: int, device: str):
    """Refuse (before the store is created) a device that is not here or a batch whose Simulator would not fit it."""
    resources.check_simulator(spec._base, batch, _check_device(device))


def _compute(
    spec, st, names, values, todo, batch, n, n_good, device, client, devices, progress, stop_after_batches, workers=1
):
    own_cluster = None
    if devices:
        devices = [str(d) for d in devices]
        if client is None and todo:
            from distributed import Client

            own_cluster = _local_cluster(devices)
            client = Client(own_cluster)
        device = devices
    bar = _bar(progress, n, n_good)
    sd = spec.to_dict()
    fp = spec.fingerprint()
    written = 0

    def finish(a, b, out):
        nonlocal written
        st.write(a, b, out, design_checksums(fp, np.arange(a, b), names, values[a:b], out, spec.stored()))
        written += 1
        if bar:
            bar(b - a)
        if stop_after_batches is not None and written >= stop_after_batches:
            raise ScanInterrupted(f"stopped after {written} batches (test hook)")

    if client is None and workers > 1:
        _compute_on_pool(spec, st, sd, values, todo, n, n_good, device, workers, bar, finish, lambda: written)
        bar = None  # closed by the pool run
    elif client is None:
        fractions = bool(bar) and hasattr(bar, "fraction")
        for a, b in todo:
            # the bar advances within a batch (per record of its run), then the batch counts exactly on finish; no
            # bar, no callback (the simulator then calls nothing back up here)
            partial = [0.0]

            def within(frac, a=a, b=b, partial=partial):
                bar.fraction((b - a) * frac - partial[0])
                partial[0] = (b - a) * frac

            try:
                out = run_designs(spec, values[a:b], device, progress=within if fractions else None)
                if fractions:
                    bar.fraction(-partial[0])
                finish(a, b, out)
            except BaseException:  # closed before the error line of a failed scan (then the last line printed)
                if bar:
                    bar(0, close=True)
                raise
    elif todo:
        from distributed import as_completed

        futs = {client.submit(run_designs, sd, values[a:b], device, pure=False): (a, b) for a, b in todo}
        try:
            for fut in as_completed(futs, loop=client.loop):  # the given client's (it need not be the default)
                a, b = futs[fut]
                finish(a, b, fut.result())
        except Exception as e:  # the scheduler or the workers lost: one line, the finished batches stay (issue 27)
            from distributed import KilledWorker
            from distributed.client import FutureCancelledError
            from distributed.comm import CommClosedError

            if not isinstance(e, (FutureCancelledError, CommClosedError, KilledWorker)):
                raise
            why = " ".join(str(e).split())
            logging.getLogger("distributed.client").setLevel(logging.CRITICAL)  # its reconnect traceback: said here
            raise ScanSpecError(
                f"scan store '{st.path}': the Dask computation was lost mid-scan ({type(e).__name__}: "
                f"{why[:200]}); {n_good + written} of {n} designs are done and kept: rerun the same command (with a "
                "running scheduler) to resume"
            ) from None
        finally:
            if bar:  # closed before the error line of a failed scan (which is then the last line printed)
                bar(0, close=True)
                bar = None
            for f in futs:
                f.cancel()
            if own_cluster is not None:
                _close_quietly(client, own_cluster)
    if bar:
        bar(0, close=True)


def _watch_parent(parent: int):
    """A pool worker's guard: exit as soon as the scanning process is gone (killed: the worker would otherwise finish
    its batch, whose result nobody reads, or wait on its task queue for ever)."""
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _pool_worker_init(parent: int):
    """Start of a pool worker process: Warp quiet (no second start-up banner), the parent watched."""
    wp.config.quiet = True
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _pool_start_method(device) -> str:
    """How the local pool's workers start: forked on a Linux CPU (a worker then begins with this process's imports and
    its loaded CPU kernels: no Python start, no module loads; Warp keeps no thread that a fork could break), else
    spawned (CUDA contexts do not survive a fork)."""
    return "fork" if sys.platform.startswith("linux") and str(device).startswith("cpu") else "spawn"


def _compute_on_pool(spec, st, sd, values, todo, n, n_good, device, workers, bar, finish, written):
    """The batches ``todo`` on a local pool of ``workers`` processes (:func:`run_designs` on each, the spec as
    its dict as for Dask); ``finish`` writes each result here, in the order they complete.  The scene path's kernels
    are loaded here first (compiled once into the cache, not once per worker).  A worker that dies (memory, a signal)
    ends the scan with one error line, the finished batches kept; an error or an interruption here stops the
    workers."""
    Simulator(spec._base, batch=1, device=device)  # warms the kernel cache for the workers (and loads the kernels)
    pool = cf.ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context(_pool_start_method(device)),
        initializer=_pool_worker_init, initargs=(os.getpid(),),
    )  # fmt: skip
    ok = False
    try:
        futs = {pool.submit(run_designs, sd, values[a:b], device): (a, b) for a, b in todo}
        for fut in cf.as_completed(futs):
            a, b = futs[fut]
            finish(a, b, fut.result())
        ok = True
    except cf.process.BrokenProcessPool as e:
        raise ScanSpecError(
            f"scan store '{st.path}': a worker process of the local pool ended mid-scan ({' '.join(str(e).split())}"
            f"); {n_good + written()} of {n} designs are done and kept: rerun the same command to resume (workers = "
            "1 / --workers 1: in this process)"
        ) from None
    finally:
        if bar:  # closed before the error line of a failed scan (which is then the last line printed)
            bar(0, close=True)
        if not ok:  # the running batches are not waited for
            for p in list(getattr(pool, "_processes", {}).values()):
                p.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


def _close_quietly(client, cluster):
    """Close our own local cluster and its client after the scan, also after an error (a full disk, Ctrl-C):
    the cancelled tasks' and the closing comms' log lines and teardown errors are not printed after the scan's own
    error line (they say nothing the error does not)."""
    quiet = [logging.getLogger(n) for n in ("distributed", "tornado", "asyncio")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:
        lg.setLevel(logging.CRITICAL)
    try:
        for closing in (client.close, cluster.close):
            try:
                closing(timeout=10)
            except Exception:  # noqa: BLE001 - teardown of a cluster that is going away anyway
                pass
    finally:
        for lg, lv in zip(quiet, levels):
            lg.setLevel(lv)


def _local_cluster(devices: list[str]):
    """One local Dask worker per device, pinned to it by worker name (:func:`worker_device`).  Every device is checked
    here first (a named DeviceError before any worker starts).  Where dask-cuda is installed and every device is a
    GPU, its LocalCUDACluster starts the workers (one per GPU, CUDA_VISIBLE_DEVICES set per worker); else a
    LocalCluster of processes."""
    for d in devices:
        _check_device(d)
    if all(d.startswith("cuda") for d in devices):
        try:
            from dask_cuda import LocalCUDACluster
        except ImportError:
            LocalCUDACluster = None
        if LocalCUDACluster is not None:  # pragma: no cover - needs GPUs and dask-cuda
            ids = ",".join(d.split(":")[1] if ":" in d else "0" for d in devices)
            # each worker sees its own GPU first (as cuda:0); the marker tells worker_device so
            return LocalCUDACluster(
                CUDA_VISIBLE_DEVICES=ids, threads_per_worker=1, dashboard_address=None, env={"WARPMOTH_DASK_CUDA": "1"}
            )
    from distributed import LocalCluster

    # the workers log nothing below CRITICAL: a cancelled task (after an error here) is not a warning line after the
    # error, nor a worker's failed heartbeat to a scheduler that is closing (an ERROR with a traceback, seen when a
    # scan's error ends the cluster); a task's own error reaches this process as its exception (one error line)
    return LocalCluster(n_workers=len(devices), threads_per_worker=1, processes=True, dashboard_address=None,
                        silence_logs=logging.CRITICAL)  # fmt: skip


def _bar(progress, total, initial):
    if not progress:
        return None
    if callable(progress):
        return lambda k, close=False: None if close else progress(k, total)
    from tqdm import tqdm

    t = tqdm(total=total, initial=initial, unit="design", desc="scan", smoothing=0.1)

    def update(k, close=False):
        if close:
            t.close()
        else:
            t.update(k)

    update.fraction = lambda k: t.update(k)  # a fractional advance within a batch (taken back when it finishes)
    return update
