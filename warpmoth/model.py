"""Batched model: per-instance parameter arrays with a leading batch dimension (MJWarp style).

:func:`pack_parameters` turns a validated :class:`~warpmoth.scene.Scene` plus optional per-instance
arrays into the ``params[NPARAM, B]`` array the kernels read (rows = parameters, see
``warpmoth.kernels.layout``).  Everything is validated here, on the host, before any kernel runs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .kernels import layout as L
from .scene import MAX_HARMONICS, SCHEMA, Scene, SceneError

_PROFILE = {"none": L.PROFILE_NONE, "exp_saturating": L.PROFILE_EXP_SATURATING, "uniform": L.PROFILE_UNIFORM}
_CHORD = {"uniform": L.CHORD_UNIFORM, "elliptic": L.CHORD_ELLIPTIC}
_MODE = {"free": L.MODE_FREE, "tethered": L.MODE_TETHERED, "prescribed": L.MODE_PRESCRIBED}
_COEF = {"dickinson1999": L.COEF_DICKINSON, "sinusoidal": L.COEF_SINUSOIDAL, "wang2004": L.COEF_WANG}
STRAINS = ("kinematics.torsion", "kinematics.bending_y", "kinematics.bending_z")


def per_instance_keys() -> list[str]:
    """Scene keys that may vary across the instances of one batch."""
    return [k for k, s in SCHEMA.items() if s.per_instance]


def _has_bool(x) -> bool:
    """Whether ``x`` (array, nested lists, scalar) holds a boolean anywhere (np.asarray would turn it into 1.0/0.0)."""
    if isinstance(x, (bool, np.bool_)):
        return True
    if isinstance(x, np.ndarray):
        return x.dtype == np.bool_ or (x.dtype == object and any(_has_bool(e) for e in x.reshape(-1)))
    if isinstance(x, (list, tuple)):
        return any(_has_bool(e) for e in x)
    return False


def _check_array(key: str, arr: np.ndarray, batch: int) -> np.ndarray:
    """Validate a per-instance array for ``key`` (every element against the schema rule)."""
    if key not in SCHEMA:
        from .scene import coerce_value

        coerce_value(key, None)  # raises the unknown-key message
    s = SCHEMA[key]
    if not s.per_instance:
        raise SceneError(f"scene key '{key}' is not per-instance (it is the same for the whole batch); "
                         f"per-instance keys: {', '.join(per_instance_keys())}")
    if _has_bool(arr):
        raise SceneError(f"per-instance values for '{key}': booleans are not numbers: must be {s.rule}")
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"per-instance values for '{key}': not an array of numbers (batch {batch}): must be "
                         f"{s.rule}") from None
    if s.kind == "float":
        want = (batch,)
    elif s.kind == "vec3":
        want = (batch, 3)
    elif s.kind == "vec6":
        want = (batch, 6)
    else:  # list
        want = (batch, a.shape[1] if a.ndim == 2 else -1)
    if a.shape != want or (s.kind == "list" and (a.ndim != 2 or a.shape[1] > s.max_len)):
        raise SceneError(f"per-instance values for '{key}': shape {a.shape}, expected {want} "
                         f"(batch {batch}{'' if s.kind != 'list' else f', at most {s.max_len} entries'})")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = int(np.argwhere(bad.reshape(batch, -1).any(axis=1))[0, 0])
        raise SceneError(f"per-instance values for '{key}': instance {idx} has {a[idx].tolist()}: must be {s.rule}")
    if s.check is not None and s.kind in ("float", "vec3"):
        rows = a if s.kind == "vec3" else a[:, None]
        uniq, inv = np.unique(rows, axis=0, return_inverse=True)
        ok = np.array([s.check(list(u) if s.kind == "vec3" else float(u[0])) for u in uniq])
        if not ok.all():
            idx = int(np.argmax(~ok[inv.reshape(-1)]))
            raise SceneError(f"per-instance values for '{key}': instance {idx} has {a[idx].tolist()}: must be {s.rule}"
                             + (f" ({s.unit})" if s.unit else ""))
    return a


def _law_rows(offset, amps, phases_deg, deg: bool) -> np.ndarray:
    """Rows (offset, a1..a3, b1..b3) of offset + sum_n A_n sin(n w t - phi_n) = offset + sum a_n cos + b_n sin."""
    k = (math.pi / 180.0) if deg else 1.0
    B = offset.shape[0]
    rows = np.zeros((L.LAW_ROWS, B))
    rows[0] = offset * k
    for n in range(amps.shape[1]):
        A = amps[:, n] * k
        ph = np.deg2rad(phases_deg[:, n])
        rows[1 + n] = -A * np.sin(ph)
        rows[1 + MAX_HARMONICS + n] = A * np.cos(ph)
    return rows


def trapezoid_weights(n: int, span: np.ndarray) -> np.ndarray:
    """[B, N] trapezoidal weights of the nodes X_i = i l/(N-1)."""
    w = np.ones(n)
    w[0] = w[-1] = 0.5
    return (span / (n - 1))[:, None] * w[None, :]


def chord_at(shape: str, cmax: np.ndarray, span: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Chord c(X) (same law as the kernel's ``chord``)."""
    if shape == "elliptic":
        u = 2.0 * x / span[:, None] - 1.0
        return cmax[:, None] * np.sqrt(np.maximum(1.0 - u * u, 0.0))
    return np.broadcast_to(cmax[:, None], x.shape).copy()


