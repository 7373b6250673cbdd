"""Named device data crossing kernel boundaries (MJWarp style: one named array per field, leading batch dimension).

Built once per scalar type S by :func:`device_types`.  Kernels take these structs instead of positional arrays, so a
swapped pair of same-typed outputs is a name error, never a silent wrong result:

- ``Model``: the static per-instance parameters of a batch (one array per field, [B] or [B, 3]; threads of consecutive
  instances read consecutive addresses) and the global switches of the run;
- ``ThoraxState``: the state of every instance (Newton's State: what a step maps state_in -> state_out): the thorax
  pose and twist, and the modal coordinates of passive wings;
- ``StageRates``: stage derivatives k of (p, q, eta, wing_q, wing_qd) (RK4, ROS2);
- ``SweepOutput``: what the forward sweep (kernels/forward_sweep.py) writes per (instance, wing), plus per-node
  storage on observation sweeps;
- ``Observation``: outputs of the thorax observation (kernels/thorax_dynamics.py ``observe``);
- ``InternalWrench``: outputs of the backward sweep (kernels/backward_sweep.py);
- ``MetricSums``: the on-device running sums and maxima of the scan metrics (kernels/metrics.py).

Shapes: [B] per instance, [B, 2] per (instance, wing), [B, 2, N] per node.  Twists (V, Omega) and wrenches (f, m),
linear part first (kernels/spatial.py).
"""

import enum
import functools
import types

import warp as wp

from .spatial import scalar_types


class Mode(enum.IntEnum):
    """How the thorax moves (scene key thorax.mode)."""

    FREE = 0
    TETHERED = 1
    PRESCRIBED = 2


class Profile(enum.IntEnum):
    """Spatial profile alpha(X) of an imposed strain (kinematics.<strain>.profile)."""

    NONE = 0
    EXP_SATURATING = 1
    UNIFORM = 2


class ChordShape(enum.IntEnum):
    """Chord distribution c(X) (wing.chord.shape)."""

    UNIFORM = 0
    ELLIPTIC = 1


class Coefficients(enum.IntEnum):
    """Stationary C_L, C_D fits (aerodynamics.coefficients)."""

    DICKINSON = 0
    SINUSOIDAL = 1
    WANG = 2
    THIN_AIRFOIL = 3


class AeroModel(enum.IntEnum):
    """Aerodynamic model (aerodynamics.model): the quasi-steady terms, or the vortex lattice's section wrench
    (Model.section_wrench, written by warpmoth/core/aero_coupling.py before each step)."""

    QUASI_STEADY = 0
    UVLM = 1


class AeroTerms(enum.IntFlag):
    """Aerodynamic terms switched on (bit mask)."""

    STATIONARY = 1
    ROTATIONAL = 2
    ADDED_MASS = 4


def _struct(name: str, S, fields: dict):
    """A wp.struct named ``<name>_<S>`` with the given field annotations (one class per precision)."""
    cls = type(f"{name}_{S.__name__}", (), {"__annotations__": fields, "__module__": __name__})
    cls.__qualname__ = cls.__name__
    return wp.struct(cls)


