"""Batched design-space scans: spec, sampling, per-design metrics, resumable Zarr store, Dask backend.

A spec (TOML) names a base scene, scene overrides, the varied per-instance parameters and the sampling::

    scene = "hawkmoth"
    periods = 3
    sampling = "grid"            # grid | random | lhs
    samples = 256                # random / lhs only
    seed = 0
    batch = "auto"               # or an integer
    metrics = ["mean_lift_N", "mean_mechanical_power_W"]   # default: all
    [overrides]
    "numerics.nodes" = 16
    [parameters]
    "kinematics.torsion.phase_deg" = { min = 0.0, max = 180.0, count = 7 }
    "kinematics.torsion.alpha1" = { values = [5.0, 15.0, 25.0] }

Designs run as batches of B instances in one Simulator (one launch per step for the whole batch).  Results go to a
Zarr store (xarray Dataset over the ``design`` dimension, the parameters as coordinates), one batch region at a time,
metrics first and the ``done`` flag last, so a killed run loses at most the batches in flight and a rerun of the same
command computes exactly the designs not yet done.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .scene import SCHEMA, SceneError, coerce_value, load_scene

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

METRICS = {
    "mean_lift_N": "mean vertical aerodynamic force over the periods after the first (N)",
    "lift_to_weight": "mean lift / weight",
    "mean_horizontal_force_N": "norm of the mean horizontal aerodynamic force (N)",
    "mean_aerodynamic_power_W": "mean power given to the air (W)",
    "mean_mechanical_power_W": "mean actuation power: flapping joints + strain field + root pitch (W)",
    "lift_per_power_N_per_W": "mean lift / mean mechanical power (N/W)",
    "peak_flapping_torque_Nm": "max |tau_j| over time and wings (N m)",
    "peak_torsion_torque_Nm": "max |Lambda_s| over time, span and wings (N m)",
    "displacement_m": "thorax displacement after P periods (m)",
    "attitude_change_deg": "rotation angle between the initial and final thorax attitude (deg)",
}
STATUS_INVALID = -1  # design parameters refused by the scene rules (not simulated)
SPEC_KEYS = {"scene", "periods", "sampling", "samples", "seed", "batch", "metrics", "overrides", "parameters",
             "record_every", "device"}


class ScanInterrupted(RuntimeError):
    """Raised by the test hook ``stop_after_batches`` (simulates a killed run)."""


@dataclass
class ScanSpec:
    scene: str = "hawkmoth"
    periods: float = 3.0
    sampling: str = "grid"
    samples: int = 0
    seed: int = 0
    batch: int | str = "auto"
    metrics: list[str] = field(default_factory=lambda: list(METRICS))
    overrides: dict[str, Any] = field(default_factory=dict)
    parameters: dict[str, dict] = field(default_factory=dict)
    record_every: int = 0  # 0: about 50 records per period
    device: str = "cpu"

    @classmethod
    def from_toml(cls, path) -> "ScanSpec":
        p = Path(path)
        if not p.exists():
            raise SceneError(f"scan spec '{p}' does not exist")
        try:
            d = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as e:
            raise SceneError(f"scan spec '{p}': not valid TOML: {e}") from None
        return cls.from_dict(d)

    @classmethod
    def from_dict(cls, d: dict) -> "ScanSpec":
        unknown = set(d) - SPEC_KEYS
        if unknown:
            raise SceneError(f"scan spec: unknown key(s) {sorted(unknown)}; allowed: {sorted(SPEC_KEYS)}")
        spec = cls(**{k: v for k, v in d.items()})
        spec.validate()
        return spec

    def validate(self):
        def bad(key, rule):
            raise SceneError(f"scan spec key '{key}' = {getattr(self, key)!r}: must be {rule}")

        if not isinstance(self.scene, str):
            bad("scene", "a built-in scene name or a path")
        if not (isinstance(self.periods, (int, float)) and not isinstance(self.periods, bool) and math.isfinite(self.periods)
                and self.periods > 0):
            bad("periods", "a number > 0")
        if self.sampling not in ("grid", "random", "lhs"):
            bad("sampling", "one of 'grid', 'random', 'lhs'")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            bad("seed", "an integer")
        if self.sampling != "grid" and (not isinstance(self.samples, int) or isinstance(self.samples, bool) or self.samples < 1):
            bad("samples", "an integer >= 1 (random and lhs sampling)")
        if not (self.batch == "auto" or (isinstance(self.batch, int) and not isinstance(self.batch, bool) and self.batch >= 1)):
            bad("batch", "'auto' or an integer >= 1")
        if not isinstance(self.record_every, int) or self.record_every < 0:
            bad("record_every", "an integer >= 0 (0: about 50 records per period)")
        if not isinstance(self.metrics, list) or not self.metrics or any(m not in METRICS for m in self.metrics):
            bad("metrics", f"a non-empty list from {list(METRICS)}")
        if not isinstance(self.overrides, dict):
            bad("overrides", "a table of scene keys")
        base = load_scene(self.scene, self.overrides)  # validates the overrides with named errors
        if not isinstance(self.parameters, dict) or not self.parameters:
            bad("parameters", "a non-empty table of \"dotted.key\" = { values = [...] } or { min, max, count }")
        for key, rng in self.parameters.items():
            if key not in SCHEMA:
                coerce_value(key, None)  # unknown-key message with suggestions
            s = SCHEMA[key]
            if not s.per_instance or s.kind != "float":
                raise SceneError(f"scan parameter '{key}': not a per-instance scalar scene key; scannable keys: "
                                 + ", ".join(k for k, v in SCHEMA.items() if v.per_instance and v.kind == "float"))
            if not isinstance(rng, dict):
                raise SceneError(f"scan parameter '{key}' = {rng!r}: must be {{ values = [...] }} or {{ min, max, count }}")
            extra = set(rng) - {"values", "min", "max", "count"}
            if extra:
                raise SceneError(f"scan parameter '{key}': unknown field(s) {sorted(extra)} (allowed: values, min, max, count)")
            if "values" in rng:
                v = rng["values"]
                if set(rng) != {"values"} or not isinstance(v, list) or len(v) == 0:
                    raise SceneError(f"scan parameter '{key}' = {rng!r}: 'values' must be a non-empty list, alone")
                if self.sampling != "grid":
                    raise SceneError(f"scan parameter '{key}': 'values' lists need sampling = 'grid' (use min/max)")
            else:
                if not {"min", "max"} <= set(rng):
                    raise SceneError(f"scan parameter '{key}' = {rng!r}: give 'values' or both 'min' and 'max'")
                lo, hi = rng["min"], rng["max"]
                if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in (lo, hi)) or not lo <= hi:
                    raise SceneError(f"scan parameter '{key}' = {rng!r}: min and max must be finite with min <= max")
                if self.sampling == "grid":
                    c = rng.get("count")
                    if not isinstance(c, int) or isinstance(c, bool) or c < 1:
                        raise SceneError(f"scan parameter '{key}' = {rng!r}: grid sampling needs an integer count >= 1 "
                                         "(an empty range)")
                    if c > 1 and lo == hi:
                        raise SceneError(f"scan parameter '{key}' = {rng!r}: min == max with count > 1 is an empty range")
        self._base = base

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("scene", "periods", "sampling", "samples", "seed", "metrics", "overrides",
                                              "parameters", "record_every")}

    def fingerprint(self) -> str:
        """Hash of everything that determines the results (not the batch size, device or scheduler)."""
        d = self.to_dict()
        d["resolved_scene"] = self._base.values
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()

    def designs(self) -> tuple[list[str], np.ndarray]:
        """Parameter names and the [n_designs, n_params] values."""
        names = list(self.parameters)
        if self.sampling == "grid":
            axes = []
            for k in names:
                r = self.parameters[k]
                axes.append(np.asarray(r["values"], dtype=float) if "values" in r
                            else np.linspace(r["min"], r["max"], r["count"]))
            mesh = np.meshgrid(*axes, indexing="ij")
            return names, np.stack([m.reshape(-1) for m in mesh], axis=1)
        rng = np.random.default_rng(self.seed)
        lo = np.array([self.parameters[k]["min"] for k in names], dtype=float)
        hi = np.array([self.parameters[k]["max"] for k in names], dtype=float)
        n = self.samples
        if self.sampling == "random":
            u = rng.random((n, len(names)))
        else:  # Latin hypercube: one sample per stratum and parameter, strata permuted independently
            u = (np.stack([rng.permutation(n) for _ in names], axis=1) + rng.random((n, len(names)))) / n
        return names, lo + u * (hi - lo)


def _metrics(m: dict, spec: ScanSpec) -> dict[str, np.ndarray]:
    """The spec's metrics from Simulator.run_metrics output."""
    lift, mech = m["mean_lift_N"], m["mean_mechanical_power_W"]
    out = {
        "mean_lift_N": lift, "lift_to_weight": lift / np.where(m["weight_N"] > 0, m["weight_N"], np.nan),
        "mean_horizontal_force_N": np.linalg.norm(m["mean_horizontal_force_N"], axis=-1),
        "mean_aerodynamic_power_W": m["mean_aerodynamic_power_W"], "mean_mechanical_power_W": mech,
        "lift_per_power_N_per_W": lift / np.where(mech != 0, mech, np.nan),
        "peak_flapping_torque_Nm": m["peak_flapping_torque_Nm"], "peak_torsion_torque_Nm": m["peak_torsion_torque_Nm"],
        "displacement_m": np.linalg.norm(m["displacement_m"], axis=-1), "attitude_change_deg": m["attitude_change_deg"],
    }
    return {k: np.asarray(out[k], dtype=np.float64) for k in spec.metrics}


