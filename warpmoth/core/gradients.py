"""Batched gradients of the period-mean flight metrics, reverse mode through the whole step loop.

``Simulator.gradients(metric, params, periods)`` (or :class:`GradientEngine`) returns d(metric)/d(param) for every
instance from one backward pass: ``{param: array [B] (or [B, 3] / [B, n] for vector / list keys)}``.  The metric is
a function of period-mean sums s (lift, powers, forces, moment: kernels/gradient_metrics.py), so

    d metric / d p = sum_s (d metric / d s) (d s / d a) (d a / d p),

with a the Model and Control device arrays.  d s / d a: the differentiable kernel builds taped with ``wp.Tape`` one
RK4 step at a time (each kernel writes its own buffer), backwards from the final state, the inner states of each
segment recomputed from checkpoints stored every ``checkpoint_every`` steps (default: every step while all states
fit in one step's tape buffers, else ~sqrt(steps)).  d a / d p: the host Jacobian of the scene -> device map
(:meth:`Model.parameter_jacobian <warpmoth.core.model.Model.parameter_jacobian>`).

At non-smooth points Warp's adjoints of |x| and sign(x) are the one-sided derivatives; inside the lift tie band
(kernels/aerodynamics.py ``smooth_ties``) lift and drag are the mean of their two one-sided branches.  With the
Dickinson fits the sampled period mean jumps where a flow-angle crossing passes a sample: the gradient is that of
the smooth pieces.  Not differentiated: the ROS2 integrator (refused), peak metrics, displacement and attitude
change, the ``initial.*`` keys, a running control transition.  Diverged instances get NaN gradients.  Under
``aerodynamics.model = "uvlm"`` the engine is warpmoth/core/uvlm_gradients.py's (the vortex lattice on the tape).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from warpmoth.core import resources
from warpmoth.core.control import Control
from warpmoth.core.errors import GradientError  # noqa: F401  (re-exported)
from warpmoth.core.frames import euler_zyx_to_quat
from warpmoth.core.layout import STAGE_RATES, STAGE_STATES, STEP_SWEEPS, gradient_carried_shapes
from warpmoth.core.metrics import metrics_from_sums
from warpmoth.core.model import Term, gradient_parameters, parameter_jacobian  # noqa: F401  (re-exported)
from warpmoth.core.result import period_weights_from_steps
from warpmoth.core.runner import record_steps
from warpmoth.core.scene import SCHEMA, is_finite_number, short_repr
from warpmoth.kernels import backward_sweep, forward_sweep, thorax_dynamics
from warpmoth.kernels.data import Mode
from warpmoth.kernels.generalized_dynamics import generalized_dynamics
from warpmoth.kernels.gradient_metrics import SUM_FIELDS, gradient_metrics

# metrics with a gradient: the period means of warpmoth.core.metrics.METRICS (no peaks, no displacement / attitude)
GRADIENT_METRICS = (
    "mean_lift_N",
    "lift_to_weight",
    "mean_horizontal_force_N",
    "mean_aerodynamic_power_W",
    "mean_mechanical_power_W",
    "lift_per_power_N_per_W",
    "mean_pitching_moment_Nm",
)

# ---------------------------------------------------------------------------------------------------- device buffers
def _is_float(dtype) -> bool:
    if wp.types.type_is_struct(dtype):  # HarmonicLaw
        return True
    return getattr(dtype, "_wp_scalar_type_", dtype) in (wp.float32, wp.float64)


def _alloc(struct, device, batch: int, nodes: int = 1, grad: bool = True, **shapes):
    """A wp.struct instance with every array field allocated (zeros; float ones with gradients when ``grad``)."""
    out = struct()
    for name, var in struct.vars.items():
        if isinstance(var.type, wp.array):
            shape = shapes.get(name, {1: (batch,), 2: (batch, 2), 3: (batch, 2, nodes)}[var.type.ndim])
            rg = grad and _is_float(var.type.dtype)
            setattr(out, name, wp.zeros(shape, dtype=var.type.dtype, device=device, requires_grad=rg))
    return out


def _arrays(struct):
    return [getattr(struct, n) for n, v in struct._cls.vars.items() if isinstance(v.type, wp.array)]


def _clone_grad(struct):
    """A copy of a wp.struct instance whose float arrays carry gradients."""
    out = struct._cls()
    for name, var in struct._cls.vars.items():
        v = getattr(struct, name)
        if isinstance(var.type, wp.array):
            v = wp.clone(v, requires_grad=_is_float(var.type.dtype))
        setattr(out, name, v)
    return out


def _copy_struct(dst, src):
    for a, b in zip(_arrays(dst), _arrays(src)):
        wp.copy(a, b)


def _zero_grads(struct):
    for a in _arrays(struct):
        if a.grad is not None:
            a.grad.zero_()


def _copy_grads(dst, src):
    """dst.<field> <- src.<field>.grad (float fields)."""
    for a, b in zip(_arrays(dst), _arrays(src)):
        if b.grad is not None:
            wp.copy(a, b.grad)


def _set_grads(dst, src):
    """dst.<field>.grad <- src.<field>."""
    for a, b in zip(_arrays(dst), _arrays(src)):
        if a.grad is not None:
            wp.copy(a.grad, b)


# ---------------------------------------------------------------------------------------------------- results
class _ReusedAdjointTape(wp.Tape):
    """wp.Tape whose adjoint containers of struct arguments are made once per struct instance and reused by every
    later tape of the engine (``cache``: id -> (instance, adjoint, gradients)).  wp.Tape builds a new mirrored struct
    of ``.grad`` arrays for every struct argument of every recorded launch, which at small batches was a third of a
    gradient's time (ctypes field assignment).  Valid because the engine never reassigns a field of a struct instance
    it tapes (buffers are filled with wp.copy; ``GradientEngine.refresh`` makes new instances and clears the cache);
    the cache holds the instance, so its id is not reused.  Same launches, same adjoint arrays: the gradients are
    bitwise those of wp.Tape (tests/test_gradients.py compares).  (In Warp 1.19 the adjoint kernels reach the array
    fields of a struct argument through the grad pointers of the primal arrays, so the container's contents do not
    even enter; the cache does not rely on that.)"""

    def __init__(self, cache: dict):
        super().__init__()
        self._cache = cache

    def get_adjoint(self, a):
        if not wp.types.is_struct(a):
            return super().get_adjoint(a)
        hit = self._cache.get(id(a))
        if hit is not None and hit[0] is a:
            self.gradients.update(hit[2])
            return hit[1]
        before = set(self.gradients)
        adj = super().get_adjoint(a)
        self._cache[id(a)] = (a, adj, {k: v for k, v in self.gradients.items() if k not in before})
        return adj


class MetricGradient(dict):
    """{param: d metric / d param} per instance ([B], [B, 3] for vec3 keys, [B, n] for list keys), with the
    metric's ``value`` [B], ``status`` [B] (0 ok) and ``info`` (timings, memory, checkpoint spacing)."""

    def __init__(self, metric, value, status, grads, info):
        super().__init__(grads)
        self.metric = metric
        self.value = value
        self.status = status
        self.info = info


