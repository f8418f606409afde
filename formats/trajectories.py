"""Executed skills' trajectories on disk (``nrp-trajectories/1``): what the simulator records,
shadow skills are trained on and SPI's data is made of.

A trajectory is (L, 22): one row per sample at ``rate`` Hz, the columns :data:`COLUMNS`
(``eos``, ``success``, the TCP pose ``x y z qx qy qz qw``, the 6 arm joints, the gripper
opening and the tared wrench ``fx fy fz tx ty tz``). A file holds a batch of them with
each skill's type, name, parameters, outcome and duration, in an ``.npz`` without pickles:

>>> save_trajectories("/tmp/run.npz", report.skill_results)        # doctest: +SKIP
>>> load_trajectories("/tmp/run.npz").trajectory(0)[:, 2:5]        # doctest: +SKIP
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["COLUMNS", "TRAJECTORY_FORMAT", "TrajectoryBatch", "load_trajectories", "save_trajectories"]

TRAJECTORY_FORMAT = "nrp-trajectories/1"
#: The columns of a recorded trajectory row.
COLUMNS: tuple[str, ...] = ("eos", "success", "x", "y", "z", "qx", "qy", "qz", "qw",
                            *(f"q{i}" for i in range(1, 7)), "gripper",
                            "fx", "fy", "fz", "tx", "ty", "tz")


@dataclass
class TrajectoryBatch:
    """Trajectories read by :func:`load_trajectories`.

    ``trajectories`` is (N, L, 22): each padded to the longest by repeating its last row (EOS
    token 1), ``lengths`` (N,) the real lengths; ``columns`` names the 22 columns.
    """

    trajectories: np.ndarray
    lengths: np.ndarray
    columns: tuple[str, ...]
    skill_types: list[str]
    skill_names: list[str]
    params: list[dict[str, Any]]
    success: np.ndarray
    reasons: list[str]
    durations: np.ndarray
    rate: float
    meta: dict[str, Any]

    def __len__(self) -> int:
        return len(self.lengths)

    def trajectory(self, i: int) -> np.ndarray:
        """(lengths[i], 22) the ``i``-th trajectory without padding."""
        return self.trajectories[i, :self.lengths[i]]


def _is_result(item: Any) -> bool:
    """A skill's result (``nrp.sim.skills.SkillResult`` or alike): a skill type and a trajectory."""
    return hasattr(item, "trajectory") and hasattr(item, "skill")


def _flatten(results: Iterable[Any]) -> list[Any]:
    out: list[Any] = []
    for r in results:
        if _is_result(r):
            out.append(r)
        elif hasattr(r, "skill_results"):
            out.extend(r.skill_results)
        else:
            out.extend(_flatten(r))
    return out


def save_trajectories(path: str | Path, results: Iterable[Any], meta: Mapping[str, Any] | None = None,
                      rate: float = 50.0) -> Path:
    """Write skill trajectories to an ``.npz`` (no pickles) and return its path.

    ``results``: skill results (:class:`nrp.sim.skills.SkillResult`), execution reports (their ``skill_results``) or lists of
    them. Arrays: ``trajectories`` (N, L, 22) padded with the last row, ``lengths``, ``columns``,
    ``skill_types``, ``skill_names``, ``params`` (JSON), ``success``, ``reasons``, ``durations``,
    ``rate``, ``meta`` (JSON), ``format``.

    >>> save_trajectories("/tmp/run.npz", report.skill_results)        # doctest: +SKIP
    >>> load_trajectories("/tmp/run.npz").trajectory(0)[:, 2:5]        # doctest: +SKIP
    """
    items = _flatten([results] if _is_result(results) or hasattr(results, "skill_results") else results)
    lengths = np.array([len(r.trajectory) for r in items], dtype=np.int64)
    width = len(COLUMNS)
    L = int(lengths.max()) if len(items) else 0
    batch = np.zeros((len(items), L, width))
    for i, r in enumerate(items):
        t = np.asarray(r.trajectory, float).reshape(-1, width)
        if len(t):
            batch[i, :len(t)] = t
            batch[i, len(t):] = t[-1]
            batch[i, len(t):, 0] = 1.0
    path = Path(path)
    np.savez_compressed(
        path, format=np.array(TRAJECTORY_FORMAT), trajectories=batch, lengths=lengths,
        columns=np.array(COLUMNS), skill_types=np.array([r.skill for r in items], dtype=str),
        skill_names=np.array([r.name for r in items], dtype=str),
        params=np.array([json.dumps(r.params) for r in items], dtype=str),
        success=np.array([r.success for r in items], dtype=bool),
        reasons=np.array([r.reason for r in items], dtype=str),
        durations=np.array([r.duration for r in items], dtype=float),
        rate=np.array(float(rate)), meta=np.array(json.dumps(dict(meta or {}))))
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def load_trajectories(path: str | Path) -> TrajectoryBatch:
    """Read a file written by :func:`save_trajectories`."""
    with np.load(path, allow_pickle=False) as z:
        if str(z["format"]) != TRAJECTORY_FORMAT:
            raise ValueError(f"{path}: not an {TRAJECTORY_FORMAT} file")
        return TrajectoryBatch(
            trajectories=z["trajectories"], lengths=z["lengths"], columns=tuple(str(c) for c in z["columns"]),
            skill_types=[str(s) for s in z["skill_types"]], skill_names=[str(s) for s in z["skill_names"]],
            params=[json.loads(str(p)) for p in z["params"]], success=z["success"],
            reasons=[str(s) for s in z["reasons"]], durations=z["durations"], rate=float(z["rate"]),
            meta=json.loads(str(z["meta"])))
