"""Batched unsteady vortex-lattice method (UVLM), host side; the model and its equations are in
:mod:`warpmoth.kernels.uvlm` (Katz & Plotkin, *Low-Speed Aerodynamics*, ch. 12-13).

Model decisions (issue 22), in short:
- vortex rings with the leading segment on each panel's quarter chord, collocation at 3/4 chord (K&P 12.3);
- Kutta condition: the trailing-edge ring's circulation is shed into the first wake ring every step (K&P 13.12);
- core: Vatistas n = 2, radius r_c = ``core_fraction`` (default 0.1) x the instance's smallest panel side (the
  smallest of the panels' mean chord lengths and span widths) at its first step, then fixed (or given per instance
  with ``core_radius``).  At 0.1 every collocation point lies at least 5 r_c from every bound segment, where the
  core changes the induced velocity by less than 0.1 %;
- wake cores: by default the bound core; with ``core_growth`` (Squire's delta) and ``wake_core_fraction`` / a wake
  core radius, each wake segment's core grows with its age (kernels/uvlm.py aged_core; Bhagwat & Leishman 2002);
- free-wake divergence: an induced speed at a wake vertex above ``divergence_factor`` x the instance's largest
  surface speed relative to the air flags it FLAG_DIVERGED (:meth:`VortexLattice.diverged`);
- wake: prescribed (vertices move with the wind) or free (wind + induced velocity, explicit Euler); at most
  ``wake_rows`` rows are kept (``wake_rows_for(wake_periods, steps_per_period)``), the oldest row is dropped;
- loads (``loads``): "bernoulli" (default), unsteady Bernoulli per panel with the dGamma/dt term (K&P eq. 13.37;
  dGamma/dt by BDF2, or K&P's backward Euler with ``time_derivative="euler"``), normal to the panel, no leading-edge
  suction (the sharp-edged wing whose flow separates at the leading edge); or "kutta_joukowski", Kutta-Joukowski
  forces on the bound segments with the full local velocity plus rho dGamma/dt A n (Simpson et al. 2013, the
  potential flow's force with its leading-edge suction: it obeys the impulse theorem); summed per section strip,
  per section (half of each adjacent strip) with the moment about a given point per section, and per instance;
- solve: dense Gaussian elimination with partial pivoting, one thread per instance, refactored every step.

Memory per instance: :func:`lattice_memory_bytes` (the s K^2 matrix dominates; s = 4 or 8 bytes per scalar).

Usage::

    lat = VortexLattice(batch=B, sections=N, chordwise=M, wings=2, wake_rows=L)
    s0, s1 = lat.new_state(), lat.new_state()
    for n in range(steps):
        loads = lat.step(s0, s1, X[n], Xdot[n], wind=w, rho=1.2, dt=dt, moment_points=P)
        s0, s1 = s1, s0          # step never writes its input state

Frames: every position, velocity, force and moment is in one inertial frame; the undisturbed air moves with ``wind``
(per instance, uniform).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from warpmoth.core.errors import DeviceError, SceneError
from warpmoth.kernels.uvlm import FLAG_DIVERGED, FLAG_SINGULAR, uvlm

LAMB_OSEEN_ALPHA = 1.25643  # Lamb-Oseen: r_c = sqrt(4 alpha nu t) is where the swirl speed peaks
AIR_KINEMATIC_VISCOSITY = 1.5e-5  # m^2/s, air at about 20 C
_DTYPES = {"float64": (wp.float64, np.float64), "float32": (wp.float32, np.float32)}
# panel load models (kernels/uvlm.py): "bernoulli" = panel_loads (K&P eq. 13.37, the normal force, no leading-edge
# suction); "kutta_joukowski" = panel_loads_kutta_joukowski (segment forces with the full local velocity: suction)
LOAD_MODELS = ("bernoulli", "kutta_joukowski")


def wake_rows_for(wake_periods: float, steps_per_period: int) -> int:
    """Wake rows that hold ``wake_periods`` periods of a motion sampled ``steps_per_period`` times a period (one
    row is shed per step)."""
    if not (isinstance(steps_per_period, (int, np.integer)) and steps_per_period >= 1):
        raise SceneError(f"steps_per_period = {steps_per_period!r}: must be an integer >= 1")
    if not (np.isfinite(wake_periods) and wake_periods > 0):
        raise SceneError(f"wake_periods = {wake_periods!r}: must be a finite number > 0")
    return max(1, int(math.ceil(wake_periods * steps_per_period - 1e-9)))


def lattice_memory_bytes(batch: int, sections: int, chordwise: int, wings: int, wake_rows: int, scalar: int) -> int:
    """Device bytes of a VortexLattice and two of its states, before allocating (``scalar`` = 8 or 4 bytes): per
    instance s [K^2 + 9 P + 33 K + 9 W N + 3 W (N - 1) + 18 + 2 (2 K + K_w + 3 P_w)] + 8 (two ints), K = W (N-1) M,
    P = W N (M+1), K_w = W (N-1) L, P_w = W N (L+1): the arrays VortexLattice.__init__ and new_state allocate, one term
    each (tests/kernels/test_uvlm.py checks it against the allocations)."""
    B, N, M, W, L, s = int(batch), int(sections), int(chordwise), int(wings), int(wake_rows), int(scalar)
    K, P, Kw, Pw = W * (N - 1) * M, W * N * (M + 1), W * (N - 1) * L, W * N * (L + 1)
    per = s * (K * K + 9 * P + 33 * K + 9 * W * N + 3 * W * (N - 1) + 18 + 2 * (2 * K + Kw + 3 * Pw)) + 8
    return B * per


def dgamma_dt_weights(dt: float, dt_prev: float, scheme: str = "bdf2") -> tuple[float, float, float]:
    """(c0, c1, c2) with dGamma/dt(t_n) ~ c0 Gamma_n + c1 Gamma_n-1 + c2 Gamma_n-2, steps dt = t_n - t_n-1 and
    dt_prev = t_n-1 - t_n-2 (0: no earlier step, Euler).  Euler: (1, -1, 0) / dt (K&P 13.12).  BDF2 with variable
    step (r = dt / dt_prev): ((1 + 2r)/(1 + r), -(1 + r), r^2/(1 + r)) / dt, exact for quadratics."""
    if scheme == "euler" or dt_prev <= 0.0:
        return 1.0 / dt, -1.0 / dt, 0.0
    r = dt / dt_prev
    return (1.0 + 2.0 * r) / ((1.0 + r) * dt), -(1.0 + r) / dt, r * r / ((1.0 + r) * dt)


def _device(device: str) -> str:
    wp.init()
    names = [d.alias for d in wp.get_devices()]
    if device == "cuda" and any(n.startswith("cuda") for n in names):
        return device
    if device not in names:
        raise DeviceError(f"device = {device!r}: must be one of {', '.join(names)}")
    return device


@dataclass
class UVLMState:
    """What carries over between steps: the bound circulation of the last step (for dGamma/dt), the wake vertices
    (rows 1..L; row 0 is the trailing edge, re-read every step) and wake ring strengths, and the number of wake
    rows in use (the same for every instance: all instances step together)."""

    gamma: wp.array  # (B, K) bound ring circulations of the last step
    gamma_prev: wp.array  # (B, K) those of the step before (BDF2 dGamma/dt)
    wake_points: wp.array  # (B, W N (L+1)) vec3, index (w N + i)(L+1) + r
    wake_gamma: wp.array  # (B, W (N-1) L), index (w (N-1) + i) L + r
    n_wake: int = 0
    steps: int = 0
    dt: float = 0.0  # the last step's dt (variable-step BDF2)


@dataclass
class UVLMLoads:
    """Loads of one step (device arrays, views owned by the lattice: copy what you keep)."""

    panel_force: wp.array  # (B, K) vec3
    panel_dp: wp.array  # (B, K) pressure jump p(-n) - p(+n)
    panel_point: wp.array  # (B, K) vec3 where each panel force acts (1/4 chord, mid-span)
    panel_couple: wp.array  # (B, K) vec3 couple with it ("kutta_joukowski": its segments' moments; else zero)
    section_force: wp.array  # (B, W N) vec3: half of each adjacent strip
    section_moment: wp.array  # (B, W N) vec3 about moment_points[b, s]
    strip_force: wp.array  # (B, W (N-1)) vec3
    total_force: wp.array  # (B,) vec3
    total_moment: wp.array  # (B,) vec3 about the origin given to step
    gamma: wp.array  # (B, K) bound circulations of this step
    flags: wp.array  # (B,) int, FLAG_SINGULAR bit: singular/non-finite solve (gamma zeroed)


class VortexLattice:
    """B independent (batched) vortex lattices of W wings x (N - 1) spanwise x M chordwise rings each.

    Geometry comes per step as vertex positions and velocities of shape (B, W, N, M + 1, 3) (numpy, or Warp arrays
    of vec3 with shape (B, W N (M + 1))): for a moth wing, section i's leading-edge point plus j/M of its chord
    vector.  Both wings of an instance are one lattice (each sees the other)."""

    def __init__(
        self,
        batch: int,
        sections: int,
        chordwise: int,
        wings: int = 1,
        wake_rows: int = 64,
        free_wake: bool = False,
        core_fraction: float = 0.1,
        core_radius=None,
        core_growth: float = 0.0,
        wake_core_fraction: float = 0.0,
        wake_core_ramp_time: float = 0.0,
        kinematic_viscosity: float = AIR_KINEMATIC_VISCOSITY,
        divergence_factor: float = 50.0,
        time_derivative: str = "bdf2",
        loads: str = "bernoulli",
        solver: str = "auto",
        matrix_layout: str = "auto",
        precision: str = "float64",
        device: str = "cpu",
        fast_math: bool = False,
    ):
        for key, val, lo in (("batch", batch, 1), ("sections", sections, 2), ("chordwise", chordwise, 1),
                             ("wings", wings, 1), ("wake_rows", wake_rows, 1)):
            if not (isinstance(val, (int, np.integer)) and not isinstance(val, bool) and val >= lo):
                raise SceneError(f"{key} = {val!r}: must be an integer >= {lo}")
        if time_derivative not in ("bdf2", "euler"):
            raise SceneError(f"time_derivative = {time_derivative!r}: must be 'bdf2' or 'euler'")
        self.time_derivative = time_derivative
        if loads not in LOAD_MODELS:
            raise SceneError(f"loads = {loads!r}: must be one of {', '.join(repr(m) for m in LOAD_MODELS)}")
        self.loads = loads
        if solver not in ("auto", "instance", "columns"):
            raise SceneError(f"solver = {solver!r}: must be 'auto', 'instance' or 'columns'")
        if matrix_layout not in ("auto", "instance", "interleaved"):
            raise SceneError(f"matrix_layout = {matrix_layout!r}: must be 'auto', 'instance' or 'interleaved'")
        if precision not in _DTYPES:
            raise SceneError(f"precision = {precision!r}: must be one of {', '.join(_DTYPES)}")
        if not (isinstance(core_fraction, (int, float)) and np.isfinite(core_fraction) and core_fraction >= 0):
            raise SceneError(f"core_fraction = {core_fraction!r}: must be a finite number >= 0")
        for key, val in (("core_growth", core_growth), ("wake_core_fraction", wake_core_fraction),
                         ("wake_core_ramp_time", wake_core_ramp_time),
                         ("kinematic_viscosity", kinematic_viscosity),
                         ("divergence_factor", divergence_factor)):
            if not (isinstance(val, (int, float)) and not isinstance(val, bool) and np.isfinite(val) and val >= 0):
                raise SceneError(f"{key} = {val!r}: must be a finite number >= 0")
        if divergence_factor <= 0:
            raise SceneError(f"divergence_factor = {divergence_factor!r}: must be > 0")
        # wake core growth (kernels/uvlm.py aged_core): r_c^2 = r_c0^2 + 4 alpha delta nu t, delta = core_growth
        self.core_growth = float(core_growth)
        self.wake_core_fraction = float(wake_core_fraction)
        self.wake_core_ramp_time = float(wake_core_ramp_time)
        self.kinematic_viscosity = float(kinematic_viscosity)
        self.divergence_factor = float(divergence_factor)
        self.B, self.N, self.M, self.W, self.L = int(batch), int(sections), int(chordwise), int(wings), int(wake_rows)
        self.free_wake = bool(free_wake)
        self.core_fraction = float(core_fraction)
        self.precision = precision
        self.S, self.np_dtype = _DTYPES[precision]
        self.device = _device(device)
        self.fast_math = bool(fast_math)  # CUDA float32: a fast-math build of the kernels (kernels/uvlm.py)
        self.k = uvlm(self.S, self.fast_math)
        vec3 = self.k.vec3
        B, N, M, W, L = self.B, self.N, self.M, self.W, self.L
        self.K = W * (N - 1) * M
        self.P = W * N * (M + 1)
        self.Kw = W * (N - 1) * L
        self.Pw = W * N * (L + 1)
        K, P, dev = self.K, self.P, self.device

        def z(shape, dtype=self.S):
            return wp.zeros(shape, dtype=dtype, device=dev)

        self._X = z((B, P), vec3)
        self._Xdot = z((B, P), vec3)
        self._ring = z((B, P), vec3)
        self._colloc = z((B, K), vec3)
        self._normal = z((B, K), vec3)
        self._area = z((B, K))
        self._tau_c = z((B, K), vec3)
        self._tau_s = z((B, K), vec3)
        self._dc = z((B, K))
        self._ds = z((B, K))
        self._vkin = z((B, K), vec3)
        self._vwake = z((B, K), vec3)
        self._apply = z((B, K), vec3)
        if B * K * K >= 2**31:
            raise SceneError(f"batch x unknowns^2 = {B} x {K}^2 = {B * K * K}: must be < 2^31 (the matrices' flat "
                             "index is a 32-bit int): split the batch")
        # matrix layout (kernels/uvlm.py mat_index): auto = instance-major on the CPU, interleaved on CUDA
        self._inter = {"instance": 0, "interleaved": 1}.get(matrix_layout, int(wp.get_device(dev).is_cuda))
        # the dense solve (kernels/uvlm.py): "instance" = solve_dense, one thread per instance (the CPU: Warp's CPU
        # kernels run on one thread anyway); "columns" = lu_pivot / lu_eliminate / lu_back_substitute, one launch per
        # pivot column with threads over (row, instance), graph-captured on CUDA (a per-instance thread leaves a GPU
        # nearly idle: B = 1024 threads, 1.9 s a step at K = 248 on an H100, bench/RESULTS.md session 6)
        self.solver = solver if solver != "auto" else ("columns" if wp.get_device(dev).is_cuda else "instance")
        self._solve_graph = None
        self._solve_runs = 0
        self._A = z(B * K * K)
        self._rhs = z((B, K))
        self._x = z((B, K))  # the column solve's solution before lu_finish
        self._bad = wp.zeros(B, dtype=int, device=dev)
        self._dp = z((B, K))
        self._force = z((B, K), vec3)
        self._couple = z((B, K), vec3)  # stays zero under "bernoulli" (each panel force acts at its point)
        self._sec_f = z((B, W * N), vec3)
        self._sec_m = z((B, W * N), vec3)
        self._strip_f = z((B, W * (N - 1)), vec3)
        self._tot_f = z(B, vec3)
        self._tot_m = z(B, vec3)
        self._wind = z(B, vec3)
        self._rho = z(B)
        self._mpts = z((B, W * N), vec3)
        self._origin = z(B, vec3)
        self._core = z(B)
        self._growth_dt = z(B)
        self._wake_core = z(B)
        self._wake_ramp = z(B)
        self._speed_bound = z(B)
        self.flags = wp.zeros(B, dtype=int, device=dev)
        self._core_set = False
        self._wake_core_set = False
        if core_radius is not None:
            self.set_core_radius(core_radius)

    # ------------------------------------------------------------------ set-up
    def memory_bytes(self) -> int:
        """Device bytes of this lattice plus two states (:func:`lattice_memory_bytes`; the dominant term is the B K^2
        matrix)."""
        return lattice_memory_bytes(self.B, self.N, self.M, self.W, self.L, np.dtype(self.np_dtype).itemsize)

    def new_state(self) -> UVLMState:
        """A state at rest: no bound circulation, no wake (an impulsive start from it has the added-mass spike)."""
        z = lambda shape, dt=self.S: wp.zeros(shape, dtype=dt, device=self.device)  # noqa: E731
        return UVLMState(gamma=z((self.B, self.K)), gamma_prev=z((self.B, self.K)),
                         wake_points=z((self.B, self.Pw), self.k.vec3), wake_gamma=z((self.B, self.Kw)))

    def reset_cores(self) -> None:
        """Size the bound and wake cores again from the geometry of the next step (as at the first step): for a new
        trajectory of other designs.  Radii given with set_core_radius / set_wake_core_radius are forgotten."""
        self._core_set = False
        self._wake_core_set = False

    def set_core_radius(self, core_radius) -> None:
        """Per-instance core radius (length units), shape (B,) or a scalar."""
        rc = np.broadcast_to(np.asarray(core_radius, dtype=np.float64), (self.B,))
        if not np.all(np.isfinite(rc)) or np.any(rc < 0):
            raise SceneError(f"core_radius = {core_radius!r}: must be finite and >= 0 for every instance")
        self._core.assign(rc.astype(self.np_dtype))
        self._core_set = True

    def set_wake_core_radius(self, radius) -> None:
        """Per-instance initial core of the shed wake (length units, shape (B,) or a scalar; kernels/uvlm.py
        aged_core): every wake vortex older than one step has at least this core, grown then by the core growth."""
        rw = np.broadcast_to(np.asarray(radius, dtype=np.float64), (self.B,))
        if not np.all(np.isfinite(rw)) or np.any(rw < 0):
            raise SceneError(f"wake_core_radius = {radius!r}: must be finite and >= 0 for every instance")
        self._wake_core.assign(rw.astype(self.np_dtype))
        self._wake_core_set = True
        self._rw0 = rw.copy()
        self._ramp_dt = None

    def _vec_input(self, key, value, count, dest):
        """Copy a (B, ..., 3) numpy input (or a Warp vec3 array of shape (B, count)) into dest, validated."""
        if isinstance(value, wp.array):
            if value.shape != (self.B, count) or value.dtype != self.k.vec3:
                raise SceneError(f"{key}: Warp array of shape {value.shape} dtype {value.dtype}: must be "
                                 f"({self.B}, {count}) of {self.k.vec3.__name__}")
            wp.copy(dest, value)
            return None
        a = np.asarray(value, dtype=np.float64)
        if a.size != self.B * count * 3:
            raise SceneError(f"{key}: shape {a.shape}: must hold {self.B} x {count} points x 3 "
                             f"(e.g. ({self.B}, {self.W}, {self.N}, {self.M + 1}, 3))")
        a = a.reshape(self.B, count, 3)
        if not np.all(np.isfinite(a)):
            raise SceneError(f"{key}: non-finite values: must be finite")
        dest.assign(a.astype(self.np_dtype))
        return a

    def _per_instance(self, key, value, dest, vector=False):
        a = np.asarray(value, dtype=np.float64)
        shape = (self.B, 3) if vector else (self.B,)
        try:
            a = np.broadcast_to(a, shape)
        except ValueError:
            raise SceneError(f"{key}: shape {np.shape(value)}: must broadcast to {shape}") from None
        if not np.all(np.isfinite(a)):
            raise SceneError(f"{key} = {value!r}: must be finite")
        if key == "rho" and np.any(a < 0):
            raise SceneError(f"rho = {value!r}: must be >= 0")
        dest.assign(np.ascontiguousarray(a).astype(self.np_dtype))

    # ------------------------------------------------------------------ one step
    def step(self, state_in: UVLMState, state_out: UVLMState, positions, velocities, wind=(0.0, 0.0, 0.0),
             rho=1.225, dt: float = 1e-3, moment_points=None, origin=(0.0, 0.0, 0.0)) -> UVLMLoads:
        """Advance the lattice to the geometry (positions, velocities) of this time step: solve the bound
        circulation with the wake of ``state_in``, compute the loads, then write the shed and convected wake for
        the next step into ``state_out`` (``state_in`` is only read).  ``moment_points``: (B, W, N, 3) points about
        which each section's moment is taken (default: each section's leading-edge vertex X[., ., 0])."""
        if state_out is state_in:
            raise SceneError("state_out is state_in: step reads state_in and writes state_out (ping-pong them)")
        if not (np.isfinite(dt) and dt > 0):
            raise SceneError(f"dt = {dt!r}: must be a finite number > 0")
        k, B, N, M, W, L, K, dev = self.k, self.B, self.N, self.M, self.W, self.L, self.K, self.device
        X = self._vec_input("positions", positions, self.P, self._X)
        self._vec_input("velocities", velocities, self.P, self._Xdot)
        self._per_instance("wind", wind, self._wind, vector=True)
        self._per_instance("rho", rho, self._rho)
        self._per_instance("origin", origin, self._origin, vector=True)
        if moment_points is None:  # on the device: no host round trip for device inputs
            wp.launch(k.leading_edge_points, dim=(B, W * N), inputs=[self._X, M], outputs=[self._mpts], device=dev)
        else:
            self._vec_input("moment_points", moment_points, W * N, self._mpts)
        if not self._core_set:
            Xh = X if X is not None else self._X.numpy().astype(np.float64).reshape(B, self.P, 3)
            self.set_core_radius(self.core_fraction * smallest_panel_size(Xh.reshape(B, W, N, M + 1, 3)))
        if not self._wake_core_set:
            Xh = X if X is not None else self._X.numpy().astype(np.float64).reshape(B, self.P, 3)
            self.set_wake_core_radius(self.wake_core_fraction * mean_chord(Xh.reshape(B, W, N, M + 1, 3)))
        S = self.S
        self._growth_dt.fill_(4.0 * LAMB_OSEEN_ALPHA * self.core_growth * self.kinematic_viscosity * float(dt))
        if self._ramp_dt != float(dt):  # the wake's initial core is reached at the age wake_core_ramp_time (>= 1 step)
            frac = 1.0 if self.wake_core_ramp_time <= float(dt) else float(dt) / self.wake_core_ramp_time
            self._wake_ramp.assign((self._rw0 * self._rw0 * frac).astype(self.np_dtype))
            self._ramp_dt = float(dt)
        wp.launch(k.ring_grid, dim=(B, self.P), inputs=[self._X, M, self._ring], device=dev)
        wp.launch(k.panel_geometry, dim=(B, K), inputs=[self._X, self._Xdot, self._wind, N, M],
                  outputs=[self._colloc, self._normal, self._area, self._tau_c, self._tau_s, self._dc, self._ds,
                           self._vkin, self._apply], device=dev)
        self.launch_influence_matrix()
        nw = state_in.n_wake
        self.launch_wake_rhs(state_in)
        self.launch_solve(state_out.gamma)
        # BDF2 needs two steps of smooth history: the first step (from rest) is the impulsive start, Gamma jumping
        # from 0 (Euler: its whole impulse), the second is Euler too (Gamma_n-2 = 0 is the rest state, not a point of
        # the motion's history: BDF2 across the jump takes back half the start's impulse, rho sum Gamma_0 A / 2, an
        # O(1) error in the force's time integral at every dt; tests/core/test_uvlm_impulse.py), then BDF2
        c0, c1, c2 = dgamma_dt_weights(dt, state_in.dt if state_in.steps >= 2 else 0.0, self.time_derivative)
        if self.loads == "bernoulli":
            wp.launch(k.panel_loads, dim=(B, K),
                      inputs=[state_out.gamma, state_in.gamma, self._vkin, self._vwake, self._normal, self._area,
                              self._tau_c, self._tau_s, self._dc, self._ds, self._rho, state_in.gamma_prev, S(c0),
                              S(c1), S(c2), N, M],
                      outputs=[self._dp, self._force], device=dev)
        else:
            wp.launch(k.panel_loads_kutta_joukowski, dim=(B, K),
                      inputs=[state_out.gamma, state_in.gamma, state_in.gamma_prev, self._ring, self._Xdot,
                              self._wind, state_in.wake_points, state_in.wake_gamma, nw, self._normal, self._area,
                              self._apply, self._rho, self._core, self._wake_core, self._wake_ramp, self._growth_dt,
                              S(c0), S(c1), S(c2), W, N, M, L],
                      outputs=[self._dp, self._force, self._couple], device=dev)
        wp.launch(k.section_loads, dim=(B, W * N), inputs=[self._force, self._apply, self._couple, self._mpts, N, M],
                  outputs=[self._sec_f, self._sec_m, self._strip_f], device=dev)
        wp.launch(k.total_loads, dim=B, inputs=[self._force, self._apply, self._couple, self._origin, K],
                  outputs=[self._tot_f, self._tot_m], device=dev)
        if self.free_wake:
            wp.launch(k.surface_speed_bound, dim=B, inputs=[self._Xdot, self._wind, self.P, S(self.divergence_factor)],
                      outputs=[self._speed_bound], device=dev)
        wp.launch(k.convect_wake, dim=(B, self.Pw),
                  inputs=[self._ring, state_out.gamma, state_in.wake_points, state_in.wake_gamma, nw, self._wind,
                          self._core, self._wake_core, self._wake_ramp, self._growth_dt, self._speed_bound,
                          int(self.free_wake), S(dt),
                          W, N, M, L],
                  outputs=[state_out.wake_points, self.flags], device=dev)
        wp.launch(k.shed_wake_strengths, dim=(B, self.Kw), inputs=[state_out.gamma, state_in.wake_gamma, nw, N, M, L],
                  outputs=[state_out.wake_gamma], device=dev)
        wp.copy(state_out.gamma_prev, state_in.gamma)
        state_out.dt = float(dt)
        state_out.n_wake = min(nw + 1, L)
        state_out.steps = state_in.steps + 1
        return UVLMLoads(panel_force=self._force, panel_dp=self._dp, panel_point=self._apply, panel_couple=self._couple,
                         section_force=self._sec_f, section_moment=self._sec_m, strip_force=self._strip_f,
                         total_force=self._tot_f, total_moment=self._tot_m, gamma=state_out.gamma, flags=self.flags)

    def launch_influence_matrix(self):
        """The bound rings' normal-velocity influence matrix A (B, K, K) on the current panel geometry (one thread
        per instance and collocation point; 4 K^2 segment evaluations per instance).  Part of step; public for
        bench/uvlm_throughput.py, which times it alone."""
        wp.launch(self.k.influence_matrix, dim=(self.B, self.K),
                  inputs=[self._ring, self._colloc, self._normal, self._core, self.W, self.N, self.M, self.K, self.B,
                          self._inter],
                  outputs=[self._A], device=self.device)

    def launch_solve(self, gamma_out):
        """gamma_out = A^-1 rhs per instance (A and rhs are scratch, overwritten), by ``self.solver``; a singular or
        non-finite instance gets FLAG_SINGULAR and zero circulation.  Part of step; public for the benchmark."""
        k, B, K, dev, inter = self.k, self.B, self.K, self.device, self._inter
        if self.solver == "instance":
            wp.launch(k.solve_dense, dim=B, inputs=[self._A, self._rhs, K, B, inter], outputs=[gamma_out, self.flags],
                      device=dev)
            return
        self._bad.zero_()
        if self._solve_graph is not None:
            wp.capture_launch(self._solve_graph)
        elif wp.get_device(dev).is_cuda and self._solve_runs >= 1:  # modules loaded by the first, uncaptured run
            with wp.ScopedCapture(device=dev) as cap:
                self._launch_columns()
            self._solve_graph = cap.graph
            wp.capture_launch(self._solve_graph)
        else:
            self._launch_columns()
        self._solve_runs += 1
        wp.launch(k.lu_finish, dim=B, inputs=[self._x, K, self._bad], outputs=[gamma_out, self.flags], device=dev)

    def _launch_columns(self):
        k, B, K, dev, inter = self.k, self.B, self.K, self.device, self._inter
        A, rhs, bad = self._A, self._rhs, self._bad
        for col in range(K):
            wp.launch(k.lu_pivot, dim=B, inputs=[A, rhs, col, K, B, inter, bad], device=dev)
            wp.launch(k.lu_eliminate, dim=(K, B), inputs=[A, rhs, col, K, B, inter, bad], device=dev)
        for col in range(K - 1, -1, -1):
            wp.launch(k.lu_back_substitute, dim=(K, B), inputs=[A, rhs, col, K, B, inter, bad], outputs=[self._x],
                      device=dev)

    def launch_wake_rhs(self, state: UVLMState):
        """The wake-induced velocity at each collocation point and the no-penetration right-hand side (K S_w segment
        evaluations per instance, S_w the wake's segments).  Part of step; public for bench/uvlm_throughput.py."""
        wp.launch(self.k.wake_velocity_rhs, dim=(self.B, self.K),
                  inputs=[self._ring, state.wake_points, state.wake_gamma, state.n_wake, self._colloc, self._normal,
                          self._vkin, self._core, self._wake_core, self._wake_ramp, self._growth_dt, self.W, self.N,
                          self.M, self.L],
                  outputs=[self._vwake, self._rhs], device=self.device)

    # ------------------------------------------------------------------ diagnostics
    def geometry(self) -> dict:
        """Host copies of the last step's panel geometry: collocation points, normals, areas, ring vertices."""
        return {"colloc": self._colloc.numpy(), "normal": self._normal.numpy(), "area": self._area.numpy(),
                "ring_points": self._ring.numpy()}

    def induced_velocity(self, state: UVLMState, points) -> np.ndarray:
        """Velocity induced by the bound rings (state.gamma, on the last step's geometry) and the wake of ``state``
        at points (B, Q, 3) (the wake rows < state.n_wake; row 0 is the last step's trailing edge)."""
        pts = np.asarray(points, dtype=np.float64)
        Q = pts.reshape(self.B, -1, 3).shape[1]
        p = wp.array(pts.reshape(self.B, Q, 3).astype(self.np_dtype), dtype=self.k.vec3, device=self.device)
        out = wp.zeros((self.B, Q), dtype=self.k.vec3, device=self.device)
        wp.launch(self.k.induced_velocity_at, dim=(self.B, Q),
                  inputs=[self._ring, state.gamma, state.wake_points, state.wake_gamma, state.n_wake, self._core,
                          self._wake_core, self._wake_ramp, self._growth_dt, self.W, self.N, self.M, self.L, p],
                  outputs=[out],
                  device=self.device)
        return out.numpy().astype(np.float64)

    def singular(self) -> np.ndarray:
        """Instances whose solve failed (their circulation was zeroed)."""
        return (self.flags.numpy() & FLAG_SINGULAR) != 0

    def diverged(self) -> np.ndarray:
        """Instances whose free wake blew up: an induced speed at a wake vertex above ``divergence_factor`` times
        the instance's largest surface speed relative to the air (or a non-finite one)."""
        return (self.flags.numpy() & FLAG_DIVERGED) != 0


def surface_from_sections(R, p, eta, chord, sides, chordwise: int):
    """Lattice vertices and velocities (B, W, N, M+1, 3) of the wing surface warpmoth draws (viz/usd.py
    wing_surface_points): section i's leading-edge point p_i plus j/M of its chord along e_c = side a (the node
    frame's third axis), X_ij = p_i + R_i r_j, r_j = (0, 0, side c_i j / M); its velocity R_i (V_i + Omega_i x r_j)
    (rigid section, eq 2).  R (B, W, N, 3, 3): node frames in the inertial frame; p (B, W, N, 3): their origins;
    eta (B, W, N, 6): node twists (V, Omega) in node axes, relative to the inertial frame; chord (B, W, N) or
    broadcastable; sides (W,): -1 right wing, +1 left wing (kernels/aerodynamics.py).  The first step of the coupling
    of issue 22 (host side; the device version is the same two lines per vertex)."""
    R = np.asarray(R, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    eta = np.asarray(eta, dtype=np.float64)
    c = np.broadcast_to(np.asarray(chord, dtype=np.float64), p.shape[:-1])
    side = np.asarray(sides, dtype=np.float64).reshape(1, -1, 1)
    u = np.linspace(0.0, 1.0, chordwise + 1)
    r = np.zeros(p.shape[:-1] + (chordwise + 1, 3))
    r[..., 2] = (side * c)[..., None] * u
    X = p[..., None, :] + np.einsum("bwnij,bwnmj->bwnmi", R, r)
    v_local = eta[..., None, :3] + np.cross(eta[..., None, 3:], r)
    return X, np.einsum("bwnij,bwnmj->bwnmi", R, v_local)


def section_wrench_density(section_force, section_moment, R, weights) -> np.ndarray:
    """The lattice's section loads as the wrench density per unit span F-bar of the sweeps (kernels/forward_sweep.py:
    the node's (force, moment) about its origin P_i, in node axes, integrated with trapezoid weights w_i):
    F-bar_i = (R_i^T f_i, R_i^T m_i) / w_i, with f_i, m_i the section force and moment about P_i (inertial axes,
    UVLMLoads.section_force / section_moment with moment_points = the sections' origins, shape (B, W N, 3) or
    (B, W, N, 3)) and w_i (N,) the weights (dX inside, dX/2 at both ends), so sum_i w_i F-bar_i transported to any
    point is the lattice's total wrench.  Returns (B, W, N, 6)."""
    R = np.asarray(R, dtype=np.float64)
    B, W, N = R.shape[:3]
    f = np.asarray(section_force, dtype=np.float64).reshape(B, W, N, 3)
    m = np.asarray(section_moment, dtype=np.float64).reshape(B, W, N, 3)
    w = np.asarray(weights, dtype=np.float64).reshape(1, 1, N, 1)
    if np.any(w <= 0):
        raise SceneError(f"weights = {weights!r}: must all be > 0 (the trapezoid weights of the nodes)")
    fl = np.einsum("bwnji,bwnj->bwni", R, f) / w
    ml = np.einsum("bwnji,bwnj->bwni", R, m) / w
    return np.concatenate([fl, ml], axis=-1)


def mean_chord(X: np.ndarray) -> np.ndarray:
    """Per instance, the wings' mean chord: the lattice's area over the length of its leading edges (vertices X
    (B, W, N, M+1, 3)); the scale of the wake's initial core (``wake_core_fraction``)."""
    X = np.asarray(X, dtype=np.float64)
    d1 = X[:, :, 1:, 1:] - X[:, :, :-1, :-1]
    d2 = X[:, :, :-1, 1:] - X[:, :, 1:, :-1]
    area = 0.5 * np.linalg.norm(np.cross(d1, d2), axis=-1).reshape(X.shape[0], -1).sum(axis=1)
    le = np.linalg.norm(X[:, :, 1:, 0] - X[:, :, :-1, 0], axis=-1).reshape(X.shape[0], -1).sum(axis=1)
    return area / le


def smallest_panel_size(X: np.ndarray) -> np.ndarray:
    """Per instance, the smallest mean chord length or mean span width over the panels of vertices X (B, W, N, M+1,
    3): the default core radius is ``core_fraction`` times it, so that no collocation point (at least half a panel
    side from every bound segment) comes within 5 core radii of a bound segment at core_fraction = 0.1."""
    X = np.asarray(X, dtype=np.float64)
    cv = 0.5 * ((X[:, :, :-1, 1:] - X[:, :, :-1, :-1]) + (X[:, :, 1:, 1:] - X[:, :, 1:, :-1]))
    sv = 0.5 * ((X[:, :, 1:, :-1] - X[:, :, :-1, :-1]) + (X[:, :, 1:, 1:] - X[:, :, :-1, 1:]))
    size = np.minimum(np.linalg.norm(cv, axis=-1), np.linalg.norm(sv, axis=-1))
    return size.reshape(X.shape[0], -1).min(axis=1)


def rectangular_wing(batch: int, span: float, chord: float, sections: int, chordwise: int, alpha=0.0,
                     spacing: str = "uniform", y0: float = None, mirror: bool = False) -> np.ndarray:
    """Vertices (B, 1, N, M+1, 3) of a flat rectangular wing: chord along +x from the leading edge at x = 0, span
    along +y from y0 (default -span/2), pitched nose-up by ``alpha`` (rad, per instance or scalar) about the
    leading edge (trailing edge goes to -z).  ``spacing`` "cosine" clusters the sections at both tips.  ``mirror``
    gives the wing's image in the plane y = 0 (sections still from root to tip).  For tests and benches."""
    if spacing not in ("uniform", "cosine"):
        raise SceneError(f"spacing = {spacing!r}: must be 'uniform' or 'cosine'")
    if y0 is None:
        y0 = -0.5 * span
    t = np.linspace(0.0, 1.0, sections)
    if spacing == "cosine":
        t = 0.5 * (1.0 - np.cos(np.pi * t))
    y = y0 + span * t
    x = np.linspace(0.0, chord, chordwise + 1)
    a = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (batch,))
    X = np.zeros((batch, 1, sections, chordwise + 1, 3))
    X[..., 0] = np.cos(a)[:, None, None, None] * x[None, None, None, :]
    X[..., 1] = y[None, None, :, None]
    X[..., 2] = -np.sin(a)[:, None, None, None] * x[None, None, None, :]
    if mirror:
        X[..., 1] *= -1.0
    return X
