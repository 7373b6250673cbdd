"""Spatial (SE(3)) algebra as Warp functions, paper appendix eqs (28)-(30).

Conventions (used everywhere in warpmoth):
- twist  eta = (V, Omega): linear part first, angular second, expressed in the moving frame (eq 2, 14);
- wrench F = (f, m): force first, moment second, dual to twists (power = eta . F);
- a pose g = (R, p) is the frame of a child expressed in its parent (eq 28);
- Ad_g maps child twists to the parent (eq 29, written for g^{-1} in the paper), Ad*_g = Ad_g^T (duality);
- ad_eta = [[Omega^, V^], [0, Omega^]] (eq 30), ad*_eta = ad_eta^T.
Warp's own ``spatial_vector`` helpers use (angular, linear) order and are not used here.

Functions are built once per scalar type (float32 / float64) by :func:`spatial`.
"""

import functools
import os
import types

import warp as wp

# the modules of the imposed-strain RK4 path, which every Simulator loads up front (in parallel): forward_sweep.py |
# thorax_dynamics.py's RK4 step | its observation and zero-impulse twist | backward_sweep.py + metrics.py
MODULE_PARTS = ("sweep", "thorax", "thorax_observe", "observe")
# modules of other paths, compiled only by a scene whose path uses them (see :func:`path_parts`), else on first launch:
# the general sweep (control input, passive wings), thorax_dynamics.py's ROS2 step and modal solve (passive wings,
# numerics.integrator = "ros2"), modal_<mx>_<my>_<mz>[_ctl] (kernels/generalized_dynamics.py)
OTHER_PARTS = ("sweep_general", "thorax_modal", "sweep_stage", "sweep_store", "sweep_metrics", "sweep_stage_fast")


def kernel_module(S, part: str, grad: bool = False):
    """The Warp module holding one part of warpmoth's forward kernels of scalar type S (one compile per precision,
    part and device; the parts compile in parallel, see :func:`load_kernels`).  Adjoints are not compiled
    (``enable_backward = False``): nothing differentiates the forward path, and skipping them cuts the cold start; a
    differentiable build gets modules of its own: ``grad`` (module ``warpmoth_<part>_<S>_grad``, adjoints on,
    warpmoth/gradients.py), compiled only when gradients are asked for."""
    if part not in MODULE_PARTS and part not in OTHER_PARTS and not part.startswith("modal_"):
        raise ValueError(
            f"part = {part!r}: one of {MODULE_PARTS}, sweep_general (control input, passive wings), thorax_modal "
            "(ROS2, modal solve) or modal_<mx>_<my>_<mz>[_ctl] (passive wings)"
        )
    if grad:
        mod = wp.get_module(f"warpmoth_{part}_{S.__name__}_grad")
        mod.options["enable_backward"] = True
        return mod
    mod = wp.get_module(f"warpmoth_{part}_{S.__name__}")
    mod.options["enable_backward"] = os.environ.get("WARPMOTH_ENABLE_BACKWARD") == "1"  # 1: only to measure its cost
    if part.endswith("_fast"):  # numerics.fast_math (CUDA float32; the CPU ignores the option)
        mod.options["fast_math"] = True
    return mod


def kernels_cached(precision: str, device, extra_parts=()) -> bool:
    """Whether Warp's kernel cache holds a build of every forward module of this precision for this kind of device
    (a cheap look at the cache folder, for the first-use announcement; a stale build of older code also counts)."""
    from pathlib import Path

    wp.init()
    root = Path(wp.config.kernel_cache_dir or "")
    if not root.is_dir():
        return False
    kind = "cpu" if str(device).startswith("cpu") else "sm"
    parts = path_parts(any(str(e).startswith("modal_") for e in extra_parts), cuda=kind == "sm") + tuple(extra_parts)
    return all(
        any(
            kind in "".join(f.name for f in d.iterdir())
            for d in root.glob(f"wp_warpmoth_{p}_{precision}_*")
            if d.is_dir()
        )
        for p in parts
    )


