"""The optimisation spec of ``warpmoth optimize`` (its TOML format: :mod:`warpmoth.analysis.optimize`): fields,
validation, the variables' box and its unit-cube map, the feasibility of evaluated designs, and the fingerprint that
decides whether a stored run may be resumed.

The gradient (field ``gradient``): ``"adjoint"`` (reverse mode through the step loop,
:class:`~warpmoth.core.gradients.GradientEngine`: one forward and one backward pass per metric) or
``"finite_difference"`` (:class:`~warpmoth.analysis.fd_gradients.FiniteDifferenceGradients`: one forward
``run_metrics`` of starts x (2 d + 1) instances, central differences of step ``fd_step`` x the box width, one-sided
second order within a step of a bound).  Default ``"adjoint"``; under ``aerodynamics.model = "uvlm"``
``"finite_difference"`` is the default; ``"adjoint"`` (the lattice's adjoint, warpmoth/core/uvlm_gradients.py) is
allowed for imposed wings with the prescribed wake and the Bernoulli loads (other values refused by name), and
``kinematics.flap.frequency`` cannot be a variable with either (the batch shares one time step).  ``fd_step``
(default 1e-3, in (0, 0.1]) only with finite differences.
A spec whose gradient resolves to ``"adjoint"`` has the fingerprint it had before the field existed (its stored runs
resume).

``workers`` (optional, an integer >= 1): worker processes that share each batched evaluation on the CPU
(:mod:`warpmoth.analysis.optimize_pool`: the adjoint's metrics and starts, or the finite differences' instances,
split over them; the results are bitwise those of one process).  Left out: one per core the process may use
(``os.sched_getaffinity``) when the device is the CPU and the run is large enough to repay the workers' start
(optimize_pool.POOL_MIN_WORK), else 1; more than 1 is refused on a GPU.  Like ``device`` it is not part of the
fingerprint: a run resumes with any ``workers``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warpmoth.core.errors import WarpmothError
from warpmoth.core.scene import SCHEMA, load_scene


class OptimizeSpecError(WarpmothError, ValueError):
    """A bad optimisation spec."""


# the grid reference (--grid) runs levels^d designs: beyond this it is never what was meant
MAX_GRID_DESIGNS = 10**7
GRADIENTS = ("adjoint", "finite_difference")


def _number(x) -> bool:
    """A real number (not a bool, not a string)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def cma_popsize(d: int) -> int:
    """CMA-ES designs per generation of :func:`~warpmoth.analysis.optimize.cma_best` (default popsize): 4 + 3 ln d,
    at least 8."""
    return max(8, 4 + int(3 * math.log(max(d, 1))))


