"""Reverse-mode gradients through the vortex lattice (issue 22): the differentiable lattice step
(:class:`LatticeTape`, device code kernels/uvlm_grad.py) and the gradient engine of ``aerodynamics.model = "uvlm"``
(:class:`UVLMGradientEngine`, built by :class:`~warpmoth.core.gradients.GradientEngine` for a Simulator whose
aerodynamics is the lattice).

The lattice step taped (one per wp.Tape; every buffer written once per tape):
  ring grid, panel geometry, influence matrix A (B, K, K), the wake's velocity term by term and the right-hand side,
  Gamma = A^-1 rhs (the forward module's LU solve on scratch copies; its adjoint recorded with wp.Tape.record_func:
  lambda = A^-T Gbar, rhs_bar += lambda, A_bar -= lambda Gamma^T, Giles 2008 sec. 2.2.3), the Bernoulli panel loads
  (BDF2 dGamma/dt from the input state's gamma and gamma_prev), the section loads, the prescribed wake's convection
  and shedding into the output state.  The core radii are sized on the host from the first step's geometry exactly
  as warpmoth/core/uvlm.py VortexLattice.step sizes them (bound core: core_fraction x the smallest panel side; wake
  core: wake_core_fraction x the mean chord, and its ramp), so they are functions of the design: their adjoints,
  summed over all steps, are carried to the first step's vertices by :func:`core_vertex_gradient` (recorded in the
  first step's tape just after lattice_surface).  Without that term d(mean lift)/d(wing.chord.max) of the small
  hawkmoth was 3.3 % off the finite differences of Simulator.run_metrics (which re-size the cores with the design);
  with it the two agree to 1e-9 (tests/core/test_uvlm_gradients.py).  Refused (GradientError naming the key and
  value, :func:`uvlm_adjoint_refusals`): the free wake, the Kutta-Joukowski loads, passive wings (the added-mass
  split), and a batch whose instances have different flap frequencies (its lattices share one time step).
"""

from __future__ import annotations

import functools
import time as _time

import numpy as np
import warp as wp

from warpmoth.core import resources
from warpmoth.core.aero_coupling import WAKE_CORE_RAMP_PERIODS
from warpmoth.core.errors import GradientError, ResourceError
from warpmoth.core.gradients import (
    ENGINES,
    GradientEngine,
    _alloc,
    _arrays,
    _copy_grads,
    _copy_struct,
    _Forward,
    _ReusedAdjointTape,
    _set_grads,
)
from warpmoth.core.scene import ELASTIC_STRAINS
from warpmoth.core.uvlm import LAMB_OSEEN_ALPHA, UVLMState, dgamma_dt_weights, mean_chord, smallest_panel_size
from warpmoth.kernels.gradient_metrics import SUM_FIELDS
from warpmoth.kernels.uvlm_grad import uvlm_grad

LATTICE_STATE_FIELDS = ("gamma", "gamma_prev", "wake_points", "wake_gamma")


def _active_tape():
    from warp._src.context import runtime  # the tape being recorded (wp.Tape.__enter__ sets it)

    return runtime.tape


