import numpy as np
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING


@pytest.fixture(scope="session")
def hawkmoth():
    import warpmoth

    return warpmoth.load_scene("hawkmoth")


def expm_twist(xi):
    """exp of the 4x4 hat of a (V, Omega) twist (footnote 2), by scipy: independent of the kernels."""
    from scipy.linalg import expm

    H = np.zeros((4, 4))
    V, W = xi[:3], xi[3:]
    H[:3, :3] = np.array([[0, -W[2], W[1]], [W[2], 0, -W[0]], [-W[1], W[0], 0]])
    H[:3, 3] = V
    return expm(H)


def vee(H):
    """(V, Omega) of a 4x4 element of se(3)."""
    return np.array([H[0, 3], H[1, 3], H[2, 3], H[2, 1], H[0, 2], H[1, 0]])
