"""Orchestration: State, the mixed continuous-discrete step of sec. VI, recording, Result.

Per time step (RK4, four stages) the device does, with no host round trip:
  for each stage: wing_forward_sweep over (instance, wing)  -> M_j, F_j-terms in the thorax frame
                  rk4_stage / rk4_finish over instances      -> M0+ (11), F0+ (12), solve (10), stage update
Observation (on recorded steps only) re-runs the sweep at the current state with node storage, then
``observe`` (eta_dot_o, F_j, joint torques, momentum) and, when asked, the backward sweep (Lambda field).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
import time as _time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import warp as wp

from .kernels import backward_sweep, forward_sweep, scalar_types, thorax_dynamics
from .kernels.metrics import N_ACC, metrics
from .kernels import layout as L
from .model import Model
from .scene import Scene, SceneError, load_scene

_initialised = False


class RunInterrupted(RuntimeError):
    """Raised by the test hook ``_stop_after_records`` of Simulator.run (simulates a killed run)."""


class CheckpointError(SceneError):
    """A checkpoint that cannot be resumed from.  ``corrupt``: unreadable, truncated or failing its checksum (no use
    keeping it in place); otherwise it is intact but belongs to a different run."""

    def __init__(self, msg: str, corrupt: bool):
        super().__init__(msg)
        self.corrupt = corrupt


def _checkpoint_digest(arrays: dict) -> str:
    """sha256 over every array of a checkpoint (name, dtype, shape, bytes), the run key included."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        v = np.ascontiguousarray(arrays[k])
        h.update(json.dumps([k, v.dtype.str, list(v.shape)]).encode())
        h.update(v.tobytes())
    return h.hexdigest()


def _load_checkpoint(ck: Path, key: str) -> dict:
    """The arrays of checkpoint ``ck``, verified: readable, complete, checksum and run key (CheckpointError)."""
    try:
        size = ck.stat().st_size
        with np.load(ck, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except Exception as e:
        what = "an empty file" if ck.exists() and ck.stat().st_size == 0 else f"not a readable .npz ({type(e).__name__}: {e})"
        raise CheckpointError(f"checkpoint '{ck}' is {what}", corrupt=True) from None
    digest = d.pop("digest", None)
    need = {"key", "step", "next_record", "peak_lam"} | {f"state_{f}" for f in ("p", "q", "eta", "t", "step", "status")}
    if digest is None or not need <= set(d) or str(digest) != _checkpoint_digest(d):
        raise CheckpointError(f"checkpoint '{ck}' ({size} bytes) fails its checksum: truncated, modified or not "
                              "written by this version of warpmoth", corrupt=True)
    if str(d["key"]) != key:
        raise CheckpointError(f"checkpoint '{ck}' belongs to a different run (scene, batch, parameters, periods or "
                              "recording differ): remove it (CLI: --restart) or use another output folder", corrupt=False)
    return d


if not os.environ.get("WARPMOTH_VERBOSE"):
    wp.config.log_level = wp.LOG_WARNING  # no per-module load lines; WARPMOTH_VERBOSE=1 shows them


def _init_warp():
    global _initialised
    if not _initialised:
        wp.init()
        _initialised = True


def _check_device(device: str) -> str:
    _init_warp()
    names = [d.alias for d in wp.get_devices()]
    if device == "cuda" and not any(n.startswith("cuda") for n in names):
        raise SceneError(f"device = 'cuda': no CUDA device available here (devices: {', '.join(names)})")
    if device != "cuda" and device not in names:
        raise SceneError(f"device = {device!r}: must be one of {', '.join(names + ['cuda'])}")
    return device


def euler_zyx_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of unit quaternions (w, x, y, z) [..., 4]."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


class State:
    """Thorax state of every instance: position, unit quaternion (w, x, y, z), body twist (V, Omega), time,
    step counter and status (0 = ok, k > 0 = diverged at step k)."""

    def __init__(self, batch: int, device, S):
        vec3, vec4, vec6, _, _ = scalar_types(S)
        self.p = wp.zeros(batch, dtype=vec3, device=device)
        self.q = wp.zeros(batch, dtype=vec4, device=device)
        self.eta = wp.zeros(batch, dtype=vec6, device=device)
        self.t = wp.zeros(batch, dtype=S, device=device)
        self.step = wp.zeros(batch, dtype=int, device=device)
        self.status = wp.zeros(batch, dtype=int, device=device)

    def assign(self, other: "State"):
        for k in ("p", "q", "eta", "t", "step", "status"):
            wp.copy(getattr(self, k), getattr(other, k))

    def numpy(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k).numpy().copy() for k in ("p", "q", "eta", "t", "step", "status")}