class LatticeTape:
    """The buffers and launches of one differentiable lattice step of B lattices of W wings x (N - 1) x M rings with
    L wake rows (prescribed wake, Bernoulli loads; module docstring).  ``step`` may run inside a wp.Tape: it records
    every launch and the solve's adjoint.  Cores: :meth:`set_cores` (constants)."""

    def __init__(self, batch, sections, chordwise, wings, wake_rows, scalar_type, device, time_derivative="bdf2",
                 solver="auto"):
        self.B, self.N, self.M, self.W, self.L = int(batch), int(sections), int(chordwise), int(wings), int(wake_rows)
        self.S, self.device, self.time_derivative = scalar_type, device, time_derivative
        self.k = uvlm_grad(scalar_type)
        vec3 = self.k.vec3
        B, N, M, W, L = self.B, self.N, self.M, self.W, self.L
        self.K, self.P = W * (N - 1) * M, W * N * (M + 1)
        self.Kw, self.Pw = W * (N - 1) * L, W * N * (L + 1)
        K = self.K
        self._inter = int(wp.get_device(device).is_cuda)  # kernels/uvlm.py mat_index, as VortexLattice's "auto"

        def z(shape, dtype=scalar_type, grad=True):
            return wp.zeros(shape, dtype=dtype, device=device, requires_grad=grad)

        self.ring, self.colloc, self.normal = z((B, self.P), vec3), z((B, K), vec3), z((B, K), vec3)
        self.area, self.dc, self.ds = z((B, K)), z((B, K)), z((B, K))
        self.tau_c, self.tau_s, self.vkin, self.apply = (z((B, K), vec3) for _ in range(4))
        self.A, self.v_wake, self.rhs, self.dp = z(B * K * K), z((B, K), vec3), z((B, K)), z((B, K))
        self.force, self.couple = z((B, K), vec3), z((B, K), vec3)  # couple: zero (Bernoulli loads act at points)
        self.sec_f, self.sec_m, self.tot_f = z((B, W * N), vec3), z((B, W * N), vec3), z(B, vec3)
        self._taped = [self.ring, self.colloc, self.normal, self.area, self.dc, self.ds, self.tau_c, self.tau_s,
                       self.vkin, self.apply, self.A, self.v_wake, self.rhs, self.dp, self.force, self.couple,
                       self.sec_f, self.sec_m, self.tot_f]  # fmt: skip
        self._A_work, self._rhs_work, self._lam = z(B * K * K, grad=False), z((B, K), grad=False), z((B, K), grad=False)
        self.flags, self._adj_flags = wp.zeros(B, dtype=int, device=device), wp.zeros(B, dtype=int, device=device)
        # the dense solves (forward and transposed): one thread per instance, or column by column as VortexLattice's
        # "columns" solve (threads over rows and instances: the CUDA default, as warpmoth/core/uvlm.py's "auto")
        if solver not in ("auto", "instance", "columns"):
            raise ValueError(f"solver = {solver!r}: must be 'auto', 'instance' or 'columns'")
        self.solver = ("columns" if self._inter else "instance") if solver == "auto" else solver
        self._x, self._bad = wp.zeros((B, K), dtype=scalar_type, device=device), wp.zeros(B, dtype=int, device=device)
        # the cores: functions of the first step's geometry (set_cores), their adjoints summed over the whole run
        self.core, self.wake_core, self.wake_ramp = (z(B) for _ in range(3))
        self.growth_dt = z(B, grad=False)
        self._core_params = None

    # ------------------------------------------------------------------ set-up
    def new_state(self, grad: bool = True) -> UVLMState:
        """A lattice state at rest (warpmoth/core/uvlm.py UVLMState), its arrays with adjoints when ``grad``."""
        B, S, dev = self.B, self.S, self.device
        return UVLMState(gamma=wp.zeros((B, self.K), dtype=S, device=dev, requires_grad=grad),
                         gamma_prev=wp.zeros((B, self.K), dtype=S, device=dev, requires_grad=grad),
                         wake_points=wp.zeros((B, self.Pw), dtype=self.k.vec3, device=dev, requires_grad=grad),
                         wake_gamma=wp.zeros((B, self.Kw), dtype=S, device=dev, requires_grad=grad))  # fmt: skip

    @staticmethod
    def state_bytes(state: UVLMState) -> int:
        """Device bytes of a lattice state's arrays (with their adjoints): s B (2 K + 3 P_w + K_w), twice with
        adjoints, the wake (3 P_w + K_w) dominating."""
        arrays = [getattr(state, f) for f in LATTICE_STATE_FIELDS]
        return sum(a.capacity + (a.grad.capacity if a.grad is not None else 0) for a in arrays)

    def buffer_bytes(self) -> int:
        """Device bytes of the step's taped buffers (with adjoints) and its scratch."""
        taped = sum(2 * a.capacity for a in self._taped)
        scratch = (self._A_work, self._rhs_work, self._lam, self.flags, self._adj_flags, self.core, self.wake_core,
                   self.wake_ramp, self.growth_dt)  # fmt: skip
        return taped + sum(a.capacity + (a.grad.capacity if a.grad is not None else 0) for a in scratch)

    def zero_grads(self):
        for a in self._taped:
            a.grad.zero_()

    def zero_core_grads(self):
        for a in (self.core, self.wake_core, self.wake_ramp):
            a.grad.zero_()

    def set_cores(self, X, core_fraction, wake_core_fraction, core_growth, kinematic_viscosity, ramp_time, dt):
        """The cores of warpmoth/core/uvlm.py VortexLattice.step from the first step's vertices X (B, W, N, M+1, 3):
        bound core = core_fraction x the smallest panel side, wake core = wake_core_fraction x the mean chord, its
        ramp over ``ramp_time``, the Squire growth per step (their dependence on X: :meth:`core_backward`)."""
        X = np.asarray(X, dtype=np.float64).reshape(self.B, self.W, self.N, self.M + 1, 3)
        npd = np.float64 if self.S == wp.float64 else np.float32
        rw0 = wake_core_fraction * mean_chord(X)
        frac = 1.0 if ramp_time <= float(dt) else float(dt) / ramp_time
        self._core_params = (float(core_fraction), float(wake_core_fraction), frac)
        self.core.assign((core_fraction * smallest_panel_size(X)).astype(npd))
        self.wake_core.assign(rw0.astype(npd))
        self.wake_ramp.assign((rw0 * rw0 * frac).astype(npd))
        self.growth_dt.fill_(4.0 * LAMB_OSEEN_ALPHA * core_growth * kinematic_viscosity * float(dt))

    def core_backward(self, X):
        """X.grad += (d cores / d X)^T cores_bar: the cores' adjoints (summed over every step that read them) carried
        to the first step's vertices X (B, P) vec3, from which set_cores sized them (:func:`core_vertex_gradient`)."""
        cf, wcf, frac = self._core_params
        shape = (self.B, self.W, self.N, self.M + 1, 3)
        dX = core_vertex_gradient(X.numpy().astype(np.float64).reshape(shape), cf, wcf, frac,
                                  *(a.grad.numpy().astype(np.float64) for a in (self.core, self.wake_core,
                                                                                self.wake_ramp)))  # fmt: skip
        X.grad.assign((X.grad.numpy().astype(np.float64) + dX.reshape(self.B, self.P, 3)).astype(X.grad.numpy().dtype))

    # ------------------------------------------------------------------ one step
    def step(self, s_in: UVLMState, s_out: UVLMState, X, Xdot, wind, rho, dt: float, moment_points):
        """One lattice step (warpmoth/core/uvlm.py VortexLattice.step, prescribed wake, Bernoulli loads): X, Xdot
        (B, P) vec3 device arrays of this step's vertices and velocities, wind (B,) vec3, rho (B,), moment_points
        (B, W N) vec3; writes s_out (gamma, gamma_prev, wake) and returns (section force, section moment)."""
        k, B, N, M, W, L, K, dev, S = self.k, self.B, self.N, self.M, self.W, self.L, self.K, self.device, self.S
        nw = s_in.n_wake
        wp.launch(k.ring_grid, dim=(B, self.P), inputs=[X, M, self.ring], device=dev)
        wp.launch(k.panel_geometry, dim=(B, K), inputs=[X, Xdot, wind, N, M],
                  outputs=[self.colloc, self.normal, self.area, self.tau_c, self.tau_s, self.dc, self.ds, self.vkin,
                           self.apply], device=dev)  # fmt: skip
        wp.launch(k.influence_matrix, dim=(B, K),
                  inputs=[self.ring, self.colloc, self.normal, self.core, W, N, M, K, B, self._inter], outputs=[self.A],
                  device=dev)  # fmt: skip
        self.v_wake.zero_()
        if nw > 0:
            wp.launch(k.wake_segments, dim=(B, K, W * N * (nw + 1)),
                      inputs=[self.ring, s_in.wake_points, s_in.wake_gamma, nw, self.colloc, self.core, self.wake_core,
                              self.wake_ramp, self.growth_dt, W, N, M, L],
                      outputs=[self.v_wake], device=dev)  # fmt: skip
        wp.launch(k.no_penetration_rhs, dim=(B, K), inputs=[self.vkin, self.v_wake, self.normal], outputs=[self.rhs],
                  device=dev)  # fmt: skip
        self._solve(s_out.gamma)
        # Euler at the first two steps, as VortexLattice.step (the impulsive start; tests/core/test_uvlm_impulse.py)
        c0, c1, c2 = dgamma_dt_weights(dt, s_in.dt if s_in.steps >= 2 else 0.0, self.time_derivative)
        wp.launch(k.panel_loads, dim=(B, K),
                  inputs=[s_out.gamma, s_in.gamma, self.vkin, self.v_wake, self.normal, self.area, self.tau_c,
                          self.tau_s, self.dc, self.ds, rho, s_in.gamma_prev, S(c0), S(c1), S(c2), N, M],
                  outputs=[self.dp, self.force], device=dev)  # fmt: skip
        self.sec_f.zero_()
        self.sec_m.zero_()
        wp.launch(k.section_terms, dim=(B, W * N, 2 * M), inputs=[self.force, self.apply, self.couple, moment_points,
                                                                   N, M], outputs=[self.sec_f, self.sec_m], device=dev)
        self.tot_f.zero_()
        wp.launch(k.total_force, dim=(B, K), inputs=[self.force], outputs=[self.tot_f], device=dev)
        wp.launch(k.convect_prescribed, dim=(B, self.Pw),
                  inputs=[self.ring, s_in.wake_points, nw, wind, S(dt), N, M, L], outputs=[s_out.wake_points],
                  device=dev)  # fmt: skip
        wp.launch(k.shed_wake_strengths, dim=(B, self.Kw), inputs=[s_out.gamma, s_in.wake_gamma, nw, N, M, L],
                  outputs=[s_out.wake_gamma], device=dev)  # fmt: skip
        wp.launch(k.copy_scalar, dim=(B, K), inputs=[s_in.gamma], outputs=[s_out.gamma_prev], device=dev)
        s_out.dt, s_out.n_wake, s_out.steps = float(dt), min(nw + 1, L), s_in.steps + 1
        return self.sec_f, self.sec_m

    def _solve(self, gamma):
        """gamma = A^-1 rhs (the forward module's solve on scratch copies, not taped: :meth:`_dense_solve`) and,
        inside a tape, its adjoint recorded (module docstring)."""
        wp.copy(self._A_work, self.A)  # scratch without adjoints: wp.copy records nothing
        wp.copy(self._rhs_work, self.rhs)
        self._dense_solve(gamma, self.flags)
        tape = _active_tape()
        if tape is not None:
            tape.record_func(backward=functools.partial(self._solve_backward, gamma), arrays=[self.A, self.rhs, gamma])

    def _dense_solve(self, out, flags):
        """out = (scratch A)^-1 (scratch rhs), the scratch overwritten, by ``self.solver`` (not taped)."""
        k, B, K, dev, inter = self.k, self.B, self.K, self.device, self._inter
        A, rhs = self._A_work, self._rhs_work
        if self.solver == "instance":
            wp.launch(k.solve_dense, dim=B, inputs=[A, rhs, K, B, inter], outputs=[out, flags], device=dev,
                      record_tape=False)  # fmt: skip
            return
        self._bad.zero_()
        for col in range(K):  # warpmoth/core/uvlm.py VortexLattice._launch_columns
            wp.launch(k.lu_pivot, dim=B, inputs=[A, rhs, col, K, B, inter, self._bad], device=dev, record_tape=False)
            wp.launch(k.lu_eliminate, dim=(K, B), inputs=[A, rhs, col, K, B, inter, self._bad], device=dev,
                      record_tape=False)  # fmt: skip
        for col in range(K - 1, -1, -1):
            wp.launch(k.lu_back_substitute, dim=(K, B), inputs=[A, rhs, col, K, B, inter, self._bad],
                      outputs=[self._x], device=dev, record_tape=False)  # fmt: skip
        wp.launch(k.lu_finish, dim=B, inputs=[self._x, K, self._bad], outputs=[out, flags], device=dev,
                  record_tape=False)  # fmt: skip

    def _solve_backward(self, gamma):
        """lambda = A^-T Gbar; rhs_bar += lambda, A_bar -= lambda Gamma^T."""
        k, B, K, dev, inter = self.k, self.B, self.K, self.device, self._inter
        wp.launch(k.transpose, dim=(B, K, K), inputs=[self.A, K, B, inter], outputs=[self._A_work], device=dev,
                  record_tape=False)  # fmt: skip
        wp.copy(self._rhs_work, gamma.grad)
        self._dense_solve(self._lam, self._adj_flags)
        wp.launch(k.solve_adjoint, dim=(B, K, K), inputs=[self._lam, gamma, K, B, inter],
                  outputs=[self.A.grad, self.rhs.grad], device=dev, record_tape=False)  # fmt: skip


