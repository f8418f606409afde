"""Trajectory tensors ``(B, L, D)``: the layout shared by shadow skills, programs and objectives.

A trajectory is a time series of ``D = 22`` wide rows in :data:`nrp.formats.trajectories.COLUMNS` order::

    [eos, success, x y z qx qy qz qw, q1..q6, gripper, fx fy fz tx ty tz]

the EOS token (0 while the skill runs, 1 from its last state on), the success token (1 while
the execution is deemed successful), then the state: TCP pose (position + unit quaternion,
scalar-last), six joints, the gripper opening, the wrench at the TCP. Trajectories of
different lengths are batched by padding to a common length ``L`` with their last state
(EOS 1 on the padding), as in the seed (2.4.1.1)::

    from nrp.shadow.tensors import pad, POS
    batch = pad([result.trajectory for result in results], length=300, stride=5)   # (B, 300, 22)
    batch[..., POS]                                                             # (B, 300, 3)

``stride`` subsamples the 50 Hz recordings (``stride=5``: 10 Hz); the last recorded row is
always kept. A trajectory longer than ``length`` is cut there (its EOS stays 0: it had not
ended within the horizon).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from nrp.formats.trajectories import COLUMNS

__all__ = ["COLUMNS", "EOS", "GRIPPER", "JOINTS", "POS", "QUAT", "STATE", "SUCCESS", "WIDTH", "WRENCH",
           "FORCE", "pad", "subsample", "valid_steps"]

WIDTH = len(COLUMNS)
EOS, SUCCESS = 0, 1
POS = slice(2, 5)
QUAT = slice(5, 9)
JOINTS = slice(9, 15)
GRIPPER = 15
WRENCH = slice(16, 22)
FORCE = slice(16, 19)
STATE = slice(2, 22)
assert COLUMNS[EOS] == "eos" and COLUMNS[SUCCESS] == "success" and COLUMNS[POS] == ("x", "y", "z")
assert COLUMNS[QUAT] == ("qx", "qy", "qz", "qw") and COLUMNS[GRIPPER] == "gripper" and COLUMNS[WRENCH][0] == "fx"


def subsample(trajectory: np.ndarray, stride: int) -> np.ndarray:
    """Rows ``0, stride, 2 stride, ...`` of a (T, 22) trajectory, and always its last row."""
    t = np.asarray(trajectory, float)
    if t.ndim != 2 or t.shape[1] != WIDTH:
        raise ValueError(f"a trajectory must be (T, {WIDTH}), got {t.shape}")
    if len(t) == 0:
        raise ValueError("an empty trajectory has no state")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    rows = t[::stride]
    if (len(t) - 1) % stride:
        rows = np.concatenate([rows, t[-1:]])
    return rows


def pad(trajectories: Sequence[np.ndarray], length: int | None = None, stride: int = 1,
        dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(B, L, 22) of (T_i, 22) trajectories: subsampled by ``stride``, cut or padded to ``length``
    (default: the longest) by repeating the last state with EOS 1.

    >>> import numpy as np
    >>> a, b = np.zeros((3, 22)), np.ones((5, 22))
    >>> batch = pad([a, b], length=4)
    >>> tuple(batch.shape), batch[0, :, 0].tolist(), batch[1, :, 0].tolist()
    ((2, 4, 22), [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0])
    """
    rows = [subsample(t, stride) for t in trajectories]
    L = max((len(r) for r in rows), default=0) if length is None else int(length)
    if L < 1:
        raise ValueError(f"length must be >= 1, got {L}")
    out = np.zeros((len(rows), L, WIDTH))
    for i, r in enumerate(rows):
        n = min(len(r), L)
        out[i, :n] = r[:n]
        if n < len(r):          # cut: it had not ended within the horizon
            out[i, :, EOS] = 0.0
        else:
            out[i, n:] = r[-1]
            out[i, n - 1:, EOS] = 1.0
    return torch.as_tensor(out, dtype=dtype)


def valid_steps(trajectory: torch.Tensor) -> torch.Tensor:
    """(B,) the number of steps before the EOS token (> 0.5) of a (B, L, 22) batch."""
    return (trajectory[..., EOS] <= 0.5).sum(dim=-1)
