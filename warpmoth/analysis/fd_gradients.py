"""Batched finite-difference gradients of the period-mean metrics, for ``warpmoth optimize`` where the adjoint
(:class:`~warpmoth.core.gradients.GradientEngine`) is not available: ``aerodynamics.model = "uvlm"`` (the vortex
lattice has no adjoint, warpmoth/core/aero_coupling.py), or on request (``gradient = "finite_difference"``).

Batch.  For B designs x_b in a box [lo, hi] of d scene keys, ONE :class:`~warpmoth.core.simulator.Simulator` of
batch B (2d + 1) runs ``run_metrics`` (the forward build, captured graphs where the model allows): instance s B + b
is design b (s = 0) or its two perturbed copies of key j (s = 2j + 1, 2j + 2), every other key at the design's value
(``warpmoth optimize`` with ``workers``: contiguous slices of it on worker processes, optimize_pool.py, the same
bits).

Step.  h_j = ``rel_step`` (hi_j - lo_j): a fixed fraction of the box width, i.e. the step ``rel_step`` in the
optimiser's unit box (optimize_spec.OptimizeSpec.from_unit); ``rel_step`` in (0, 0.1], default 1e-3.

Stencil.  The derivative at x0 of the quadratic through (x0, f0), (x1, f1), (x2, f2) (Lagrange; Fornberg 1988,
"Generation of finite difference formulas on arbitrarily spaced grids", Math. Comp. 51, eq. for m = 1, n = 2):

    f'(x0) ~ w1 f1 + w2 f2 - (w1 + w2) f0,   w1 = (x0 - x2) / ((x1 - x0)(x1 - x2)),
                                             w2 = (x0 - x1) / ((x2 - x0)(x2 - x1)),

with the points as computed (so rounding of x0 +- h enters exactly).  Inside the box x1, x2 = x0 + h, x0 - h: the
central difference (f1 - f2) / (2h), error h^2 f''' / 6 (Taylor).  Within h of a bound (x0 + h > hi: x1, x2 = x0 - h,
x0 - 2h; x0 - h < lo: x0 + h, x0 + 2h) the one-sided second-order difference +-(3 f0 - 4 f(x0 -+ h) + f(x0 -+ 2h))
/ (2h), error h^2 f''' / 3: the perturbed points never leave the box (2h <= 0.2 of its width), so they stay inside
the scene rules the bounds were checked against.  A design outside the box (trust-constr may step a little beyond a
bound) gets the one-sided stencil towards the box: its points lie between it and the box.

Errors.  Truncation O(h^2) (above); rounding ~ eps |f| / h (eps = 2.2e-16 in float64: ~1e-13 |f| / (|f'| W) at
h = 1e-3 W; in float32, eps = 1.2e-7, take rel_step ~ 1e-2).  A metric that jumps (the Dickinson fits' sampled lift,
docs/optimize.md) gives a wrong derivative where the jump falls between the stencil's points.  A diverged instance
(status != 0) makes the design's value NaN (its centre) or that key's derivative NaN (a perturbed copy).

Under uvlm the batch shares one time step (Model._check_uvlm): ``kinematics.flap.frequency`` (the only key that sets
dt = 1 / (f steps_per_period) per instance) cannot be a key, refused up front by name.
"""

from __future__ import annotations

import math
import time as _time

import numpy as np

from warpmoth.core.errors import SceneError
from warpmoth.core.gradients import MetricGradient, check_gradient_request
from warpmoth.core.scene import SCHEMA, Scene, short_repr

DEFAULT_REL_STEP = 1e-3
MAX_REL_STEP = 0.1  # 2h <= 0.2 W: the one-sided stencil x0 -+ 2h of a design in the box stays in the box
FREQUENCY_KEY = "kinematics.flap.frequency"


def check_rel_step(rel_step, name: str = "rel_step") -> float:
    """The relative step: a finite number in (0, MAX_REL_STEP] (SceneError naming it, its value and the range)."""
    ok = isinstance(rel_step, (int, float)) and not isinstance(rel_step, bool) and math.isfinite(rel_step)
    if not (ok and 0 < rel_step <= MAX_REL_STEP):
        raise SceneError(f"{name} = {short_repr(rel_step)}: must be a number in (0, {MAX_REL_STEP}] (the "
                         "finite-difference step as a fraction of each variable's box width)")  # fmt: skip
    return float(rel_step)