def core_vertex_gradient(X, core_fraction, wake_core_fraction, ramp_frac, core_bar, wake_core_bar, ramp_bar):
    """d/dX of sum_b [core_bar r_c + wake_core_bar r_w0 + ramp_bar r_w0^2 f] for the cores of
    :meth:`LatticeTape.set_cores` on vertices X (B, W, N, M+1, 3): r_c = core_fraction x min over panels of
    min(|c|, |s|) (warpmoth/core/uvlm.py smallest_panel_size; c, s the panel's mean chord and span vectors, the
    derivative that of the smallest one: the first in index order at a tie, a one-sided derivative),
    r_w0 = wake_core_fraction x area / leading-edge length (mean_chord; area = sum of |d1 x d2| / 2 with the panel
    diagonals d1, d2, d|d1 x d2| = (d2 x e) . dd1 + (e x d1) . dd2, e the unit normal).  Returns (B, W, N, M+1, 3)."""
    X = np.asarray(X, dtype=np.float64)
    B = X.shape[0]
    out = np.zeros_like(X)
    x00, x01, x10, x11 = X[:, :, :-1, :-1], X[:, :, :-1, 1:], X[:, :, 1:, :-1], X[:, :, 1:, 1:]
    cv, sv = 0.5 * ((x01 - x00) + (x11 - x10)), 0.5 * ((x10 - x00) + (x11 - x01))
    lens = np.stack([np.linalg.norm(cv, axis=-1), np.linalg.norm(sv, axis=-1)], axis=-1)  # (B, W, N-1, M, 2)
    for b in range(B):
        w, i, j, t = np.unravel_index(np.argmin(lens[b]), lens[b].shape)
        v = (cv if t == 0 else sv)[b, w, i, j]
        u = 0.5 * core_fraction * core_bar[b] * v / max(np.linalg.norm(v), 1e-300)
        corners = ((i, j + 1, 1), (i, j, -1), (i + 1, j + 1, 1), (i + 1, j, -1)) if t == 0 else \
            ((i + 1, j, 1), (i, j, -1), (i + 1, j + 1, 1), (i, j + 1, -1))  # fmt: skip
        for ii, jj, sgn in corners:
            out[b, w, ii, jj] += sgn * u
    d1, d2 = x11 - x00, x01 - x10
    cr = np.cross(d1, d2)
    ncr = np.linalg.norm(cr, axis=-1, keepdims=True)
    e = np.where(ncr > 0, cr / np.where(ncr > 0, ncr, 1.0), 0.0)
    area = 0.5 * ncr[..., 0].reshape(B, -1).sum(axis=1)
    le_v = X[:, :, 1:, 0] - X[:, :, :-1, 0]
    nle = np.linalg.norm(le_v, axis=-1, keepdims=True)
    le = nle[..., 0].reshape(B, -1).sum(axis=1)
    rw0 = wake_core_fraction * area / le
    c_rw = (np.asarray(wake_core_bar) + np.asarray(ramp_bar) * 2.0 * rw0 * ramp_frac) * wake_core_fraction  # (B,)
    ca, cl = (c_rw / le)[:, None, None, None, None], (-c_rw * area / le**2)[:, None, None, None]
    g1, g2 = 0.5 * np.cross(d2, e) * ca, 0.5 * np.cross(e, d1) * ca  # d area / d d1, d d2
    out[:, :, 1:, 1:] += g1
    out[:, :, :-1, :-1] -= g1
    out[:, :, :-1, 1:] += g2
    out[:, :, 1:, :-1] -= g2
    gl = np.where(nle > 0, le_v / np.where(nle > 0, nle, 1.0), 0.0) * cl
    out[:, :, 1:, 0] += gl
    out[:, :, :-1, 0] -= gl
    return out