@dataclass
class _Forward:
    sums: dict
    weight_sum: float
    status: np.ndarray
    nsteps: int
    k: int
    rec: dict  # step -> weight (nonzero)
    time_s: float = 0.0
    extra: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------------- host chain rule
def metric_values(model, fw: _Forward) -> dict[str, np.ndarray]:
    """The metrics (warpmoth.core.metrics.metrics_from_sums: the one definition) from the forward sums."""
    B = model.batch
    sums = {"weight": np.full(B, fw.weight_sum), **fw.sums}
    sums.update({k: np.zeros(B) for k in ("peak_flapping_torque", "peak_torsion_torque")})
    g = np.linalg.norm(model.value("environment.gravity"), axis=-1)
    last = fw.extra["last"]
    out = metrics_from_sums(sums, model.total_mass * g, last, last)
    return {k: np.where(fw.status == 0, out[k], np.nan) for k in GRADIENT_METRICS}


def metric_seeds(model, metric: str, fw: _Forward) -> dict[str, np.ndarray]:
    """d(metric)/d(sum) per instance: the derivatives of the metric's formula in the period-mean sums
    (warpmoth.core.metrics.metrics_from_sums), the seeds of the backward pass."""
    W = fw.weight_sum
    s = fw.sums
    lift, mech = s["lift"] / W, s["power_mechanical"] / W
    g = np.linalg.norm(model.value("environment.gravity"), axis=-1)
    if metric == "mean_lift_N":
        return {"lift": np.full(model.batch, 1.0 / W)}
    if metric == "lift_to_weight":
        return {"lift": 1.0 / (W * model.total_mass * g)}
    if metric == "mean_aerodynamic_power_W":
        return {"power_air_to_wings": np.full(model.batch, -1.0 / W)}
    if metric == "mean_mechanical_power_W":
        return {"power_mechanical": np.full(model.batch, 1.0 / W)}
    if metric == "lift_per_power_N_per_W":
        return {"lift": 1.0 / (W * mech), "power_mechanical": -lift / (W * mech * mech)}
    if metric == "mean_pitching_moment_Nm":
        return {"pitching_moment": np.full(model.batch, 1.0 / W)}
    if metric == "mean_horizontal_force_N":
        fx, fy = s["force_x"] / W, s["force_y"] / W
        h = np.hypot(fx, fy)
        hs = np.where(h > 0, h, np.inf)
        return {"force_x": fx / hs / W, "force_y": fy / hs / W}
    raise GradientError(f"metric = {metric!r}: one of {', '.join(GRADIENT_METRICS)}")