def path_parts(passive: bool, integrator: str = "rk4", cuda: bool = False, fast_math: bool = False) -> tuple[str, ...]:
    """The kernel modules (parts, :func:`kernel_module`) that a scene's code path launches and a Simulator loads up
    front: the imposed-strain RK4 path's :data:`MODULE_PARTS`, plus the ROS2 step / modal solve (``thorax_modal``)
    and the general sweep for passive wings or the ROS2 integrator.  Anything else (a control input engaged later,
    gradients, the vortex lattice) compiles when first launched, in the same process.  ``cuda``: the fast sweep as
    its stage and observation builds (``sweep_stage``, ``sweep_store``: kernels/forward_sweep.py) instead of
    ``sweep``, and the metrics observation's (``sweep_metrics``: what a scan's run_metrics launches; compiled beside
    the others rather than serially at the first scan batch); with ``fast_math`` (numerics.fast_math) the stage
    build's fast-math module ``sweep_stage_fast``."""
    parts = tuple(MODULE_PARTS)
    if cuda:
        stage = "sweep_stage_fast" if fast_math else "sweep_stage"
        parts = tuple(q for p in parts for q in ((stage, "sweep_store", "sweep_metrics") if p == "sweep" else (p,)))
    if passive or integrator == "ros2":
        parts += ("thorax_modal",)
    if passive:
        parts += ("sweep_general",)
    return parts


def load_kernels(S, device, extra=(), parts=MODULE_PARTS):
    """Compile (or load from the kernel cache) the ``parts`` of the forward kernels of scalar type S on ``device``
    (default: the imposed-strain RK4 path; a scene's own: :func:`path_parts`) and the ``extra`` modules (a
    passive-wing layout), in parallel (NVRTC / clang in worker threads).  Every kernel of these modules must have been
    built (its factory called) before: a kernel added to a loaded module changes its hash and recompiles all of it."""
    mods = [kernel_module(S, p) for p in parts] + list(extra)
    wp.force_load(device=device, modules=mods, max_workers=len(mods))


def scalar_types(S):
    """Vector/matrix types of scalar type S: vec3, vec4, vec6, mat33, mat66."""
    if S == wp.float64:
        return wp.vec3d, wp.vec4d, wp.types.vector(6, wp.float64), wp.mat33d, wp.types.matrix((6, 6), wp.float64)
    return wp.vec3f, wp.vec4f, wp.types.vector(6, wp.float32), wp.mat33f, wp.types.matrix((6, 6), wp.float32)