def uvlm_adjoint_refusals(scene) -> list[tuple[str, object, str]]:
    """(key, value, why) for each setting of ``scene`` (under aerodynamics.model = "uvlm") that the lattice's adjoint
    does not cover: the free wake, the Kutta-Joukowski loads, passive strains; empty when it covers the scene."""
    out = []
    if scene["aerodynamics.uvlm.wake"] != "prescribed":
        out.append(("aerodynamics.uvlm.wake", scene["aerodynamics.uvlm.wake"], "the free wake's convection (an "
                    "induced velocity summed over the lattice in one loop) is not differentiated"))  # fmt: skip
    if scene["aerodynamics.uvlm.loads"] != "bernoulli":
        out.append(("aerodynamics.uvlm.loads", scene["aerodynamics.uvlm.loads"], "only the 'bernoulli' loads are "
                    "differentiated"))  # fmt: skip
    for e in ELASTIC_STRAINS:
        if scene[f"{e}.model"] == "passive":
            out.append((f"{e}.model", "passive", "passive wings (the lattice's added-mass split) are not "
                        "differentiated"))  # fmt: skip
    return out


def check_lattice_gradient(scene):
    """Refuse (GradientError naming the key and value) the uvlm settings the lattice's adjoint does not cover."""
    for key, value, what in uvlm_adjoint_refusals(scene):
        raise GradientError(f"gradients with aerodynamics.model = 'uvlm': {key} = {value!r}: {what}; allowed: "
                            "imposed wings, aerodynamics.uvlm.wake = 'prescribed', aerodynamics.uvlm.loads = "
                            "'bernoulli' (or batched finite differences, warpmoth.analysis.fd_gradients)")  # fmt: skip


