"""The scene schema: every scene key with its default, unit, rule (the check a value must pass) and whether it may
vary per instance (:data:`SCHEMA`, dotted keys), and the names of the time laws and elastic strains.  The harmonic
laws are offset + sum_n A_n sin(n w t - phi_n), n <= :data:`MAX_HARMONICS`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

# the time laws of a scene: two angles (deg) and the three imposed angular strains (profile x h(t))
ANGLE_LAWS = ("kinematics.flap", "kinematics.pitch")
STRAIN_LAWS = ("kinematics.torsion", "kinematics.bending_y", "kinematics.bending_z")
TIME_LAWS = ANGLE_LAWS + STRAIN_LAWS
MAX_HARMONICS = 3  # Fourier harmonics per time law (the paper's laws use the first one)


@dataclass(frozen=True)
class Spec:
    kind: str  # float | int | bool | choice | vec3 | list
    default: Any
    doc: str
    unit: str = ""
    per_instance: bool = False
    check: Callable[[Any], bool] | None = None
    rule: str = ""  # what is allowed, in words
    choices: tuple = ()
    max_len: int = 0
    auto: bool = False  # the string "auto" is also allowed (resolved per instance by the model)


@dataclass(frozen=True)
class Bounds:
    """A range rule as data: the check and the message's words come from the same numbers."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    each: bool = False  # for vectors: every component

    def __call__(self, x) -> bool:
        return all(self._ok(float(v)) for v in (x if self.each else [x]))

    def _ok(self, v: float) -> bool:
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            return False
        return True

    def text(self, what: str) -> str:
        """E.g. 'a number > 0', 'an integer in [4, 10000000]', '3 numbers > 0'."""
        f = lambda x: f"{x:g}" if isinstance(x, float) else str(x)  # noqa: E731
        if self.lo is not None and self.hi is not None:
            return f"{what} in {'(' if self.lo_open else '['}{f(self.lo)}, {f(self.hi)}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{what} {'>' if self.lo_open else '>='} {f(self.lo)}"
        if self.hi is not None:
            return f"{what} {'<' if self.hi_open else '<='} {f(self.hi)}"
        return f"any finite {what.split(' ', 1)[1]}" if " " in what else what


_pos = Bounds(lo=0.0, lo_open=True)
_nonneg = Bounds(lo=0.0)
_fraction = Bounds(0.0, 1.0)
_angle180 = Bounds(-180.0, 180.0)


def _any(_x):
    return True


def _F(default, doc, unit="", check=_any, rule=None, per_instance=True):
    if rule is None:
        rule = check.text("a number") if isinstance(check, Bounds) else "any finite number"
    return Spec("float", default, doc, unit, per_instance, check, rule)


def _V3(default, doc, unit="", check=_any, rule=None, per_instance=True):
    if rule is None:
        rule = check.text("3 numbers") if isinstance(check, Bounds) else "3 finite numbers"
    return Spec("vec3", default, doc, unit, per_instance, check, rule)


def _I(default, doc, bounds: Bounds):
    return Spec("int", default, doc, "", False, bounds, bounds.text("an integer"))


def _V6(default, doc, unit="", per_instance=True):
    return Spec("vec6", default, doc, unit, per_instance, _any, "6 finite numbers")


def _L(doc, unit="", rule=f"a list of at most {MAX_HARMONICS - 1} finite numbers"):
    return Spec("list", [], doc, unit, True, _any, rule, max_len=MAX_HARMONICS - 1)


def _C(default, choices, doc):
    return Spec("choice", default, doc, "", False, None, "one of " + ", ".join(map(repr, choices)), tuple(choices))


def _law(prefix: str, what: str, amp_default: float, unit: str, amp_key="amplitude_deg"):
    """Keys of a time law  offset + sum_n A_n sin(n w t - phi_n)  (first harmonic + higher ones)."""
    d = {}
    if amp_key == "amplitude_deg":
        d[f"{prefix}.offset_deg"] = _F(0.0, f"{what}: constant offset", "deg", _angle180)
        d[f"{prefix}.amplitude_deg"] = _F(amp_default, f"{what}: first-harmonic amplitude", "deg", _angle180)
    d[f"{prefix}.phase_deg"] = _F(0.0, f"{what}: phase lag of the first harmonic, sin(w t - phase)", "deg")
    d[f"{prefix}.higher_amplitude" + ("_deg" if amp_key == "amplitude_deg" else "")] = _L(
        f"{what}: amplitudes of harmonics 2..{MAX_HARMONICS}", unit
    )
    d[f"{prefix}.higher_phase_deg"] = _L(f"{what}: phases of harmonics 2..{MAX_HARMONICS}", "deg")
    return d


