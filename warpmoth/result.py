"""Result of a run: recorded trajectories with names (as ``Simulator.observe``'s :class:`Observation`), period
means, the summary, and ``trajectory.npz`` I/O (:meth:`Result.save_npz`, :meth:`Result.load`)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .scene import Scene

# per-record arrays [T, B, ...] of a Result, by name (the Recorder stacks the Observation fields of these names)
RECORDED = (
    "time",
    "position",
    "quaternion",
    "twist",
    "acceleration",
    "joint_angle",
    "joint_rate",
    "joint_torque",
    "reaction_wrench",
    "tether_wrench",
    "momentum",
    "impulse",
    "com",
    "aero_force",
    "aero_moment",
    "aero_power",
    "joint_power",
    "kinetic_energy",
)


@dataclass
class Result:
    """Recorded trajectories, numpy arrays with leading dims [T (records), B (instances)].

    Twists are (V, Omega) in the thorax frame; wrenches (f, m).  ``reaction_wrench`` is F_j, the wrench of the
    thorax on wing j in the joint frame j (eq 6/7/22); ``momentum`` is the structural momentum (linear, angular about
    the
    world origin, world axes) and ``impulse`` the total impulse of body + fluid (momentum + the wings' added-mass
    impulse
    M_add eta_r relative to the air), the quantity a zero-momentum start sets to zero."""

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
    impulse: np.ndarray | None = None  # [T, B, 6] total impulse of body + fluid (world origin, world axes)
    frequency: np.ndarray | None = None  # [B]
    peak_internal_torque: np.ndarray | None = (
        None  # [B, 3] max |angular part of Lambda| (s, n, a) over records, span, wings
    )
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
        out = {k: getattr(self, k) for k in RECORDED + ("total_mass", "status", "record_steps", "peak_internal_torque")}
        if self.internal_wrench is not None:
            out.update(snapshot_time=self.snapshot_time, internal_wrench=self.internal_wrench, node_x=self.node_x)
        for k, v in self.params.items():
            out[f"param:{k}"] = v
        return out

    def save_npz(self, path):
        """All arrays (``arrays()``) plus the resolved scene (TOML text), compressed, written atomically (never a
        truncated file; a symlink is refused); :meth:`load` reads it back."""
        from ._io import atomic_savez

        atomic_savez(
            path,
            compressed=True,
            **self.arrays(),
            **{
                "meta:scene_toml": np.array(self.scene.to_toml()),
                "meta:steps_per_period": np.array(self.steps_per_period),
            },
        )

    @classmethod
    def load(cls, path) -> "Result":
        """A Result back from ``trajectory.npz`` (or the run folder holding it), as written by :meth:`save_npz`."""
        from .scene import load_scene_text

        p = Path(path)
        if p.is_dir():
            p = p / "trajectory.npz"
        with np.load(p, allow_pickle=False) as d:
            data = {k: d[k] for k in d.files}
        scene = load_scene_text(str(data.pop("meta:scene_toml")), source=str(p))
        spp = int(data.pop("meta:steps_per_period"))
        params = {k.split(":", 1)[1]: data.pop(k) for k in list(data) if k.startswith("param:")}
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in data.items() if k in names}
        g = np.asarray(scene["environment.gravity"], dtype=np.float64)
        B = data["status"].shape[0]
        kw.setdefault("gravity", params.get("environment.gravity", np.broadcast_to(g, (B, 3)).copy()))
        f = params.get("kinematics.flap.frequency", np.full(B, float(scene["kinematics.flap.frequency"])))
        return cls(scene=scene, steps_per_period=spp, params=params, frequency=np.asarray(f, dtype=np.float64), **kw)

    def period_weights(self) -> np.ndarray:
        """[T, B] quadrature weights of the mean over the whole flapping periods after the first, [1/f, n/f] (all
        whole periods if n < 2, the whole run if shorter than a period): see :func:`period_weights_from_steps`."""
        w = period_weights_from_steps(list(self.record_steps), self.steps_per_period)
        return np.broadcast_to(w[:, None], self.time.shape)

    def period_mean(self, x: np.ndarray) -> np.ndarray:
        """Mean over the whole periods after the first (:meth:`period_weights`) of a [T, B, ...] array; NaN for a
        diverged instance (its records after the divergence are of a frozen state)."""
        w = self.period_weights()
        w = w.reshape(w.shape + (1,) * (x.ndim - 2))
        m = (x * w).sum(axis=0) / w.sum(axis=0)
        ok = (self.status == 0).reshape((-1,) + (1,) * (m.ndim - 1))
        return np.where(ok, m, np.nan)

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
            "mean_lift_components_N": {
                k: self.period_mean(Fz[..., i]).tolist()
                for i, k in enumerate(("stationary", "rotational", "added_mass"))
            },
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
            "momentum_drift_linear_kg_m_s": np.abs(self.momentum[:, :, :3] - self.momentum[:1, :, :3])
            .max(axis=(0, 2))
            .tolist(),
            "initial_momentum_structural": self.momentum[0].tolist(),
            "initial_impulse_total": self.impulse[0].tolist() if self.impulse is not None else None,
            "momentum_drift_angular_kg_m2_s": np.abs(self.momentum[:, :, 3:] - self.momentum[:1, :, 3:])
            .max(axis=(0, 2))
            .tolist(),
            "status": ["ok" if s == 0 else f"diverged at step {int(s)}" for s in self.status],
            "total_mass_kg": self.total_mass.tolist(),
            "wall_time_s": self.wall_time,
        }


def flag_nonfinite_records(res: Result):
    """Second line of defence behind the kernels' divergence check: an instance still marked ok whose recorded outputs
    (thorax state, forces, torques, powers, momentum) hold a non-finite value gets status = the step of that record."""
    T, B = res.time.shape
    bad = np.zeros((T, B), dtype=bool)
    for k, v in res.arrays().items():
        if isinstance(v, np.ndarray) and v.ndim >= 2 and v.shape[:2] == (T, B) and v.dtype.kind == "f":
            bad |= ~np.isfinite(v.reshape(T, B, -1)).all(axis=2)
    for b in np.nonzero(bad.any(axis=0) & (res.status == 0))[0]:
        res.status[b] = max(1, int(res.record_steps[int(np.argmax(bad[:, b]))]))


def mean_window(last_step: int, steps_per_period: int) -> tuple[int, int]:
    """The steps [a, b] a period mean averages over: the whole periods after the first, [T, nT] (n >= 2); all whole
    periods [0, T] if n = 1; the whole run [0, last_step] if it is shorter than one period (then not a period mean)."""
    n = last_step // steps_per_period
    if n >= 2:
        return steps_per_period, n * steps_per_period
    if n == 1:
        return 0, steps_per_period
    return 0, last_step


def period_weights_from_steps(rec_steps, steps_per_period: int) -> np.ndarray:
    """Quadrature weights of the records (integer step numbers) for the mean over :func:`mean_window`.  The records
    must include the window's ends (``Simulator`` always records the period boundaries).  Uniformly spaced records in
    the window: composite Simpson for an even number of intervals (fourth order), trapezoid for an odd one (second
    order, spectrally accurate for periodic signals over whole periods); non-uniform records (a ``record_every`` that
    does not divide the period): trapezoid on the actual spacing (second order)."""
    steps = np.asarray(rec_steps, dtype=np.int64)
    a, b = mean_window(int(steps[-1]), steps_per_period)
    idx = np.nonzero((steps >= a) & (steps <= b))[0]
    w = np.zeros(len(steps))
    if len(idx) == 0 or steps[idx[0]] != a or steps[idx[-1]] != b:
        raise ValueError(f"records {steps[idx].tolist()[:5]}...: must include the mean window's ends {a} and {b}")
    m = len(idx) - 1
    if m < 1:
        w[idx] = 1.0
        return w
    d = np.diff(steps[idx]).astype(np.float64)
    if np.all(d == d[0]):
        ww = np.ones(m + 1)
        if m % 2 == 0:
            ww[1:-1:2], ww[2:-1:2] = 4.0, 2.0
        else:
            ww[0] = ww[-1] = 0.5
    else:
        ww = np.zeros(m + 1)
        ww[:-1] += 0.5 * d
        ww[1:] += 0.5 * d
    w[idx] = ww
    return w
    ww = np.ones(m + 1)
    if m % 2 == 0:
        ww[1:-1:2], ww[2:-1:2] = 4.0, 2.0
    else:
        ww[0] = ww[-1] = 0.5
    w[idx] = ww
    return w
