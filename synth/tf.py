"""The TF store on the Python side: timed poses per frame, interpolated, batched with numpy.

Positions are interpolated linearly, orientations spherically (slerp, shorter arc); poses
are ``[x, y, z, qx, qy, qz, qw]``. Outside a track's sampled range a pose is undefined
and comes back as NaN.

Usage::

    from nrp.synth.tf import TFStore
    store = TFStore.from_trace(trace)
    store.pose("right_hand", 1.25)                      # (7,)
    store.poses("right_hand", np.linspace(0, 2, 1000))  # (1000, 7)
"""

from __future__ import annotations

import numpy as np

from nrp.formats.trace import Trace
from nrp.sim.geometry import slerp


class TFStore:
    """Tracks keyed by frame name: ``t`` (N,) strictly increasing and ``pose`` (N, 7)."""

    def __init__(self, tracks: dict[str, tuple[np.ndarray, np.ndarray]] | None = None):
        self._tracks: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for frame, (t, pose) in (tracks or {}).items():
            self.set_track(frame, t, pose)

    @classmethod
    def from_trace(cls, trace: Trace) -> "TFStore":
        """The tracks of every tf frame of a trace."""
        return cls({frame: (track.t, track.pose) for frame, track in trace.tf.items()})

    def set_track(self, frame: str, t: np.ndarray, pose: np.ndarray) -> None:
        """Set the samples of ``frame``: ``t`` (N,), ``pose`` (N, 7) with unit quaternions."""
        t = np.asarray(t, dtype=np.float64)
        pose = np.asarray(pose, dtype=np.float64)
        if t.ndim != 1 or pose.shape != (len(t), 7) or len(t) == 0:
            raise ValueError(f"track {frame!r}: need t (N,) and pose (N, 7), got {t.shape} and {pose.shape}")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"track {frame!r}: t must be strictly increasing")
        self._tracks[frame] = (t, pose)

    @property
    def frames(self) -> list[str]:
        return sorted(self._tracks)

    def span(self, frame: str) -> tuple[float, float]:
        """The first and last sample time of ``frame``."""
        t, _ = self._track(frame)
        return float(t[0]), float(t[-1])

    def poses(self, frame: str, times: np.ndarray) -> np.ndarray:
        """Poses of ``frame`` at ``times`` (M,) -> (M, 7); NaN rows outside the sampled range."""
        t, pose = self._track(frame)
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        out = np.full((len(times), 7), np.nan)
        inside = (times >= t[0]) & (times <= t[-1])
        if len(t) == 1:
            out[inside] = pose[0]
            return out
        tq = times[inside]
        i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
        u = (tq - t[i]) / (t[i + 1] - t[i])
        a, b = pose[i], pose[i + 1]
        out[inside, :3] = a[:, :3] + u[:, None] * (b[:, :3] - a[:, :3])
        out[inside, 3:] = slerp(a[:, 3:], b[:, 3:], u)
        return out

    def pose(self, frame: str, time: float) -> np.ndarray:
        """The pose of ``frame`` at ``time`` (7,); raises ``ValueError`` outside the sampled range."""
        result = self.poses(frame, np.array([time]))[0]
        if np.isnan(result[0]):
            lo, hi = self.span(frame)
            raise ValueError(f"frame {frame!r} has no pose at t={time}: sampled from {lo} to {hi}")
        return result

    def _track(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        try:
            return self._tracks[frame]
        except KeyError:
            raise KeyError(f"no track for frame {frame!r}; frames: {', '.join(self.frames)}") from None