def check_uvlm_keys(scene: Scene, keys, name: str = "keys"):
    """Under aerodynamics.model = "uvlm" the whole batch shares one time step: the flap frequency cannot vary per
    instance, so it cannot be a finite-difference key (SceneError naming it)."""
    if scene["aerodynamics.model"] == "uvlm" and FREQUENCY_KEY in keys:
        raise SceneError(f"{name}: '{FREQUENCY_KEY}' with aerodynamics.model = 'uvlm': the vortex lattices of a "
                         "batch shed one wake row per step together, so the flap frequency (which sets the time step) "
                         "must not vary per instance; allowed: any other key, or aerodynamics.model = "
                         "'quasi_steady'")  # fmt: skip


def stencil(x, lo, hi, h):
    """The two perturbed points [B, d, 2] of every design and key (module doc) and the stencil kind [B, d]
    (0 central, -1 backward near hi, +1 forward near lo)."""
    xp, xm = x + h, x - h
    up = xp <= hi  # x + h inside the box
    down = xm >= lo
    kind = np.where(up & down, 0, np.where(up, 1, -1)).astype(np.int8)
    p1 = np.where(kind == 0, xp, np.where(kind == 1, xp, xm))
    p2 = np.where(kind == 0, xm, np.where(kind == 1, x + 2 * h, x - 2 * h))
    return np.stack([p1, p2], axis=-1), kind


def lagrange_weights(x0, x1, x2):
    """Weights (w0, w1, w2) of f'(x0) ~ w0 f0 + w1 f1 + w2 f2: the derivative at x0 of the quadratic through the three
    points (Fornberg 1988); w0 = -(w1 + w2), so a constant has derivative 0 exactly."""
    w1 = (x0 - x2) / ((x1 - x0) * (x1 - x2))
    w2 = (x0 - x1) / ((x2 - x0) * (x2 - x1))
    return -(w1 + w2), w1, w2


class InstanceRunner:
    """``run_metrics`` of a fixed number of instances in one :class:`~warpmoth.core.simulator.Simulator`: the
    B (2d + 1) batch in-process, or one worker's contiguous slice of it (warpmoth/analysis/optimize_pool.py: every
    instance's metrics depend on its own parameters only, so a slice gives the same bits).  Under uvlm
    :meth:`set_params` makes a new Simulator (~10 ms): ``Simulator.set_params`` keeps the vortex cores the lattice
    sized at its first step, from the first designs' geometry (AeroCoupling.reset does not clear
    VortexLattice._core_set), so the metrics of a design would depend on the designs evaluated before it (4e-6
    relative, measured)."""

    def __init__(self, scene: Scene, instances: int, device: str, params: dict | None):
        from warpmoth.core.simulator import Simulator

        self.scene, self.device = scene, device
        self.sim = Simulator(scene, batch=instances, device=device, params=params)

    def set_params(self, params: dict | None):
        self.sim.set_params(params)  # under uvlm the lattice restarts from rest with cores sized for the new designs

    def run_metrics(self, periods, record_every: int = 1) -> dict:
        return self.sim.run_metrics(periods=periods, record_every=record_every)