@dataclass
class OptimizeSpec:
    scene: str = "hawkmoth"
    periods: float = 2.0
    starts: int = 8
    seed: int = 0
    method: str = "SLSQP"
    max_iter: int = 60
    max_evaluations: int = 0  # per start (line searches included); 0: 3 x max_iter
    tol: float = 1e-7
    device: str = "cpu"
    set: dict = field(default_factory=dict)
    objective: dict = field(default_factory=dict)
    variables: dict = field(default_factory=dict)
    constraints: list = field(default_factory=list)
    gradient: str | None = None  # "adjoint" | "finite_difference"; None: adjoint, finite_difference under uvlm
    fd_step: float | None = None  # finite_difference: step / box width; None: DEFAULT_REL_STEP (1e-3)
    workers: int | None = None  # CPU worker processes per evaluation (optimize_pool); None: automatic
    base_dir: str = "."

    @classmethod
    def from_toml(cls, path) -> "OptimizeSpec":
        from warpmoth.core.scene import tomllib

        p = Path(path)
        if not p.is_file():
            raise OptimizeSpecError(f"spec {str(path)!r}: not a file")
        try:
            d = tomllib.loads(p.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            raise OptimizeSpecError(f"spec {str(path)!r}: not TOML ({e})") from None
        known = set(cls.__dataclass_fields__) - {"base_dir"}
        bad = set(d) - known
        if bad:
            raise OptimizeSpecError(f"spec: unknown field(s) {sorted(bad)}; fields: {sorted(known)}")
        spec = cls(**d, base_dir=str(p.parent))
        spec.validate()
        return spec

    def validate(self):
        """Refuse, before anything is simulated, every field that the optimisation would refuse later or use wrongly
        (the message names the field, the value and what is allowed)."""
        from warpmoth.core.gradients import GRADIENT_METRICS, gradient_parameters

        def integer(name, v, least):
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= least):
                raise OptimizeSpecError(f"{name} = {v!r}: must be an integer >= {least}")

        def positive(name, v, what):
            if not (_number(v) and math.isfinite(v) and v > 0):
                raise OptimizeSpecError(f"{name} = {v!r}: must be a finite number > 0 ({what})")

        if not isinstance(self.scene, str) or not self.scene:
            raise OptimizeSpecError(f"scene = {self.scene!r}: a built-in scene name or a .toml path")
        positive("periods", self.periods, "flapping periods per evaluation")
        if self.method not in ("SLSQP", "trust-constr"):
            raise OptimizeSpecError(f"method = {self.method!r}: one of 'SLSQP', 'trust-constr'")
        integer("starts", self.starts, 1)
        integer("seed", self.seed, 0)
        if self.seed >= 2**63:
            raise OptimizeSpecError(f"seed = {self.seed!r}: must be an integer in [0, 2**63)")
        integer("max_iter", self.max_iter, 1)
        integer("max_evaluations", self.max_evaluations, 0)
        positive("tol", self.tol, "the optimiser's tolerance")
        if not isinstance(self.device, str):
            raise OptimizeSpecError(f"device = {self.device!r}: a device name (cpu, cuda, cuda:N)")
        from warpmoth.analysis.optimize_pool import check_workers

        check_workers(self.workers, self.device)
        for name in ("set", "objective", "variables"):
            if not isinstance(getattr(self, name), dict):
                raise OptimizeSpecError(f"{name} = {getattr(self, name)!r}: must be a table")
        if not isinstance(self.constraints, list) or not all(isinstance(c, dict) for c in self.constraints):
            raise OptimizeSpecError(f"constraints = {self.constraints!r}: must be a list of [[constraints]] tables")
        bad = sorted(set(self.objective) - {"metric", "sense"})
        if bad:
            raise OptimizeSpecError(f"objective: unknown field(s) {bad}; fields: metric, sense")
        m = self.objective.get("metric")
        if not isinstance(m, str) or m not in GRADIENT_METRICS:
            raise OptimizeSpecError(f"objective.metric = {m!r}: one of {', '.join(GRADIENT_METRICS)}")
        if self.objective.get("sense", "minimize") not in ("minimize", "maximize"):
            raise OptimizeSpecError(f"objective.sense = {self.objective.get('sense')!r}: 'minimize' or 'maximize'")
        if not self.variables:
            raise OptimizeSpecError("variables: at least one KEY = [LO, HI]")
        allowed = set(gradient_parameters())
        for k, b in self.variables.items():
            if k not in allowed or SCHEMA[k].kind != "float":
                raise OptimizeSpecError(f"variables: '{k}' is not a float key with a gradient")
            if not (isinstance(b, list) and len(b) == 2 and all(_number(v) for v in b)):
                raise OptimizeSpecError(f"variables.'{k}' = {b!r}: must be [LO, HI] (two numbers) with LO < HI")
            if not all(math.isfinite(v) for v in b):
                raise OptimizeSpecError(f"variables.'{k}' = {b!r}: LO and HI must be finite numbers (no inf or nan)")
            if not b[0] < b[1]:
                raise OptimizeSpecError(f"variables.'{k}' = {b!r}: must be [LO, HI] with LO < HI")
            s = SCHEMA[k]
            for v in b:
                if s.check is not None and not s.check(float(v)):
                    raise OptimizeSpecError(f"variables.'{k}' = {b!r}: {v:g} is outside the scene rule of '{k}' "
                                            f"({s.rule}{' ' + s.unit if s.unit else ''})")  # fmt: skip
        for c in self.constraints:
            cm = c.get("metric")
            if not isinstance(cm, str) or cm not in GRADIENT_METRICS:
                raise OptimizeSpecError(f"constraints: metric = {cm!r}: one of {', '.join(GRADIENT_METRICS)}")
            bad = sorted(set(c) - {"metric", "min", "max"})
            if bad:
                raise OptimizeSpecError(f"constraints: {cm}: unknown field(s) {bad}; fields: metric, min, max")
            if "min" not in c and "max" not in c:
                raise OptimizeSpecError(f"constraints: {cm}: give min and/or max")
            for bound in ("min", "max"):
                if bound in c and not (_number(c[bound]) and math.isfinite(c[bound])):
                    raise OptimizeSpecError(f"constraints: {cm}: {bound} = {c[bound]!r}: must be a finite number")
            if "min" in c and "max" in c and not c["min"] <= c["max"]:
                raise OptimizeSpecError(f"constraints: {cm}: min = {c['min']!r} > max = {c['max']!r}: no design "
                                        "can meet it (min must be <= max)")  # fmt: skip
        try:
            scene = self.scene_obj()  # the scene and its [set] overrides (their own named errors), before any run
        except WarpmothError as e:
            raise OptimizeSpecError(f"spec: scene = {self.scene!r}: {e}") from None
        self._check_gradient(scene)

    def _check_gradient(self, scene):
        """``gradient`` and ``fd_step`` against the scene (module doc): refused by name before anything runs."""
        from warpmoth.analysis.fd_gradients import FREQUENCY_KEY, MAX_REL_STEP
        from warpmoth.core.uvlm_gradients import uvlm_adjoint_refusals

        uvlm = scene["aerodynamics.model"] == "uvlm"
        if self.gradient is not None and self.gradient not in GRADIENTS:
            raise OptimizeSpecError(f"gradient = {self.gradient!r}: one of 'adjoint', 'finite_difference' (default "
                                    "'adjoint'; under aerodynamics.model = 'uvlm' 'finite_difference')")  # fmt: skip
        method = self.gradient_method(scene)
        if uvlm and method == "adjoint":  # the lattice's adjoint (warpmoth/core/uvlm_gradients.py) covers these
            for key, value, what in uvlm_adjoint_refusals(scene):
                raise OptimizeSpecError(f"gradient = 'adjoint' with aerodynamics.model = 'uvlm' and {key} = "
                                        f"{value!r}: {what}; allowed: gradient = 'finite_difference' (the default "
                                        "under uvlm), or the lattice's adjoint: imposed wings, aerodynamics.uvlm.wake "
                                        "= 'prescribed', aerodynamics.uvlm.loads = 'bernoulli'")  # fmt: skip
        if method == "adjoint" and scene["numerics.integrator"] != "rk4":
            raise OptimizeSpecError(f"gradient = 'adjoint' with numerics.integrator = "
                                    f"{scene['numerics.integrator']!r}: only 'rk4' is differentiated; allowed: "
                                    "gradient = 'finite_difference', or numerics.integrator = 'rk4'")  # fmt: skip
        if self.fd_step is not None:
            if method != "finite_difference":
                raise OptimizeSpecError(f"fd_step = {self.fd_step!r}: only used with gradient = 'finite_difference' "
                                        f"(here gradient = {method!r}): remove it or set that gradient")  # fmt: skip
            if not (_number(self.fd_step) and math.isfinite(self.fd_step) and 0 < self.fd_step <= MAX_REL_STEP):
                raise OptimizeSpecError(f"fd_step = {self.fd_step!r}: must be a number in (0, {MAX_REL_STEP}] (the "
                                        "finite-difference step as a fraction of each variable's box "
                                        "width)")  # fmt: skip
        if uvlm and FREQUENCY_KEY in self.variables:  # either gradient: the lattices step together
            raise OptimizeSpecError(f"variables: '{FREQUENCY_KEY}' with aerodynamics.model = 'uvlm': the batch "
                                    "shares one time step (its lattices shed one wake row per step together), so the "
                                    "flap frequency cannot vary per instance; allowed: the other keys, or "
                                    "aerodynamics.model = 'quasi_steady'")  # fmt: skip

    def gradient_method(self, scene=None) -> str:
        """The gradient this spec uses: its ``gradient``, or by default 'finite_difference' under
        aerodynamics.model = 'uvlm' and 'adjoint' otherwise."""
        if self.gradient is not None:
            return self.gradient
        scene = scene if scene is not None else self.scene_obj()
        return "finite_difference" if scene["aerodynamics.model"] == "uvlm" else "adjoint"

    def fd_rel_step(self) -> float:
        """The finite-difference step as a fraction of the box width (``fd_step``, default 1e-3)."""
        from warpmoth.analysis.fd_gradients import DEFAULT_REL_STEP

        return DEFAULT_REL_STEP if self.fd_step is None else float(self.fd_step)

    def check_grid(self, levels, name: str = "--grid"):
        """A grid reference of ``levels`` per variable: 0 (none) or an integer >= 2 (one level is the lower bound
        alone); refused before the optimisation runs."""
        if not (isinstance(levels, int) and not isinstance(levels, bool) and (levels == 0 or levels >= 2)):
            raise OptimizeSpecError(f"{name} = {levels!r}: must be 0 (no grid) or an integer >= 2 (levels per "
                                    "variable)")  # fmt: skip
        n = levels ** len(self.variables)
        if n > MAX_GRID_DESIGNS:
            raise OptimizeSpecError(f"{name} = {levels}: {levels}^{len(self.variables)} = {n} designs, more than "
                                    f"{MAX_GRID_DESIGNS}: use fewer levels")  # fmt: skip

    def check_cma(self, sims, name: str = "--cma"):
        """The CMA-ES baseline's budget: 0 (none) or at least one generation (:func:`cma_popsize` designs); the
        optional package cma must be installed.  Refused before the optimisation runs."""
        lam = cma_popsize(len(self.variables))
        if not (isinstance(sims, int) and not isinstance(sims, bool) and (sims == 0 or sims >= lam)):
            raise OptimizeSpecError(f"{name} = {sims!r}: must be 0 (no CMA-ES baseline) or an integer >= {lam} "
                                    f"(one generation of {lam} designs)")  # fmt: skip
        if sims:
            try:
                import cma  # noqa: F401
            except ImportError:
                raise OptimizeSpecError(f"{name}: the CMA-ES baseline needs the package cma (pip install "
                                        "warpmoth[optimize])") from None  # fmt: skip

    @property
    def sign(self) -> float:
        """+1 to minimise, -1 to maximise: every optimiser here minimises sign x objective."""
        return -1.0 if self.objective.get("sense", "minimize") == "maximize" else 1.0

    def box(self) -> tuple[list[str], np.ndarray, np.ndarray]:
        """The variables and their lower and upper bounds."""
        keys = list(self.variables)
        lo = np.array([self.variables[k][0] for k in keys], dtype=np.float64)
        hi = np.array([self.variables[k][1] for k in keys], dtype=np.float64)
        return keys, lo, hi

    def from_unit(self, U) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Points U [B, d] of the unit cube -> (per-instance scene values {key: [B]}, the points X [B, d])."""
        keys, lo, hi = self.box()
        X = lo + np.asarray(U) * (hi - lo)
        return {k: X[:, j].copy() for j, k in enumerate(keys)}, X

    def scene_point_unit(self, scene) -> np.ndarray:
        """The scene's own values of the variables in the unit cube (clipped to the bounds)."""
        keys, lo, hi = self.box()
        return np.clip((np.array([float(scene[k]) for k in keys]) - lo) / (hi - lo), 0.0, 1.0)

    def scene_obj(self):
        s = self.scene
        if s.endswith(".toml") and not Path(s).is_absolute():
            s = str(Path(self.base_dir) / s)
        return load_scene(s, dict(self.set))