class _Sweep:
    """Output buffers of one forward sweep."""

    def __init__(self, B, N, device, S, store):
        vec3, vec4, vec6, mat33, mat66 = scalar_types(S)
        n = N if store else 1
        self.M_plus = wp.zeros((B, 2), dtype=mat66, device=device)
        self.F_plus = wp.zeros((B, 2), dtype=vec6, device=device)
        self.M_root = wp.zeros((B, 2), dtype=mat66, device=device)
        self.B_root = wp.zeros((B, 2), dtype=vec6, device=device)
        self.zeta_root = wp.zeros((B, 2), dtype=vec6, device=device)
        self.H_thorax = wp.zeros((B, 2), dtype=vec6, device=device)
        self.C_thorax = wp.zeros((B, 2), dtype=vec4, device=device)
        self.aero_root = wp.zeros((B, 2, 3), dtype=vec6, device=device)
        self.wing_energy = wp.zeros((B, 2), dtype=vec4, device=device)
        self.node_R = wp.zeros((B, 2, n), dtype=mat33, device=device)
        self.node_p = wp.zeros((B, 2, n), dtype=vec3, device=device)
        self.node_eta = wp.zeros((B, 2, n), dtype=vec6, device=device)
        self.node_zeta = wp.zeros((B, 2, n), dtype=vec6, device=device)
        self.node_F = wp.zeros((B, 2, n), dtype=vec6, device=device)
        self.node_M = wp.zeros((B, 2, n), dtype=mat66, device=device)
        self.node_Ma = wp.zeros((B, 2, n), dtype=mat66, device=device)
        self.node_Fav = wp.zeros((B, 2, n), dtype=vec6, device=device)
        self.node_xidot = wp.zeros((B, 2, n), dtype=vec3, device=device)
        self.store = 1 if store else 0

    def outputs(self):
        return [self.M_plus, self.F_plus, self.M_root, self.B_root, self.zeta_root, self.H_thorax, self.C_thorax,
                self.aero_root, self.wing_energy, self.node_R, self.node_p, self.node_eta, self.node_zeta, self.node_F,
                self.node_M, self.node_Ma, self.node_Fav, self.node_xidot]


@dataclass
class Result:
    """Recorded trajectories, numpy arrays with leading dims [T (records), B (instances)].

    Twists are (V, Omega) in the thorax frame; wrenches (f, m).  ``reaction_wrench`` is F_j, the wrench of the
    thorax on wing j in the joint frame j (eq 6/7/22); ``momentum`` is (linear, angular about the world origin)."""

    time: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    twist: np.ndarray
    acceleration: np.ndarray
    joint_angle: np.ndarray
    joint_rate: np.ndarray
    joint_torque: np.ndarray
    reaction_wrench: np.ndarray
    tether_wrench: np.ndarray
    momentum: np.ndarray
    com: np.ndarray
    total_mass: np.ndarray
    status: np.ndarray
    scene: Scene
    aero_force: np.ndarray | None = None  # [T, B, 2 wings, 3 (stationary, rotational, added mass), 3] world axes
    aero_moment: np.ndarray | None = None  # same, moment about the thorax centre, world axes
    aero_power: np.ndarray | None = None  # [T, B, 3] power delivered by the air to the wings (stat, rot, add)
    joint_power: np.ndarray | None = None  # [T, B, 3] actuation power: flapping joints, strain field, root pitch
    kinetic_energy: np.ndarray | None = None  # [T, B] kinetic energy of thorax + wings (structure only)
    frequency: np.ndarray | None = None  # [B]
    peak_internal_torque: np.ndarray | None = None  # [B, 3] max |angular part of Lambda| (s, n, a) over records, span, wings
    gravity: np.ndarray | None = None  # [B, 3]
    record_steps: np.ndarray | None = None  # [T] step number of each record
    steps_per_period: int | None = None
    params: dict[str, np.ndarray] = field(default_factory=dict)
    snapshot_time: np.ndarray | None = None
    internal_wrench: np.ndarray | None = None  # [S, B, 2, N, 6] Lambda at the nodes (node frames)
    node_x: np.ndarray | None = None  # [B, N]
    wall_time: float = 0.0
    # per-record node data of selected instances (record_nodes): world poses, chord, Lambda
    node_instances: np.ndarray | None = None  # [K] instance indices
    node_R: np.ndarray | None = None  # [T, K, 2, N, 3, 3] section frames (s, n, a) in the world
    node_p: np.ndarray | None = None  # [T, K, 2, N, 3] leading-edge points in the world
    node_lambda: np.ndarray | None = None  # [T, K, 2, N, 6] internal wrench Lambda (section frames)
    node_chord: np.ndarray | None = None  # [K, N] chord at the nodes
    leading_edge_radius: np.ndarray | None = None  # [K]

    @property
    def diverged(self) -> np.ndarray:
        return self.status > 0

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self, k) for k in ("time", "position", "quaternion", "twist", "acceleration", "joint_angle",
                                             "joint_rate", "joint_torque", "reaction_wrench", "tether_wrench",
                                             "momentum", "com", "total_mass", "status", "aero_force", "aero_moment",
                                             "aero_power", "joint_power", "kinetic_energy", "record_steps")}
        if self.internal_wrench is not None:
            out.update(snapshot_time=self.snapshot_time, internal_wrench=self.internal_wrench, node_x=self.node_x)
        for k, v in self.params.items():
            out[f"param:{k}"] = v
        return out

    def save_npz(self, path):
        """Compressed .npz of :meth:`arrays`, written atomically (never a truncated file; a symlink is refused)."""
        from ._io import atomic_savez

        atomic_savez(path, compressed=True, **self.arrays())

    def period_weights(self) -> np.ndarray:
        """[T, B] quadrature weights of the mean over the whole flapping periods after the first, [1/f, n/f]
        (all whole periods if n < 2): composite Simpson on the uniform records (trapezoid for an odd count of
        intervals), so the mean is exact to the records' accuracy for smooth, also non-periodic, signals."""
        w = period_weights_from_steps(list(self.record_steps), self.steps_per_period)
        return np.broadcast_to(w[:, None], self.time.shape)

    def period_mean(self, x: np.ndarray) -> np.ndarray:
        """Mean over the whole periods after the first (:meth:`period_weights`) of a [T, B, ...] array."""
        w = self.period_weights()
        w = w.reshape(w.shape + (1,) * (x.ndim - 2))
        return (x * w).sum(axis=0) / w.sum(axis=0)

    @property
    def lift(self) -> np.ndarray:
        """[T, B] total vertical aerodynamic force (N), both wings, all components."""
        return self.aero_force[..., 2].sum(axis=(2, 3))

    def aero_summary(self) -> dict[str, Any]:
        """Period means (after the first period) of lift, its components, horizontal force and powers."""
        weight = self.total_mass * np.linalg.norm(self.gravity, axis=-1)
        Fz = self.aero_force[..., 2].sum(axis=2)  # [T, B, 3] per component
        lift = self.period_mean(Fz.sum(-1))
        out = {
            "mean_lift_N": lift.tolist(),
            "lift_to_weight": (lift / np.where(weight > 0, weight, np.nan)).tolist(),
            "weight_N": weight.tolist(),
            "mean_lift_components_N": {k: self.period_mean(Fz[..., i]).tolist()
                                       for i, k in enumerate(("stationary", "rotational", "added_mass"))},
            "mean_horizontal_force_N": self.period_mean(self.aero_force[..., :2].sum(axis=(2, 3))).tolist(),
            "mean_aerodynamic_power_W": (-self.period_mean(self.aero_power.sum(-1))).tolist(),
            "mean_mechanical_power_W": self.period_mean(self.joint_power.sum(-1)).tolist(),
            "mean_flapping_power_W": self.period_mean(self.joint_power[..., 0]).tolist(),
            "mean_positive_mechanical_power_W": self.period_mean(np.maximum(self.joint_power.sum(-1), 0)).tolist(),
        }
        return out

    def summary(self) -> dict[str, Any]:
        """Key scalar results per instance (lists over the batch), with units in the key names."""
        T = self.time.shape[0]
        disp = self.position[-1] - self.position[0]
        return {
            "mode": self.scene["thorax.mode"],
            **self.aero_summary(),
            "instances": int(self.status.shape[0]),
            "records": int(T),
            "final_time_s": self.time[-1].tolist(),
            "thorax_displacement_m": disp.tolist(),
            "thorax_displacement_norm_m": np.linalg.norm(disp, axis=-1).tolist(),
            "peak_flapping_torque_Nm": np.abs(self.joint_torque).max(axis=(0, 2)).tolist(),
            "momentum_drift_linear_kg_m_s": np.abs(self.momentum[:, :, :3] - self.momentum[:1, :, :3]).max(axis=(0, 2)).tolist(),
            "momentum_drift_angular_kg_m2_s": np.abs(self.momentum[:, :, 3:] - self.momentum[:1, :, 3:]).max(axis=(0, 2)).tolist(),
            "status": ["ok" if s == 0 else f"diverged at step {int(s)}" for s in self.status],
            "total_mass_kg": self.total_mass.tolist(),
            "wall_time_s": self.wall_time,
        }


