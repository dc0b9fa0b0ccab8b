"""scipy's ``Rotation.from_matrix(m).as_quat()`` for one matrix, bit for bit, in scalar math.

Meta-World's observation holds each object's quaternion, which it computes with scipy's
``Rotation`` object (about 60 us a call); the lean step needs the same numbers in about 1 us.
"""

from __future__ import annotations

import math

import numpy as np

_GRAM_TOL = 1e-13
"""Our Gram-matrix check: far inside scipy's ``isclose(..., atol=1e-12)`` orthogonality test,
so that a matrix passing it also passes scipy's, whatever the last-bit rounding."""


def quat_from_matrix(m: list[float]) -> list[float]:
    """scipy's ``Rotation.from_matrix(m).as_quat()`` (x, y, z, w) for one row-major 3x3.

    The same operations in the same order as scipy's Cython backend (its diagonal/trace
    choice, then one normalisation), on Python floats: bit-identical, and ~1 us instead of
    ~60 us. A matrix that is not orthogonal to near machine precision is first projected
    with an SVD, as scipy does.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    if (
        abs(m00 * m00 + m01 * m01 + m02 * m02 - 1.0) > _GRAM_TOL
        or abs(m10 * m10 + m11 * m11 + m12 * m12 - 1.0) > _GRAM_TOL
        or abs(m20 * m20 + m21 * m21 + m22 * m22 - 1.0) > _GRAM_TOL
        or abs(m00 * m10 + m01 * m11 + m02 * m12) > _GRAM_TOL
        or abs(m00 * m20 + m01 * m21 + m02 * m22) > _GRAM_TOL
        or abs(m10 * m20 + m11 * m21 + m12 * m22) > _GRAM_TOL
    ):
        # scipy first projects such a matrix onto the rotations (U @ Vt of its SVD, on a
        # stack of one); MuJoCo's frames are orthonormal to rounding, so this never runs.
        u, _, vt = np.linalg.svd(np.reshape(m, (1, 3, 3)))
        return quat_from_matrix((u @ vt).ravel().tolist())
    trace = m00 + m11 + m22
    # scipy's argmax over (m00, m11, m22, trace): the first strictly largest.
    choice, best = 0, m00
    if m11 > best:
        choice, best = 1, m11
    if m22 > best:
        choice, best = 2, m22
    if trace > best:
        choice = 3
    # q[i] = 1 - trace + 2 m_ii, q[j] = m_ji + m_ij, q[k] = m_ki + m_ik, w = m_kj - m_jk for
    # (i, j, k) a cyclic order; w = 1 + trace and the antisymmetric part for the trace case.
    if choice == 0:
        x, y, z, w = 1 - trace + 2 * m00, m10 + m01, m20 + m02, m21 - m12
    elif choice == 1:
        x, y, z, w = m01 + m10, 1 - trace + 2 * m11, m21 + m12, m02 - m20
    elif choice == 2:
        x, y, z, w = m02 + m20, m12 + m21, 1 - trace + 2 * m22, m10 - m01
    else:
        x, y, z, w = m21 - m12, m02 - m20, m10 - m01, 1 + trace
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return [x / norm, y / norm, z / norm, w / norm]
