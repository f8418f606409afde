"""Gradient-safe rotation conversions in torch (batched over leading dimensions, any float dtype).

pytorch-kinematics' ``matrix_to_quaternion`` takes ``sqrt(clamp(x, 0))`` of all four Shepperd
candidates and keeps one; at an axis-aligned orientation (the identity, a top-down grasp, 90 or
180 degrees about an axis) some of the unused candidates are exactly 0, whose ``sqrt`` has an
infinite derivative, and ``0 * inf`` makes the whole gradient NaN -- or not, depending on how
the CPU rounded the matrix entries.  The functions here never evaluate a function at a point
where its derivative is infinite, in any branch:

* :func:`matrix_to_quaternion` -- Shepperd's method: of the four quantities ``4 q_i^2`` (which
  sum to 4 for *any* matrix) the largest is chosen by index (``gather``), so only one ``sqrt``
  is taken, of a number >= 1;
* :func:`quaternion_to_rotvec` / :func:`matrix_to_rotvec` -- the log map, with a series at
  angle 0 and plain ``atan2`` up to and including 180 degrees;
* :func:`quaternion_angle` -- the rotation angle between two quaternions, from ``atan2`` of the
  lengths of their difference and sum (exactly 0 for equal rotations, no ``acos``);
* :func:`sinc` -- ``sin(x) / x`` with a series at 0 (for slerp weights).

Small-argument branches use the "double where": the argument of the branch not taken is
replaced by a harmless constant *before* the branch is evaluated, so its (discarded) gradient
is finite and ``torch.where`` cannot turn ``0 * inf`` into NaN.

Quaternions are scalar-first ``[w, x, y, z]`` as in pytorch-kinematics, whose standardised
values (``standardize_quaternion``: ``w >= 0``) these match to rounding::

    import torch
    from nrp.shadow.rotations import matrix_to_quaternion, matrix_to_rotvec
    R = torch.eye(3, dtype=torch.float64).requires_grad_(True)
    q = matrix_to_quaternion(R)             # tensor([1., 0., 0., 0.])
    q[0].backward()                         # R.grad == eye(3) / 8: finite (pk's gradient here is NaN)
    matrix_to_rotvec(torch.diag(torch.tensor([1.0, -1.0, -1.0])))   # tensor([3.1416, 0., 0.])

At 180 degrees the log map itself is discontinuous (the rotation vectors ``pi a`` and ``-pi a``
describe the same rotation, and a standardised quaternion flips sign as ``w`` crosses 0); the
value there is pk's, and the gradient is finite (the derivative from the ``w >= 0`` side).
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["matrix_to_quaternion", "matrix_to_rotvec", "quaternion_angle", "quaternion_to_rotvec", "sinc",
           "standardize"]

_SINC_SERIES = 1e-3      # |x| below this: sin(x)/x = 1 - x^2/6 + x^4/120 (error < x^6/5040 ~ 2e-22)
_ATAN_SERIES = 1e-4      # s/w below this: atan(x)/x = 1 - x^2/3 + x^4/5 (error < x^6/7 ~ 1.5e-25)


def standardize(q: Tensor) -> Tensor:
    """(..., 4) ``[w, x, y, z]`` quaternions with ``w >= 0`` (``-q`` where ``w < 0``; the same rotation).

    >>> standardize(torch.tensor([-1.0, 0.0, 0.0, 0.0]))
    tensor([1., -0., -0., -0.])
    """
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_quaternion(Rm: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions ``[w, x, y, z]`` with ``w >= 0``
    (Shepperd's method), as pytorch-kinematics' ``standardize_quaternion(matrix_to_quaternion(R))``.
    Differentiable everywhere with finite gradients; ``q q^T`` is smooth at every rotation, ``q``
    itself wherever ``w`` does not cross 0 (it flips sign there, as pk's does).

    >>> matrix_to_quaternion(torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]))   # 90 deg about x
    tensor([0.7071, 0.7071, 0.0000, 0.0000])
    """
    if Rm.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3); got {tuple(Rm.shape)}")
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = Rm.reshape(Rm.shape[:-2] + (9,)).unbind(-1)
    # t_i = 4 q_i^2 for (w, x, y, z); they sum to 4, so the largest is >= 1
    t = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    # row i = 4 q_i q  (its i-th entry is t_i)
    rows = torch.stack([
        torch.stack([t[..., 0], m21 - m12, m02 - m20, m10 - m01], -1),
        torch.stack([m21 - m12, t[..., 1], m10 + m01, m02 + m20], -1),
        torch.stack([m02 - m20, m10 + m01, t[..., 2], m12 + m21], -1),
        torch.stack([m10 - m01, m02 + m20, m12 + m21, t[..., 3]], -1)], -2)
    best = t.detach().argmax(-1, keepdim=True)                                  # (..., 1)
    t_best = t.gather(-1, best)                                                 # (..., 1), >= 1
    row = rows.gather(-2, best[..., None].expand(best.shape[:-1] + (1, 4))).squeeze(-2)
    return standardize(row / (2 * torch.sqrt(t_best)))


