"""The solver: the mixed continuous-discrete step of sec. VI of Belkhiri, Porez & Boyer (2012) for a batch of
instances (``step``, ``advance``) and its observation (``observe``), Newton-style: a static
:class:`~warpmoth.core.model.Model`, :class:`~warpmoth.core.state.State` in and out, a
:class:`~warpmoth.core.control.Control` input; the run loops are in :mod:`warpmoth.core.runner`.

Per RK4 stage the device runs, with no host round trip, wing_forward_sweep over (instance, wing) (eqs 17-19: the
terms M_j, F_j in the thorax frame) and rk4_stage / rk4_finish over instances (M0+ (11), F0+ (12), the solve (10)).
An observation re-runs the sweep with node storage, ``observe`` (eta_dot_o, F_j, joint torques, momentum) and, when
asked, the backward sweep (20) for the internal wrench Lambda.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import warp as wp

from warpmoth.core import resources, runner, stability
from warpmoth.core.aero_coupling import AeroCoupling
from warpmoth.core.control import Control, check_state
from warpmoth.core.errors import DeviceError
from warpmoth.core.frames import euler_zyx_to_quat, node_accelerations, node_world, quat_to_matrix  # noqa: F401
from warpmoth.core.gradients import GradientEngine, check_gradient_request
from warpmoth.core.layout import STAGE_RATES, STAGE_STATES, STEP_SWEEPS, modal_sweep_shapes
from warpmoth.core.model import Model
from warpmoth.core.result import Result, period_weights_from_steps  # noqa: F401  (re-exported)
from warpmoth.core.runner import RunInterrupted  # noqa: F401  (re-exported)
from warpmoth.core.scene import Scene, SceneError, load_scene
from warpmoth.core.stability import MAX_STEPS  # noqa: F401  (re-exported)
from warpmoth.core.state import Observation, ObservationBuffers, State, allocate, modal_shape  # noqa: F401
from warpmoth.core.uvlm_gradients import check_lattice_gradient  # (and registers the lattice's GradientEngine)
from warpmoth.core.warp_init import quiet_warp_logs
from warpmoth.kernels import backward_sweep, forward_sweep, scalar_types, thorax_dynamics
from warpmoth.kernels.data import AeroModel, Mode, device_types
from warpmoth.kernels.generalized_dynamics import generalized_dynamics
from warpmoth.kernels.metrics import metrics as metric_kernels
from warpmoth.kernels.spatial import load_kernels, path_parts

_initialised = False

quiet_warp_logs(wp)


def _init_warp():
    global _initialised
    if not _initialised:
        wp.init()
        _initialised = True


def _check_device(device: str) -> str:
    _init_warp()
    names = [d.alias for d in wp.get_devices()]
    if device == "cuda" and not any(n.startswith("cuda") for n in names):
        raise DeviceError(f"device = 'cuda': no CUDA device available here (devices: {', '.join(names)})")
    if device != "cuda" and device not in names:
        raise DeviceError(f"device = {device!r}: must be one of {', '.join(names + ['cuda'])}")
    return device


class Simulator:
    """Batched simulator of B moth instances (Newton-style: a static Model, ping-pong States, ``step``).

    >>> sim = Simulator(load_scene("hawkmoth"), batch=4, params={"kinematics.flap.amplitude_deg": [50, 55, 60, 65]})
    >>> res = sim.run(periods=2)
    """

    def __init__(
        self, scene: Scene | str = "hawkmoth", batch: int = 1, device: str = "cpu", params: dict[str, Any] | None = None
    ):
        if isinstance(scene, str):
            scene = load_scene(scene)
        if not isinstance(scene, Scene):
            raise SceneError(f"scene = {scene!r}: must be a Scene (warpmoth.load_scene) or a scene name/path")
        self.device = _check_device(device)
        resources.check_simulator(scene, batch, self.device)  # refuse what cannot fit before allocating anything
        self.model = Model(scene, batch, params)
        self.scene = scene
        self.scalar_type = wp.float64 if self.model.precision == "float64" else wp.float32
        self.np_dtype = np.float64 if self.scalar_type == wp.float64 else np.float32
        S, B, N = self.scalar_type, self.model.batch, self.model.nodes
        self.vec3, self.vec4, self.vec6, self.mat33, self.mat66 = scalar_types(S)
        # numerics.fast_math: the stage sweep's fast-math build (CUDA float32 only; float64 and the CPU ignore it)
        self.fast_math = bool(scene["numerics.fast_math"]) and wp.get_device(self.device).is_cuda and S == wp.float32
        self.forward_kernels = forward_sweep(S, fast_math=self.fast_math)
        self.thorax_kernels = thorax_dynamics(S)
        self.backward_kernels = backward_sweep(S)
        structs = self.structs = device_types(S)
        dev = self.device
        # passive wings: the generalized-dynamics sweep of this modal layout (kernels/generalized_dynamics.py)
        # (numerics.fast_math: the scene-law build's fast-math module, as the stage sweep's)
        passive = self.model.passive
        self.modal_kernels = generalized_dynamics(S, self.model.modes, fast_math=self.fast_math) if passive else None
        # the kernel modules compile in parallel on first use; the general sweep (control input, modal segments of
        # passive strains) only when a passive wing needs it for its observations (or a control is engaged: lazily)
        metric_kernels(S)  # built before the load: a kernel added to a loaded module would recompile all of it
        extra = [self.modal_kernels.module] if self.model.passive else []
        self._split_sweep = wp.get_device(dev).is_cuda  # CUDA: the stage and observation sweeps are two builds
        self._metrics_pass = self._split_sweep  # CUDA: run_metrics observes by the metrics path (_metrics_observation)
        # A kinematic thorax: tethered, or moving at its prescribed twist, with imposed wings (no modal state).  Its
        # RK4 stage rates are exactly zero for eta_dot_o (kernels/thorax_dynamics.py thorax_acceleration) and
        # (R V, q (x) Omega / 2) of the state itself for p, q: no sweep enters them, so a step sweeps once, at its
        # last stage (whose wing wrenches and node speeds the divergence check reads), not four times; the results
        # are the same bits (tests/core/test_kinematic_thorax.py).
        self._kinematic_thorax = self.model.mode != Mode.FREE and not self.model.passive
        load_kernels(S, dev, extra=extra,
                     parts=path_parts(self.model.passive, scene["numerics.integrator"], self._split_sweep,
                                      self.fast_math))
        self.model_data = self.model.device(S, dev)  # kernels/data.py Model: one named array per parameter
        self.integrator = self.scene["numerics.integrator"]
        mshape = modal_shape(B, self.model.n_modes)
        modal = modal_sweep_shapes(self.model.n_modes, B)
        self.control = Control(self)  # control input (warpmoth/core/control.py): the scene's laws until set_control
        # step buffers: the sweeps of the 4 RK4 stages (no node storage), the stage states y2..y4, the rates k1..k3
        self._sweeps = [allocate(structs.SweepOutput, dev, B, 1, **modal) for _ in range(STEP_SWEEPS)]
        self._stage = [self.new_state() for _ in range(STAGE_STATES)]
        self._rates = [allocate(structs.StageRates, dev, B, wing_q=mshape, wing_qd=mshape) for _ in range(STAGE_RATES)]
        self._qdd = wp.zeros(mshape, dtype=S, device=dev)  # modal accelerations of the observation sweep
        # the last observation: sweep with node storage, observation, internal wrench
        self.observation_buffers = ObservationBuffers(
            sweep=allocate(structs.SweepOutput, dev, B, N, **modal),
            observation=allocate(structs.Observation, dev, B),
            internal_wrench=allocate(structs.InternalWrench, dev, B, N),
        )
        self._prescribed = wp.zeros(B, dtype=self.vec6, device=dev)
        self._modal_shapes = modal
        # aerodynamics.model = "uvlm": the vortex lattice writing model_data.section_wrench (core/aero_coupling.py)
        self.aero = AeroCoupling(self) if self.model.aero_model == AeroModel.UVLM else None
        self._pong = None
        self._graph = None
        self._record_pairs = None  # run_metrics: its state, sums and captured record-pair graphs (core/runner.py)

    # ------------------------------------------------------------------ state
    def new_state(self) -> State:
        """A zeroed State of this simulator's batch, precision and modal layout."""
        return State(self.model.batch, self.device, self.scalar_type, self.model.n_modes)

    def initial_state(self) -> State:
        """Thorax at initial.position / initial.euler_deg; twist initial.twist (free, prescribed) or zero (tethered),
        or in free flight with initial.zero_momentum the twist of zero total impulse of body + fluid
        (``zero_impulse_twist``)."""
        B = self.model.batch
        st = self.new_state()
        if self.model.passive:  # wings at their rest strain (and its rate) at t = 0
            q0, qd0 = self.model.rest_modal_state(np.zeros(B))
            st.wing_q.assign(q0.astype(self.np_dtype))
            st.wing_qd.assign(qd0.astype(self.np_dtype))
        pos = self.model.value("initial.position")
        eul = np.deg2rad(self.model.value("initial.euler_deg"))
        q = np.stack([euler_zyx_to_quat(*e) for e in eul])
        st.p.assign(pos.astype(self.np_dtype))
        st.q.assign(q.astype(self.np_dtype))
        if self.model.mode != Mode.TETHERED and not self.model.zero_momentum:
            st.eta.assign(self.model.value("initial.twist").astype(self.np_dtype))
        if self.model.zero_momentum:
            sweep = self.observation_buffers.sweep
            self._launch_sweep(st, sweep, store_nodes=True)
            wp.launch(self.thorax_kernels.zero_impulse_twist, dim=B, device=self.device,
                      inputs=[self.model_data, sweep], outputs=[st.eta])  # fmt: skip
        return st

    # ------------------------------------------------------------------ step
    def _launch_sweep(self, st: State, sweep, store_nodes: bool = False, control=None, kernel=None):
        """The imposed-strain forward sweep (kernels/forward_sweep.py); passive strains use the modal state of ``st``
        and the modal accelerations ``self._qdd`` (set by the observation's modal solve).  ``kernel``: one of the
        fast path's builds chosen by the caller (the metrics observation's)."""
        c = control or self.control
        fk = self.forward_kernels
        if kernel is None:
            if self._general_sweep(c):
                kernel = fk.wing_forward_sweep_general
            elif self._split_sweep:
                kernel = fk.wing_forward_sweep_store if store_nodes else fk.wing_forward_sweep_stage
            else:
                kernel = fk.wing_forward_sweep
        buf = self.observation_buffers  # read / written by the metrics observation's second pass only
        wp.launch(kernel, dim=(self.model.batch, 2), device=self.device,
                  inputs=[self.model_data, int(store_nodes), c.data, st.data, self._qdd, buf.observation],
                  outputs=[sweep, buf.internal_wrench])  # fmt: skip

    def _general_sweep(self, control) -> bool:
        """Whether the sweeps of ``control`` use the general builds (control input engaged, passive wings) rather
        than the fast path's (compile-time variants of one kernel source)."""
        return control.engaged or self.model.passive

    def _stage_sweep(
        self, st: State, sweep, shift=None, shift_scale: float = 0.0, gamma: float = 0.0, control=None, mass=False
    ):
        """The sweep whose terms a time-integration stage needs: imposed strains, the forward sweep; passive wings,
        the generalized dynamics (articulated M_j+, F_j+ and the modal map; ROS2: ``gamma``, ``shift``)."""
        if self.modal_kernels is None:
            self._launch_sweep(st, sweep, control=control)
            return
        c, S = control or self.control, self.scalar_type
        kernels = generalized_dynamics(S, self.model.modes, True) if c.engaged else self.modal_kernels
        wp.launch(kernels.wing_modal_sweep, dim=(self.model.batch, 2), device=self.device,
                  inputs=[self.model_data, c.data, st.data, shift if shift is not None else self._rates[0],
                          S(shift_scale), S(gamma), int(mass)], outputs=[sweep])  # fmt: skip

    def set_params(self, params: dict[str, np.ndarray] | None):
        """Give this Simulator new per-instance scene values in place (the device arrays keep their addresses, so
        captured graphs stay valid); the control input returns to its defaults (the new scene values)."""
        m = Model(self.scene, self.model.batch, params)
        new = m.device(self.scalar_type, self.device)
        for name, var in new._cls.vars.items():
            if isinstance(var.type, wp.array):
                wp.copy(getattr(self.model_data, name), getattr(new, name))
        self.model = m
        self.control.reset()

    def set_control(self, state: State, duration=None, mask=None, **values):
        """Change control parameters from ``state``'s time on (``Control.set``, warpmoth/control.py): a C2 transition
        over ``duration`` (default one period) to the given values (host units, e.g. ``flap_amplitude_deg=62``)."""
        self.control.set(state, duration=duration, mask=mask, **values)

    def step(self, state_in: State, state_out: State, control=None):
        """One time step of every instance: state_in -> state_out (state_in is not modified).  RK4, or with
        numerics.integrator = "ros2" the Rosenbrock W-method ROS2 (kernels/generalized_dynamics.py); ``control``: a
        :class:`~warpmoth.core.control.Control` (default ``self.control``)."""
        self._check_step_args(state_in, state_out, control)
        if self.integrator == "ros2":
            self._step_ros2(state_in, state_out, control)
            return
        if self.aero is not None:  # the lattice's wrench at the step's start, held over the stages
            self.aero.ensure(state_in)
        B, dev, S = self.model.batch, self.device, self.scalar_type
        y = state_in
        cs = (0.5, 0.5, 1.0)
        ys = y  # the stage state whose derivative is evaluated
        for k in range(3):
            sweep = self._sweeps[k]
            if not self._kinematic_thorax:  # (a kinematic thorax's stage rates do not read the sweep)
                self._stage_sweep(ys, sweep, control=control)
            nxt = self._stage[k]
            wp.launch(self.thorax_kernels.rk4_stage, dim=B, device=dev,
                      inputs=[self.model_data, y.data, ys.data, sweep, S(cs[k])],
                      outputs=[self._rates[k], nxt.data])  # fmt: skip
            ys = nxt
        sweep = self._sweeps[3]
        self._stage_sweep(ys, sweep, control=control)  # also the divergence check's (rk4_finish: step_ok)
        k1, k2, k3 = self._rates
        wp.launch(self.thorax_kernels.rk4_finish, dim=B, device=dev,
                  inputs=[self.model_data, y.data, ys.data, sweep, k1, k2, k3], outputs=[state_out.data])  # fmt: skip

    ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)  # L-stable ROS2 (Verwer et al. 1999)

    def _step_ros2(self, state_in: State, state_out: State, control=None):
        """ROS2: k1 = W^-1 F(y0), k2 = W^-1 (F(y0 + h k1) - 2 k1), y1 = y0 + 3/2 h k1 + 1/2 h k2 (W = 1 outside the
        modal rows of passive wings)."""
        if self.aero is not None:
            self.aero.ensure(state_in)
        B, dev, S, g = self.model.batch, self.device, self.scalar_type, self.ROS2_GAMMA
        k1, ys = self._rates[0], self._stage[0]
        self._stage_sweep(state_in, self._sweeps[0], None, 0.0, g, control)
        wp.launch(self.thorax_kernels.ros2_stage, dim=B, device=dev,
                  inputs=[self.model_data, state_in.data, self._sweeps[0], S(g)], outputs=[k1, ys.data])  # fmt: skip
        self._stage_sweep(ys, self._sweeps[1], k1, 2.0, g, control)
        wp.launch(self.thorax_kernels.ros2_finish, dim=B, device=dev,
                  inputs=[self.model_data, state_in.data, ys.data, self._sweeps[1], k1, S(g)],
                  outputs=[state_out.data])  # fmt: skip

    def advance(self, state: State, n: int, use_graph: bool = True) -> State:
        """Advance ``state`` by n steps in place (ping-pong through an internal buffer).  With ``use_graph`` the step
        pair is captured once as a graph (CUDA graph on GPUs, Warp's CPU graph on the CPU) and replayed, so there is
        no launch overhead and no host synchronisation inside the loop."""
        if not isinstance(n, (int, np.integer)) or isinstance(n, (bool, np.bool_)):
            raise SceneError(f"advance: n = {n!r}: must be an integer number of steps (<= 0: none)")
        check_state(self, state, "state")
        if n <= 0:
            return state
        self.check_step_size()  # about the initial state: once per model
        if self._pong is None:
            self._pong = self.new_state()
        if use_graph and n >= 2 and self.aero is None:  # the lattice step is host-driven: no capture under uvlm
            key = (id(state), self.control.engaged)  # an engaged control switches to the general kernel builds
            if self._graph is None or self._graph[0] != key:
                with wp.ScopedCapture(device=self.device) as cap:
                    self.step(state, self._pong)
                    self.step(self._pong, state)
                self._graph = (key, cap.graph, state)
            for _ in range(n // 2):
                wp.capture_launch(self._graph[1])
            n -= 2 * (n // 2)
        for _ in range(n):
            self.step(state, self._pong)
            state.assign(self._pong)
        return state

    def gradients(self, metric, params, periods: float, record_every: int = 1, checkpoint_every: int | None = None):
        """d(metric)/d(param) of every instance from one backward pass ({param: array [B]}; a list of metrics:
        {metric: ...}): period means of ``run_metrics`` over ``periods``, reverse mode through the step loop with
        checkpoints every ``checkpoint_every`` steps (warpmoth/core/gradients.py).  The differentiable kernels
        compile on the first call."""
        check_gradient_request(metric, params, periods)  # before the engine is built (compiles, allocates)
        if self.aero is not None:  # the lattice's adjoint (warpmoth/core/uvlm_gradients.py): refused by name first
            check_lattice_gradient(self.scene)
        if getattr(self, "_gradient_engine", None) is None or self._gradient_engine.model is not self.model:
            self._gradient_engine = GradientEngine(self)
        return self._gradient_engine.gradients(metric, params, periods, record_every, checkpoint_every)

    # ------------------------------------------------------------------ observation
    def _metrics_observation(self, internal_wrench: bool, metrics_only: bool, prescribed) -> bool:
        """Whether an observation takes the metrics path: the per-wing sums, ``observe``, and the internal wrench's
        per-wing outputs from the root (kernels/forward_sweep.py make_sweep_kernel, store = 2 and 3) instead of the
        node storage and the tip -> root Lambda sweep.  For :func:`run_metrics <warpmoth.core.runner.run_metrics>`
        (``metrics_only``: the scan metrics, never the node fields) on the fast path with the quasi-steady loads, by
        default on CUDA: there the node storage's writes made an observation cost 3.7 steps (H200, B = 65536,
        bench/RESULTS.md); on the CPU, which writes them cheaply, the Lambda sweep stays (``_metrics_pass`` turns it on
        there for the tests)."""
        return (metrics_only and internal_wrench and self._metrics_pass and prescribed is None and self.aero is None
                and not self._general_sweep(self.control))

    def observe_on_device(
        self, state: State, internal_wrench: bool, prescribed_acceleration=None, metrics_only: bool = False
    ):
        """The launches of an observation into :attr:`observation_buffers` (no host copy): the sweep with node
        storage, ``observe``, optionally the Lambda sweep.  ``metrics_only``: what the scan metrics
        (kernels/metrics.py accumulate_metrics) read is all that is wanted; on CUDA the node storage and the internal
        wrench's field are then not written (:meth:`_metrics_observation`)."""
        check_state(self, state, "state")
        metrics = self._metrics_observation(internal_wrench, metrics_only, prescribed_acceleration)
        fk = self.forward_kernels
        B, dev = self.model.batch, self.device
        if self.aero is not None:  # the lattice's wrench at the state's time
            self.aero.ensure(state)
        buf = self.observation_buffers
        mode = int(self.model.mode)
        if prescribed_acceleration is not None:
            self._prescribed.assign(
                np.broadcast_to(np.asarray(prescribed_acceleration, dtype=self.np_dtype), (B, 6)).copy()
            )
            mode = int(Mode.PRESCRIBED)
        if self.modal_kernels is not None:  # passive wings: solve for the modal accelerations first
            self._stage_sweep(state, self._sweeps[3])
            wp.launch(self.thorax_kernels.modal_acceleration, dim=B, device=dev,
                      inputs=[self.model_data, mode, state.data, self._sweeps[3], self._prescribed],
                      outputs=[self._qdd])  # fmt: skip
        self._launch_sweep(state, buf.sweep, store_nodes=True, kernel=fk.wing_forward_sweep_sums if metrics else None)
        wp.launch(self.thorax_kernels.observe, dim=B, device=dev,
                  inputs=[self.model_data, mode, self.control.data, state.data, buf.sweep, self._prescribed],
                  outputs=[buf.observation])  # fmt: skip
        if metrics:  # the internal wrench's per-wing outputs from the root (a second forward pass)
            self._launch_sweep(state, buf.sweep, store_nodes=True, kernel=fk.wing_internal_wrench_prefix)
        elif internal_wrench:
            bk = self.backward_kernels  # CUDA: the build that recomputes the inertias the observation did not store
            fast = self._split_sweep and not self._general_sweep(self.control)
            kernel = bk.wing_internal_wrench_recompute if fast else bk.wing_internal_wrench
            wp.launch(kernel, dim=(B, 2), device=dev,
                      inputs=[self.model_data, self.control.data, state.data, buf.sweep, buf.observation],
                      outputs=[buf.internal_wrench])  # fmt: skip

    def observe(
        self, state: State, internal_wrench: bool = False, prescribed_acceleration=None, copy_field: bool = True
    ) -> Observation:
        """Forward sweep with node storage + eq (10), F_j, torques, momentum; with ``internal_wrench`` the Lambda field
        (20) and everything that needs it (added-mass wrench, powers, world-axes aerodynamic force);
        ``copy_field=False``: run the backward sweep but do not copy the [B, 2, N, 6] field to the host."""
        self.observe_on_device(state, internal_wrench, prescribed_acceleration)
        buffers = self.observation_buffers
        return Observation.from_buffers(self.model, state.numpy(), buffers, internal_wrench, copy_field)

    def modal_acceleration(self, state: State, prescribed_acceleration=None) -> np.ndarray:
        """[B, 2, NQ] modal accelerations q_ddot of passive wings at ``state`` (the coupled solve of
        kernels/generalized_dynamics.py with eta_dot_o from (10), or the prescribed one); empty when every strain is
        imposed."""
        if self.modal_kernels is None:
            return np.zeros((self.model.batch, 2, 0))
        self.observe_on_device(state, internal_wrench=False, prescribed_acceleration=prescribed_acceleration)
        return self._qdd.numpy().copy()

    def modal_mass_sweep(self, state: State):
        """The modal sweep of ``state`` with the modal mass matrix M_qq stored (SweepOutput.modal_mass)."""
        self._stage_sweep(state, self._sweeps[3], mass=True)
        return self._sweeps[3]

    def elastic_energy(self, state: State) -> np.ndarray:
        """[B] elastic energy of the passive strains of both wings at ``state`` (:meth:`Model.elastic_energy`)."""
        return self.model.elastic_energy(state.wing_q.numpy(), state.t.numpy().astype(np.float64))

    def node_world(self, state: State, obs: Observation):
        """World frames and points of the nodes from the last observation's sweep (:func:`frames.node_world`)."""
        st, sw = state.numpy(), self.observation_buffers.sweep
        return node_world(st["p"], st["q"], obs, sw.node_R.numpy(), sw.node_p.numpy())

    def node_kinematics(self, state: State, prescribed_acceleration=None) -> dict[str, np.ndarray]:
        """World poses, body twists and accelerations of every node [B, 2, N] (eqs 17-19) at the state's time:
        eta_dot_i = Ad_{G_i^-1} eta_dot_j + zeta_i."""
        obs = self.observe(state, prescribed_acceleration=prescribed_acceleration)
        sw = self.observation_buffers.sweep
        R_w, p_w = self.node_world(state, obs)
        acc = node_accelerations(sw.node_R.numpy(), sw.node_p.numpy(), obs.joint_acceleration, sw.node_zeta.numpy())
        return {"R": R_w, "p": p_w, "eta": sw.node_eta.numpy().copy(), "etadot": acc, "x": self.model.node_positions()}

    # ------------------------------------------------------------------ runs and step limits (runner, stability)
    def run(
        self,
        periods: float = 5,
        record_every: int = 1,
        snapshots: int | list[int] | None = None,
        progress: bool | str | Callable[[int, int], None] | None = None,
        initial: State | None = None,
        record_nodes: list[int] | None = None,
        use_graph: bool = True,
        checkpoint=None,
        checkpoint_every: int = 100,
        keep_checkpoint: bool = False,
        restart: bool = False,
        _stop_after_records: int | None = None,
    ) -> Result:
        """Integrate ``periods`` flapping periods (periods * steps_per_period steps), recording every
        ``record_every`` steps, and return the :class:`~warpmoth.core.result.Result` (:func:`warpmoth.core.runner.run`
        documents the arguments: snapshots, record_nodes, checkpoint and resume)."""
        return runner.run(self, periods, record_every, snapshots, progress, initial, record_nodes, use_graph,
                          checkpoint, checkpoint_every, keep_checkpoint, restart, _stop_after_records)  # fmt: skip

    def run_metrics(self, periods: float, record_every: int = 1, use_graph: bool = True, progress=None):
        """The metrics of :data:`warpmoth.core.metrics.METRICS` per instance, accumulated on the device at the records
        (no host copy per record; the same accumulator and definitions as ``run``'s ``Result.metrics``), plus
        ``weight_N`` and ``status`` (:func:`warpmoth.core.runner.run_metrics`)."""
        return runner.run_metrics(self, periods, record_every, use_graph, progress)

    def _record_steps(self, periods, record_every):
        return runner.record_steps(self.model, periods, record_every)

    def _record_count(self, periods, record_every) -> tuple[int, int]:
        return runner.record_count(self.model, periods, record_every)

    def modal_frequencies(self, state: State | None = None) -> dict[str, np.ndarray]:
        """Linearised modes of the passive strains (:func:`warpmoth.core.stability.modal_frequencies`)."""
        return stability.modal_frequencies(self, state)

    def min_steps_per_period(self, state: State | None = None, margin: float = 1.2) -> np.ndarray:
        """[B] fewest stable RK4 steps per period (:func:`warpmoth.core.stability.min_steps_per_period`)."""
        return stability.min_steps_per_period(self, state, margin)

    def check_step_size(self, state: State | None = None):
        """Refuse an RK4 run too coarse for the passive modes (:func:`warpmoth.core.stability.check_step_size`); about
        the initial state (``state`` None) the verdict is computed once per model (:meth:`_check_step_size_once`)."""
        if state is None:
            self._check_step_size_once()
        else:
            stability.check_step_size(self, state)

    def _check_step_size_once(self):
        """:func:`~warpmoth.core.stability.check_step_size` about the initial state, once per model (``set_params``
        gives a new one): step and advance are guarded as run and run_metrics are, without a modal analysis per call."""
        v = getattr(self, "_step_size_verdict", None)
        if v is None or v[0] is not self.model:
            try:
                stability.check_step_size(self)
                v = (self.model, None)
            except SceneError as e:
                v = (self.model, str(e))
            self._step_size_verdict = v
        if v[1] is not None:
            raise SceneError(v[1])

    def _check_step_args(self, state_in, state_out, control):
        """step's arguments: States of this simulator, a Control of its batch; the RK4 step size (once)."""
        check_state(self, state_in, "state_in")
        check_state(self, state_out, "state_out")
        if control is not None and (not isinstance(control, Control) or control.batch != self.model.batch):
            raise SceneError(f"control = {type(control).__name__}: must be a Control of this simulator's batch "
                             f"({self.model.batch}), e.g. Control(sim)")  # fmt: skip
        self.check_step_size()  # about the initial state: once per model