def worker_device(devices: list[str], dask_worker=None) -> str:
    """The device of the Dask worker running this task: devices[worker name % len(devices)] (LocalCluster names
    its workers 0, 1, ...), so each worker stays pinned to its own GPU."""
    if dask_worker is None:
        from distributed import get_worker

        dask_worker = get_worker()
    name = dask_worker.name
    k = int(name) if isinstance(name, (int, np.integer)) or str(name).isdigit() else abs(hash(name))
    return devices[k % len(devices)]


def run_designs(spec_dict: dict, values: np.ndarray, device: str | list[str] = "cpu") -> dict[str, np.ndarray]:
    """Simulate one batch of designs ([n, n_params] values) in one Simulator; returns metrics and status per design.
    Designs whose parameters break the scene rules are not simulated (status -1, metrics NaN).  ``device`` may be a
    list: the Dask worker's own entry is used (:func:`worker_device`)."""
    from .simulator import Simulator

    if isinstance(device, (list, tuple)):
        device = worker_device(list(device))
    spec = ScanSpec.from_dict(spec_dict)
    names = list(spec.parameters)
    base = spec._base
    n = len(values)
    valid = np.ones(n, dtype=bool)
    for j, k in enumerate(names):
        for i in range(n):
            try:
                coerce_value(k, float(values[i, j]))
            except SceneError:
                valid[i] = False
    params = {k: np.where(valid, values[:, j], float(base[k])) for j, k in enumerate(names)}
    steps = base["numerics.steps_per_period"]
    rec = spec.record_every or max(1, steps // 50)
    m = Simulator(base, batch=n, device=device, params=params).run_metrics(periods=spec.periods, record_every=rec)
    out = _metrics(m, spec)
    status = m["status"].astype(np.int64)
    status[~valid] = STATUS_INVALID
    bad = status != 0
    for k in out:
        out[k][bad] = np.nan
    out["status"] = status
    return out


def auto_batch(spec: ScanSpec, n_designs: int, device: str) -> int:
    """Instances per batch: all designs if they fit, else what a quarter of the free device memory holds."""
    base = spec._base
    N = base["numerics.nodes"]
    per = 8 if base["numerics.precision"] == "float64" else 4
    # sweep buffers (4 stages + observation incl. node storage) + states: a generous count of scalars per instance
    bytes_per = per * (4 * 2 * (36 * 2 + 6 * 6) + 2 * N * (36 * 2 + 9 + 3 * 6 + 3 + 3) + 40 * 13)
    try:
        import warp as wp

        wp.init()
        free = wp.get_device(device).free_memory if str(device).startswith("cuda") else None
    except Exception:  # pragma: no cover
        free = None
    if free is None:
        pages = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        cap = 4096  # one CPU thread: larger batches only add latency between checkpoints
        return int(max(1, min(n_designs, cap, pages // (4 * bytes_per))))
    return int(max(1, min(n_designs, 262144, free // (4 * bytes_per))))


class ScanStore:
    """The Zarr store of a scan (xarray Dataset over ``design``)."""

    def __init__(self, path):
        self.path = Path(path)

    def create_or_open(self, spec: ScanSpec, names: list[str], values: np.ndarray, batch: int) -> int:
        """Create the store (atomically, via a temporary folder) or check an existing one; returns its batch size."""
        import xarray as xr

        fp = spec.fingerprint()
        if self.path.exists():
            try:
                ds = xr.open_zarr(self.path, consolidated=False)
            except Exception as e:
                raise SceneError(f"scan store '{self.path}' exists but is not a readable scan store ({e}); "
                                 "remove it or choose another --out") from None
            if ds.attrs.get("warpmoth_fingerprint") != fp:
                raise SceneError(f"scan store '{self.path}' was written by a different spec (scene, parameters, sampling, "
                                 "periods, metrics or overrides differ): remove it or choose another --out")
            return int(ds.attrs["batch"])
        n = len(values)
        coords = {k: ("design", values[:, j]) for j, k in enumerate(names)}
        data = {m: ("design", np.full(n, np.nan)) for m in spec.metrics}
        data["status"] = ("design", np.zeros(n, dtype=np.int64))
        data["done"] = ("design", np.zeros(n, dtype=bool))
        ds = xr.Dataset(data, coords={"design": np.arange(n), **coords})
        ds.attrs.update({"warpmoth_fingerprint": fp, "spec": json.dumps(spec.to_dict(), default=str), "batch": batch,
                         "status_codes": "0 ok; k > 0 diverged at step k; -1 parameters refused by the scene rules",
                         **{f"metric:{m}": METRICS[m] for m in spec.metrics}})
        tmp = self.path.with_name(self.path.name + ".creating")
        shutil.rmtree(tmp, ignore_errors=True)
        enc = {v: {"chunks": (batch,)} for v in list(data) + list(coords) + ["design"]}
        ds.to_zarr(tmp, mode="w", encoding=enc, consolidated=False)
        os.replace(tmp, self.path)
        return batch

    def done(self) -> np.ndarray:
        import xarray as xr

        return xr.open_zarr(self.path, consolidated=False)["done"].values

    def write(self, start: int, stop: int, out: dict[str, np.ndarray]):
        """Write one batch: metrics and status first, the done flags last (a kill in between leaves it not done)."""
        import xarray as xr

        part = xr.Dataset({k: ("design", v) for k, v in out.items()})
        part.to_zarr(self.path, region={"design": slice(start, stop)}, consolidated=False)
        xr.Dataset({"done": ("design", np.ones(stop - start, dtype=bool))}).to_zarr(
            self.path, region={"design": slice(start, stop)}, consolidated=False)

    def open(self):
        import xarray as xr

        return xr.open_zarr(self.path, consolidated=False).load()


def run_scan(spec: ScanSpec, store, batch: int | None = None, device: str | None = None, client=None,
             progress: bool | Callable[[int, int], None] = False, stop_after_batches: int | None = None,
             devices: list[str] | None = None):
    """Run (or resume) a scan into ``store``; returns the xarray Dataset.  ``client``: a dask.distributed Client
    (one batch per task); default: in-process.  ``devices``: one Dask worker per entry (e.g. ["cuda:0", "cuda:1"]),
    each pinned to its device — on a LocalCluster started here unless ``client`` is given (then worker k uses
    devices[k % len]).  ``stop_after_batches``: test hook, raise ScanInterrupted after k batches."""
    device = device or spec.device
    own_cluster = None
    if devices:
        devices = [str(d) for d in devices]
        if client is None:
            from distributed import Client, LocalCluster

            own_cluster = LocalCluster(n_workers=len(devices), threads_per_worker=1, processes=True,
                                       dashboard_address=None)
            client = Client(own_cluster)
        device = devices
    names, values = spec.designs()
    n = len(values)
    if batch is None:
        first = device[0] if isinstance(device, list) else device
        batch = spec.batch if spec.batch != "auto" else auto_batch(spec, n, first)
    st = ScanStore(store)
    batch = st.create_or_open(spec, names, values, int(batch))
    done = st.done()
    todo = [(a, min(a + batch, n)) for a in range(0, n, batch) if not done[a:min(a + batch, n)].all()]
    bar = _bar(progress, n, int(done.sum()))
    sd = spec.to_dict()
    written = 0

    def finish(a, b, out):
        nonlocal written
        st.write(a, b, out)
        written += 1
        if bar:
            bar(b - a)
        if stop_after_batches is not None and written >= stop_after_batches:
            raise ScanInterrupted(f"stopped after {written} batches (test hook)")

    if client is None:
        for a, b in todo:
            finish(a, b, run_designs(sd, values[a:b], device))
    else:
        from distributed import as_completed

        futs = {client.submit(run_designs, sd, values[a:b], device, pure=False): (a, b) for a, b in todo}
        try:
            for fut in as_completed(futs):
                a, b = futs[fut]
                finish(a, b, fut.result())
        finally:
            for f in futs:
                f.cancel()
            if own_cluster is not None:
                client.close()
                own_cluster.close()
    if bar:
        bar(0, close=True)
    return st.open()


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

    return update


def plot_scan(store, metric: str, out, x: str | None = None, y: str | None = None):
    """Heatmap (two parameters on a grid), line (one) or scatter plot of ``metric`` over the scan's parameters (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = ScanStore(store).open()
    if metric not in ds:
        raise SceneError(f"metric '{metric}': not in the store (has: {[v for v in ds.data_vars if v not in ('done', 'status')]})")
    params = [c for c in ds.coords if c != "design"]
    x = x or params[0]
    y = y if y is not None else (params[1] if len(params) > 1 else None)
    for k in (x, y):
        if k is not None and k not in params:
            raise SceneError(f"parameter '{k}': not a parameter of the scan (has: {params})")
    spec = json.loads(ds.attrs["spec"])
    v = np.where(ds["status"].values == 0, ds[metric].values, np.nan)
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    if y is None:
        order = np.argsort(ds[x].values)
        ax.plot(ds[x].values[order], v[order], "o-")
        ax.set_ylabel(metric)
    elif spec["sampling"] == "grid" and len(params) == 2:
        xs, ys = np.unique(ds[x].values), np.unique(ds[y].values)
        Z = np.full((len(ys), len(xs)), np.nan)
        Z[np.searchsorted(ys, ds[y].values), np.searchsorted(xs, ds[x].values)] = v
        im = ax.pcolormesh(xs, ys, Z, shading="nearest", cmap="viridis")
        fig.colorbar(im, ax=ax, label=metric)
        ax.set_ylabel(y)
    else:
        sc = ax.scatter(ds[x].values, ds[y].values, c=v, cmap="viridis")
        fig.colorbar(sc, ax=ax, label=metric)
        ax.set_ylabel(y)
    ax.set_xlabel(x)
    ax.set_title(f"{metric} ({int((ds['status'].values != 0).sum())} designs not ok)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)