# ---------------------------------------------------------------------------------------------------- the engine
def _lattice_copy(dst: UVLMState, src: UVLMState):
    for f in LATTICE_STATE_FIELDS:
        wp.copy(getattr(dst, f), getattr(src, f))
    dst.n_wake, dst.steps, dst.dt = src.n_wake, src.steps, src.dt


def _lattice_rest(st: UVLMState):
    for f in LATTICE_STATE_FIELDS:
        getattr(st, f).zero_()
    st.n_wake, st.steps, st.dt = 0, 0, 0.0


class UVLMGradientEngine(GradientEngine):
    """:class:`~warpmoth.core.gradients.GradientEngine` of a Simulator under ``aerodynamics.model = "uvlm"``
    (imposed wings, tethered, prescribed or free flight; prescribed wake, Bernoulli loads).

    The lattice state (gamma, gamma_prev, wake points and strengths) is carried and checkpointed with the thorax
    state.  Step i's tape covers: the observation sweep of x_i for the lattice geometry, lattice_surface, the lattice
    step L_i -> L_i+1 (:class:`LatticeTape`), section_wrench_density into the engine's ``section_wrench`` (read by
    the stage sweeps and the observation of x_i, written once per tape; its adjoint zeroed between tapes), the record
    of x_i, and the RK4 step x_i -> x_i+1: the order of Simulator.run_metrics, whose observation at a record solves
    the lattice at that state and whose next step reuses it.  The last record (x_n) gets a tape of its own."""

    def __init__(self, sim):
        check_lattice_gradient(sim.scene)
        super().__init__(sim)
        t0 = _time.perf_counter()
        wp.force_load(device=self.device, modules=[self.lat.k.module])
        self.compile_time += _time.perf_counter() - t0

    def _buffers(self):
        super()._buffers()
        sim, dev, B, N = self.sim, self.device, self.batch, self.nodes
        aero = sim.aero
        self.M, self.wake_rows = aero.M, aero.wake_rows
        self.dt = float(sim.model.arrays["dt"][0])
        self.lat = LatticeTape(B, N, self.M, 2, self.wake_rows, self.scalar_type, dev, aero.lattice.time_derivative)
        NQ = self.modal_columns
        modal = {"modal_bias": (B, 2, NQ), "modal_gain": (B, 2, NQ)}
        self.lat_sweep = _alloc(sim.structs.SweepOutput, dev, B, N, **modal)
        self.lat_obs = _alloc(sim.structs.Observation, dev, B)
        P = 2 * N * (self.M + 1)
        self.X = wp.zeros((B, P), dtype=sim.vec3, device=dev, requires_grad=True)
        self.Xdot = wp.zeros((B, P), dtype=sim.vec3, device=dev, requires_grad=True)
        self.node_point = wp.zeros((B, 2 * N), dtype=sim.vec3, device=dev, requires_grad=True)
        self.node_frame = wp.zeros((B, 2, N), dtype=sim.mat33, device=dev, requires_grad=True)
        self.eta_stub = wp.zeros((1, 1, 1), dtype=sim.vec6, device=dev)  # the added-mass split's history: unused
        self.L_in, self.L_out = self.lat.new_state(True), self.lat.new_state(True)
        self.L_adj, self.L_end = self.lat.new_state(False), self.lat.new_state(False)
        self.x_end = self._state(False)
        self.lping = [self.lat.new_state(False) for _ in range(2)]
        self._taped += [self.lat_sweep, self.lat_obs]
        self._taped_arrays += [self.X, self.Xdot, self.node_point, self.node_frame, *self.lat._taped]
        self._taped_arrays += [getattr(s, f) for s in (self.L_in, self.L_out) for f in LATTICE_STATE_FIELDS]
        self._lck: list = []
        self._lseg: list = []
        self._cores_set = False

    def state_bytes(self, nsteps: int, k: int) -> dict[str, int]:
        """GradientEngine.state_bytes with the lattice: its state (gamma, gamma_prev, wake) stored with every thorax
        state, its step's taped buffers (matrix, geometry, loads, the lattice sweep: with adjoints) in
        ``tape_buffers``; ``lattice_*`` the lattice's parts alone."""
        b = super().state_bytes(nsteps, k)
        one = self.lat.state_bytes(self.L_adj)
        nseg = -(-nsteps // k)
        taped = self.lat.buffer_bytes() + 2 * sum(a.capacity for a in (self.X, self.Xdot, self.node_point,
                                                                       self.node_frame))  # fmt: skip
        taped += sum(self.lat.state_bytes(s) for s in (self.L_in, self.L_out, self.L_adj, self.L_end, *self.lping))
        sweep = sum(a.capacity + a.grad.capacity for t in (self.lat_sweep, self.lat_obs) for a in _arrays(t)
                    if a.grad is not None)  # fmt: skip  (in GradientEngine's tape_buffers already: self._taped)
        lat = {"lattice_state": one, "lattice_checkpoints": nseg * one, "lattice_segment_states": (k + 1) * one,
               "lattice_tape_buffers": taped + sweep}  # fmt: skip
        out = {"tape_buffers": b["tape_buffers"] + taped, "checkpoints": b["checkpoints"] + nseg * one,
               "segment_states": b["segment_states"] + (k + 1) * one, "state": b["state"] + one}  # fmt: skip
        return {**out, **lat}

    # ------------------------------------------------------------------ launches
    def _lattice(self, x, l_in: UVLMState, l_out: UVLMState, first: bool = False):
        """The lattice at x: its geometry (observation sweep, observe, lattice_surface), one lattice step l_in ->
        l_out and the section wrench into ``model_data.section_wrench`` (warpmoth/core/aero_coupling.py solve)."""
        B, N, M, dev, S = self.batch, self.nodes, self.M, self.device, self.scalar_type
        k = self.lat.k
        md = self.model_data
        self._sweep(x, self.lat_sweep, 1)
        wp.launch(self.thorax_kernels.observe, dim=B, device=dev,
                  inputs=[md, int(self.model.mode), self.control, x, self.lat_sweep, self.prescribed],
                  outputs=[self.lat_obs])  # fmt: skip
        wp.launch(k.lattice_surface, dim=(B, 2 * N * (M + 1)), device=dev, inputs=[md, x, self.lat_sweep,
                                                                                   self.lat_obs, M],
                  outputs=[self.X, self.Xdot, self.node_point, self.node_frame])  # fmt: skip
        tape = _active_tape()
        if first and tape is not None:  # the cores' adjoints (all steps) to the first step's vertices, in the backward
            tape.record_func(backward=functools.partial(self.lat.core_backward, self.X), arrays=[self.X])
        if not self._cores_set:  # the first step of the forward pass: the cores (constants, module docstring)
            lat = self.sim.aero.lattice
            self.lat.set_cores(self.X.numpy(), lat.core_fraction, lat.wake_core_fraction, lat.core_growth,
                               lat.kinematic_viscosity, WAKE_CORE_RAMP_PERIODS * self.dt * self.model.steps_per_period,
                               self.dt)  # fmt: skip
            self._cores_set = True
        sec_f, sec_m = self.lat.step(l_in, l_out, self.X, self.Xdot, md.wind, md.air_density, self.dt,
                                     self.node_point)  # fmt: skip
        z = S(0.0)
        wp.launch(k.section_wrench_density, dim=(B, 2, N), device=dev,
                  inputs=[md, sec_f, sec_m, self.node_frame, self.lat.flags, S(float("nan")), 0, self.lat_sweep.node_Ma,
                          self.lat_sweep.node_Fav, self.lat_sweep.node_eta, self.eta_stub, self.eta_stub, z, z, z],
                  outputs=[md.section_wrench, self.eta_stub])  # fmt: skip

    # ------------------------------------------------------------------ passes
    def forward(self, periods, record_every: int = 1, checkpoint_every: int | None = None) -> _Forward:
        """GradientEngine.forward with the lattice: at each step the lattice at x_i, the record of x_i, the step;
        the lattice states stored with the checkpoints; the last state kept for the last record's tape."""
        t0 = _time.perf_counter()
        dts = np.asarray(self.model.arrays["dt"], dtype=np.float64)
        if np.ptp(dts) > 1e-12 * dts[0]:  # the lattices of a batch shed one wake row per step together
            raise GradientError("gradients with aerodynamics.model = 'uvlm': kinematics.flap.frequency differs "
                                f"between instances (time steps from {dts.min():.6g} to {dts.max():.6g} s): the "
                                "batch's lattices share one time step; allowed: one frequency per batch")  # fmt: skip
        self.dt = float(dts[0])
        nsteps, rec, wsum = self._schedule(periods, record_every)
        k = self._spacing(nsteps, checkpoint_every)
        nseg = -(-nsteps // k)
        more = max(0, nseg - len(self._ck)) + max(0, k + 1 - len(self._seg))
        if more:
            what = f", periods = {periods}, checkpoint_every = {k} ({nsteps} steps)"
            resources.check_gradient(self.sim.scene, self.batch, str(self.device), more, what)
            self._check_lattice_states(more, what)
        if len(self._ck) < nseg:
            self._ck = [self._state(False) for _ in range(nseg)]
            self._lck = [self.lat.new_state(False) for _ in range(nseg)]
        if len(self._seg) < k + 1:
            self._seg = [self._state(False) for _ in range(k + 1)]
            self._lseg = [self.lat.new_state(False) for _ in range(k + 1)]
        for a in _arrays(self.sums):
            a.zero_()
        self.lat.flags.zero_()
        self._cores_set = False
        self._initial(self._ck[0])
        _lattice_rest(self._lck[0])
        cur, lcur = self._ck[0], self._lck[0]
        for i in range(nsteps):
            nxt, lnxt = self.ping[i % 2], self.lping[i % 2]
            self._lattice(cur, lcur, lnxt)
            if i in rec:
                self._observe(cur, rec[i])
            self._step(cur, nxt)
            if (i + 1) % k == 0 and i + 1 < nsteps:
                c = (i + 1) // k
                _copy_struct(self._ck[c], nxt)
                _lattice_copy(self._lck[c], lnxt)
                nxt, lnxt = self._ck[c], self._lck[c]
            cur, lcur = nxt, lnxt
        _copy_struct(self.x_end, cur)
        _lattice_copy(self.L_end, lcur)
        self._lattice(cur, lcur, self.L_out)
        if nsteps in rec:
            self._observe(cur, rec[nsteps])
        sums = {f: getattr(self.sums, f).numpy().astype(np.float64) for f in SUM_FIELDS}
        fw = _Forward(sums, wsum, cur.status.numpy().copy(), nsteps, k, rec)
        fw.extra["last"] = {"p": cur.p.numpy().copy(), "q": cur.q.numpy().copy()}
        fw.time_s = _time.perf_counter() - t0
        return fw

    def _check_lattice_states(self, more: int, what: str):
        """Refuse (ResourceError) ``more`` stored lattice states (the wake's share of the checkpoints) that do not fit
        the free device memory (CUDA) or the available host memory (CPU), before they are allocated."""
        need = more * self.lat.state_bytes(self.L_adj)
        free = resources.device_free(str(self.device), need)
        avail = resources.host_available() if free is None else free
        if need > avail:
            wake = self.sim.scene["aerodynamics.uvlm.wake_periods"]
            raise ResourceError(f"gradients of batch = {self.batch}{what}: {more} stored vortex-lattice states (wake "
                                f"of aerodynamics.uvlm.wake_periods = {wake}) need about {resources.fmt_bytes(need)}, "
                                f"{resources.fmt_bytes(avail)} available: "
                                "simulate fewer periods, a shorter wake or a larger checkpoint_every")  # fmt: skip

    def _spacing(self, nsteps, checkpoint_every) -> int:
        if checkpoint_every is None:
            return self.default_checkpoint_every(nsteps)
        if isinstance(checkpoint_every, (int, np.integer)) and not isinstance(checkpoint_every, bool) and (
                checkpoint_every >= 1):  # fmt: skip
            return int(checkpoint_every)
        raise GradientError(f"checkpoint_every = {checkpoint_every!r}: an integer >= 1 or None (automatic)")

    def _taped_step(self, x, l_state, weight, step: bool, step_grads, first: bool = False):
        """One tape: the lattice at x (from l_state), the record of x (weight, or None), the step x -> x_out when
        ``step``; the adjoints of x_out, L_out in, of x, L_in out (self.adj, self.L_adj)."""
        for g in step_grads:
            g.zero_()
        _copy_struct(self.x_in, x)
        _lattice_copy(self.L_in, l_state)
        if step:
            _set_grads(self.x_out, self.adj)
            for f in LATTICE_STATE_FIELDS:
                wp.copy(getattr(self.L_out, f).grad, getattr(self.L_adj, f))
        tape = _ReusedAdjointTape(self._adjoint_cache)
        with tape:
            self._lattice(self.x_in, self.L_in, self.L_out, first)
            if weight is not None:
                self._observe(self.x_in, weight)
            if step:
                self._step(self.x_in, self.x_out)
        tape.backward()
        _copy_grads(self.adj, self.x_in)
        for f in LATTICE_STATE_FIELDS:
            wp.copy(getattr(self.L_adj, f), getattr(self.L_in, f).grad)

    def backward(self, fw: _Forward, seeds: dict[str, np.ndarray]):
        """GradientEngine.backward with the lattice: the last record's tape, then the steps backwards (each with the
        lattice and the record of its start state), then the initial state's tape."""
        self._seed(seeds)
        for f in LATTICE_STATE_FIELDS:
            getattr(self.L_adj, f).zero_()
        self.lat.zero_core_grads()
        nsteps, k, rec = fw.nsteps, fw.k, fw.rec
        nseg = -(-nsteps // k)
        step_grads = [a.grad for t in self._taped for a in _arrays(t) if a.grad is not None]
        step_grads += [a.grad for a in self._taped_arrays] + [self.model_data.section_wrench.grad]
        self._taped_step(self.x_end, self.L_end, rec.get(nsteps), False, step_grads)
        for seg in reversed(range(nseg)):
            s0 = seg * k
            n = min(k, nsteps - s0)
            _copy_struct(self._seg[0], self._ck[seg])
            _lattice_copy(self._lseg[0], self._lck[seg])
            for j in range(n - 1):
                self._lattice(self._seg[j], self._lseg[j], self._lseg[j + 1])
                self._step(self._seg[j], self._seg[j + 1])
            for j in reversed(range(n)):
                self._taped_step(self._seg[j], self._lseg[j], rec.get(s0 + j), True, step_grads, s0 + j == 0)
        self._initial_adjoint(step_grads)
        return self._parameter_adjoints()


ENGINES["uvlm"] = UVLMGradientEngine  # GradientEngine(sim) of a Simulator under aerodynamics.model = "uvlm"