def _strain(prefix: str, what: str, profile: str, alpha1: float, alpha2: float, phase: float):
    d = {
        f"{prefix}.profile": _C(
            profile,
            ("none", "exp_saturating", "uniform"),
            f"{what}: spatial profile alpha(X); exp_saturating = alpha1 (1 - exp(-alpha2 X)) (paper sec. VII), "
            "uniform = alpha1",
        ),
        f"{prefix}.alpha1": _F(alpha1, f"{what}: profile magnitude alpha1", "rad/m"),
        f"{prefix}.alpha2": _F(alpha2, f"{what}: profile rate alpha2", "1/m", _pos),
    }
    d.update(_law(prefix, f"{what} time law h(t)", 1.0, "", amp_key="none"))
    d[f"{prefix}.phase_deg"] = _F(phase, f"{what}: phase lag phi of h(t) = sin(w t - phi)", "deg")
    return d


ELASTIC_STRAINS = ("elasticity.torsion", "elasticity.bending_y", "elasticity.bending_z")  # same order as STRAIN_LAWS


def _elastic(prefix: str, what: str, law: str, modulus: str, stiffness: float):
    """Keys of one strain component's constitutive model (passive wings, kernels/generalized_dynamics.py)."""
    return {
        f"{prefix}.model": _C(
            "imposed",
            ("imposed", "passive"),
            f"{what}: imposed = the strain follows {law} exactly (the paper's model); passive = the strain is a "
            "state K(X, t) = sum_k P_k(2X/l - 1) q_k(t) (Legendre modes) moved by inertia, air and elasticity, with "
            f"{law} as its rest strain (an imposed strain is the limit of infinite stiffness)",
        ),
        f"{prefix}.modes": _I(
            3, f"{what}: number of Legendre strain modes when passive (polynomial degree modes - 1)", Bounds(1, 6)
        ),
        f"{prefix}.stiffness": _F(
            stiffness, f"{what}: stiffness {modulus} at the root when passive", "N m^2", Bounds(lo=0.0, lo_open=True)
        ),
        f"{prefix}.stiffness_profile": _C(
            "uniform",
            ("uniform", "linear", "exponential"),
            f"{what}: spanwise law of {modulus}: uniform; linear from the root value to tip_ratio times it; "
            "exponential root * tip_ratio^(X/l) (the decline measured on Manduca wings, Combes & Daniel 2003)",
        ),
        f"{prefix}.stiffness_tip_ratio": _F(
            1.0,
            f"{what}: {modulus}(l) / {modulus}(0) of the linear and exponential profiles (1 for uniform)",
            "",
            Bounds(lo=0.0, lo_open=True),
        ),
        f"{prefix}.damping": _F(
            0.0,
            f"{what}: stiffness-proportional (Kelvin-Voigt) damping coefficient beta: internal torque "
            f"{modulus} ((K - K_rest) + beta (K - K_rest)_dot)",
            "s",
            _nonneg,
        ),
    }


