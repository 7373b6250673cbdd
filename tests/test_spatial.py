"""Spatial algebra identities (appendix eqs 28-30), checked against scipy matrix exponentials and numpy."""

import numpy as np
import warp as wp
from conftest import expm_twist, vee
from scipy.spatial.transform import Rotation

from warpmoth.kernels import spatial

S = wp.float64
sp = spatial(S)


@wp.kernel
def _eval(
    R: wp.array(dtype=wp.mat33d),
    p: wp.array(dtype=wp.vec3d),
    x: wp.array(dtype=sp.vec6),
    F: wp.array(dtype=sp.vec6),
    q: wp.array(dtype=wp.vec4d),
    to_parent: wp.array(dtype=sp.vec6),
    to_child: wp.array(dtype=sp.vec6),
    w_child: wp.array(dtype=sp.vec6),
    w_parent: wp.array(dtype=sp.vec6),
    adx: wp.array(dtype=sp.vec6),
    coadF: wp.array(dtype=sp.vec6),
    Amat: wp.array(dtype=sp.mat66),
    qR: wp.array(dtype=wp.mat33d),
    Msym: wp.array(dtype=sp.mat66),
    cong: wp.array(dtype=sp.mat66),
):
    i = wp.tid()
    to_parent[i] = sp.twist_to_parent(R[i], p[i], x[i])
    to_child[i] = sp.twist_to_child(R[i], p[i], x[i])
    w_child[i] = sp.wrench_to_child(R[i], p[i], F[i])
    w_parent[i] = sp.wrench_to_parent(R[i], p[i], F[i])
    adx[i] = sp.ad(F[i], x[i])
    coadF[i] = sp.coad(x[i], F[i])
    Amat[i] = sp.twist_to_child_matrix(R[i], p[i])
    qR[i] = sp.quat_to_rot(q[i])
    cong[i] = sp.congruence_pose(R[i], p[i], Msym[i])


@wp.kernel
def _solve(A: wp.array(dtype=sp.mat66), b: wp.array(dtype=sp.vec6), x: wp.array(dtype=sp.vec6)):
    i = wp.tid()
    x[i] = sp.spd_solve6(A[i], b[i])