class Model:
    """Static batched model: per-instance parameter table and the global switches of a run."""

    def __init__(self, scene: Scene, batch: int = 1, params: dict[str, Any] | None = None):
        if not isinstance(batch, (int, np.integer)) or isinstance(batch, bool) or batch < 1:
            raise SceneError(f"batch = {batch!r}: must be an integer >= 1")
        self.scene = scene
        self.batch = B = int(batch)
        self.nodes = int(scene["numerics.nodes"])
        self.steps_per_period = int(scene["numerics.steps_per_period"])
        self.precision = scene["numerics.precision"]
        self.chord_shape = _CHORD[scene["wing.chord.shape"]]
        self.profile_kinds = tuple(_PROFILE[scene[f"{s}.profile"]] for s in STRAINS)
        self.mode = _MODE[scene["thorax.mode"]]
        self.coefficients = _COEF[scene["aerodynamics.coefficients"]]
        self.aero_terms = (L.AERO_STAT * scene["aerodynamics.stationary"] + L.AERO_ROT * scene["aerodynamics.rotational"]
                           + L.AERO_ADD * scene["aerodynamics.added_mass"])
        self.zero_momentum = bool(scene["initial.zero_momentum"]) and self.mode == L.MODE_FREE
        overrides = {k: _check_array(k, v, B) for k, v in (params or {}).items()}
        self.overrides = overrides

        def val(key):
            if key in overrides:
                return overrides[key]
            v = np.asarray(scene[key], dtype=np.float64)
            return np.broadcast_to(v, (B,) + v.shape).copy()

        self.value = val
        P = np.zeros((L.NPARAM, B))
        P[L.THORAX_MASS] = val("thorax.mass")
        P[L.THORAX_AX:L.THORAX_AX + 3] = val("thorax.semi_axes").T
        P[L.SPAN] = span = val("wing.span")
        P[L.CHORD_MAX] = cmax = val("wing.chord.max")
        P[L.WING_MASS] = val("wing.mass")
        P[L.LE_FRACTION] = lef = val("wing.leading_edge.mass_fraction")
        P[L.LE_RADIUS] = val("wing.leading_edge.radius")
        P[L.ROOT_X:L.ROOT_X + 3] = val("wing.root_position").T
        P[L.STROKE_PLANE] = np.deg2rad(val("wing.stroke_plane_deg"))
        f = val("kinematics.flap.frequency")
        P[L.OMEGA] = 2.0 * np.pi * f
        P[L.GRAVITY_X:L.GRAVITY_X + 3] = val("environment.gravity").T
        P[L.AIR_DENSITY] = val("environment.air_density")
        P[L.WIND_X:L.WIND_X + 3] = val("environment.wind").T
        P[L.C_ROT] = val("aerodynamics.rotational_coefficient")
        P[L.AC_FRACTION] = val("aerodynamics.center_chord_fraction")
        P[L.DT] = 1.0 / (f * self.steps_per_period)
        x = np.arange(self.nodes)[None, :] * (span / (self.nodes - 1))[:, None]
        area = (trapezoid_weights(self.nodes, span) * chord_at(scene["wing.chord.shape"], cmax, span, x)).sum(axis=1)
        if np.any((area <= 0) & (lef < 1.0)):
            raise SceneError(f"numerics.nodes = {self.nodes} with wing.chord.shape = '{scene['wing.chord.shape']}' gives a "
                             "zero discrete membrane area while the membrane has mass: use at least 3 nodes")
        P[L.MEMBRANE_AREA] = np.where(area > 0, area, 1.0)  # discrete area: the lumped wing has exactly wing.mass

        def law(base, deg):
            if deg:
                off = val(f"{base}.offset_deg")
                a1 = val(f"{base}.amplitude_deg")
                hi_a = val(f"{base}.higher_amplitude_deg")
            else:
                off = np.zeros(B)
                a1 = np.ones(B)
                hi_a = val(f"{base}.higher_amplitude")
            hi_p = val(f"{base}.higher_phase_deg")
            amps = np.concatenate([a1[:, None], hi_a.reshape(B, -1)], axis=1)
            phs = np.concatenate([val(f"{base}.phase_deg")[:, None], hi_p.reshape(B, -1)], axis=1)
            if amps.shape != phs.shape:
                raise SceneError(f"'{base}.higher_*' amplitude and phase lists differ in length")
            return _law_rows(off, amps, phs, deg)

        P[L.LAW_FLAP:L.LAW_FLAP + L.LAW_ROWS] = law("kinematics.flap", True)
        P[L.LAW_PITCH:L.LAW_PITCH + L.LAW_ROWS] = law("kinematics.pitch", True)
        for c, (base, row) in enumerate(zip(STRAINS, (L.LAW_TORSION, L.LAW_BEND_Y, L.LAW_BEND_Z))):
            P[row:row + L.LAW_ROWS] = law(base, False)
            P[L.PROFILE + 2 * c] = val(f"{base}.alpha1")
            P[L.PROFILE + 2 * c + 1] = val(f"{base}.alpha2")
        self.params = P
        self.frequency = f
        self.dt = P[L.DT].copy()

    @property
    def total_mass(self) -> np.ndarray:
        return self.params[L.THORAX_MASS] + 2.0 * self.params[L.WING_MASS]

    def node_positions(self) -> np.ndarray:
        """[B, N] abscissae X_i of the nodes."""
        span = self.params[L.SPAN]
        return np.arange(self.nodes)[None, :] * (span / (self.nodes - 1))[:, None]
