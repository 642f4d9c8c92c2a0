"""
Choices of the matrix alpha of the local model ``Y'' = F + alpha u`` (section III-B).

- ``switching`` (eq. (10)): ``alpha = [[sig(cos), -sig(sin)], [sig(sin), sig(cos)]]`` of the
  estimated heading, with ``sig(0) = 1``: one of the four constant matrices alpha_1..alpha_4,
  selected by the switching index ``i(theta_hat)`` (the paper's Fig. 6);
- ``rotation``: the rotation matrix of the estimated heading (the second choice of III-B);
- ``linearizing``: ``G`` of eq. (4) with the estimated heading and speed (the first choice),
  the speed kept at least ``v_min`` in magnitude so the matrix stays invertible.
"""
from __future__ import annotations

import math

import numpy as np

from .modes import AlphaMode


ALPHA_MATRICES = {
    1: np.array([[1.0, -1.0], [1.0, 1.0]]),
    2: np.array([[-1.0, -1.0], [1.0, -1.0]]),
    3: np.array([[-1.0, 1.0], [-1.0, -1.0]]),
    4: np.array([[1.0, 1.0], [-1.0, 1.0]]),
}
_INVERSES = {k: np.linalg.inv(a) for k, a in ALPHA_MATRICES.items()}
# the same as flat tuples of floats (a00, a01, a10, a11) for the scalar path
_FLAT = {k: tuple(float(v) for v in a.ravel()) for k, a in ALPHA_MATRICES.items()}
_FLAT_INV = {k: tuple(float(v) for v in a.ravel()) for k, a in _INVERSES.items()}


def sig(value: float) -> float:
    """Return -1.0 for a negative value, else 1.0 (the paper's sign function, 0 -> 1)."""
    return -1.0 if value < 0.0 else 1.0


def switching_index(theta_hat: float) -> int:
    """
    Switching signal ``i(theta_hat)`` of eq. (10), in {1, 2, 3, 4}.

    Built from the signs of cos and sin with ``sig(0) = 1``, so the boundaries (where eq. (10)
    leaves the index open) fall on the side where the sign function puts them.
    """
    c, s = sig(math.cos(theta_hat)), sig(math.sin(theta_hat))
    if c > 0:
        return 1 if s > 0 else 4
    return 2 if s > 0 else 3


def alpha_entries(mode: AlphaMode, theta_hat: float, v_hat: float = 0.0, v_min: float = 0.1
                  ) -> tuple[tuple[float, float, float, float],
                             tuple[float, float, float, float], int]:
    """
    Return ``alpha_matrix`` on plain floats: ``((a00, a01, a10, a11), inverse, index)``.

    The matrices are row-major flattened; the numbers are those of ``alpha_matrix``.
    """
    c, s = math.cos(theta_hat), math.sin(theta_hat)
    if c < 0.0:  # switching_index with the cos and sin computed once
        idx = 3 if s < 0.0 else 2
    else:
        idx = 4 if s < 0.0 else 1
    if mode is AlphaMode.SWITCHING:
        return _FLAT[idx], _FLAT_INV[idx], idx
    if mode is AlphaMode.ROTATION:
        return (c, -s, s, c), (c, s, -s, c), idx
    vf = v_hat if abs(v_hat) >= v_min else (v_min if v_hat >= 0.0 else -v_min)
    return (c, -vf * s, s, vf * c), (c, s, -s / vf, c / vf), idx


def alpha_matrix(mode: AlphaMode, theta_hat: float, v_hat: float = 0.0,
                 v_min: float = 0.1) -> tuple[np.ndarray, np.ndarray, int]:
    """Return ``(alpha, alpha_inverse, switching_index)`` for the estimated heading and speed."""
    idx = switching_index(theta_hat)
    if mode is AlphaMode.SWITCHING:
        return ALPHA_MATRICES[idx], _INVERSES[idx], idx
    c, s = math.cos(theta_hat), math.sin(theta_hat)
    if mode is AlphaMode.ROTATION:
        return np.array([[c, -s], [s, c]]), np.array([[c, s], [-s, c]]), idx
    vf = v_hat if abs(v_hat) >= v_min else (v_min if v_hat >= 0.0 else -v_min)
    a = np.array([[c, -vf * s], [s, vf * c]])
    a_inv = np.array([[c, s], [-s / vf, c / vf]])
    return a, a_inv, idx