def hat3(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def Ad_np(g):
    """Ad_g in (V, Omega) order, built from its definition g xi^ g^-1 (independent of the kernels)."""
    A = np.zeros((6, 6))
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1
        A[:, k] = vee(g @ _hat4(e) @ np.linalg.inv(g))
    return A


def _hat4(xi):
    H = np.zeros((4, 4))
    H[:3, :3] = hat3(xi[3:])
    H[:3, 3] = xi[:3]
    return H


def _run(n=16, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    p = rng.normal(size=(n, 3))
    x = rng.normal(size=(n, 6))
    F = rng.normal(size=(n, 6))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    X = rng.normal(size=(n, 6, 6))
    Msym = X @ X.transpose(0, 2, 1)
    outs = [wp.zeros(n, dtype=sp.vec6) for _ in range(6)] + [wp.zeros(n, dtype=sp.mat66), wp.zeros(n, dtype=wp.mat33d)]
    cong = wp.zeros(n, dtype=sp.mat66)
    wp.launch(
        _eval,
        n,
        inputs=[
            wp.array(R, dtype=wp.mat33d),
            wp.array(p, dtype=wp.vec3d),
            wp.array(x, dtype=sp.vec6),
            wp.array(F, dtype=sp.vec6),
            wp.array(q, dtype=wp.vec4d),
        ],
        outputs=outs + [wp.array(Msym, dtype=sp.mat66), cong],
    )
    _run.cong = (Msym, cong.numpy())
    return (R, p, x, F, q), [o.numpy() for o in outs]


def test_adjoint_matches_definition_and_printed_eq29():
    (R, p, x, F, q), (tp, tc, wc, wpar, adx, coadF, Amat, qR) = _run()
    for i in range(len(R)):
        g = np.eye(4)
        g[:3, :3], g[:3, 3] = R[i], p[i]
        Ad = Ad_np(g)
        np.testing.assert_allclose(tp[i], Ad @ x[i], atol=1e-12)
        np.testing.assert_allclose(tc[i], np.linalg.solve(Ad, x[i]), atol=1e-12)
        np.testing.assert_allclose(Amat[i], np.linalg.inv(Ad), atol=1e-12)
        # printed eq (29): [[R', -R' p^], [0, R']] with R' = R^T (the paper writes Ad for ^j g_o = g^-1)
        Rt = R[i].T
        printed = np.block([[Rt, -Rt @ hat3(p[i])], [np.zeros((3, 3)), Rt]])
        np.testing.assert_allclose(Amat[i], printed, atol=1e-12)
        # block congruence (eq 24 transport) = Ad_{g^-1}^T M Ad_{g^-1}
        Msym, cong = _run.cong
        Ai = np.linalg.inv(Ad)
        np.testing.assert_allclose(cong[i], Ai.T @ Msym[i] @ Ai, rtol=1e-12, atol=1e-12 * np.abs(Msym[i]).max())
        # duality: Ad*_g = Ad_g^T
        np.testing.assert_allclose(wc[i], Ad.T @ F[i], atol=1e-12)
        np.testing.assert_allclose(wpar[i], np.linalg.inv(Ad).T @ F[i], atol=1e-12)


def test_adjoint_composition_and_inverse():
    rng = np.random.default_rng(3)
    for _ in range(5):
        g1, g2 = expm_twist(rng.normal(size=6)), expm_twist(rng.normal(size=6))
        np.testing.assert_allclose(Ad_np(g1 @ g2), Ad_np(g1) @ Ad_np(g2), atol=1e-10)
        np.testing.assert_allclose(Ad_np(np.linalg.inv(g1)), np.linalg.inv(Ad_np(g1)), atol=1e-10)
    (R, p, x, F, q), (tp, tc, *_rest) = _run(seed=5)
    # twist_to_child inverts twist_to_parent: apply child(parent(x)) via the kernel outputs' linearity
    for i in range(len(R)):
        g = np.eye(4)
        g[:3, :3], g[:3, 3] = R[i], p[i]
        np.testing.assert_allclose(Ad_np(g) @ tc[i], x[i], atol=1e-12)


def test_ad_is_derivative_of_Ad_and_coad_is_its_dual():
    (R, p, x, F, q), (tp, tc, wc, wpar, adx, coadF, Amat, qR) = _run(seed=7)
    eps = 1e-6
    for i in range(len(R)):
        xi, y = F[i], x[i]  # adx = ad_F x
        d = (Ad_np(expm_twist(eps * xi)) - Ad_np(expm_twist(-eps * xi))) / (2 * eps)
        np.testing.assert_allclose(adx[i], d @ y, atol=1e-7)
        # eq (30) block form
        ad30 = np.block([[hat3(xi[3:]), hat3(xi[:3])], [np.zeros((3, 3)), hat3(xi[3:])]])
        np.testing.assert_allclose(adx[i], ad30 @ y, atol=1e-12)
        # ad*_x F = ad_x^T F
        adx_mat = np.block([[hat3(y[3:]), hat3(y[:3])], [np.zeros((3, 3)), hat3(y[3:])]])
        np.testing.assert_allclose(coadF[i], adx_mat.T @ xi, atol=1e-12)


def test_quaternion_and_spd_solve():
    (R, p, x, F, q), (*_r, qR) = _run(seed=11)
    ref = Rotation.from_quat(np.c_[q[:, 1:], q[:, 0]]).as_matrix()
    np.testing.assert_allclose(qR, ref, atol=1e-12)
    rng = np.random.default_rng(2)
    X = rng.normal(size=(8, 6, 6))
    A = X @ X.transpose(0, 2, 1) + 0.1 * np.eye(6)
    b = rng.normal(size=(8, 6))
    out = wp.zeros(8, dtype=sp.vec6)
    wp.launch(_solve, 8, inputs=[wp.array(A, dtype=sp.mat66), wp.array(b, dtype=sp.vec6)], outputs=[out])
    np.testing.assert_allclose(out.numpy(), np.linalg.solve(A, b[..., None])[..., 0], rtol=1e-9, atol=1e-9)


@wp.kernel
def _exp(xi: wp.array(dtype=sp.vec6), R: wp.array(dtype=wp.mat33d), p: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    Ri, pi = sp.se3_exp(xi[i])
    R[i] = Ri
    p[i] = pi


def test_se3_exp_matches_matrix_exponential():
    rng = np.random.default_rng(4)
    xi = rng.normal(size=(12, 6))
    xi[:4, 3:] *= 1e-4  # small rotations: the Taylor branch
    xi[4:6, 3:] = 0.0
    R, p = wp.zeros(12, dtype=wp.mat33d), wp.zeros(12, dtype=wp.vec3d)
    wp.launch(_exp, 12, inputs=[wp.array(xi, dtype=sp.vec6)], outputs=[R, p])
    for i in range(12):
        g = expm_twist(xi[i])
        np.testing.assert_allclose(R.numpy()[i], g[:3, :3], atol=1e-13)
        np.testing.assert_allclose(p.numpy()[i], g[:3, 3], atol=1e-13)
