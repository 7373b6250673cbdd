"""The vortex lattice (warpmoth/core/uvlm.py, kernels/uvlm.py) as the aerodynamic model of a Simulator
(``aerodynamics.model = "uvlm"``, issue 22).  Device code: kernels/aero_coupling.py.

Design
- **Lattice.** Both wings' membranes, the surface the USD export draws (viz/usd.py wing_surface_points): each section
  i's leading-edge point plus j/M of its chord along the section's membrane axis, deformed by the imposed strains;
  (N - 1) x M rings per wing (N = numerics.nodes, M = aerodynamics.uvlm.chordwise_panels); both wings are one
  lattice (each sees the other's bound and wake vorticity).  Vertex positions and velocities come from the node
  frames and body twists of an observation sweep, in the world frame (kernels/aero_coupling.py lattice_surface).
- **Loads.** The lattice's panel loads (unsteady Bernoulli with dGamma/dt, normal to the panels, no leading-edge
  suction: kernels/uvlm.py) summed per section (half of each adjacent strip, moment about the node origin) and
  divided by the trapezoid weight: the wrench density F-bar_i in node axes that the forward sweep adds to the section
  loads of eqs (25)-(26) (``Model.section_wrench``); Lambda (20), F_j, the thorax dynamics, the powers and the
  metrics then take it unchanged.  Observations report it in the *stationary* slot (``aero_stationary_root``,
  ``node_aero``, ``power_stationary``); the rotational and added-mass slots are zero (imposed wings; passive wings
  report the flat-plate added mass of the split below in the added-mass slot).
- **No double counting.** Under "uvlm" the quasi-steady stationary, rotational and added-mass terms are switched off
  (Model.aero_terms = 0, whatever aerodynamics.stationary / rotational / added_mass say; passive wings keep the
  flat-plate added mass, whose explicit counterpart is subtracted: the split below): the lattice's potential flow
  already holds the circulatory force of the translating wing (the bound circulation that satisfies no-penetration
  and the Kutta condition: the stationary term's attached-flow counterpart), the pitch-rate part of that circulation
  (the rotational term: no-penetration at every collocation point sees the section's rotation), and the
  non-circulatory reaction of the accelerated air (the added-mass term: the dGamma/dt part of the unsteady Bernoulli
  pressure, tested in tests/kernels/test_uvlm.py against Theodorsen's apparent mass).  With M_add = 0 in the section
  inertia nothing of the air is in M_j either (tests/core/test_uvlm_coupling.py: with the lattice's wrench zeroed the
  aerodynamic force and power are exactly zero; with rho = 0 the run equals the quasi-steady one at rho = 0).
- **Time coupling.** The lattice is solved once per time step, at the step's start state y_n (t_n: geometry,
  velocities, wake shed and convected by one row), and its wrench is held constant over the step's RK4 (or ROS2)
  stages (the Simulator's stages take Model.section_wrench as it is).  For imposed wings the loads an observation
  reports at t_n are exactly the lattice's loads at t_n, and tethered (or prescribed) the wing motion does not depend
  on the loads, so the coupling adds no error: the outputs converge in dt as the lattice does, at first order (mean
  lift, N = 8, M = 2, tethered, periods 2: 0.028147, 0.028585, 0.028781, 0.028876 N at 200, 400, 800, 1600 steps a
  period, differences shrinking x2.2, x2.1: one wake row per step).  In free flight the held loads are a
  first-order (in dt) forcing of the thorax; the added-mass part of the lattice's force is then explicit (lagged by
  up to one step), which is stable when the air's added mass is small against the mass it accelerates (the model
  problem below: below half of it): for imposed wings that is the whole moth (the wings' flat-plate added mass
  rho pi c^2/4 over the span, rho pi c_max^2 l / 6 for the elliptic chord, is 0.031 g per hawkmoth wing, 0.06 g for
  two against the moth's 1.8 g), measured stable and first-order convergent in tests/core/test_uvlm_coupling.py.
- **Passive wings: why the explicit added mass fails.** The lattice's added-mass reaction is its dGamma/dt pressure,
  dGamma/dt = c0 Gamma_n + c1 Gamma_n-1 + c2 Gamma_n-2 (BDF2, warpmoth/core/uvlm.py dgamma_dt_weights), each Gamma
  solved from the surface velocities at its step start: a function of the velocities up to t_n, held over the step,
  i.e. an explicit added mass in the wing's own modal dynamics. Model problem (one mode, structural mass m_s, lattice
  added mass m_L, held force -m_L D(v)_n, RK4 exact for a constant force): v_n+1 = v_n - mu (3 v_n - 4 v_n-1 + v_n-2)
  / 2, mu = m_L / m_s, characteristic polynomial z^3 + (3 mu / 2 - 1) z^2 - 2 mu z + mu / 2 (z = 1: the free drift),
  stable iff -1 <= mu <= 1/2 (a root z = -1 at mu = 1/2), whatever dt: no step size cures it. On the hawkmoth the
  flat-plate added mass lowers the held wing's first mode from 89 to 75 Hz (N = 8: m_a / m_s = (89 / 75)^2 - 1 = 0.41
  in that mode); the lattice's is about (1 + 1/M) times the 2-D flat plate's, less by the finite span. Measured with
  the explicit coupling (hawkmoth-passive, tethered, N = 8, M = 2, RK4, before the split; CPU): stable at rho = 1.2
  (two periods) and 1.4 (one period), first order in dt (mean lift of period 2: 0.044857, 0.045138, 0.045278 N at 640,
  1280, 2560 steps a period, differences 2.80e-4, 1.40e-4; modal coordinates at t/T = k/8: 3.32e-2, 1.68e-2), but
  diverged at rho = 1.6 (step 419 of 1000 a period), 2.0 (step 35), 2.4 (step 21; step 22 at 2000 steps a period: the
  dt-independent instability of the model problem) and 4.8 (step 8): sea-level air is within x1.33 of the edge.
- **Passive wings: the added-mass split** (Model.added_mass_split, kernels/aero_coupling.py section_wrench_density).
  The flat-plate added mass of the quasi-steady model stays in the sweeps exactly as there (kernels/aerodynamics.py:
  M_add in the section inertia, so in M_qq and M_j: implicit; its velocity part F_v in F-bar, at every stage), and the
  held wrench is the lattice's minus its flat-plate counterpart at t_n,
      F-bar_held = F_lat,n - F_cp,n,   F_cp,n = F_v(y_n) - M_add D(eta)_n,
  the quasi-steady added-mass force F_add = F_v - M_add eta_dot at t_n with the node acceleration replaced by D(eta)_n
  = c0 eta_n + c1 eta_n-1 + c2 eta_n-2: the lattice's own weights on the same step starts (eta the node twist in node
  axes; the wind's part of d(eta_r)/dt is in F_v, as in kernels/aerodynamics.py). *Nothing is counted twice:* at a
  stage state y the wing feels F_lat,n + [F_add(y) - F_cp,n] = F_lat,n + [F_v(y) - F_v(y_n)] - M_add [eta_dot(y) -
  D(eta)_n]; both brackets vanish as dt -> 0 (at first order: the held wrench makes the acceleration jump at every
  step start), so the coupled load is the lattice's, its added mass counted once: the flat plate's is added implicitly
  once and subtracted explicitly once. *Stable:* only (m_L - m_a) D(v) stays explicit, against m_s + m_a: the model
  problem with mu' = (m_L - m_a) / (m_s + m_a), stable iff m_L <= 1.5 m_a + 0.5 m_s, for any density while the
  lattice's added mass is at most 1.5 times the flat plate's (2-D: M >= 2; the finite span lowers it). Measured stable
  (N = 8, M = 2, 1000 steps a period, one period) at rho = 2.4, 4.8, 12 (max |q| 21.5, 26.0, 33.9 against 18.3 at
  1.2), and M = 1 at rho = 4.8 (640 steps), ROS2 at 100 steps a period, free flight. *Converges* at first order, the
  order of the held wrench and of the lattice itself (above; RK4's fourth order is the structure's with given loads):
  hawkmoth-passive tethered, N = 8, M = 2, mean lift of period 2: 0.044835, 0.045127, 0.045272 N at 640, 1280, 2560
  steps a period (differences 2.92e-4, 1.45e-4, x2.0; modal coordinates 3.25e-2, 1.62e-2, x2.0; extrapolated 0.04542
  N), within 2.2e-5, 1.1e-5, 0.6e-5 N of the explicit coupling (the same limit). tests/core/test_uvlm_passive.py (2 +
  2 modes, 200-800 steps a period): the explicit coupling diverges at rho = 2.4 (step 28), the split stays within
  twice the vacuum amplitude; mean lift and modal coordinates converge x2.2 per halved step; the coupled load minus
  the lattice's shrinks x3.0, x2.4 (1.9 % of the flat-plate added-mass force at 800 steps). *First steps:* no history
  at the first solve (D = 0: F_cp = F_v), Euler at the second, then BDF2; the lattice's impulsive start (fluid at
  rest, wing moving) reaches the wing in full, resisted by m_s + m_a (a velocity change -m_L v0 / (m_s + m_a), near an
  implicit coupling's -m_L v0 / (m_s + m_L); explicit: -m_L v0 / m_s). *Reports:* the stationary slot holds F_lat -
  F_cp, the added-mass slot the flat-plate force at the solved acceleration; their sum is the lattice's load at t_n
  plus the bracket at t_n (first order after the start, O(1/dt) in the first steps). Under "uvlm"
  aerodynamics.added_mass does not switch the split (the lattice holds the added mass either way); imposed wings have
  no split (M_add = 0, as above). The RK4 step check (warpmoth/core/stability.py) sees the split's modal mass (M_add
  included, as in the quasi-steady model) and refuses a too coarse step before the run's first lattice solve.
- **Wake.** Prescribed by default (the wake moves with the wind) and kept for 0.25 periods: in hover a prescribed
  wake stays in the stroke plane, and kept for a whole period the wings fly back through it (tethered hawkmoth,
  N = 8, M = 2, 40 steps: mean lift -0.009 N vs +0.022 N quasi-steady); the near wake of the current half-stroke
  gives 0.019-0.028 N over N = 8-16, M = 2-4, 40-160 steps a period (bench/uvlm_coupling.py).  The free wake
  (kernels/uvlm.py convect_wake, explicit Euler) has cores that grow with age (aerodynamics.uvlm.core_growth, Squire's
  delta; aerodynamics.uvlm.wake_core_fraction, the initial wake core reached at WAKE_CORE_RAMP_PERIODS): with fixed
  cores it went unstable in hover (N = 16, M = 4, 80 steps a period: lift spikes of +-0.8 N within two periods), with
  the defaults it is stable over 3 periods at 40-160 steps a period; a wake that still blows up is flagged
  (FLAG_DIVERGED: an induced speed above 50 x the largest surface speed) and its instance frozen (docs/uvlm.md).
- **Start.** Each run starts the lattice from rest (no bound circulation, no wake): the first step is an impulsive
  start (the added-mass spike of the wing already moving at t = 0; the period means skip the first period).  In free
  flight with initial.zero_momentum the thorax starts with zero structural momentum (M_add = 0 under "uvlm"); the
  impulsive start then hands the fluid its impulse and the body the opposite one.  (Passive wings: the zero
  impulse includes the flat-plate fluid impulse M_add eta_r of the split, while the lattice starts from rest.)
- **One trajectory.** The lattice advances with the simulation: a Simulator under "uvlm" steps one trajectory forward
  (each step or observation at the lattice's time reuses its solve, one step later advances it, a state at the
  lattice's start time restarts it from rest; any other time is refused by name); ``Simulator.run`` /
  ``run_metrics`` restart it from rest.  No CUDA graph capture (the lattice step
  is driven from the host), one time step for the whole batch.  Gradients: warpmoth/core/uvlm_gradients.py (the
  lattice's adjoint, imposed wings, prescribed wake, Bernoulli loads).
- **Resume.** :meth:`AeroCoupling.state_dict` / :meth:`AeroCoupling.load_state_dict` carry everything that passes
  from one solve to the next (:data:`STATE_VERSION`; the run checkpoints store it with every chunk,
  warpmoth/core/checkpoint.py, and a resumed run equals the uninterrupted one bitwise: tests/core/test_uvlm_resume.py).

Memory and cost per instance (K = 2 (N - 1) M unknowns, L = ceil(wake_periods x steps_per_period) wake rows): memory
:meth:`VortexLattice.memory_bytes` (s K^2 for the matrix plus s (K + 2 (N - 1) L + 6 N (L + 1)) per wake state, s = 8
or 4 bytes) plus this module's s (12 N (M + 1) + 24 N + 36 N a) buffers (a = 1 with passive wings; :func:`memory_bytes`,
checked before allocating; the node-storage sweep buffer it also keeps is an observation's); segment evaluations per
step: 4 K^2 (influence matrix) + K S_w (wake, S_w ~ 4 N L segments) and K^3/3 multiply-adds for the solve; a free wake
adds (4 K + S_w) 2 N (L + 1).  E.g. the hawkmoth (N = 32, M = 4, 200 steps a period, one period of wake): K = 248,
L = 200, ~0.9 MB and ~6.6e6 segment evaluations per step and instance.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpmoth.core import resources
from warpmoth.core.errors import CheckpointError, ResourceError, SceneError
from warpmoth.core.scene import ELASTIC_STRAINS
from warpmoth.core.state import allocate
from warpmoth.core.uvlm import UVLMLoads, VortexLattice, dgamma_dt_weights, lattice_memory_bytes, wake_rows_for
from warpmoth.kernels.aero_coupling import aero_coupling

# the shed wake reaches its initial core (aerodynamics.uvlm.wake_core_fraction of the mean chord) at this age, in
# periods (kernels/uvlm.py aged_core): the same age at any step down to 10 steps a period (so the model, not only its
# discretisation, is the same at every dt: the outputs converge in dt)
WAKE_CORE_RAMP_PERIODS = 0.1
# the layout of AeroCoupling.state_dict (a checkpoint of another layout is refused by this number)
STATE_VERSION = 1
# AeroCoupling.state_dict: device arrays of the lattice (``lattice._<name>``) that a later step reads before writing
# them (cores, the wake core's ramp, the flags: kept from step to step) or that its diagnostics read (the last step's
# geometry and loads: VortexLattice.geometry / induced_velocity, AeroCoupling.loads); the rest of the lattice's
# buffers (matrix, right-hand side, per-step inputs) are rewritten by every step before they are read
_LATTICE_ARRAYS = ("core", "wake_core", "wake_ramp", "growth_dt", "speed_bound", "ring", "colloc", "normal", "area",
                   "dp", "force", "apply", "couple", "sec_f", "sec_m", "strip_f", "tot_f", "tot_m", "mpts")  # fmt: skip


def _passive(scene) -> bool:
    """Whether a strain of ``scene`` is passive (the added-mass split of the module docstring is then on)."""
    return any(scene[f"{e}.model"] == "passive" for e in ELASTIC_STRAINS)


def memory_bytes(scene, batch: int) -> int:
    """Device bytes of the lattice of ``batch`` instances of ``scene`` (two states; warpmoth/core/uvlm.py
    lattice_memory_bytes, the count VortexLattice.memory_bytes gives) plus the coupling's buffers, before anything is
    allocated: per instance s [12 N (M + 1) + 24 N + 36 N a] (s = 8 or 4; a = 1 with passive strains: the added-mass
    split's three steps of node twists, else 0)."""
    s = 8 if scene["numerics.precision"] == "float64" else 4
    N, M, W = int(scene["numerics.nodes"]), int(scene["aerodynamics.uvlm.chordwise_panels"]), 2
    L = wake_rows_for(float(scene["aerodynamics.uvlm.wake_periods"]), int(scene["numerics.steps_per_period"]))
    own = s * (12 * N * (M + 1) + 24 * N + 36 * N * int(_passive(scene)))
    return lattice_memory_bytes(batch, N, M, W, L, s) + int(batch) * own


def check_memory(scene, batch: int, device: str):
    """Refuse a lattice that cannot fit (device memory on CUDA, host memory on the CPU), naming the keys to lower."""
    need = memory_bytes(scene, batch)
    free = resources.device_free(device, need)
    avail = free if free is not None else resources.host_available()
    if need > avail:
        raise ResourceError(
            f"aerodynamics.model = 'uvlm': the vortex lattices of batch = {batch} need about "
            f"{resources.fmt_bytes(need)} ({resources.fmt_bytes(need / batch)} per instance: numerics.nodes = "
            f"{scene['numerics.nodes']}, aerodynamics.uvlm.chordwise_panels = "
            f"{scene['aerodynamics.uvlm.chordwise_panels']}, aerodynamics.uvlm.wake_periods = "
            f"{scene['aerodynamics.uvlm.wake_periods']}), {device} has {resources.fmt_bytes(avail)}: use a smaller "
            "batch, fewer panels or a shorter wake"
        )


class AeroCoupling:
    """The vortex lattice of a Simulator's batch and the section wrench it writes into ``sim.model_data`` (module
    docstring).  ``ensure(state)`` before a step or an observation of ``state``."""

    def __init__(self, sim):
        scene, model = sim.scene, sim.model
        self.sim = sim
        self.B, self.N = model.batch, model.nodes
        self.M = int(scene["aerodynamics.uvlm.chordwise_panels"])
        self.wake_rows = wake_rows_for(float(scene["aerodynamics.uvlm.wake_periods"]), model.steps_per_period)
        self.dt = float(model.arrays["dt"][0])
        self.split = bool(model.added_mass_split)  # passive wings: the added-mass split (module docstring)
        check_memory(scene, self.B, sim.device)
        self.lattice = VortexLattice(
            batch=self.B, sections=self.N, chordwise=self.M, wings=2, wake_rows=self.wake_rows,
            free_wake=scene["aerodynamics.uvlm.wake"] == "free",
            core_fraction=float(scene["aerodynamics.uvlm.core_fraction"]),
            wake_core_fraction=float(scene["aerodynamics.uvlm.wake_core_fraction"]),
            core_growth=float(scene["aerodynamics.uvlm.core_growth"]),
            wake_core_ramp_time=WAKE_CORE_RAMP_PERIODS * self.dt * model.steps_per_period,
            loads=scene["aerodynamics.uvlm.loads"], precision=model.precision, device=sim.device,
            fast_math=bool(scene["aerodynamics.uvlm.fast_math"]),
        )  # fmt: skip
        S, dev, B, N, M = sim.scalar_type, sim.device, self.B, self.N, self.M
        self.kernels = aero_coupling(S)
        self.sweep = allocate(sim.structs.SweepOutput, dev, B, N, **sim._modal_shapes)
        self.observation = allocate(sim.structs.Observation, dev, B)
        vec3, mat33 = sim.vec3, sim.mat33
        self.X = wp.zeros((B, 2 * N * (M + 1)), dtype=vec3, device=dev)
        self.Xdot = wp.zeros((B, 2 * N * (M + 1)), dtype=vec3, device=dev)
        self.node_point = wp.zeros((B, 2 * N), dtype=vec3, device=dev)
        self.node_frame = wp.zeros((B, 2, N), dtype=mat33, device=dev)
        # the added-mass split: the node twists at the last three solves (ring buffer; a stand-in without the split)
        shape = (B, 2, N) if self.split else (1, 1, 1)
        self.eta_hist = [wp.zeros(shape, dtype=sim.vec6, device=dev) for _ in range(3)]
        self.loads = None
        self.reset()

    def memory_bytes(self) -> int:
        """Device bytes of the lattice (two states) and of this coupling's buffers, for the whole batch."""
        s = 8 if self.sim.model.precision == "float64" else 4
        B, N, M = self.B, self.N, self.M
        return self.lattice.memory_bytes() + s * B * (2 * 3 * 2 * N * (M + 1) + 3 * 2 * N + 9 * 2 * N
                                                      + 3 * 6 * 2 * N * int(self.split))  # fmt: skip

    def reset(self):
        """Start the lattice from rest (no circulation, no wake) at the next ``ensure``."""
        self.states = [self.lattice.new_state(), self.lattice.new_state()]
        self.lattice.flags.zero_()
        for a in self.eta_hist:
            a.zero_()
        self.dt = float(self.sim.model.arrays["dt"][0])  # Simulator.set_params may give a new (uniform) frequency
        # the cores are sized from each instance's geometry at its first step (warpmoth/core/uvlm.py): new designs
        # (set_params) get their own, the same design the same again; the wake's core ramp is a time in periods
        self.lattice.reset_cores()
        self.lattice.wake_core_ramp_time = WAKE_CORE_RAMP_PERIODS * self.dt * self.sim.model.steps_per_period
        self.time = None
        self.start = None
        self.solves = 0

    def ensure(self, state):
        """Make ``sim.model_data.section_wrench`` the lattice's wrench at ``state``'s time: nothing if the lattice is
        there already, one lattice step if ``state`` is one time step after it (or the lattice is at rest), a restart
        from rest if ``state`` is at the time the lattice started from (a new trajectory), otherwise a SceneError (the
        lattice cannot go back or skip steps)."""
        t = float(np.max(state.t.numpy()))
        if self.time is not None and abs(t - self.time) > 1e-2 * self.dt and abs(t - self.start) <= 1e-2 * self.dt:
            self.reset()  # a new trajectory from the start time (trim, hover and optimize loops): from rest again
        if self.time is None:
            self.dt = float(self.sim.model.arrays["dt"][0])
            self.start = t
        else:
            if abs(t - self.time) <= 1e-2 * self.dt:
                return
            if abs(t - (self.time + self.dt)) > 1e-2 * self.dt:
                raise SceneError(
                    f"aerodynamics.model = 'uvlm': a step or observation at t = {t:.9g} s, but the vortex lattice is "
                    f"at t = {self.time:.9g} s and advances one step ({self.dt:.6g} s) at a time along one trajectory "
                    "(re-stepping from an earlier state is not supported: start a new run, Simulator.run)"
                )
        self.solve(state)
        self.time = t

    def solve(self, state):
        """One lattice step at ``state``: the node frames (observation sweep and joint poses), the lattice geometry,
        the bound circulation, the loads, the shed wake; then F-bar into ``sim.model_data.section_wrench``."""
        sim, k, B, N, M, dev = self.sim, self.kernels, self.B, self.N, self.M, self.sim.device
        sim._launch_sweep(state, self.sweep, store_nodes=True)
        wp.launch(sim.thorax_kernels.observe, dim=B, device=dev,
                  inputs=[sim.model_data, int(sim.model.mode), sim.control.data, state.data, self.sweep,
                          sim._prescribed], outputs=[self.observation])  # fmt: skip
        wp.launch(k.lattice_surface, dim=(B, 2 * N * (M + 1)), device=dev,
                  inputs=[sim.model_data, state.data, self.sweep, self.observation, M],
                  outputs=[self.X, self.Xdot, self.node_point, self.node_frame])  # fmt: skip
        s_in, s_out = self.states
        model = sim.model
        self.loads = self.lattice.step(
            s_in, s_out, self.X, self.Xdot, wind=model.value("environment.wind"), rho=model.arrays["air_density"],
            dt=self.dt, moment_points=self.node_point,
        )  # fmt: skip
        self.states = [s_out, s_in]
        c, n, S = self.split_weights(), self.solves, sim.scalar_type
        er = self.eta_hist
        wp.launch(k.section_wrench_density, dim=(B, 2, N), device=dev,
                  inputs=[sim.model_data, self.loads.section_force, self.loads.section_moment, self.node_frame,
                          self.lattice.flags, S(float("nan")), int(self.split), self.sweep.node_Ma,
                          self.sweep.node_Fav, self.sweep.node_eta, er[(n - 1) % 3], er[(n - 2) % 3],
                          S(c[0]), S(c[1]), S(c[2])],
                  outputs=[sim.model_data.section_wrench, er[n % 3]])  # fmt: skip
        self.solves += 1

    def split_weights(self) -> tuple[float, float, float]:
        """(c0, c1, c2) of the added-mass split's D(eta) at this solve (module docstring): zero at the first solve
        (no history), the lattice's Euler weights at the second, then its dGamma/dt weights (BDF2 by default)."""
        if not self.split or self.solves == 0:
            return 0.0, 0.0, 0.0
        return dgamma_dt_weights(self.dt, self.dt if self.solves >= 2 else 0.0, self.lattice.time_derivative)

    def geometry(self) -> dict[str, np.ndarray]:
        """Host copies of the last solve's lattice vertices and velocities [B, 2, N, M + 1, 3] (world frame)."""
        shape = (self.B, 2, self.N, self.M + 1, 3)
        return {"X": self.X.numpy().reshape(shape).astype(np.float64),
                "Xdot": self.Xdot.numpy().reshape(shape).astype(np.float64)}  # fmt: skip

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, np.ndarray]:
        """Host copies of everything that carries over from one solve to the next (module docstring, Resume): the
        lattice's current state (bound circulation of the last two steps, wake points and strengths, n_wake, steps,
        dt; the other ping-pong state is written whole by the next step before it is read, kernels/uvlm.py
        convect_wake / shed_wake_strengths: not kept), its per-instance cores, wake-core ramp and flags with their
        bookkeeping (``_core_set``, ``_wake_core_set``, ``_rw0``, ``_ramp_dt``, wake_core_ramp_time), the last step's
        geometry and loads (diagnostics), this coupling's time / start / solves / dt, the held wrench
        (``model_data.section_wrench``: the next step at the same time reuses it), the added-mass split's
        ``eta_hist`` and the Simulator's modal accelerations ``_qdd`` (the solve's sweep reads them).  Every entry is
        a numpy array (0-d for scalars; None as NaN); the keys, shapes and dtypes depend only on the scene and batch
        (:meth:`load_state_dict` checks them against this coupling's)."""
        lat, st = self.lattice, self.states[0]
        nan = float("nan")
        out = {
            "version": np.array(STATE_VERSION, dtype=np.int64),
            "time": np.array(nan if self.time is None else self.time, dtype=np.float64),
            "start": np.array(nan if self.start is None else self.start, dtype=np.float64),
            "solves": np.array(self.solves, dtype=np.int64),
            "dt": np.array(self.dt, dtype=np.float64),
            "section_wrench": self.sim.model_data.section_wrench.numpy(),
            "qdd": self.sim._qdd.numpy(),
            "X": self.X.numpy(), "Xdot": self.Xdot.numpy(), "node_point": self.node_point.numpy(),
            "node_frame": self.node_frame.numpy(),
            **{f"eta_hist{i}": a.numpy() for i, a in enumerate(self.eta_hist)},
            "gamma": st.gamma.numpy(), "gamma_prev": st.gamma_prev.numpy(), "wake_points": st.wake_points.numpy(),
            "wake_gamma": st.wake_gamma.numpy(), "n_wake": np.array(st.n_wake, dtype=np.int64),
            "steps": np.array(st.steps, dtype=np.int64), "state_dt": np.array(st.dt, dtype=np.float64),
            "flags": lat.flags.numpy(),
            **{f"lattice_{n}": getattr(lat, f"_{n}").numpy() for n in _LATTICE_ARRAYS},
            "core_set": np.array(lat._core_set), "wake_core_set": np.array(lat._wake_core_set),
            "rw0": np.asarray(getattr(lat, "_rw0", np.zeros(self.B)), dtype=np.float64).reshape(self.B).copy(),
            "ramp_dt": np.array(nan if getattr(lat, "_ramp_dt", None) is None else lat._ramp_dt, dtype=np.float64),
            "wake_core_ramp_time": np.array(lat.wake_core_ramp_time, dtype=np.float64),
        }  # fmt: skip
        return out

    def load_state_dict(self, d: dict, where: str = "state"):
        """Set this coupling (and its lattice) to a :meth:`state_dict` of a coupling of the same scene and batch: the
        next ``ensure`` goes on from it as the saved coupling would have.  Refused (CheckpointError, corrupt, naming
        the entry) before anything is changed: another version, a missing or unknown entry, another shape or dtype
        than this coupling's, or bookkeeping that is not one this coupling reaches (n_wake = min(steps, wake rows):
        VortexLattice.step sheds one row a step and keeps at most wake_rows; steps = solves: one lattice step per
        solve; a time without a start or before it).  The runner checks that the time is the thorax state's."""

        def refuse(what):
            raise CheckpointError(f"{where}: the vortex-lattice state {what}: not what this run writes (written by "
                                  "another version, re-forged or damaged): remove it (CLI: --restart)",
                                  corrupt=True)  # fmt: skip

        mine = self.state_dict()
        if "version" in d and not (np.shape(d["version"]) == () and np.asarray(d["version"]).dtype.kind in "iu"
                                   and int(d["version"]) == STATE_VERSION):  # fmt: skip
            refuse(f"has version = {short_value(d['version'])}, this warpmoth reads version {STATE_VERSION}")
        missing, unknown = sorted(set(mine) - set(d)), sorted(set(d) - set(mine))
        if missing or unknown:
            refuse(f"lacks {missing}" if missing else f"has unknown entries {unknown}")
        for k, ref in mine.items():
            v = np.asarray(d[k])
            if v.shape != ref.shape or v.dtype != ref.dtype:
                refuse(f"entry '{k}' has shape {v.shape} and dtype {v.dtype}, this run's is {ref.shape} {ref.dtype}")
        solves, steps, n_wake = int(d["solves"]), int(d["steps"]), int(d["n_wake"])
        time, start = float(d["time"]), float(d["start"])
        if solves < 0 or steps != solves:
            refuse(f"has solves = {solves}, steps = {steps}: must be equal and >= 0")
        if n_wake != min(steps, self.wake_rows):
            refuse(f"has n_wake = {n_wake}: must be min(steps, wake rows) = {min(steps, self.wake_rows)}")
        if (solves > 0) != np.isfinite(time) or np.isfinite(time) != np.isfinite(start) or time < start:
            refuse(f"has time = {time!r}, start = {start!r} after {solves} solves: both finite (time >= start) once "
                   "solved, else both NaN")  # fmt: skip
        if not (np.isfinite(float(d["dt"])) and float(d["dt"]) > 0):
            refuse(f"has dt = {float(d['dt'])!r}: must be a finite number > 0")
        lat, st = self.lattice, self.states[0]
        self.time, self.start = (time, start) if solves > 0 else (None, None)
        self.solves, self.dt = solves, float(d["dt"])
        self.sim.model_data.section_wrench.assign(d["section_wrench"])
        self.sim._qdd.assign(d["qdd"])
        for name in ("X", "Xdot", "node_point", "node_frame"):
            getattr(self, name).assign(d[name])
        for i, a in enumerate(self.eta_hist):
            a.assign(d[f"eta_hist{i}"])
        for name in ("gamma", "gamma_prev", "wake_points", "wake_gamma"):
            getattr(st, name).assign(d[name])
        st.n_wake, st.steps, st.dt = n_wake, steps, float(d["state_dt"])
        lat.flags.assign(d["flags"])
        for n in _LATTICE_ARRAYS:
            getattr(lat, f"_{n}").assign(d[f"lattice_{n}"])
        lat._core_set, lat._wake_core_set = bool(d["core_set"]), bool(d["wake_core_set"])
        lat._rw0 = np.array(d["rw0"], dtype=np.float64)
        lat._ramp_dt = None if np.isnan(float(d["ramp_dt"])) else float(d["ramp_dt"])
        lat.wake_core_ramp_time = float(d["wake_core_ramp_time"])
        self.loads = None if solves == 0 else UVLMLoads(
            panel_force=lat._force, panel_dp=lat._dp, panel_point=lat._apply, panel_couple=lat._couple,
            section_force=lat._sec_f, section_moment=lat._sec_m, strip_force=lat._strip_f, total_force=lat._tot_f,
            total_moment=lat._tot_m, gamma=st.gamma, flags=lat.flags)  # fmt: skip


def short_value(v) -> str:
    r = repr(np.asarray(v).tolist())
    return r if len(r) <= 40 else r[:37] + "..."