@functools.lru_cache(maxsize=None)
def device_types(S):
    """Namespace of the structs above for scalar type S."""
    vec3, vec4, vec6, mat33, mat66 = scalar_types(S)
    a1 = functools.partial(wp.array, ndim=1)
    a2 = functools.partial(wp.array, ndim=2)
    a3 = functools.partial(wp.array, ndim=3)

    HarmonicLaw = _struct(
        "HarmonicLaw",
        S,
        {
            "offset": S,  # offset + sum_n cos_n cos(n w t) + sin_n sin(n w t), n = 1..3
            "cos": vec3,
            "sin": vec3,
        },
    )
    Model = _struct(
        "Model",
        S,
        {
            # global switches of the run (same for every instance)
            "nodes": int,
            "chord_shape": int,
            "torsion_profile": int,
            "bend_y_profile": int,
            "bend_z_profile": int,
            "coefficients": int,
            "aero_terms": int,
            "mode": int,
            "aero_model": int,  # AeroModel: 1 = add section_wrench to F_bar (the quasi-steady terms are then off)
            # passive strain modes per wing (kernels/strain_modes.py): Legendre modes of K_X, K_Y, K_Z (0 = imposed)
            "modes_x": int,
            "modes_y": int,
            "modes_z": int,
            # per-instance parameters [B] / [B] of vec3
            "thorax_mass": a1(dtype=S),
            "thorax_semi_axes": a1(dtype=vec3),
            "span": a1(dtype=S),
            "chord_max": a1(dtype=S),
            "wing_mass": a1(dtype=S),
            "leading_edge_mass_fraction": a1(dtype=S),
            "leading_edge_radius": a1(dtype=S),
            "membrane_area": a1(dtype=S),  # discrete area of one membrane (areal density normalisation)
            "root_position": a1(dtype=vec3),  # right wing, thorax frame (left mirrored)
            "stroke_plane": a1(dtype=S),  # rad
            "omega": a1(dtype=S),
            "dt": a1(dtype=S),
            "gravity": a1(dtype=vec3),
            "air_density": a1(dtype=S),
            "wind": a1(dtype=vec3),
            "rotational_coefficient": a1(dtype=S),
            "center_chord_fraction": a1(dtype=S),
            "flap": a1(dtype=HarmonicLaw),
            "pitch": a1(dtype=HarmonicLaw),  # angles (rad)
            "torsion": a1(dtype=HarmonicLaw),
            "bend_y": a1(dtype=HarmonicLaw),
            "bend_z": a1(dtype=HarmonicLaw),  # h(t)
            "torsion_alpha1": a1(dtype=S),
            "torsion_alpha2": a1(dtype=S),
            "bend_y_alpha1": a1(dtype=S),
            "bend_y_alpha2": a1(dtype=S),
            "bend_z_alpha1": a1(dtype=S),
            "bend_z_alpha2": a1(dtype=S),
            # passive strain modes (NQ = modes_x + modes_y + modes_z per wing; [B, 1(, 1)] zeros when none):
            # generalized stiffness K_kl = int k(X) P_k P_l dX (block-diagonal per strain), rest-strain load
            # rho_k = int k(X) P_k alpha_rest(X) dX, stiffness-proportional damping beta_k (D = beta K)
            "modal_stiffness": a3(dtype=S),  # [B, NQ, NQ]  N m^2 * m (q in rad/m)
            "modal_rest": a2(dtype=S),  # [B, NQ]
            "modal_damping": a2(dtype=S),  # [B, NQ]  s
            "modal_rest_energy": a2(dtype=S),  # [B, 3] c = int k(X) alpha_rest(X)^2 dX per strain (rest-strain power)
            # aerodynamics.model = "uvlm": the lattice's wrench per unit span at every node (force, moment about the
            # node's origin P, node axes), held over a time step ([B, 2, N]; [B, 2, 1] zeros otherwise)
            "section_wrench": a3(dtype=vec6),
        },
    )
    ThoraxState = _struct(
        "ThoraxState",
        S,
        {
            "p": a1(dtype=vec3),  # position (world)
            "q": a1(dtype=vec4),  # unit quaternion (w, x, y, z)
            "eta": a1(dtype=vec6),  # body twist (V, Omega)
            "t": a1(dtype=S),  # time (s)
            "step": a1(dtype=int),  # steps taken
            "status": a1(dtype=int),  # 0 ok, k > 0 diverged at step k
            # passive wings: modal coordinates q_k and rates of the strain modes [B, 2, NQ] ([B, 2, 1] when none)
            "wing_q": a3(dtype=S),
            "wing_qd": a3(dtype=S),
        },
    )
    StageRates = _struct(
        "StageRates",
        S,
        {
            "p": a1(dtype=vec3),
            "q": a1(dtype=vec4),
            "eta": a1(dtype=vec6),
            "wing_q": a3(dtype=S),
            "wing_qd": a3(dtype=S),
        },
    )
    SweepOutput = _struct(
        "SweepOutput",
        S,
        {
            # every sweep [B, 2]
            "M_plus": a2(dtype=mat66),  # M_j transported to the thorax frame (11)
            "F_plus": a2(dtype=vec6),  # wing terms of F0+ (12), thorax frame
            "node_speed_sq_max": a2(dtype=S),  # max over the nodes of |V|^2 and |Omega|^2 (divergence check)
            # passive wings (kernels/generalized_dynamics.py) [B, 2, NQ]: the modal rate is bias - gain . eta_dot_o
            "modal_bias": a3(dtype=S),
            "modal_gain": a3(dtype=vec6),
            "modal_mass": a3(dtype=S),  # M_qq [B, 2, NQ * NQ] (row-major), written when asked (step-size check)
            # observation sweeps only (store_nodes = 1) [B, 2]
            "M_root": a2(dtype=mat66),  # M_j (24), frame j
            "B_root": a2(dtype=vec6),  # F_gyr,j - F_ext,j (26) - (25), frame j
            "zeta_root": a2(dtype=vec6),  # zeta_j: joint acceleration free of eta_dot_o (4)
            "momentum": a2(dtype=vec6),  # structural momentum of the wing, thorax frame
            "fluid_impulse": a2(dtype=vec6),  # added-mass impulse M_add eta_r of the wing, thorax frame
            "mass": a2(dtype=S),  # lumped wing mass
            "com": a2(dtype=vec3),  # wing centre of mass, thorax frame
            "aero_stationary": a2(dtype=vec6),  # stationary aerodynamic wrench, frame j
            "aero_rotational": a2(dtype=vec6),  # rotational aerodynamic wrench, frame j
            "kinetic_energy": a2(dtype=S),  # structural kinetic energy of the wing
            "power_stationary": a2(dtype=S),  # power of the stationary forces on the wing
            "power_rotational": a2(dtype=S),
            "pitch_rate": a2(dtype=S),  # root pitch rate (for the pitch actuation power)
            # differentiable build only (kernels/forward_sweep.py grad): node-loop running sums, reloaded after it
            "carry_momentum": a2(dtype=vec6),
            "carry_fluid_impulse": a2(dtype=vec6),
            "carry_first": a2(dtype=vec3),
            # differentiable modal sweep (kernels/generalized_dynamics.py grad) [B, 2, NQ]: the running C columns and
            # F_q; per node [B, 2, N NQ]: the carried Jacobian columns (its M_qq: modal_mass, M_j, Bsum: M_root, B_root)
            "carry_C": a3(dtype=vec6),
            "carry_Fq": a3(dtype=S),
            "node_J": a3(dtype=vec6),
            # per node [B, 2, N]
            "node_R": a3(dtype=mat33),
            "node_p": a3(dtype=vec3),  # node frames / points in frame j
            "node_eta": a3(dtype=vec6),
            "node_zeta": a3(dtype=vec6),  # node twists, root-acceleration-free part of eta_dot
            "node_F": a3(dtype=vec6),  # F_bar: gravity + stationary + rotational + added-mass velocity part
            "node_M": a3(dtype=mat66),
            "node_Ma": a3(dtype=mat66),  # M_s + M_add, M_add
            "node_Fav": a3(dtype=vec6),  # velocity part of the added-mass force
            "node_strain_rate": a3(dtype=vec3),  # imposed angular strain rates (K_X, K_Y, K_Z)_dot
            "node_aero": a3(dtype=vec6),  # stationary + rotational aerodynamic wrench per unit span, node frame
        },
    )
    Observation = _struct(
        "Observation",
        S,
        {
            "thorax_acceleration": a1(dtype=vec6),  # eta_dot_o (10)
            "tether_wrench": a1(dtype=vec6),  # wrench of the support on the thorax, thorax frame
            "reaction_wrench": a2(dtype=vec6),  # F_j (6)/(7)/(22), frame j
            "joint_acceleration": a2(dtype=vec6),  # eta_dot_j, frame j
            "joint_angle": a2(dtype=S),
            "joint_rate": a2(dtype=S),
            "joint_angle_acceleration": a2(dtype=S),
            "joint_torque": a2(dtype=S),  # tau_j = A_j^T F_j
            "joint_R": a2(dtype=mat33),
            "joint_P": a2(dtype=vec3),  # ^o g_j (1)
            "momentum": a1(dtype=vec6),  # structural momentum about the world origin, world axes
            "impulse": a1(dtype=vec6),  # momentum + added-mass impulse of the air
            "total_mass": a1(dtype=S),
            "com": a1(dtype=vec3),  # world
            "kinetic_energy": a1(dtype=S),
        },
    )
    InternalWrench = _struct(
        "InternalWrench",
        S,
        {
            "field": a3(dtype=vec6),  # Lambda at the nodes, node frames [B, 2, N]
            "root": a2(dtype=vec6),  # Lambda(0) in frame j (= F_j, eq 22)
            "added_mass_wrench": a2(dtype=vec6),  # added-mass wrench on the wing, frame j
            "power_added_mass": a2(dtype=S),  # power of the added-mass force on the wing
            "power_strain": a2(dtype=S),  # actuation power of the strain field (imposed + passive rest strains)
            "power_pitch": a2(dtype=S),  # actuation power of the root pitch
            "peak": a2(dtype=vec3),  # max over the nodes of |Lambda_s|, |Lambda_n|, |Lambda_a| (torsion, bendings)
        },
    )
    MetricSums = _struct(
        "MetricSums",
        S,
        {
            "weight": a1(dtype=S),
            "lift": a1(dtype=S),
            "force_x": a1(dtype=S),
            "force_y": a1(dtype=S),
            "power_air_to_wings": a1(dtype=S),
            "power_mechanical": a1(dtype=S),
            "pitching_moment": a1(dtype=S),  # weighted sums
            "peak_flapping_torque": a1(dtype=S),
            "peak_torsion_torque": a1(dtype=S),  # running maxima
            "peak_bending_n_torque": a1(dtype=S),
            "peak_bending_a_torque": a1(dtype=S),
        },
    )
    return types.SimpleNamespace(
        HarmonicLaw=HarmonicLaw,
        Model=Model,
        ThoraxState=ThoraxState,
        StageRates=StageRates,
        SweepOutput=SweepOutput,
        Observation=Observation,
        InternalWrench=InternalWrench,
        MetricSums=MetricSums,
    )


def struct_fields(struct) -> dict:
    """Field name -> Warp type of a wp.struct (for allocation by name on the host)."""
    return dict(struct.vars)