def _atan2_over_s(s2: Tensor, w: Tensor) -> Tensor:
    """``atan2(s, w) / s`` for ``s = sqrt(s2) >= 0`` and ``w >= 0``, not both 0 (the series near ``s = 0``)."""
    small = s2 < (_ATAN_SERIES * w) ** 2
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))                # the branch not taken sees s = 1
    w_series = torch.where(small, w, torch.ones_like(w))
    x2 = torch.where(small, s2, torch.zeros_like(s2)) / (w_series * w_series)
    series = (1 - x2 / 3 + x2 * x2 / 5) / w_series
    return torch.where(small, series, torch.atan2(s, w) / s)


def quaternion_to_rotvec(q: Tensor) -> Tensor:
    """(..., 4) quaternions ``[w, x, y, z]`` -> (..., 3) rotation vectors ``angle * axis``, angle in [0, pi].

    The quaternion is standardised first (``w >= 0``) and need not be of unit length (its
    direction counts).  Equals pk's ``quaternion_to_axis_angle(standardize_quaternion(q))`` for
    unit ``q``; finite gradients at angle 0 (derivative ``2 I``) and at 180 degrees.

    >>> quaternion_to_rotvec(torch.tensor([0.0, 0.0, 0.0, 1.0]))        # 180 deg about z
    tensor([0.0000, 0.0000, 3.1416])
    """
    q = standardize(q)
    w, v = q[..., :1], q[..., 1:]
    return 2 * v * _atan2_over_s((v * v).sum(-1, keepdim=True), w)


def matrix_to_rotvec(Rm: Tensor) -> Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) rotation vectors (the log map), gradient-safe.

    >>> matrix_to_rotvec(torch.eye(3))
    tensor([0., 0., 0.])
    """
    return quaternion_to_rotvec(matrix_to_quaternion(Rm))


def quaternion_angle(q1: Tensor, q2: Tensor) -> Tensor:
    """(...) angle in [0, pi] of the rotation between unit quaternions (..., 4) (either order of
    components, the sign of either quaternion does not matter): ``acos(2 <q1, q2>^2 - 1)``,
    computed as ``4 atan2(|q1 - s q2|, |q1 + s q2|)`` with ``s = sign <q1, q2>``, which is exactly
    0 for equal rotations and accurate for small angles.  Not differentiable at 0 (it is the
    length of a rotation vector), where the gradient is the finite subgradient 0.

    >>> round(float(quaternion_angle(torch.tensor([0.0, 0, 0, 1]), torch.tensor([0.0, 0, 1, 0]))), 6)   # pi
    3.141593
    """
    s = torch.where((q1 * q2).sum(-1, keepdim=True) < 0, -torch.ones_like(q2[..., :1]), torch.ones_like(q2[..., :1]))
    return 4 * torch.atan2(torch.linalg.vector_norm(q1 - s * q2, dim=-1),
                           torch.linalg.vector_norm(q1 + s * q2, dim=-1))


def sinc(x: Tensor) -> Tensor:
    """``sin(x) / x`` (1 at 0), with accurate values and finite gradients everywhere.

    >>> sinc(torch.tensor([0.0, 3.141592653589793 / 2]))
    tensor([1.0000, 0.6366])
    """
    small = x.abs() < _SINC_SERIES
    xs = torch.where(small, torch.ones_like(x), x)
    x2 = torch.where(small, x * x, torch.zeros_like(x))
    return torch.where(small, 1 - x2 / 6 + x2 * x2 / 120, torch.sin(xs) / xs)