SCHEMA: dict[str, Spec] = {
    "environment.gravity": _V3([0.0, 0.0, -9.81], "gravity vector in the world frame (z up)", "m/s^2"),
    "environment.air_density": _F(1.2, "air density (0 switches aerodynamics off exactly)", "kg/m^3", _nonneg),
    "environment.wind": _V3([0.0, 0.0, 0.0], "uniform wind velocity in the world frame", "m/s"),
    "aerodynamics.coefficients": _C(
        "dickinson1999",
        ("dickinson1999", "sinusoidal", "wang2004", "thin_airfoil"),
        "stationary C_L, C_D fits: dickinson1999 = 0.225 + 1.58 sin(2.13a - 7.20), 1.92 - 1.55 cos(2.04a - 9.82) "
        "(deg); sinusoidal = 1.8 sin 2a, 1.9 - 1.5 cos 2a; wang2004 = 1.2 sin 2a, 1.4 - cos 2a; "
        "thin_airfoil = potential-flow flat plate, normal force 2 pi sin a (pi sin 2a, 2 pi sin^2 a)",
    ),
    "aerodynamics.rotational_coefficient": Spec(
        "float",
        "auto",
        'C_rot of the rotational circulation rho c^2 |U| C_rot Omega_s; "auto" = pi (0.75 - '
        "center_chord_fraction), consistent with the stationary term taken at that point (thin-airfoil 3/4-chord "
        "circulation, see kernels/aerodynamics.py), or a number (e.g. a measured 1.55)",
        "",
        True,
        _any,
        '"auto" or any finite number',
        auto=True,
    ),
    "aerodynamics.center_chord_fraction": _F(
        0.25, "aerodynamic centre, chord fraction from the leading edge", "", _fraction
    ),
    "aerodynamics.stationary": Spec(
        "bool", True, "stationary (translational) lift and drag on", "", False, None, "true or false"
    ),
    "aerodynamics.rotational": Spec("bool", True, "rotational circulation on", "", False, None, "true or false"),
    "aerodynamics.added_mass": Spec("bool", True, "flat-plate added mass on", "", False, None, "true or false"),
    "aerodynamics.model": _C(
        "quasi_steady",
        ("quasi_steady", "uvlm"),
        "aerodynamic model: quasi_steady = the blade-element terms above (eq 27); uvlm = an unsteady vortex lattice "
        "on the deformed membranes of both wings (warpmoth/core/aero_coupling.py): the stationary, rotational and "
        "added-mass switches are then ignored (the lattice's potential flow holds all three)",
    ),
    "aerodynamics.uvlm.chordwise_panels": _I(
        4, "uvlm: vortex rings M along each section's chord (spanwise: numerics.nodes - 1 per wing)", Bounds(1, 64)
    ),
    "aerodynamics.uvlm.wake_periods": Spec(
        "float",
        0.25,
        "uvlm: wake length kept, in flapping periods (one row shed per time step; older rows are dropped), which "
        "bounds memory and cost per instance; in hover a prescribed wake longer than about half a stroke lies where "
        "the wings fly back through it (1 period: negative mean lift), so the default keeps the near wake",
        "",
        False,
        Bounds(lo=0.0, lo_open=True, hi=100.0),
        Bounds(lo=0.0, lo_open=True, hi=100.0).text("a number"),
    ),
    "aerodynamics.uvlm.wake": _C(
        "prescribed",
        ("prescribed", "free"),
        "uvlm: wake vertices move with the wind alone (prescribed) or with the wind plus the induced velocity (free: "
        "explicit Euler, cores growing with age; a wake that blows up is flagged, see docs/uvlm.md)",
    ),
    "aerodynamics.uvlm.loads": _C(
        "bernoulli",
        ("bernoulli", "kutta_joukowski"),
        "uvlm: panel load model: bernoulli = unsteady Bernoulli pressure normal to each panel, no leading-edge suction "
        "(K&P eq. 13.37; a sharp leading edge whose flow separates); kutta_joukowski = Kutta-Joukowski forces on the "
        "bound segments with the full local velocity plus the dGamma/dt term (Simpson et al. 2013; the potential "
        "flow's force, leading-edge suction included; ~2-3x the load cost; docs/uvlm.md)",
    ),
    "aerodynamics.uvlm.fast_math": Spec(
        "bool",
        False,
        "uvlm on CUDA: compile the lattice's kernels with fast math (approximate float32 division and square root: "
        "2.3x the Biot-Savart rate on an H200, total forces within ~1e-5 relative of the IEEE build in float32; the "
        "CPU ignores it; docs/uvlm.md)",
        "",
        False,
        None,
        "true or false",
    ),
    "aerodynamics.uvlm.core_fraction": Spec(
        "float",
        0.1,
        "uvlm: Vatistas n = 2 vortex core radius as a fraction of the smallest panel side at the first step",
        "",
        False,
        Bounds(0.0, 1.0),
        Bounds(0.0, 1.0).text("a number"),
    ),
    "aerodynamics.uvlm.wake_core_fraction": Spec(
        "float",
        0.1,
        "uvlm: initial core radius of the shed wake vortices as a fraction of the wing's mean chord (area / span), "
        "reached one step after shedding; it bounds the free wake's roll-up (docs/uvlm.md)",
        "",
        False,
        Bounds(0.0, 1.0),
        Bounds(0.0, 1.0).text("a number"),
    ),
    "aerodynamics.uvlm.core_growth": Spec(
        "float",
        1.0,
        "uvlm: Squire's eddy-viscosity coefficient delta of the wake cores' growth r_c^2 = r_c0^2 + 4 alpha delta nu t "
        "(Bhagwat & Leishman 2002; nu of air 1.5e-5 m^2/s; 0 = fixed cores)",
        "",
        False,
        Bounds(0.0, 1000.0),
        Bounds(0.0, 1000.0).text("a number"),
    ),
    "thorax.mass": _F(1.62e-3, "thorax mass", "kg", _pos),
    "thorax.semi_axes": _V3(
        [0.020, 0.005, 0.005],
        "ellipsoid semi-axes along thorax x (forward), y (left), z (up)",
        "m",
        Bounds(lo=0.0, lo_open=True, each=True),
    ),
    "thorax.mode": _C(
        "free",
        ("free", "tethered", "prescribed"),
        "free flight; tethered = thorax held fixed; prescribed = thorax moves at the constant body twist "
        "initial.twist (a screw motion); the last two report the holding wrench",
    ),
    "wing.span": _F(0.055, "leading-edge length l", "m", _pos),
    "wing.chord.shape": _C(
        "elliptic",
        ("elliptic", "uniform"),
        "chord distribution c(X): elliptic = c_max sqrt(1-(2X/l-1)^2), uniform = c_max",
    ),
    "wing.chord.max": _F(0.030, "maximum chord c_max", "m", _pos),
    "wing.mass": _F(0.09e-3, "mass of one wing (leading edge + membrane)", "kg", _pos),
    "wing.leading_edge.mass_fraction": _F(
        0.3,
        "share of the wing mass in the leading edge (rest: membrane, uniform areal density)",
        "",
        _fraction,
    ),
    "wing.leading_edge.radius": _F(0.5e-3, "leading-edge radius (section rotational inertia of the rod)", "m", _nonneg),
    "wing.root_position": _V3(
        [0.0, -0.005, 0.0], "right-wing root in the thorax frame (left wing mirrored, y -> -y)", "m"
    ),
    "wing.stroke_plane_deg": _F(
        0.0,
        "tilt of the flapping axis about thorax y (0: flapping axis = thorax z)",
        "deg",
        _angle180,
    ),
    "kinematics.flap.frequency": _F(25.0, "flapping frequency f (w = 2 pi f)", "Hz", _pos),
    **_law("kinematics.flap", "flapping angle r(t) (eq 1-4)", 60.0, "deg"),
    **_law(
        "kinematics.pitch", "root pitch (feathering) angle about the span axis, before the leading edge", 0.0, "deg"
    ),
    **_strain("kinematics.torsion", "torsion strain K_X (eq 16)", "exp_saturating", 15.5, 100.0, 90.0),
    **_strain("kinematics.bending_y", "bending strain K_Y (eq 16)", "none", 0.0, 100.0, 0.0),
    **_strain(
        "kinematics.bending_z", "bending strain K_Z, flexion in the stroke plane (eq 16)", "none", 0.0, 100.0, 0.0
    ),
    **_elastic("elasticity.torsion", "torsion K_X", "kinematics.torsion", "GJ", 1.0e-6),
    **_elastic(
        "elasticity.bending_y", "bending K_Y (about n: in the wing plane)", "kinematics.bending_y", "EI_n", 1.0e-4
    ),
    **_elastic(
        "elasticity.bending_z", "bending K_Z (about a: out of the wing plane)", "kinematics.bending_z", "EI_a", 1.0e-5
    ),
    "numerics.integrator": _C(
        "rk4",
        ("rk4", "ros2"),
        "time integrator: rk4 = classical Runge-Kutta (explicit); ros2 = Rosenbrock W-method ROS2 (Verwer et al. "
        "1999), second order, linearly implicit and L-stable in the elastic and damping forces of passive strain "
        "modes (stiff wings at large steps), explicit (Heun) for the rest",
    ),
    "numerics.nodes": _I(
        32, "cross-sections N per wing (nodes of the spatial grid, root and tip included)", Bounds(2, 4096)
    ),
    "numerics.steps_per_period": _I(200, "time steps per flapping period (RK4)", Bounds(4, 10_000_000)),
    "numerics.precision": _C("float64", ("float64", "float32"), "floating-point precision of the kernels"),
    "numerics.fast_math": Spec(
        "bool",
        False,
        "CUDA, float32: compile the sweeps of the time-integration stages (the forward sweep; passive wings: the "
        "modal sweep) with fast math (approximate float32 sin, cos, exp, division and square root; denormals flushed "
        "to zero): 1.25x the float32 forward rate on an H200 (N = 32); the observations stay IEEE; float64 and the "
        "CPU ignore it (docs/benchmarks.md)",
        "",
        False,
        None,
        "true or false",
    ),
    "initial.position": _V3([0.0, 0.0, 0.0], "initial thorax position", "m"),
    "initial.euler_deg": _V3([0.0, 0.0, 0.0], "initial thorax attitude: roll, pitch, yaw (ZYX order)", "deg"),
    "initial.twist": _V6(
        [0.0] * 6,
        "initial thorax body twist (V, Omega); used when zero_momentum is false and by the prescribed mode",
        "m/s, rad/s",
    ),
    "initial.zero_momentum": Spec(
        "bool",
        True,
        "free flight: start with the thorax twist that makes the total impulse of "
        "body + surrounding fluid zero (structural momentum + added-mass impulse of the wings, "
        "relative to the air; in vacuum, the total momentum), as for a moth released in still "
        "air; false: the thorax starts at initial.twist",
        "",
        False,
        None,
        "true or false",
    ),
}