def chain_rule(model, metric: str, params: list[str], adjoints: dict, value: np.ndarray) -> dict[str, np.ndarray]:
    """d(metric)/d(param) = sum over terms of adjoint(a) d a / d param, the device arrays' adjoints contracted with
    the map's Jacobian (:meth:`Model.parameter_jacobian <warpmoth.core.model.Model.parameter_jacobian>`);
    lift_to_weight adds its own dependence through the weight, - (L/W) dW/dp / W."""
    out = {}
    for key in params:
        comps = []
        for terms in model.parameter_jacobian(key):
            tot = np.zeros(model.batch)
            for t in terms:
                a = adjoints[(t.kind if t.kind != "law" else "model", t.name)]
                if t.kind == "law":
                    part, n = t.index
                    v = a[part].astype(np.float64)
                    v = v if part == "offset" else v[:, n]
                elif t.kind == "control":
                    v = a[:, t.index]
                elif t.index == "dense":
                    tot = tot + (a.astype(np.float64) * t.d).reshape(model.batch, -1).sum(axis=1)
                    continue
                else:
                    v = a.astype(np.float64) if t.index is None else a[:, t.index].astype(np.float64)
                tot = tot + v * t.d
            comps.append(tot)
        if metric == "lift_to_weight":
            wj = model.weight_jacobian(key)
            if wj is not None:
                weight = model.total_mass * np.linalg.norm(model.value("environment.gravity"), axis=-1)
                comps = [c - value / weight * d for c, d in zip(comps, wj)]
        kind = SCHEMA[key].kind
        out[key] = comps[0] if kind == "float" else np.stack(comps, axis=1) if comps else np.zeros((model.batch, 0))
    return out