def spec_fingerprint(spec: OptimizeSpec) -> dict:
    """What makes two optimisations the same for a resume: every spec field but the device, the workers and the spec's
    folder; the gradient as resolved (:meth:`OptimizeSpec.gradient_method`), and with its step only for finite
    differences, so an adjoint spec's fingerprint is the one it had before the ``gradient`` field (its stored runs
    resume)."""
    from dataclasses import asdict

    d = asdict(spec)
    for k in ("base_dir", "device", "workers", "gradient", "fd_step"):
        d.pop(k, None)
    if spec.gradient_method() == "finite_difference":
        d["gradient"] = "finite_difference"
        d["fd_step"] = spec.fd_rel_step()
    return d


def feasible(spec, values) -> np.ndarray:
    """Per design: every constraint holds (to 1e-6 relative) and the objective is finite."""
    ok = np.ones_like(np.asarray(values[spec.objective["metric"]]), dtype=bool)
    for c in spec.constraints:
        v = np.asarray(values[c["metric"]])
        tol = 1e-6 * max(1.0, abs(float(c.get("min", c.get("max", 1.0)))))
        if "min" in c:
            ok &= v >= float(c["min"]) - tol
        if "max" in c:
            ok &= v <= float(c["max"]) + tol
    return ok & np.isfinite(np.asarray(values[spec.objective["metric"]]))