@functools.lru_cache(maxsize=None)
def spatial(S):
    """Namespace of spatial-algebra @wp.func's for scalar type S."""
    vec3, vec4, vec6, mat33, mat66 = scalar_types(S)
    zero = S(0.0)
    one = S(1.0)

    @wp.func
    def lin(x: vec6) -> vec3:
        """Linear part V of a twist (or force f of a wrench)."""
        return vec3(x[0], x[1], x[2])

    @wp.func
    def ang(x: vec6) -> vec3:
        """Angular part Omega of a twist (or moment m of a wrench)."""
        return vec3(x[3], x[4], x[5])

    @wp.func
    def join(a: vec3, b: vec3) -> vec6:
        """(linear, angular) -> 6-vector."""
        return vec6(a[0], a[1], a[2], b[0], b[1], b[2])

    @wp.func
    def hat(v: vec3) -> mat33:
        """Skew matrix v^ with v^ b = v x b (footnote 1)."""
        return mat33(zero, -v[2], v[1], v[2], zero, -v[0], -v[1], v[0], zero)

    @wp.func
    def rot_axis(axis: int, q: S) -> mat33:
        """Rotation by angle q about local axis 0 (x / s), 1 (y / n) or 2 (z / a)."""
        c = wp.cos(q)
        s = wp.sin(q)
        if axis == 0:
            return mat33(one, zero, zero, zero, c, -s, zero, s, c)
        if axis == 1:
            return mat33(c, zero, s, zero, one, zero, -s, zero, c)
        return mat33(c, -s, zero, s, c, zero, zero, zero, one)

    @wp.func
    def se3_exp(xi: vec6):
        """exp of the strain step xi^ in SE(3) (closed form, eq 17 over a segment of constant xi): returns (R, p) with
        R = I + (sin t / t) W + ((1 - cos t) / t^2) W^2 and p = (I + ((1 - cos t) / t^2) W + ((t - sin t) / t^3) W^2) V,
        W = Omega^, t = |Omega| (Taylor series below t = 1e-3)."""
        V = lin(xi)
        W = hat(ang(xi))
        W2 = W * W
        t = wp.length(ang(xi))
        a = one
        b = S(0.5)
        c = one / S(6.0)
        if t > S(1.0e-3):
            a = wp.sin(t) / t
            b = (one - wp.cos(t)) / (t * t)
            c = (t - wp.sin(t)) / (t * t * t)
        else:
            t2 = t * t
            a = one - t2 / S(6.0)
            b = S(0.5) - t2 / S(24.0)
            c = one / S(6.0) - t2 / S(120.0)
        I = mat33(one, zero, zero, zero, one, zero, zero, zero, one)
        return I + a * W + b * W2, (I + b * W + c * W2) * V

    @wp.func
    def unit_axis(axis: int) -> vec3:
        if axis == 0:
            return vec3(one, zero, zero)
        if axis == 1:
            return vec3(zero, one, zero)
        return vec3(zero, zero, one)

    @wp.func
    def twist_to_parent(R: mat33, p: vec3, x: vec6) -> vec6:
        """Ad_g x for g = (R, p): child twist -> parent frame (eq 29)."""
        w = R * ang(x)
        return join(R * lin(x) + wp.cross(p, w), w)

    @wp.func
    def twist_to_child(R: mat33, p: vec3, x: vec6) -> vec6:
        """Ad_{g^-1} x: parent twist -> child frame (eq 2: eta_j = Ad_{jg_o} eta_o)."""
        Rt = wp.transpose(R)
        return join(Rt * (lin(x) - wp.cross(p, ang(x))), Rt * ang(x))

    @wp.func
    def wrench_to_child(R: mat33, p: vec3, F: vec6) -> vec6:
        """Ad*_g F = Ad_g^T F: parent wrench -> child frame (appendix)."""
        Rt = wp.transpose(R)
        return join(Rt * lin(F), Rt * (ang(F) - wp.cross(p, lin(F))))

    @wp.func
    def max_keep_nonfinite(a: S, x: S) -> S:
        """max(a, x) that keeps a NaN or inf of either argument (wp.max drops NaN: a NaN design would report 0)."""
        if not wp.isfinite(a):
            return a
        if not wp.isfinite(x):
            return x
        return wp.max(a, x)

    @wp.func
    def peak_torques(pk: vec3, lam: vec6) -> vec3:
        """Running maxima (max_keep_nonfinite) of |Lambda_s|, |Lambda_n|, |Lambda_a|: the torsion and bending torques
        (the angular part of an internal wrench Lambda, node axes s, n, a)."""
        return vec3(
            max_keep_nonfinite(pk[0], wp.abs(lam[3])),
            max_keep_nonfinite(pk[1], wp.abs(lam[4])),
            max_keep_nonfinite(pk[2], wp.abs(lam[5])),
        )

    @wp.func
    def wrench_to_parent(R: mat33, p: vec3, F: vec6) -> vec6:
        """Ad*_{g^-1} F = Ad_{g^-1}^T F: child wrench -> parent frame (eq 5, 11-12, 24-26)."""
        f = R * lin(F)
        return join(f, R * ang(F) + wp.cross(p, f))

    @wp.func
    def ad(eta: vec6, x: vec6) -> vec6:
        """ad_eta x (eq 30)."""
        V = lin(eta)
        W = ang(eta)
        return join(wp.cross(W, lin(x)) + wp.cross(V, ang(x)), wp.cross(W, ang(x)))

    @wp.func
    def coad(eta: vec6, F: vec6) -> vec6:
        """ad*_eta F = ad_eta^T F (eq 20, 26)."""
        V = lin(eta)
        W = ang(eta)
        return join(-wp.cross(W, lin(F)), -wp.cross(V, lin(F)) - wp.cross(W, ang(F)))

    @wp.func
    def twist_to_child_matrix(R: mat33, p: vec3) -> mat66:
        """The 6x6 matrix of Ad_{g^-1} (eq 29)."""
        Rt = wp.transpose(R)
        B = -(Rt * hat(p))
        A = mat66()
        for i in range(3):
            for j in range(3):
                A[i, j] = Rt[i, j]
                A[i, j + 3] = B[i, j]
                A[i + 3, j + 3] = Rt[i, j]
        return A

    @wp.func
    def congruence_pose(R: mat33, p: vec3, M: mat66) -> mat66:
        """Ad_{g^-1}^T M Ad_{g^-1} for symmetric M (eq 24), by 3x3 blocks: B_ij = R M_ij R^T, P = p^,
        [[B11, B12 - B11 P], [P B11 + B21, B22 + P B12 - B21 P - P B11 P]] (about half the work of two 6x6 products)."""
        M11 = mat33()
        M12 = mat33()
        M22 = mat33()
        for i in range(3):
            for j in range(3):
                M11[i, j] = M[i, j]
                M12[i, j] = M[i, j + 3]
                M22[i, j] = M[i + 3, j + 3]
        Rt = wp.transpose(R)
        B11 = R * M11 * Rt
        B12 = R * M12 * Rt
        B21 = wp.transpose(B12)
        B22 = R * M22 * Rt
        P = hat(p)
        PB11 = P * B11
        TR = B12 - B11 * P
        BL = PB11 + B21
        BR = B22 + P * B12 - B21 * P - PB11 * P
        out = mat66()
        for i in range(3):
            for j in range(3):
                out[i, j] = B11[i, j]
                out[i, j + 3] = TR[i, j]
                out[i + 3, j] = BL[i, j]
                out[i + 3, j + 3] = BR[i, j]
        return out

    @wp.func
    def rigid_inertia(m: S, ms: vec3, I: mat33) -> mat66:
        """6x6 inertia (eq 8): [[m 1, -ms^], [ms^, I]] with I about the frame origin."""
        H = hat(ms)
        M = mat66()
        for i in range(3):
            M[i, i] = m
            for j in range(3):
                M[i, j + 3] = -H[i, j]
                M[i + 3, j] = H[i, j]
                M[i + 3, j + 3] = I[i, j]
        return M

    @wp.func
    def spd_solve6(A: mat66, b: vec6) -> vec6:
        """Solve A x = b for symmetric positive definite 6x6 A (Cholesky), used for eq (10).  Every loop has a constant
        range (unrolled): Warp's adjoint of a function does not run a dynamic loop forward (range(j + 1, 6) is one)."""
        L = mat66()
        for j in range(6):
            s = A[j, j]
            for k in range(j):
                s = s - L[j, k] * L[j, k]
            d = wp.sqrt(s)
            L[j, j] = d
            for i in range(6):
                if i > j:
                    t = A[i, j]
                    for k in range(j):
                        t = t - L[i, k] * L[j, k]
                    L[i, j] = t / d
        y = vec6()
        for i in range(6):
            t = b[i]
            for k in range(i):
                t = t - L[i, k] * y[k]
            y[i] = t / L[i, i]
        x = vec6()
        for i in range(5, -1, -1):
            t = y[i]
            for k in range(6):
                if k > i:
                    t = t - L[k, i] * x[k]
            x[i] = t / L[i, i]
        return x

    @wp.func
    def quat_to_rot(q: vec4) -> mat33:
        """Rotation matrix of a unit quaternion q = (w, x, y, z)."""
        w = q[0]
        x = q[1]
        y = q[2]
        z = q[3]
        two = S(2.0)
        return mat33(
            one - two * (y * y + z * z),
            two * (x * y - w * z),
            two * (x * z + w * y),
            two * (x * y + w * z),
            one - two * (x * x + z * z),
            two * (y * z - w * x),
            two * (x * z - w * y),
            two * (y * z + w * x),
            one - two * (x * x + y * y),
        )

    @wp.func
    def quat_rate(q: vec4, W: vec3) -> vec4:
        """dq/dt = q (x) (0, Omega) / 2 for body angular velocity Omega."""
        h = S(0.5)
        return vec4(
            h * (-q[1] * W[0] - q[2] * W[1] - q[3] * W[2]),
            h * (q[0] * W[0] + q[2] * W[2] - q[3] * W[1]),
            h * (q[0] * W[1] + q[3] * W[0] - q[1] * W[2]),
            h * (q[0] * W[2] + q[1] * W[1] - q[2] * W[0]),
        )

    ns = types.SimpleNamespace(**{k: v for k, v in locals().items() if isinstance(v, wp.Function)})
    ns.vec3, ns.vec4, ns.vec6, ns.mat33, ns.mat66, ns.S = vec3, vec4, vec6, mat33, mat66, S
    return ns