def check_gradient_request(metric, params, periods) -> tuple[list[str], list[str]]:
    """The metrics and parameters of a gradient request as lists, refused (GradientError, naming the argument, the
    value and what is allowed) before anything is built or run: ``metric`` a metric name or a non-empty list of them,
    ``params`` a key with a gradient or a non-empty list of distinct ones, ``periods`` a finite number > 0."""
    if isinstance(metric, str):
        metrics = [metric]
    elif isinstance(metric, (list, tuple)) and metric:
        metrics = list(metric)
    else:
        raise GradientError(f"metric = {short_repr(metric)}: a metric name or a list of at least one, of "
                            f"{', '.join(GRADIENT_METRICS)}")  # fmt: skip
    for m in metrics:
        if not isinstance(m, str) or m not in GRADIENT_METRICS:
            raise GradientError(f"metric = {short_repr(m)}: one of {', '.join(GRADIENT_METRICS)} (period means)")
    if isinstance(params, str):
        params = [params]
    elif isinstance(params, (list, tuple)) and params:
        params = list(params)
    else:
        raise GradientError(f"params = {short_repr(params)}: a scene key or a list of at least one, of "
                            f"{', '.join(gradient_parameters())}")  # fmt: skip
    allowed = set(gradient_parameters())
    for p in params:
        if not isinstance(p, str) or p not in allowed:
            raise GradientError(f"params: {short_repr(p)} has no gradient; keys with one: "
                                f"{', '.join(gradient_parameters())}")  # fmt: skip
    twice = sorted({p for p in params if params.count(p) > 1})
    if twice:
        raise GradientError(f"params = {short_repr(params)}: names {', '.join(twice)} twice (each key once)")
    if not (is_finite_number(periods) and periods > 0):
        raise GradientError(f"periods = {short_repr(periods)}: must be a number > 0")
    return metrics, params


ENGINES: dict = {}  # engines of other aerodynamic models, registered by their modules (simulator.py imports them)