class FiniteDifferenceGradients:
    """Values and finite-difference gradients of the period-mean metrics of B designs (module doc), in the shape of
    :meth:`GradientEngine.gradients <warpmoth.core.gradients.GradientEngine.gradients>`: ``{metric:
    MetricGradient}`` with ``.value`` [B] and ``[key]`` [B].  ``runner``: what runs the B (2d + 1) instances,
    ``runner(scene, instances, device, params)`` with ``set_params`` and ``run_metrics(periods, record_every)``
    (default :class:`InstanceRunner`, in this process; ``warpmoth optimize``'s worker pool passes its own).

    >>> fd = FiniteDifferenceGradients(scene, {"kinematics.flap.amplitude_deg": (40.0, 80.0)}, batch=4)
    >>> fd.set_params({"kinematics.flap.amplitude_deg": [45.0, 50.0, 60.0, 80.0]})
    >>> g = fd.gradients(["mean_lift_N"], ["kinematics.flap.amplitude_deg"], periods=1)
    """

    def __init__(self, scene: Scene, bounds: dict, batch: int, device: str = "cpu", rel_step: float = DEFAULT_REL_STEP,
                 params: dict | None = None, runner=None):  # fmt: skip
        if not isinstance(scene, Scene):
            raise SceneError(f"scene = {short_repr(scene)}: must be a Scene (warpmoth.load_scene)")
        if not (isinstance(batch, int) and not isinstance(batch, bool) and batch >= 1):
            raise SceneError(f"batch = {short_repr(batch)}: must be an integer >= 1 (designs)")
        if not isinstance(bounds, dict) or not bounds:
            raise SceneError(f"bounds = {short_repr(bounds)}: a table {{key: (lo, hi)}} of at least one float key")
        for k, b in bounds.items():
            if k not in SCHEMA or SCHEMA[k].kind != "float":
                raise SceneError(f"bounds: {short_repr(k)}: not a float scene key (finite differences of float keys)")
            ok = isinstance(b, (list, tuple, np.ndarray)) and len(b) == 2
            if not (ok and all(math.isfinite(float(v)) for v in b) and float(b[0]) < float(b[1])):
                raise SceneError(f"bounds.'{k}' = {short_repr(b)}: must be (LO, HI), finite, LO < HI")
        check_uvlm_keys(scene, bounds, "bounds")
        self.rel_step = check_rel_step(rel_step)
        self.scene, self.batch, self.device = scene, batch, device
        self.keys = list(bounds)
        self.lo = np.array([float(bounds[k][0]) for k in self.keys])
        self.hi = np.array([float(bounds[k][1]) for k in self.keys])
        self.h = self.rel_step * (self.hi - self.lo)
        self.stride = 2 * len(self.keys) + 1
        make = InstanceRunner if runner is None else runner
        self.runner = make(scene, batch * self.stride, device, self._expand(params))

    @property
    def sim(self):
        """The Simulator of the B (2d + 1) instances (in-process runner; a pool's runner has one per worker)."""
        return self.runner.sim

    # ------------------------------------------------------------------ points
    def _design_points(self, params) -> np.ndarray:
        """X [B, d]: the designs' values of the keys (the scene's where ``params`` has none)."""
        B, X = self.batch, np.empty((self.batch, len(self.keys)))
        for j, k in enumerate(self.keys):
            v = (params or {}).get(k, self.scene[k])
            a = np.asarray(v, dtype=np.float64)
            if a.ndim == 0:
                a = np.full(B, float(a))
            if a.shape != (B,):
                raise SceneError(f"params['{k}']: shape {a.shape}: one value per design ({B},)")
            X[:, j] = a
        return X

    def _expand(self, params):
        """Per-instance values of the B (2d + 1) batch: every key of ``params`` repeated per block, the keys' values
        replaced by the stencil's points in their own blocks."""
        X = self._design_points(params)
        P, kind = stencil(X, self.lo, self.hi, self.h)
        self.X, self.points, self.kind = X, P, kind
        out = {}
        for k, v in (params or {}).items():
            if k in self.keys:
                continue
            a = np.asarray(v)
            a = np.broadcast_to(a, (self.batch,) + a.shape[1:]) if a.ndim <= 1 else a
            out[k] = np.concatenate([a] * self.stride, axis=0)
        for j, k in enumerate(self.keys):
            col = np.tile(X[:, j], self.stride)  # block s: instances s B .. s B + B - 1
            col[(2 * j + 1) * self.batch : (2 * j + 2) * self.batch] = P[:, j, 0]
            col[(2 * j + 2) * self.batch : (2 * j + 3) * self.batch] = P[:, j, 1]
            out[k] = col
        return out

    def set_params(self, params: dict | None):
        """New designs ({key: [B]}, validated by the Model) for the next :meth:`gradients`."""
        self.runner.set_params(self._expand(params))

    # ------------------------------------------------------------------ gradients
    def gradients(self, metric, params, periods, record_every: int = 1):
        """{metric: MetricGradient} (a metric name: its MetricGradient) of the current designs, from one
        ``run_metrics`` of the B (2d + 1) batch; ``params`` the keys wanted (each one of the box's)."""
        metrics, params = check_gradient_request(metric, params, periods)
        bad = [p for p in params if p not in self.keys]
        if bad:
            raise SceneError(f"params: {', '.join(bad)}: not a key of this finite-difference batch (keys: "
                             f"{', '.join(self.keys)})")  # fmt: skip
        t0 = _time.perf_counter()
        r = self.runner.run_metrics(periods, record_every)
        wall = _time.perf_counter() - t0
        B = self.batch
        ok = np.asarray(r["status"]).reshape(self.stride, B) == 0
        res = {}
        for m in metrics:
            f = np.asarray(r[m], dtype=np.float64).reshape(self.stride, B)
            f = np.where(ok, f, np.nan)
            grads = {}
            for k in params:
                j = self.keys.index(k)
                w0, w1, w2 = lagrange_weights(self.X[:, j], self.points[:, j, 0], self.points[:, j, 1])
                grads[k] = w0 * f[0] + w1 * f[2 * j + 1] + w2 * f[2 * j + 2]
            info = {"forward_s": wall, "backward_s": 0.0, "instances": B * self.stride, "rel_step": self.rel_step,
                    "step": dict(zip(self.keys, self.h.tolist())), "stencil": self.kind.copy()}  # fmt: skip
            res[m] = MetricGradient(m, f[0].copy(), np.asarray(r["status"])[:B].copy(), grads, info)
        return res[metric] if isinstance(metric, str) else res
