"""The scene -> device map of a batch and its derivative.

:class:`Model` turns a validated :class:`~warpmoth.core.scene.Scene` plus per-instance arrays (leading batch
dimension, MJWarp style) into one named array per field of the kernels' ``Model`` struct (kernels/data.py;
``Model.arrays``, ``Model.laws``), the run's switches (enums) and the control input's defaults:

    identity fields (:data:`IDENTITY_FIELDS`), omega = 2 pi f, dt = 1 / (f n_steps), the stroke plane in rad,
    C_rot = pi (0.75 - x_v) when "auto", the discrete membrane area A = sum_i w_i c(X_i) (trapezoid on the nodes),
    harmonic laws offset + sum_n cos_n cos(n w t) + sin_n sin(n w t) with (cos_n, sin_n) = A_n k (-sin phi_n,
    cos phi_n) (k = pi/180 for angles), and for passive wings the modal stiffness, rest load and damping by
    Gauss-Legendre quadrature.

:func:`parameter_jacobian` (``Model.parameter_jacobian``) is the derivative of this map with respect to a scene key,
the host half of the chain rule of warpmoth/core/gradients.py.  Values are validated (warpmoth/core/params.py) before
any kernel runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from warpmoth.core.errors import GradientError
from warpmoth.core.params import check_per_instance_values, per_instance_keys  # noqa: F401  (re-exported)
from warpmoth.core.scene import ELASTIC_STRAINS, MAX_HARMONICS, SCHEMA, STRAIN_LAWS, Scene, SceneError
from warpmoth.kernels.aerodynamics import rotational_coefficient_auto
from warpmoth.kernels.control import (
    N_PARAMS,
    P_FLAP_AMPLITUDE,
    P_FLAP_OFFSET,
    P_OMEGA,
    P_PITCH_OFFSET,
    P_STROKE_PLANE,
    P_TORSION_PHASE,
    P_TORSION_SCALE,
)
from warpmoth.kernels.data import AeroModel, AeroTerms, ChordShape, Coefficients, Mode, Profile, device_types
from warpmoth.kernels.strain_modes import MAX_MODES

_PROFILE = {"none": Profile.NONE, "exp_saturating": Profile.EXP_SATURATING, "uniform": Profile.UNIFORM}
_CHORD = {"uniform": ChordShape.UNIFORM, "elliptic": ChordShape.ELLIPTIC}
_MODE = {"free": Mode.FREE, "tethered": Mode.TETHERED, "prescribed": Mode.PRESCRIBED}
_COEF = {
    "dickinson1999": Coefficients.DICKINSON,
    "sinusoidal": Coefficients.SINUSOIDAL,
    "wang2004": Coefficients.WANG,
    "thin_airfoil": Coefficients.THIN_AIRFOIL,
}
_AERO_MODEL = {"quasi_steady": AeroModel.QUASI_STEADY, "uvlm": AeroModel.UVLM}
STRAINS = STRAIN_LAWS
STRAIN_FIELDS = ("torsion", "bend_y", "bend_z")  # their names in the device model
# scene key -> Model field holding the same value (vec3 keys componentwise)
IDENTITY_FIELDS = {
    "thorax.mass": "thorax_mass",
    "thorax.semi_axes": "thorax_semi_axes",
    "wing.span": "span",
    "wing.chord.max": "chord_max",
    "wing.mass": "wing_mass",
    "wing.leading_edge.mass_fraction": "leading_edge_mass_fraction",
    "wing.leading_edge.radius": "leading_edge_radius",
    "wing.root_position": "root_position",
    "environment.gravity": "gravity",
    "environment.air_density": "air_density",
    "environment.wind": "wind",
    "aerodynamics.center_chord_fraction": "center_chord_fraction",
    "aerodynamics.rotational_coefficient": "rotational_coefficient",  # unless "auto" (then from the fraction)
    **{f"{law}.{a}": f"{name}_{a}" for law, name in zip(STRAIN_LAWS, STRAIN_FIELDS) for a in ("alpha1", "alpha2")},
}
# harmonic law of the scene -> (Model.laws name, angle law: amplitudes and offset in degrees)
LAW_FIELDS = {
    "kinematics.flap": ("flap", True),
    "kinematics.pitch": ("pitch", True),
    **{law: (name, False) for law, name in zip(STRAIN_LAWS, STRAIN_FIELDS)},
}
_DEG = math.pi / 180.0


def _law_coefficients(offset, amps, phases_deg, deg: bool) -> dict[str, np.ndarray]:
    """offset + sum_n A_n sin(n w t - phi_n) = offset + sum_n cos_n cos(n w t) + sin_n sin(n w t): the ``offset`` [B],
    ``cos`` and ``sin`` [B, 3] of a harmonic law (kernels/data.py HarmonicLaw)."""
    k = (math.pi / 180.0) if deg else 1.0
    B = offset.shape[0]
    cos, sin = np.zeros((B, MAX_HARMONICS)), np.zeros((B, MAX_HARMONICS))
    for n in range(amps.shape[1]):
        A = amps[:, n] * k
        ph = np.deg2rad(phases_deg[:, n])
        cos[:, n] = -A * np.sin(ph)
        sin[:, n] = A * np.cos(ph)
    return {"offset": offset * k, "cos": cos, "sin": sin}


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
        terms = AeroTerms(0)
        for flag, key in (
            (AeroTerms.STATIONARY, "stationary"),
            (AeroTerms.ROTATIONAL, "rotational"),
            (AeroTerms.ADDED_MASS, "added_mass"),
        ):
            if scene[f"aerodynamics.{key}"]:
                terms |= flag
        self.aero_model = _AERO_MODEL[scene["aerodynamics.model"]]
        if self.aero_model == AeroModel.UVLM:
            terms = AeroTerms(0)  # the lattice's potential flow holds the stationary, rotational and added-mass loads
        self.aero_terms = terms  # passive wings under "uvlm": the flat-plate added mass (after _passive_model)
        self.zero_momentum = bool(scene["initial.zero_momentum"]) and self.mode == Mode.FREE
        if params is not None and not isinstance(params, dict):
            raise SceneError(
                f"params = {type(params).__name__}: must be a dict of per-instance scene keys -> arrays with a "
                f"leading batch dimension ({B})"
            )
        overrides = {k: check_per_instance_values(k, v, B) for k, v in (params or {}).items()}
        self.overrides = overrides

        def val(key):
            if key in overrides:
                return overrides[key]
            v = np.asarray(scene[key], dtype=np.float64)
            return np.broadcast_to(v, (B,) + v.shape).copy()

        self.value = val
        self.rotational_auto = (  # C_rot from the velocity point (kernels/aerodynamics.py)
            "aerodynamics.rotational_coefficient" not in overrides
            and scene["aerodynamics.rotational_coefficient"] == "auto"
        )
        A: dict[str, np.ndarray] = {}  # field of kernels/data.py Model -> [B] or [B, 3], float64
        for key, name in IDENTITY_FIELDS.items():
            if name != "rotational_coefficient" or not self.rotational_auto:
                A[name] = val(key)
        span, cmax, lef = A["span"], A["chord_max"], A["leading_edge_mass_fraction"]
        A["stroke_plane"] = np.deg2rad(val("wing.stroke_plane_deg"))
        f = val("kinematics.flap.frequency")
        A["omega"] = 2.0 * np.pi * f
        A["dt"] = 1.0 / (f * self.steps_per_period)
        if self.rotational_auto:
            A["rotational_coefficient"] = rotational_coefficient_auto(A["center_chord_fraction"])
        x = np.arange(self.nodes)[None, :] * (span / (self.nodes - 1))[:, None]
        area = (trapezoid_weights(self.nodes, span) * chord_at(scene["wing.chord.shape"], cmax, span, x)).sum(axis=1)
        if np.any((area <= 0) & (lef < 1.0)):
            raise SceneError(
                f"numerics.nodes = {self.nodes} with wing.chord.shape = '{scene['wing.chord.shape']}' gives a "
                "zero discrete membrane area while the membrane has mass: use at least 3 nodes"
            )
        A["membrane_area"] = np.where(area > 0, area, 1.0)  # discrete area: the lumped wing has exactly wing.mass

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
            return _law_coefficients(off, amps, phs, deg)

        self.laws = {name: law(base, deg) for base, (name, deg) in LAW_FIELDS.items()}
        self._passive_model(scene, val, A, span, lef)
        # passive wings under "uvlm": the added-mass split of warpmoth/core/aero_coupling.py: the flat-plate added mass
        # stays in the section inertia (implicit in the modal dynamics) and the coupling subtracts its counterpart
        # at t_n from the lattice's held wrench (whatever aerodynamics.added_mass says: the lattice holds the added
        # mass, the split only moves its flat-plate part into the inertia)
        self.added_mass_split = self.aero_model == AeroModel.UVLM and self.passive
        if self.added_mass_split:
            self.aero_terms = AeroTerms.ADDED_MASS
        A["section_wrench"] = np.zeros((B, 2, self.nodes if self.aero_model == AeroModel.UVLM else 1, 6))
        if self.aero_model == AeroModel.UVLM:
            self._check_uvlm(scene, A)
        self.arrays = A
        self.frequency = f
        self.dt = A["dt"].copy()

    def _check_uvlm(self, scene, A):
        """What aerodynamics.model = "uvlm" does not support, refused by name (warpmoth/core/aero_coupling.py)."""
        dt = A["dt"]
        if np.any(dt != dt[0]):
            raise SceneError(
                "aerodynamics.model = 'uvlm' needs one time step for the whole batch (the lattices shed one wake row "
                "per step together): kinematics.flap.frequency must not vary per instance"
            )

    # ------------------------------------------------------------------ passive wings
    def _passive_model(self, scene, val, A, span, lef):
        """Modal layout (m_X, m_Y, m_Z), generalized stiffness K [B, NQ, NQ], rest loads rho [B, NQ], damping
        beta [B, NQ] of passive strains (kernels/generalized_dynamics.py), by Gauss-Legendre quadrature (exact for
        the uniform and linear stiffness profiles, to round-off for the exponential one)."""
        B = self.batch
        self.modes = tuple(int(scene[f"{e}.modes"]) if scene[f"{e}.model"] == "passive" else 0 for e in ELASTIC_STRAINS)
        assert max(self.modes) <= MAX_MODES
        NQ = self.n_modes = sum(self.modes)
        self.passive = NQ > 0
        if not self.passive:
            A["modal_stiffness"] = np.zeros((B, 1, 1))
            A["modal_rest"] = np.zeros((B, 1))
            A["modal_damping"] = np.zeros((B, 1))
            self.rest_energy = A["modal_rest_energy"] = np.zeros((B, 3))
            return
        if self.nodes < max(self.modes) + 1:
            raise SceneError(
                f"numerics.nodes = {self.nodes}: passive strains with {max(self.modes)} modes need at least "
                f"{max(self.modes) + 1} nodes (a segment per mode)"
            )
        if self.modes[0] > 0:
            rle = A["leading_edge_radius"]
            bad = (rle <= 0) & (lef >= 1.0)
            if bad.any():
                i = int(np.argmax(bad))
                raise SceneError(
                    f"elasticity.torsion.model = 'passive' needs a rotary inertia about the span: instance {i} has "
                    "wing.leading_edge.radius = 0 and wing.leading_edge.mass_fraction = 1 (no membrane): give a "
                    "radius > 0 or a membrane"
                )
        for base in ELASTIC_STRAINS:
            ratio = val(f"{base}.stiffness_tip_ratio")
            if scene[f"{base}.model"] == "passive" and scene[f"{base}.stiffness_profile"] == "uniform":
                if np.any(ratio != 1.0):
                    i = int(np.argmax(ratio != 1.0))
                    raise SceneError(
                        f"per-instance values for '{base}.stiffness_tip_ratio': instance {i} has {ratio[i]} with "
                        f"'{base}.stiffness_profile' = 'uniform': a tip ratio needs the profile 'linear' or "
                        "'exponential'"
                    )
        K, rho, beta, self.rest_energy = self.modal_quadrature(scene, val, span)
        A["modal_stiffness"] = K
        A["modal_rest"] = rho
        A["modal_damping"] = beta
        A["modal_rest_energy"] = self.rest_energy

    def modal_quadrature(self, scene, val, span):
        """(K [B, NQ, NQ], rho [B, NQ], beta [B, NQ], rest energy [B, 3]) of the modal layout ``self.modes`` from the
        scene values ``val(key)`` and the span (complex values allowed: warpmoth/gradients.py differentiates this one
        definition by the complex step)."""
        B, NQ = self.batch, self.n_modes
        cplx = (
            np.iscomplexobj(span)
            or any(
                np.iscomplexobj(val(f"{b}.{k}")) for b in ELASTIC_STRAINS for k in ("stiffness", "stiffness_tip_ratio")
            )
            or any(np.iscomplexobj(val(f"{law}.{a}")) for law in STRAIN_LAWS for a in ("alpha1", "alpha2"))
        )
        dt = complex if cplx else float
        xg, wg = np.polynomial.legendre.leggauss(48)  # u in [-1, 1]
        X = 0.5 * (xg[None, :] + 1.0) * span[:, None]  # [B, G]
        dXw = 0.5 * span[:, None] * wg[None, :]
        K = np.zeros((B, NQ, NQ), dtype=dt)
        rho = np.zeros((B, NQ), dtype=dt)
        beta = np.zeros((B, NQ), dtype=np.result_type(*(val(f"{b}.damping") for b in ELASTIC_STRAINS), float))
        rest_energy = np.zeros((B, 3), dtype=dt)  # int k alpha^2 dX per component (elastic energy of the rest offset)
        off = 0
        for c, (base, law) in enumerate(zip(ELASTIC_STRAINS, STRAIN_LAWS)):
            m = self.modes[c]
            if m == 0:
                continue
            prof = scene[f"{base}.stiffness_profile"]
            ratio = val(f"{base}.stiffness_tip_ratio")
            s_ = X / span[:, None]
            shape = {
                "uniform": np.ones_like(s_),
                "linear": 1.0 - (1.0 - ratio[:, None]) * s_,
                "exponential": ratio[:, None] ** s_,
            }[prof]
            k = val(f"{base}.stiffness")[:, None] * shape  # [B, G] N m^2
            kind = scene[f"{law}.profile"]
            a1, a2 = val(f"{law}.alpha1")[:, None], val(f"{law}.alpha2")[:, None]
            alpha = {
                "none": np.zeros_like(X),
                "uniform": a1 * np.ones_like(X),
                "exp_saturating": a1 * (1.0 - np.exp(-a2 * X)),
            }[kind]
            P = np.stack([np.polynomial.legendre.Legendre.basis(j)(xg) for j in range(m)])  # [m, G]
            sl = slice(off, off + m)
            K[:, sl, sl] = np.einsum("bg,kg,lg->bkl", k * dXw, P, P)
            rho[:, sl] = np.einsum("bg,kg->bk", k * dXw * alpha, P)
            beta[:, sl] = val(f"{base}.damping")[:, None]
            rest_energy[:, c] = (k * dXw * alpha**2).sum(axis=1)
            off += m
        return K, rho, beta, rest_energy

    def law_values(self, name: str, t: np.ndarray) -> np.ndarray:
        """[B, 3] (value, d/dt, d2/dt2) of the harmonic law ``name`` (flap, pitch, torsion, bend_y, bend_z) at the
        times t [B] (kernels/forward_sweep.py harmonic_law, on the host)."""
        c = self.laws[name]
        w = self.arrays["omega"]
        v = c["offset"].copy()
        dv = np.zeros_like(v)
        ddv = np.zeros_like(v)
        for n in range(1, MAX_HARMONICS + 1):
            a, b = c["cos"][:, n - 1], c["sin"][:, n - 1]
            nw = n * w
            cs, sn = np.cos(nw * t), np.sin(nw * t)
            v = v + a * cs + b * sn
            dv = dv + nw * (b * cs - a * sn)
            ddv = ddv - nw * nw * (a * cs + b * sn)
        return np.stack([v, dv, ddv], axis=-1)

    def _rest_laws(self, t: np.ndarray) -> np.ndarray:
        """[B, 2, NQ, 2] (h, h_dot) of the rest law of each mode's component per wing (left wing mirrored for K_X,
        K_Y as in the kernels)."""
        B, NQ = self.batch, self.n_modes
        out = np.zeros((B, 2, NQ, 2))
        off = 0
        for c, name in enumerate(("torsion", "bend_y", "bend_z")):
            m = self.modes[c]
            if m == 0:
                continue
            h = self.law_values(name, t)[:, :2]
            for w, mirror in ((0, 1.0), (1, -1.0 if c < 2 else 1.0)):
                out[:, w, off : off + m, :] = (mirror * h)[:, None, :]
            off += m
        return out

    def rest_modal_state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, q_dot) [B, 2, NQ] of the rest strain at the times t [B]: the stiffness-weighted projection of
        alpha(X) h(t) on the modes, q = K^-1 rho h (the state of zero elastic force)."""
        H = self._rest_laws(t)
        K, rho = self.arrays["modal_stiffness"], self.arrays["modal_rest"]
        q = np.zeros((self.batch, 2, self.n_modes))
        qd = np.zeros_like(q)
        for w in range(2):
            q[:, w] = np.linalg.solve(K, (rho * H[:, w, :, 0])[..., None])[..., 0]
            qd[:, w] = np.linalg.solve(K, (rho * H[:, w, :, 1])[..., None])[..., 0]
        return q, qd

    def elastic_energy(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        """[B] elastic energy of both wings, 1/2 sum_c int k_c (K_c - K_rest,c)^2 dX, from the modal coordinates
        q [B, 2, NQ] at the times t [B] (zero for imposed wings)."""
        B = self.batch
        if not self.passive:
            return np.zeros(B)
        K, rho = self.arrays["modal_stiffness"], self.arrays["modal_rest"]
        H = self._rest_laws(t)[..., 0]  # [B, 2, NQ]
        e = np.zeros(B)
        comp = np.concatenate([np.full(m, c) for c, m in enumerate(self.modes)])
        first = np.array([np.argmax(comp == c) if (comp == c).any() else -1 for c in range(3)])
        for w in range(2):
            qw = q[:, w].astype(np.float64)
            e += 0.5 * np.einsum("bk,bkl,bl->b", qw, K, qw) - np.einsum("bk,bk,bk->b", H[:, w], rho, qw)
            for c in range(3):
                if self.modes[c]:
                    e += 0.5 * H[:, w, first[c]] ** 2 * self.rest_energy[:, c]
        return e

    def device(self, S, device):
        """The kernels' ``Model`` struct (kernels/data.py) of scalar type S on ``device``: every field set by name."""
        D = device_types(S)
        m = D.Model()
        m.nodes, m.chord_shape, m.coefficients, m.aero_terms, m.mode = (
            self.nodes,
            int(self.chord_shape),
            int(self.coefficients),
            int(self.aero_terms),
            int(self.mode),
        )
        m.torsion_profile, m.bend_y_profile, m.bend_z_profile = (int(k) for k in self.profile_kinds)
        m.modes_x, m.modes_y, m.modes_z = self.modes
        m.aero_model = int(self.aero_model)
        np_dtype = np.float64 if S.__name__ == "float64" else np.float32
        fields = dict(D.Model.vars)
        for name, v in self.arrays.items():
            setattr(m, name, wp.array(v.astype(np_dtype), dtype=fields[name].type.dtype, device=device))
        for name, c in self.laws.items():
            a = np.zeros(self.batch, dtype=D.HarmonicLaw.numpy_dtype())
            a["offset"], a["cos"], a["sin"] = c["offset"], c["cos"], c["sin"]
            setattr(m, name, wp.array(a, dtype=D.HarmonicLaw, device=device))
        missing = [k for k, v in fields.items() if isinstance(v.type, wp.array) and getattr(m, k) is None]
        if missing:  # pragma: no cover - a field of kernels/data.py Model without a host value
            raise AssertionError(f"device model fields not set: {missing}")
        return m

    def control_defaults(self) -> np.ndarray:
        """[B, P] the control input's parameters at the scene's values, device units (kernels/control.py P_*): the
        defaults of warpmoth/core/control.py Control and the references of its ratios and shifts."""
        base = np.zeros((self.batch, N_PARAMS))
        base[:, P_FLAP_AMPLITUDE] = np.deg2rad(self.value("kinematics.flap.amplitude_deg"))
        base[:, P_FLAP_OFFSET] = self.laws["flap"]["offset"]
        base[:, P_OMEGA] = self.arrays["omega"]
        base[:, P_STROKE_PLANE] = self.arrays["stroke_plane"]
        base[:, P_TORSION_PHASE] = np.deg2rad(self.value("kinematics.torsion.phase_deg"))
        base[:, P_TORSION_SCALE] = 1.0
        base[:, P_PITCH_OFFSET] = self.laws["pitch"]["offset"]
        return base

    def parameter_jacobian(self, key: str) -> list[list["Term"]]:
        """d(device arrays)/d(key) per component of the key's value (:func:`parameter_jacobian`)."""
        return parameter_jacobian(self, key)

    def weight_jacobian(self, key: str) -> list[np.ndarray] | None:
        """d(m |g|)/d(key) per component, None when the weight does not depend on the key."""
        g = np.linalg.norm(self.value("environment.gravity"), axis=-1)
        if key == "thorax.mass":
            return [g]
        if key == "wing.mass":
            return [2.0 * g]
        if key == "environment.gravity":
            gv = self.value("environment.gravity")
            return [self.total_mass * gv[:, i] / np.where(g > 0, g, np.inf) for i in range(3)]
        return None

    @property
    def total_mass(self) -> np.ndarray:
        return self.arrays["thorax_mass"] + 2.0 * self.arrays["wing_mass"]

    def node_positions(self) -> np.ndarray:
        """[B, N] abscissae X_i of the nodes."""
        span = self.arrays["span"]
        return np.arange(self.nodes)[None, :] * (span / (self.nodes - 1))[:, None]


# ---------------------------------------------------------------------------------------------------- the Jacobian
ELASTIC_KEYS = tuple(f"{e}.{k}" for e in ELASTIC_STRAINS for k in ("stiffness", "stiffness_tip_ratio", "damping"))
# keys the modal quadrature of passive wings (Model.modal_quadrature) depends on
MODAL_KEYS = ELASTIC_KEYS + ("wing.span",) + tuple(f"{law}.{a}" for law in STRAIN_LAWS for a in ("alpha1", "alpha2"))


def gradient_parameters() -> list[str]:
    """Scene keys with a gradient: continuous per-instance values the map depends on smoothly (not initial.*)."""
    keys = set(IDENTITY_FIELDS) | set(ELASTIC_KEYS) | {"wing.stroke_plane_deg", "kinematics.flap.frequency"}
    for base, (_, deg) in LAW_FIELDS.items():
        keys |= {f"{base}.{k}" for k in ("phase_deg", "higher_phase_deg")}
        keys |= {f"{base}.{k}" for k in (("offset_deg", "amplitude_deg", "higher_amplitude_deg") if deg
                                          else ("higher_amplitude",))}  # fmt: skip
    return [k for k in SCHEMA if k in keys]  # schema order


@dataclass
class Term:
    """One term of d(device array entry)/d(parameter component): ``kind`` = "model" (field, component or None, or
    "dense": ``d`` has the field's shape [B, ...], contracted with its whole adjoint), "law" (law name, ("offset" |
    "cos" | "sin", harmonic)), "control" (field of the ControlState, parameter column); ``d`` [B]."""

    kind: str
    name: str
    index: object
    d: np.ndarray


def _control_terms(column: int, d: np.ndarray) -> list[Term]:
    """The control input's scene values of one parameter (its base, target and start value: Control)."""
    return [Term("control", f, column, d) for f in ("base", "target", "p0")]


def _law_terms(model: Model, base: str, key: str) -> list[list[Term]]:
    """Terms of a harmonic-law key: the coefficients (cos_n, sin_n) = A_n k (-sin phi_n, cos phi_n), k = pi/180 for
    angle laws (1 for strains; :func:`_law_coefficients`), and the control input's scene values
    (:meth:`Model.control_defaults`)."""
    law, deg = LAW_FIELDS[base]
    B = model.batch
    k = _DEG if deg else 1.0
    leaf = key[len(base) + 1 :]
    if deg:
        amps = [model.value(f"{base}.amplitude_deg")] + list(
            model.value(f"{base}.higher_amplitude_deg").reshape(B, -1).T
        )
    else:
        amps = [np.ones(B)] + list(model.value(f"{base}.higher_amplitude").reshape(B, -1).T)
    phs = [model.value(f"{base}.phase_deg")] + list(model.value(f"{base}.higher_phase_deg").reshape(B, -1).T)

    def amp(n):
        s, c = np.sin(phs[n] * _DEG), np.cos(phs[n] * _DEG)
        return [Term("law", law, ("cos", n), -k * s), Term("law", law, ("sin", n), k * c)]

    def phase(n):
        s, c = np.sin(phs[n] * _DEG), np.cos(phs[n] * _DEG)
        return [
            Term("law", law, ("cos", n), -amps[n] * k * c * _DEG),
            Term("law", law, ("sin", n), -amps[n] * k * s * _DEG),
        ]

    if leaf == "offset_deg":
        ctl = {"flap": P_FLAP_OFFSET, "pitch": P_PITCH_OFFSET}[law]
        return [[Term("law", law, ("offset", 0), np.full(B, k))] + _control_terms(ctl, np.full(B, k))]
    if leaf == "amplitude_deg":
        out = amp(0)
        if law == "flap":
            out += _control_terms(P_FLAP_AMPLITUDE, np.full(B, _DEG))
        return [out]
    if leaf == "phase_deg":
        out = phase(0)
        if law == "torsion":
            out += _control_terms(P_TORSION_PHASE, np.full(B, _DEG))
        return [out]
    if leaf in ("higher_amplitude_deg", "higher_amplitude"):
        return [amp(n) for n in range(1, len(amps))]
    if leaf == "higher_phase_deg":
        return [phase(n) for n in range(1, len(phs))]
    raise GradientError(f"params: '{key}' has no gradient")  # pragma: no cover - guarded by gradient_parameters


def _modal_terms(model: Model, key: str) -> list[Term]:
    """d(modal_stiffness, modal_rest, modal_damping)/d(key) of passive wings (float keys of MODAL_KEYS): the modal
    quadrature (:meth:`Model.modal_quadrature`, the one definition) differentiated by the complex step (exact: no
    subtraction, step 1e-30)."""
    if not model.passive or key not in MODAL_KEYS:
        return []
    h = 1e-30

    def val(k):
        v = model.value(k)
        return v + 1j * h if k == key else v

    span = model.value("wing.span") + (1j * h if key == "wing.span" else 0.0)
    K, rho, beta, c = model.modal_quadrature(model.scene, val, span)
    return [
        Term("model", "modal_stiffness", "dense", np.imag(K) / h),
        Term("model", "modal_rest", "dense", np.imag(rho) / h),
        Term("model", "modal_damping", "dense", np.imag(beta) / h),
        Term("model", "modal_rest_energy", "dense", np.imag(c) / h),
    ]


def parameter_jacobian(model: Model, key: str) -> list[list[Term]]:
    """d(device arrays)/d(key): one list of :class:`Term` per component of the key's value (one for a float key, 3
    for a vec3 key, n for a list key of n entries per instance), the derivative of the map of :class:`Model` (module
    doc) and of :meth:`Model.control_defaults`."""
    B = model.batch
    one = np.ones(B)
    A = model.arrays
    if key in ELASTIC_KEYS:
        out = [[]]
    elif key in IDENTITY_FIELDS:
        name = IDENTITY_FIELDS[key]
        out = [[Term("model", name, i, one)] for i in range(3)] if SCHEMA[key].kind == "vec3" else [
            [Term("model", name, None, one)]]  # fmt: skip
        if key == "aerodynamics.center_chord_fraction" and model.rotational_auto:
            out[0].append(Term("model", "rotational_coefficient", None, np.full(B, -math.pi)))  # pi (0.75 - x)
        elif key == "wing.span":  # the node chords c(i l/(N-1)) do not depend on l: the discrete area is linear in l
            out[0].append(Term("model", "membrane_area", None, A["membrane_area"] / A["span"]))
        elif key == "wing.chord.max":
            out[0].append(Term("model", "membrane_area", None, A["membrane_area"] / A["chord_max"]))
    elif key == "wing.stroke_plane_deg":
        deg = np.full(B, _DEG)
        out = [[Term("model", "stroke_plane", None, deg)] + _control_terms(P_STROKE_PLANE, deg)]
    elif key == "kinematics.flap.frequency":
        f = model.frequency
        out = [[Term("model", "omega", None, np.full(B, 2.0 * math.pi)),
                Term("model", "dt", None, -1.0 / (f * f * model.steps_per_period))]
               + _control_terms(P_OMEGA, np.full(B, 2.0 * math.pi))]  # fmt: skip
    else:
        base = next((b for b in LAW_FIELDS if key.startswith(b + ".")), None)
        if base is None:
            raise GradientError(f"params: '{key}' has no gradient; keys with one: {', '.join(gradient_parameters())}")
        out = _law_terms(model, base, key)
    modal = _modal_terms(model, key)
    if modal:
        out[0] = out[0] + modal
    return out