class GradientEngine:
    """Reverse-mode gradients of the period-mean metrics of a :class:`~warpmoth.Simulator`'s batch (module doc).

    >>> eng = GradientEngine(sim)
    >>> g = eng.gradients("mean_lift_N", ["kinematics.flap.amplitude_deg"], periods=2)
    """

    def __new__(cls, sim):
        """A Simulator under aerodynamics.model = "uvlm" gets the lattice's engine (warpmoth/core/uvlm_gradients.py)."""
        if cls is GradientEngine and getattr(sim, "aero", None) is not None:
            return super().__new__(ENGINES["uvlm"])  # registered by warpmoth/core/uvlm_gradients.py at its import
        return super().__new__(cls)

    def __init__(self, sim):
        m = sim.model
        if sim.integrator != "rk4":
            raise GradientError(f"gradients: numerics.integrator = '{sim.integrator}': only 'rk4' is differentiated")
        self.sim = sim
        S, N, dev = sim.scalar_type, m.nodes, sim.device
        self.scalar_type, self.nodes, self.device, self.batch = S, N, dev, m.batch
        self.forward_kernels = forward_sweep(S, True)
        self.thorax_kernels = thorax_dynamics(S, True)
        self.backward_kernels = backward_sweep(S, True)
        self.sum_kernels = gradient_metrics(S)
        self.passive = bool(m.passive)
        self.modal_columns = max(m.n_modes, 1)
        self.modal_kernels = generalized_dynamics(S, m.modes, True, True) if self.passive else None
        t0 = _time.perf_counter()
        mods = [
            self.forward_kernels.wing_forward_sweep.module,
            self.thorax_kernels.rk4_stage.module,
            self.thorax_kernels.observe.module,
            self.backward_kernels.wing_internal_wrench.module,
        ]
        if self.modal_kernels is not None:
            mods += [self.modal_kernels.module, self.thorax_kernels.modal_acceleration.module]
        wp.force_load(device=dev, modules=mods, max_workers=len(mods))
        self.compile_time = _time.perf_counter() - t0
        resources.check_gradient(sim.scene, self.batch, str(dev), 0, "")  # before any buffer is allocated
        self._buffers()
        self.refresh()

    # ------------------------------------------------------------------ buffers
    def _state(self, grad: bool):
        nq = (self.batch, 2, self.modal_columns)
        return _alloc(self.sim.structs.ThoraxState, self.device, self.batch, wing_q=nq, wing_qd=nq, grad=grad)

    def _buffers(self):
        structs, dev, B, N, NQ = self.sim.structs, self.device, self.batch, self.nodes, self.modal_columns
        modal = {"modal_bias": (B, 2, NQ), "modal_gain": (B, 2, NQ)}
        self.x_pre = self._state(True)  # initial state before the zero-impulse twist (eta = 0)
        self.x_in, self.x_out = self._state(True), self._state(True)
        self.adj = self._state(False)  # adjoint of the current state (host of the seeds between tapes)
        carried = gradient_carried_shapes(N, self.sim.model.n_modes, self.passive, B)  # the node loops' carry
        self.sweeps = [_alloc(structs.SweepOutput, dev, B, 1, **modal, **carried) for _ in range(STEP_SWEEPS)]
        self.stage = [self._state(True) for _ in range(STAGE_STATES)]
        nq = (B, 2, NQ)
        self.rates = [_alloc(structs.StageRates, dev, B, wing_q=nq, wing_qd=nq) for _ in range(STAGE_RATES)]
        self.observation_sweep = _alloc(structs.SweepOutput, dev, B, N, **modal)
        self.init_sweep = _alloc(structs.SweepOutput, dev, B, N, **modal)
        self.observation = _alloc(structs.Observation, dev, B)
        self.internal_wrench = _alloc(structs.InternalWrench, dev, B, N)
        self.sums = _alloc(self.sum_kernels.Sums, dev, B)
        self.qdd = wp.zeros((B, 2, NQ), dtype=self.scalar_type, device=dev)  # zero modal accelerations (initial sweep)
        self.prescribed = wp.zeros(B, dtype=self.sim.vec6, device=dev)
        self._taped = [self.x_pre, self.x_in, self.x_out, *self.sweeps, *self.stage, *self.rates,
                       self.observation_sweep, self.init_sweep, self.observation, self.internal_wrench]  # fmt: skip
        self._taped_arrays = []
        if self.passive:  # the observation's modal sweep and modal accelerations
            self.observation_modal_sweep = _alloc(structs.SweepOutput, dev, B, 1, **modal, **carried)
            self.observation_qdd = wp.zeros((B, 2, NQ), dtype=self.scalar_type, device=dev, requires_grad=True)
            self._taped.append(self.observation_modal_sweep)
            self._taped_arrays.append(self.observation_qdd)
        self.ping = [self._state(False), self._state(False)]
        self._ck: list = []  # checkpoints and one segment's states, grown by forward() as a run needs them
        self._seg: list = []
        self._adjoint_cache: dict = {}  # _ReusedAdjointTape's containers

    def refresh(self):
        """Take the simulator's current model (e.g. after ``Simulator.set_params``) and the scene's control input."""
        self.model = self.sim.model
        self.model_data = _clone_grad(self.sim.model_data)
        self.control = _clone_grad(Control(self.sim).data)
        self._adjoint_cache = {}  # new struct instances: _ReusedAdjointTape's containers are made anew

    def set_params(self, params: dict | None):
        """New per-instance scene values (validated by :class:`~warpmoth.core.model.Model`) for the next gradients."""
        self.sim.set_params(params)
        self.refresh()

    def default_checkpoint_every(self, nsteps: int) -> int:
        """1 (every state kept: the backward pass recomputes nothing) when the nsteps states take no more memory than
        one step's tape buffers, else ceil(sqrt(nsteps)) (memory ~ sqrt(steps), one recomputation per step)."""
        b = self.state_bytes(nsteps, 1)
        if nsteps * b["state"] <= b["tape_buffers"]:
            return 1
        return max(1, int(math.ceil(math.sqrt(nsteps))))

    def state_bytes(self, nsteps: int, k: int) -> dict[str, int]:
        """Device bytes of the gradient's buffers: per-step tape buffers (with their adjoints), checkpoints and one
        segment's states."""

        def nbytes(struct):
            return sum(a.capacity + (a.grad.capacity if a.grad is not None else 0) for a in _arrays(struct))

        step = sum(nbytes(s) for s in self._taped) + nbytes(self.sums) + nbytes(self.adj)
        one = nbytes(self.ping[0])
        nseg = -(-nsteps // k)
        return {"tape_buffers": step, "checkpoints": nseg * one, "segment_states": (k + 1) * one, "state": one}

    # ------------------------------------------------------------------ launches
    def _sweep(self, x, out, store_nodes: int, qdd=None):
        qdd = qdd if qdd is not None else self.qdd
        buf = self.sim.observation_buffers  # the metrics pass's arguments (not read or written by this build)
        wp.launch(self.forward_kernels.wing_forward_sweep, dim=(self.batch, 2), device=self.device,
                  inputs=[self.model_data, store_nodes, self.control, x, qdd, buf.observation],
                  outputs=[out, buf.internal_wrench])  # fmt: skip

    def _stage_sweep(self, x, out):
        """The sweep of an RK4 stage: the forward sweep, or for passive wings the modal sweep (generalized
        dynamics, RK4 form)."""
        if self.modal_kernels is None:
            self._sweep(x, out, 0)
            return
        S = self.scalar_type
        wp.launch(self.modal_kernels.wing_modal_sweep, dim=(self.batch, 2), device=self.device,
                  inputs=[self.model_data, self.control, x, self.rates[0], S(0.0), S(0.0), 0],
                  outputs=[out])  # fmt: skip

    def _step(self, x_in, x_out):
        """One RK4 step x_in -> x_out (the launches of Simulator.step with this build's kernels and buffers)."""
        S, B, dev = self.scalar_type, self.batch, self.device
        ys = x_in
        for k, c in enumerate((0.5, 0.5, 1.0)):
            self._stage_sweep(ys, self.sweeps[k])
            wp.launch(self.thorax_kernels.rk4_stage, dim=B, device=dev,
                      inputs=[self.model_data, x_in, ys, self.sweeps[k], S(c)],
                      outputs=[self.rates[k], self.stage[k]])  # fmt: skip
            ys = self.stage[k]
        self._stage_sweep(ys, self.sweeps[3])
        wp.launch(self.thorax_kernels.rk4_finish, dim=B, device=dev,
                  inputs=[self.model_data, x_in, ys, self.sweeps[3], *self.rates], outputs=[x_out])  # fmt: skip

    def _observe(self, x, weight: float):
        """Observation of x and the sums += weight x (record terms)."""
        B, dev = self.batch, self.device
        qdd = None
        if self.modal_kernels is not None:  # passive wings: the modal accelerations first (Simulator.observe_on_device)
            self._stage_sweep(x, self.observation_modal_sweep)
            wp.launch(self.thorax_kernels.modal_acceleration, dim=B, device=dev,
                      inputs=[self.model_data, int(self.model.mode), x, self.observation_modal_sweep, self.prescribed],
                      outputs=[self.observation_qdd])  # fmt: skip
            qdd = self.observation_qdd
        self._sweep(x, self.observation_sweep, 1, qdd)
        wp.launch(self.thorax_kernels.observe, dim=B, device=dev,
                  inputs=[self.model_data, int(self.model.mode), self.control, x, self.observation_sweep,
                          self.prescribed], outputs=[self.observation])  # fmt: skip
        wp.launch(self.backward_kernels.wing_internal_wrench, dim=(B, 2), device=dev,
                  inputs=[self.model_data, self.control, x, self.observation_sweep, self.observation],
                  outputs=[self.internal_wrench])  # fmt: skip
        wp.launch(self.sum_kernels.accumulate_sums, dim=B, device=dev,
                  inputs=[self.scalar_type(weight), x, self.observation_sweep, self.observation, self.internal_wrench],
                  outputs=[self.sums])  # fmt: skip

    def _initial(self, x0):
        """x0 <- the simulator's initial state; its twist in free flight with zero momentum through the taped
        zero-impulse solve (from x_pre, eta = 0)."""
        st = self.sim.new_state()
        m = self.model
        npd = self.sim.np_dtype
        eul = np.deg2rad(m.value("initial.euler_deg"))
        for f in (self.x_pre, x0):
            f.p.assign(m.value("initial.position").astype(npd))
            f.q.assign(np.stack([euler_zyx_to_quat(*e) for e in eul]).astype(npd))
            for name in ("eta", "t", "step", "status"):
                getattr(f, name).zero_()
        del st
        if self.modal_kernels is not None:  # wings at their rest strain and its rate at t = 0 (Simulator.initial_state)
            wp.launch(self.modal_kernels.rest_modal_state, dim=(self.batch, 2), device=self.device,
                      inputs=[self.model_data, self.x_pre, x0])  # fmt: skip
        if m.mode != Mode.TETHERED and not m.zero_momentum:
            x0.eta.assign(m.value("initial.twist").astype(npd))
        if m.zero_momentum:
            self._sweep(self.x_pre, self.init_sweep, 1)
            wp.launch(self.thorax_kernels.zero_impulse_twist, dim=self.batch, device=self.device,
                      inputs=[self.model_data, self.init_sweep], outputs=[x0.eta])  # fmt: skip

    # ------------------------------------------------------------------ passes
    def _schedule(self, periods, record_every):
        sim = self.sim
        nsteps, rec_steps = record_steps(sim.model, periods, record_every)
        w = period_weights_from_steps(rec_steps, sim.model.steps_per_period)
        rec = {int(s): float(x) for s, x in zip(rec_steps, w) if x != 0.0}
        return nsteps, rec, float(np.sum(w))

    def forward(self, periods, record_every: int = 1, checkpoint_every: int | None = None) -> _Forward:
        """The forward pass: sums of the period means at the records and the checkpoints (every k steps)."""
        t0 = _time.perf_counter()
        nsteps, rec, wsum = self._schedule(periods, record_every)
        if checkpoint_every is None:
            k = self.default_checkpoint_every(nsteps)
        elif (
            isinstance(checkpoint_every, (int, np.integer))
            and not isinstance(checkpoint_every, bool)
            and (checkpoint_every >= 1)
        ):
            k = int(checkpoint_every)
        else:
            raise GradientError(f"checkpoint_every = {checkpoint_every!r}: an integer >= 1 or None (automatic)")
        nseg = -(-nsteps // k)
        more = max(0, nseg - len(self._ck)) + max(0, k + 1 - len(self._seg))
        if more:  # refused before the run, not by a failed allocation inside it
            what = f", periods = {periods}, checkpoint_every = {k} ({nsteps} steps)"
            resources.check_gradient(self.sim.scene, self.batch, str(self.device), more, what)
        if len(self._ck) < nseg:
            self._ck = [self._state(False) for _ in range(nseg)]
        if len(self._seg) < k + 1:
            self._seg = [self._state(False) for _ in range(k + 1)]
        for a in _arrays(self.sums):
            a.zero_()
        self._initial(self._ck[0])
        cur = self._ck[0]
        if 0 in rec:
            self._observe(cur, rec[0])
        for i in range(nsteps):
            nxt = self.ping[i % 2]
            self._step(cur, nxt)
            if i + 1 in rec:
                self._observe(nxt, rec[i + 1])
            if (i + 1) % k == 0 and i + 1 < nsteps:
                _copy_struct(self._ck[(i + 1) // k], nxt)
                nxt = self._ck[(i + 1) // k]
            cur = nxt
        sums = {f: getattr(self.sums, f).numpy().astype(np.float64) for f in SUM_FIELDS}
        fw = _Forward(sums, wsum, cur.status.numpy().copy(), nsteps, k, rec)
        fw.extra["last"] = {"p": cur.p.numpy().copy(), "q": cur.q.numpy().copy()}
        fw.time_s = _time.perf_counter() - t0
        return fw

    def backward(self, fw: _Forward, seeds: dict[str, np.ndarray]):
        """Adjoints of the Model and Control arrays for the sums' seeds (host arrays by field)."""
        self._seed(seeds)
        nsteps, k, rec = fw.nsteps, fw.k, fw.rec
        nseg = -(-nsteps // k)
        step_grads = [a.grad for t in self._taped for a in _arrays(t) if a.grad is not None]
        step_grads += [a.grad for a in self._taped_arrays]
        for seg in reversed(range(nseg)):
            s0 = seg * k
            n = min(k, nsteps - s0)
            _copy_struct(self._seg[0], self._ck[seg])
            for j in range(n - 1):  # the inputs of the segment's steps (its end state is the next checkpoint)
                self._step(self._seg[j], self._seg[j + 1])
            for j in reversed(range(n)):
                for g in step_grads:  # the adjoints of one step's buffers
                    g.zero_()
                _copy_struct(self.x_in, self._seg[j])
                _set_grads(self.x_out, self.adj)
                tape = _ReusedAdjointTape(self._adjoint_cache)
                with tape:
                    self._step(self.x_in, self.x_out)
                    if s0 + j + 1 in rec:
                        self._observe(self.x_out, rec[s0 + j + 1])
                tape.backward()
                _copy_grads(self.adj, self.x_in)
        self._initial_adjoint(step_grads, rec.get(0))
        return self._parameter_adjoints()

    def _initial_adjoint(self, step_grads, record=None):
        """The last piece of a backward pass: through the initial state (its zero-impulse twist) and, when given, the
        record at step 0 (the quasi-steady engine's; the lattice engine tapes that record with its first step)."""
        for g in step_grads:
            g.zero_()
        _set_grads(self.x_in, self.adj)
        tape = _ReusedAdjointTape(self._adjoint_cache)
        with tape:
            self._initial(self.x_in)
            if record is not None:
                self._observe(self.x_in, record)
        tape.backward()

    def _seed(self, seeds: dict[str, np.ndarray]):
        """Start of a backward pass: the sums' adjoints set to the seeds (host arrays by field), the Model, Control
        and carried-state adjoints zeroed."""
        npd = self.sim.np_dtype
        for f in SUM_FIELDS:
            getattr(self.sums, f).grad.assign(np.asarray(seeds.get(f, np.zeros(self.batch)), dtype=npd))
        _zero_grads(self.model_data)
        _zero_grads(self.control)
        for a in _arrays(self.adj):
            a.zero_()

    def _parameter_adjoints(self) -> dict:
        """End of a backward pass: host copies of the Model and Control arrays' adjoints, by (struct, field)."""
        grads = {}
        for name, var in self.model_data._cls.vars.items():
            a = getattr(self.model_data, name)
            if isinstance(var.type, wp.array) and a.grad is not None:
                grads[("model", name)] = a.grad.numpy().copy()
        for name in ("base", "target", "p0"):
            grads[("control", name)] = getattr(self.control, name).grad.numpy().astype(np.float64)
        return grads

    def gradients(self, metric, params, periods, record_every: int = 1, checkpoint_every: int | None = None):
        """d(metric)/d(param) for every instance: a :class:`MetricGradient` ({param: array}); ``metric`` a list:
        {metric: MetricGradient} from one forward pass (one backward pass each)."""
        metrics, params = check_gradient_request(metric, params, periods)
        self.sim.check_step_size()  # as run_metrics: RK4 and the passive modes
        fw = self.forward(periods, record_every, checkpoint_every)
        vals = metric_values(self.model, fw)
        res = {}
        for m in metrics:
            t0 = _time.perf_counter()
            adj = self.backward(fw, metric_seeds(self.model, m, fw))
            g = chain_rule(self.model, m, params, adj, vals[m])
            bad = fw.status != 0
            for v in g.values():
                v[bad] = np.nan
            info = {"forward_s": fw.time_s, "backward_s": _time.perf_counter() - t0, "steps": fw.nsteps,
                    "checkpoint_every": fw.k, "bytes": self.state_bytes(fw.nsteps, fw.k)}  # fmt: skip
            res[m] = MetricGradient(m, vals[m], fw.status, g, info)
        return res[metric] if isinstance(metric, str) else res