class Simulator:
    """Batched simulator of B moth instances (Newton-style: a static Model, ping-pong States, ``step``).

    >>> sim = Simulator(load_scene("hawkmoth"), batch=4, params={"kinematics.flap.amplitude_deg": [50, 55, 60, 65]})
    >>> res = sim.run(periods=2)
    """

    def __init__(self, scene: Scene | str = "hawkmoth", batch: int = 1, device: str = "cpu",
                 params: dict[str, Any] | None = None):
        if isinstance(scene, str):
            scene = load_scene(scene)
        if not isinstance(scene, Scene):
            raise SceneError(f"scene = {scene!r}: must be a Scene (warpmoth.load_scene) or a scene name/path")
        self.device = _check_device(device)
        self.model = Model(scene, batch, params)
        self.scene = scene
        self.S = wp.float64 if self.model.precision == "float64" else wp.float32
        self.np_dtype = np.float64 if self.S == wp.float64 else np.float32
        S, B, N = self.S, self.model.batch, self.model.nodes
        self.vec3, self.vec4, self.vec6, self.mat33, self.mat66 = scalar_types(S)
        self.k_fwd = forward_sweep(S)
        self.k_thx = thorax_dynamics(S)
        self.k_bwd = backward_sweep(S)
        self.k_met = metrics(S)
        dev = self.device
        self.params = wp.array(self.model.params.astype(self.np_dtype), dtype=S, device=dev)
        self.span = wp.array(self.model.params[L.SPAN].astype(self.np_dtype), dtype=S, device=dev)
        self._sweeps = [_Sweep(B, N, dev, S, False) for _ in range(4)]
        self._obs_sweep = _Sweep(B, N, dev, S, True)
        self._stage = [State(B, dev, S) for _ in range(3)]  # y2, y3, y4
        self._k = [(wp.zeros(B, dtype=self.vec3, device=dev), wp.zeros(B, dtype=self.vec4, device=dev),
                    wp.zeros(B, dtype=self.vec6, device=dev)) for _ in range(3)]
        v6, v4, v3, m33 = self.vec6, self.vec4, self.vec3, self.mat33
        self._obs = {
            "prescribed": wp.zeros(B, dtype=v6, device=dev), "etadot_o": wp.zeros(B, dtype=v6, device=dev),
            "tether": wp.zeros(B, dtype=v6, device=dev), "F_joint": wp.zeros((B, 2), dtype=v6, device=dev),
            "etadot_joint": wp.zeros((B, 2), dtype=v6, device=dev), "joint": wp.zeros((B, 2), dtype=v4, device=dev),
            "momentum": wp.zeros(B, dtype=v6, device=dev), "com": wp.zeros(B, dtype=v4, device=dev),
            "joint_R": wp.zeros((B, 2), dtype=m33, device=dev), "joint_P": wp.zeros((B, 2), dtype=v3, device=dev),
            "kinetic": wp.zeros(B, dtype=S, device=dev),
        }
        self._pong = None
        self._graph = None
        self._lam = wp.zeros((B, 2, N), dtype=v6, device=dev)
        self._lam_root = wp.zeros((B, 2), dtype=v6, device=dev)
        self._add_root = wp.zeros((B, 2), dtype=v6, device=dev)
        self._power_root = wp.zeros((B, 2), dtype=v4, device=dev)

    # ------------------------------------------------------------------ state
    def initial_state(self) -> State:
        """Thorax at initial.position / initial.euler_deg; twist zero, or the zero-total-momentum twist."""
        B = self.model.batch
        st = State(B, self.device, self.S)
        pos = self.model.value("initial.position")
        eul = np.deg2rad(self.model.value("initial.euler_deg"))
        q = np.stack([euler_zyx_to_quat(*e) for e in eul])
        st.p.assign(pos.astype(self.np_dtype))
        st.q.assign(q.astype(self.np_dtype))
        if self.model.mode != L.MODE_TETHERED and not self.model.zero_momentum:
            st.eta.assign(self.model.value("initial.twist").astype(self.np_dtype))
        if self.model.zero_momentum:
            self._launch_sweep(st, self._obs_sweep)
            wp.launch(self.k_thx.zero_momentum_twist, dim=B, device=self.device,
                      inputs=[self.params, st.p, st.q, self._obs_sweep.M_plus, self._obs_sweep.H_thorax, st.eta])
        return st

    # ------------------------------------------------------------------ step
    def _launch_sweep(self, st: State, sw: _Sweep, p=None, q=None, eta=None, t=None):
        m = self.model
        wp.launch(self.k_fwd.wing_forward_sweep, dim=(m.batch, 2), device=self.device,
                  inputs=[self.params, m.nodes, m.chord_shape, *m.profile_kinds, m.coefficients, m.aero_terms, sw.store,
                          p if p is not None else st.p, q if q is not None else st.q,
                          eta if eta is not None else st.eta, t if t is not None else st.t],
                  outputs=sw.outputs())

    def step(self, state_in: State, state_out: State):
        """One RK4 step of every instance: state_in -> state_out (state_in is not modified)."""
        m, B, dev, S = self.model, self.model.batch, self.device, self.S
        y = state_in
        cs = (0.5, 0.5, 1.0)
        q_s, eta_s = y.q, y.eta
        for k in range(3):
            sw = self._sweeps[k]
            nxt = self._stage[k]
            self._launch_sweep(y, sw, q=q_s, eta=eta_s, p=(y.p if k == 0 else self._stage[k - 1].p),
                               t=(y.t if k == 0 else self._stage[k - 1].t))
            kp, kq, ke = self._k[k]
            wp.launch(self.k_thx.rk4_stage, dim=B, device=dev,
                      inputs=[self.params, m.mode, y.p, y.q, y.eta, y.t, q_s, eta_s, sw.M_plus, sw.F_plus, S(cs[k])],
                      outputs=[kp, kq, ke, nxt.p, nxt.q, nxt.eta, nxt.t])
            q_s, eta_s = nxt.q, nxt.eta
        sw = self._sweeps[3]
        last = self._stage[2]
        self._launch_sweep(last, sw)
        (k1p, k1q, k1e), (k2p, k2q, k2e), (k3p, k3q, k3e) = self._k
        wp.launch(self.k_thx.rk4_finish, dim=B, device=dev,
                  inputs=[self.params, m.mode, y.p, y.q, y.eta, y.t, y.step, y.status, last.q, last.eta,
                          sw.M_plus, sw.F_plus, k1p, k1q, k1e, k2p, k2q, k2e, k3p, k3q, k3e],
                  outputs=[state_out.p, state_out.q, state_out.eta, state_out.t, state_out.step, state_out.status])

    def advance(self, state: State, n: int, use_graph: bool = True) -> State:
        """Advance ``state`` by n steps in place (ping-pong through an internal buffer).  With ``use_graph`` the step
        pair is captured once as a graph (CUDA graph on GPUs, Warp's CPU graph on the CPU) and replayed, so there is
        no launch overhead and no host synchronisation inside the loop."""
        if n <= 0:
            return state
        if self._pong is None:
            self._pong = State(self.model.batch, self.device, self.S)
        if use_graph and n >= 2:
            key = id(state)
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

    # ------------------------------------------------------------------ observation
    def _observe_device(self, state: State, internal_wrench: bool, prescribed_acceleration=None):
        """Launches of an observation (no host copy): sweep with node storage, ``observe``, optionally the Lambda sweep."""
        m, B, dev = self.model, self.model.batch, self.device
        sw = self._obs_sweep
        self._launch_sweep(state, sw)
        o = self._obs
        mode = m.mode
        if prescribed_acceleration is not None:
            o["prescribed"].assign(np.broadcast_to(np.asarray(prescribed_acceleration, dtype=self.np_dtype), (B, 6)).copy())
            mode = L.MODE_PRESCRIBED
        wp.launch(self.k_thx.observe, dim=B, device=dev,
                  inputs=[self.params, mode, state.p, state.q, state.eta, sw.M_plus, sw.F_plus, sw.M_root, sw.B_root,
                          sw.zeta_root, sw.H_thorax, sw.C_thorax, state.t, sw.wing_energy, o["prescribed"]],
                  outputs=[o["etadot_o"], o["tether"], o["F_joint"], o["etadot_joint"], o["joint"], o["momentum"],
                           o["com"], o["joint_R"], o["joint_P"], o["kinetic"]])
        if internal_wrench:
            wp.launch(self.k_bwd.wing_internal_wrench, dim=(B, 2), device=dev,
                      inputs=[m.nodes, self.span, o["etadot_joint"], sw.node_R, sw.node_p, sw.node_eta, sw.node_zeta,
                              sw.node_F, sw.node_M, sw.node_Ma, sw.node_Fav, sw.node_xidot, sw.wing_energy],
                      outputs=[self._lam, self._lam_root, self._add_root, self._power_root])

    def observe(self, state: State, internal_wrench: bool = False, prescribed_acceleration=None,
                copy_field: bool = True) -> dict[str, np.ndarray]:
        """Forward sweep with node storage + eq (10), F_j, torques, momentum; optionally the Lambda field (20)
        (``copy_field=False``: run the backward sweep but do not copy the [B, 2, N, 6] field to the host)."""
        self._observe_device(state, internal_wrench, prescribed_acceleration)
        sw = self._obs_sweep
        out = {k: v.numpy().copy() for k, v in self._obs.items() if k != "prescribed"}
        if internal_wrench:
            if copy_field:
                out["internal_wrench"] = self._lam.numpy().copy()
            out["internal_wrench_root"] = self._lam_root.numpy().copy()
            out["added_mass_root"] = self._add_root.numpy().copy()
            out["power_root"] = self._power_root.numpy().copy()
        out["aero_root"] = sw.aero_root.numpy().copy()
        out["wing_energy"] = sw.wing_energy.numpy().copy()
        return out

    def run_metrics(self, periods: float, record_every: int = 1, use_graph: bool = True) -> dict[str, np.ndarray]:
        """Scan metrics per instance accumulated on the device at the records (no host copy per record): means over
        the whole periods after the first (Simpson weights, as ``Result.period_mean``), maxima, displacement, status."""
        nsteps, rec_steps = self._record_steps(periods, record_every)
        w = period_weights_from_steps(rec_steps, self.model.steps_per_period)
        B = self.model.batch
        acc = wp.zeros((B, N_ACC), dtype=self.S, device=self.device)
        a = State(B, self.device, self.S)
        a.assign(self.initial_state())
        first = a.numpy()
        step = 0
        sw = self._obs_sweep
        o = self._obs
        for k, target in enumerate(rec_steps):
            self.advance(a, target - step, use_graph=use_graph)
            step = target
            self._observe_device(a, internal_wrench=True)
            wp.launch(self.k_met.accumulate_metrics, dim=B, device=self.device,
                      inputs=[self.model.nodes, self.S(float(w[k])), a.q, o["joint_R"], o["joint"], sw.aero_root,
                              self._add_root, sw.wing_energy, self._power_root, self._lam], outputs=[acc])
        A = acc.numpy().astype(np.float64)
        last = a.numpy()
        g = np.linalg.norm(self.model.value("environment.gravity"), axis=-1)
        lift = A[:, 1] / A[:, 0]
        q0, q1 = first["q"], last["q"]
        return {"mean_lift_N": lift, "weight_N": self.model.total_mass * g,
                "mean_horizontal_force_N": np.stack([A[:, 2], A[:, 3]], -1) / A[:, :1],
                "mean_aerodynamic_power_W": -A[:, 4] / A[:, 0], "mean_mechanical_power_W": A[:, 5] / A[:, 0],
                "peak_flapping_torque_Nm": A[:, 6], "peak_torsion_torque_Nm": A[:, 7],
                "displacement_m": last["p"] - first["p"],
                "attitude_change_deg": np.degrees(2 * np.arccos(np.clip(np.abs((q0 * q1).sum(-1)), 0, 1))),
                "status": last["status"]}

    def _record_steps(self, periods, record_every):
        if not (isinstance(periods, (int, float)) and math.isfinite(periods) and periods > 0):
            raise SceneError(f"periods = {periods!r}: must be a number > 0")
        if not isinstance(record_every, int) or record_every < 1:
            raise SceneError(f"record_every = {record_every!r}: must be an integer >= 1")
        nsteps = int(round(periods * self.model.steps_per_period))
        if nsteps < 1:
            raise SceneError(f"periods = {periods}: fewer than one time step")
        rec_steps = list(range(0, nsteps + 1, record_every))
        if rec_steps[-1] != nsteps:
            rec_steps.append(nsteps)
        return nsteps, rec_steps

    def node_kinematics(self, state: State, prescribed_acceleration=None) -> dict[str, np.ndarray]:
        """World poses, body twists and accelerations of every node [B, 2, N] (eqs 17-19) at the state's time."""
        obs = self.observe(state, prescribed_acceleration=prescribed_acceleration)
        sw = self._obs_sweep
        R_w, p_w = self._node_world(state, obs)
        Rn, pn = sw.node_R.numpy().astype(np.float64), sw.node_p.numpy().astype(np.float64)
        edj = obs["etadot_joint"].astype(np.float64)
        # eta_dot_i = Ad_{G_i^-1} eta_dot_j + zeta_i
        V, W = edj[..., :3], edj[..., 3:]
        Vn = np.einsum("bwnji,bwnj->bwni", Rn, V[:, :, None, :] - np.cross(pn, W[:, :, None, :]))
        Wn = np.einsum("bwnji,bwj->bwni", Rn, W)
        acc = np.concatenate([Vn, Wn], axis=-1) + sw.node_zeta.numpy()
        return {"R": R_w, "p": p_w, "eta": sw.node_eta.numpy().copy(), "etadot": acc, "x": self.model.node_positions()}

    def _run_key(self, periods, record_every, snap, record_nodes, initial) -> str:
        """Fingerprint of a run's arguments, for checkpoints."""
        h = hashlib.sha256(json.dumps([self.scene.values, self.model.batch, periods, record_every, snap, record_nodes,
                                       initial is not None], sort_keys=True, default=str).encode())
        for k in sorted(self.model.overrides):
            h.update(k.encode())
            h.update(np.ascontiguousarray(self.model.overrides[k]).tobytes())
        return h.hexdigest()

    @staticmethod
    def _save_checkpoint(path: Path, key: str, a: State, step: int, next_record: int, peak_lam, lists: dict):
        """Atomic (unique temporary file, fsync, rename), with a sha256 of every array verified on load."""
        from ._io import atomic_savez

        arrays = {f"state_{k}": v for k, v in a.numpy().items()}
        arrays.update({name: np.stack(lst) for name, lst in lists.items() if lst})
        arrays.update(key=np.array(key), step=np.array(step), next_record=np.array(next_record),
                      peak_lam=np.asarray(peak_lam))
        atomic_savez(path, digest=np.array(_checkpoint_digest(arrays)), what="checkpoint", **arrays)

    def _check_initial(self, initial):
        """Refuse an ``initial`` state that is not a State of this simulator's batch and precision, or whose (finite)
        quaternions are not unit."""
        B = self.model.batch
        if not isinstance(initial, State):
            raise SceneError(f"initial = {type(initial).__name__}: must be a State (e.g. Simulator.initial_state())")
        ref = State(1, self.device, self.S)
        for f in ("p", "q", "eta", "t", "step", "status"):
            arr = getattr(initial, f)
            if arr.shape[0] != B:
                raise SceneError(f"initial: a State of batch {arr.shape[0]}, this simulator has batch {B}")
            if arr.dtype != getattr(ref, f).dtype:
                raise SceneError(f"initial: State.{f} has dtype {arr.dtype.__name__}, this simulator runs in "
                                 f"{self.model.precision} (a State of another precision)")
        q = initial.q.numpy().astype(np.float64)
        with np.errstate(invalid="ignore"):  # non-finite instances are allowed: the step flags them as diverged
            bad = np.isfinite(q).all(axis=1) & (np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-3)
        if bad.any():
            i = int(np.argmax(bad))
            raise SceneError(f"initial: instance {i} has the quaternion {q[i].tolist()}: must be a unit quaternion "
                             "(w, x, y, z), e.g. from Simulator.initial_state()")

    @staticmethod
    def _aero_world(st: dict, o: dict):
        """Aerodynamic force [B,2,3(stat,rot,add),3] (world axes) and moment about the thorax centre (world axes)."""
        F = np.stack([o["aero_root"][:, :, 0], o["aero_root"][:, :, 1], o["added_mass_root"]], axis=2).astype(np.float64)
        Rj, Pj = o["joint_R"].astype(np.float64), o["joint_P"].astype(np.float64)
        R_o = quat_to_matrix(st["q"].astype(np.float64))
        f_t = np.einsum("bwij,bwcj->bwci", Rj, F[..., :3])
        m_t = np.einsum("bwij,bwcj->bwci", Rj, F[..., 3:]) + np.cross(Pj[:, :, None, :], f_t)
        return np.einsum("bij,bwcj->bwci", R_o, f_t), np.einsum("bij,bwcj->bwci", R_o, m_t)

    def _node_world(self, state: State, obs: dict):
        """World frames [B,2,N,3,3] and points [B,2,N,3] of the nodes from the last observation's sweep (eq 1, 17)."""
        sw = self._obs_sweep
        st = state.numpy()
        R_o = quat_to_matrix(st["q"].astype(np.float64))  # [B,3,3]
        Rj, Pj = obs["joint_R"].astype(np.float64), obs["joint_P"].astype(np.float64)  # [B,2,3,3], [B,2,3]
        Rn, pn = sw.node_R.numpy().astype(np.float64), sw.node_p.numpy().astype(np.float64)
        R_w = np.einsum("bij,bwjk,bwnkl->bwnil", R_o, Rj, Rn)
        p_w = (st["p"][:, None, None, :] + np.einsum("bij,bwj->bwi", R_o, Pj)[:, :, None, :]
               + np.einsum("bij,bwjk,bwnk->bwni", R_o, Rj, pn))
        return R_w, p_w

    # ------------------------------------------------------------------ run
    def run(self, periods: float = 5, record_every: int = 1, snapshots: int | list[int] | None = None,
            progress: bool | Callable[[int, int], None] = False, initial: State | None = None,
            record_nodes: list[int] | None = None, use_graph: bool = True, checkpoint=None,
            checkpoint_every: int = 100, keep_checkpoint: bool = False,
            _stop_after_records: int | None = None) -> Result:
        """Integrate ``periods`` flapping periods (periods * steps_per_period steps) and record every ``record_every``
        steps.  ``snapshots``: record indices (or a count, spread evenly) at which the Lambda field is stored.
        ``record_nodes``: instance indices whose node poses and Lambda are kept at every record (USD export).
        ``checkpoint``: a .npz path; the state and the records so far are saved there every ``checkpoint_every``
        records (atomically), and a run started with the same arguments and an existing checkpoint resumes from it
        (the result equals an uninterrupted run's); the file is removed when the run completes, unless
        ``keep_checkpoint``: then the complete run is checkpointed and the caller removes the file once it has written
        its outputs (a rerun before that rebuilds the result from the checkpoint without stepping).  A checkpoint that
        is unreadable, fails its sha256 or belongs to other arguments raises CheckpointError."""
        if initial is not None:
            self._check_initial(initial)
        nsteps, rec_steps = self._record_steps(periods, record_every)
        T = len(rec_steps)
        if snapshots is None:
            snap = set()
        elif isinstance(snapshots, int):
            snap = set(np.linspace(0, T - 1, max(1, snapshots)).round().astype(int).tolist()) if snapshots > 0 else set()
        else:
            snap = set(int(s) for s in snapshots)
            if any(s < 0 or s >= T for s in snap):
                raise SceneError(f"snapshots = {sorted(snap)}: record indices must be in [0, {T - 1}]")
        B = self.model.batch
        if record_nodes is not None:
            record_nodes = [int(i) for i in record_nodes]
            if not record_nodes or any(i < 0 or i >= B for i in record_nodes):
                raise SceneError(f"record_nodes = {record_nodes}: instance indices must be in [0, {B - 1}]")
        node_R, node_p, node_lam = [], [], []
        peak_lam = np.zeros((B, 3))
        acc = wp.zeros((B, N_ACC), dtype=self.S, device=self.device)  # device-side running maxima
        a = State(B, self.device, self.S)
        a.assign(initial if initial is not None else self.initial_state())
        recs: dict[str, list] = {k: [] for k in ("time", "position", "quaternion", "twist", "acceleration", "joint",
                                                "F_joint", "tether", "momentum", "com", "aero_force", "aero_moment",
                                                "aero_power", "joint_power", "kinetic")}
        snaps, snap_t = [], []
        bar = _progress(progress, nsteps)
        t0 = _time.perf_counter()
        step = 0
        start_ri = 0
        ck = Path(checkpoint) if checkpoint is not None else None
        key = self._run_key(periods, record_every, sorted(snap), record_nodes, initial)
        lists = {**{f"rec_{k}": v for k, v in recs.items()}, "node_R": node_R, "node_p": node_p, "node_lam": node_lam,
                 "snaps": snaps, "snap_t": snap_t}
        if ck is not None and (ck.exists() or ck.is_symlink()):
            d = _load_checkpoint(ck, key)
            for f in ("p", "q", "eta", "t", "step", "status"):
                getattr(a, f).assign(d[f"state_{f}"])
            step, start_ri, peak_lam = int(d["step"]), int(d["next_record"]), d["peak_lam"].copy()
            for name, lst in lists.items():
                if name in d:
                    lst.extend(list(d[name]))
            self.resumed_from_step = step
        for ri, target in enumerate(rec_steps):
            if ri < start_ri:
                continue
            while step < target:
                k = min(target - step, 50)
                self.advance(a, k, use_graph=use_graph)
                step += k
                if bar is not None:
                    bar(step, nsteps)
            o = self.observe(a, internal_wrench=True, copy_field=(ri in snap) or record_nodes is not None)
            wp.launch(self.k_met.accumulate_metrics, dim=B, device=self.device,
                      inputs=[self.model.nodes, self.S(0.0), a.q, self._obs["joint_R"], self._obs["joint"],
                              self._obs_sweep.aero_root, self._add_root, self._obs_sweep.wing_energy, self._power_root,
                              self._lam], outputs=[acc])
            if record_nodes is not None:
                nk = self._node_world(a, o)
                node_R.append(nk[0][record_nodes]), node_p.append(nk[1][record_nodes])
                node_lam.append(o["internal_wrench"][record_nodes])
            st = a.numpy()
            recs["time"].append(st["t"]), recs["position"].append(st["p"]), recs["quaternion"].append(st["q"])
            recs["twist"].append(st["eta"]), recs["acceleration"].append(o["etadot_o"]), recs["joint"].append(o["joint"])
            recs["F_joint"].append(o["F_joint"]), recs["tether"].append(o["tether"])
            recs["momentum"].append(o["momentum"]), recs["com"].append(o["com"])
            fw, mw = self._aero_world(st, o)
            recs["aero_force"].append(fw), recs["aero_moment"].append(mw)
            recs["aero_power"].append(np.stack([o["wing_energy"][..., 1].sum(1), o["wing_energy"][..., 2].sum(1),
                                                o["power_root"][..., 0].sum(1)], axis=-1))
            recs["joint_power"].append(np.stack([(o["joint"][..., 3] * o["joint"][..., 1]).sum(1),
                                                 o["power_root"][..., 1].sum(1), o["power_root"][..., 2].sum(1)], axis=-1))
            recs["kinetic"].append(o["kinetic"])
            if ri in snap:
                snaps.append(o["internal_wrench"])
                snap_t.append(st["t"])
            stop = _stop_after_records is not None and ri + 1 >= _stop_after_records
            if ck is not None and (stop or ((ri + 1) % checkpoint_every == 0 and ri + 1 < T)):
                self._save_checkpoint(ck, key, a, step, ri + 1, np.maximum(peak_lam, acc.numpy()[:, 7:10]), lists)
            if stop:
                raise RunInterrupted(f"stopped after {ri + 1} records (test hook)")
        peak_lam = np.maximum(peak_lam, acc.numpy()[:, 7:10].astype(np.float64))
        if ck is not None:
            if not keep_checkpoint:
                ck.unlink(missing_ok=True)
            elif start_ri < T:  # complete: a rerun rebuilds the result from it
                self._save_checkpoint(ck, key, a, step, T, peak_lam, lists)
        wall = _time.perf_counter() - t0
        status = a.status.numpy()
        J = np.stack(recs["joint"])
        com = np.stack(recs["com"])
        res = Result(
            time=np.stack(recs["time"]), position=np.stack(recs["position"]), quaternion=np.stack(recs["quaternion"]),
            twist=np.stack(recs["twist"]), acceleration=np.stack(recs["acceleration"]), joint_angle=J[..., 0],
            joint_rate=J[..., 1], joint_torque=J[..., 3], reaction_wrench=np.stack(recs["F_joint"]),
            tether_wrench=np.stack(recs["tether"]), momentum=np.stack(recs["momentum"]), com=com[..., 1:],
            aero_force=np.stack(recs["aero_force"]), aero_moment=np.stack(recs["aero_moment"]),
            aero_power=np.stack(recs["aero_power"]), joint_power=np.stack(recs["joint_power"]),
            kinetic_energy=np.stack(recs["kinetic"]), frequency=self.model.frequency.copy(),
            gravity=self.model.value("environment.gravity"), peak_internal_torque=peak_lam,
            record_steps=np.array(rec_steps), steps_per_period=self.model.steps_per_period,
            total_mass=com[0, :, 0], status=status, scene=self.scene,
            params={k: np.asarray(v) for k, v in self.model.overrides.items()},
            snapshot_time=np.stack(snap_t) if snaps else None,
            internal_wrench=np.stack(snaps) if snaps else None,
            node_x=self.model.node_positions() if snaps else None, wall_time=wall)
        if record_nodes is not None:
            from .model import chord_at

            P = self.model.params
            res.node_instances = np.array(record_nodes)
            res.node_R, res.node_p, res.node_lambda = np.stack(node_R), np.stack(node_p), np.stack(node_lam)
            res.node_chord = chord_at(self.scene["wing.chord.shape"], P[L.CHORD_MAX], P[L.SPAN],
                                      self.model.node_positions())[record_nodes]
            res.leading_edge_radius = P[L.LE_RADIUS][record_nodes]
        return res


def period_weights_from_steps(rec_steps: list[int], steps_per_period: int) -> np.ndarray:
    """Quadrature weights of the records for the mean over the whole periods after the first (as Result.period_weights,
    from the integer step numbers): composite Simpson, trapezoid for an odd number of intervals."""
    steps = np.asarray(rec_steps)
    n = steps[-1] // steps_per_period
    start = steps_per_period if n >= 2 else 0
    idx = np.nonzero((steps >= start) & (steps <= n * steps_per_period))[0]
    w = np.zeros(len(steps))
    m = len(idx) - 1
    if m < 1:
        w[idx] = 1.0
        return w
    ww = np.ones(m + 1)
    if m % 2 == 0:
        ww[1:-1:2], ww[2:-1:2] = 4.0, 2.0
    else:
        ww[0] = ww[-1] = 0.5
    w[idx] = ww
    return w


def _progress(progress, total):
    if progress is False or progress is None:
        return None
    if callable(progress):
        return progress
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    bar = tqdm(total=total, unit="step", desc="warpmoth")

    def update(done, tot):
        bar.update(done - bar.n)
        if done >= tot:
            bar.close()

    return update
