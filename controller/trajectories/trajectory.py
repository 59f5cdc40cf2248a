"""The joint-space trajectory the engine replays, and its file format.

A :class:`JointTrajectory` is sampled at a fixed rate (30 Hz, the KST servo's period). It is
saved as an uncompressed ``.npz`` with the arrays ``t`` (T,), ``q`` (T, 7), ``rate`` () and
``source`` () (a string), written atomically (:mod:`controller.atomic`): a crash leaves either
the old file or the new one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controller import atomic

__all__ = ["JointTrajectory", "sample_times"]


def sample_times(duration: float, rate: float) -> NDArray[np.float64]:
    """``0, 1/rate, ..., duration`` in s; the duration must be a whole number of periods."""
    count = duration * rate
    if not (rate > 0.0 and duration > 0.0) or abs(count - round(count)) > 1e-9:
        raise ValueError(f"duration {duration} s is not a whole number of periods at {rate} Hz")
    return np.arange(round(count) + 1) / rate


@dataclass(frozen=True)
class JointTrajectory:
    """Desired joint positions at a fixed rate.

    Attributes
    ----------
    t : ndarray, shape (T,), s
        Sample times ``k / rate``, starting at 0.
    q : ndarray, shape (T, 7), rad
        Joint positions A1..A7 at those times.
    rate : float, Hz
        Sampling rate (30.0 for the KST servo).
    source : str
        What the trajectory was made from (for the circle and drinking tasks, the path of the
        task's YAML configuration).
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    rate: float
    source: str

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64)
        q = np.array(self.q, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or q.shape != (t.size, 7):
            raise ValueError(f"need t (T,) and q (T, 7) with T >= 2, got {t.shape}, {q.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise ValueError("t and q must be finite")
        if not self.rate > 0.0:
            raise ValueError(f"rate must be positive, got {self.rate}")
        expected = np.arange(t.size) / self.rate
        if not np.allclose(t, expected, rtol=0.0, atol=1e-6):
            raise ValueError(f"t must be k / rate for k = 0 .. T-1 (rate {self.rate} Hz)")
        t.setflags(write=False)
        q.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "rate", float(self.rate))

    @property
    def duration(self) -> float:
        """Time of the last sample, s."""
        return float(self.t[-1])

    def save(self, path: Path) -> None:
        """Write the trajectory to ``path`` (``.npz``) atomically."""

        def write(temporary: Path) -> None:
            # a file object, not a name: numpy would append ".npz" to the temporary name
            with temporary.open("wb") as stream:
                np.savez(
                    stream,
                    t=self.t,
                    q=self.q,
                    rate=np.float64(self.rate),
                    source=np.str_(self.source),
                )

        atomic.write_with(Path(path), write)

    @classmethod
    def load(cls, path: Path) -> JointTrajectory:
        """Read a trajectory written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file lacks an array or holds inconsistent ones.
        """
        with np.load(Path(path), allow_pickle=False) as archive:
            missing = {"t", "q", "rate", "source"} - set(archive.files)
            if missing:
                raise ValueError(f"{path}: not a joint trajectory, missing {sorted(missing)}")
            return cls(
                t=archive["t"],
                q=archive["q"],
                rate=float(archive["rate"]),
                source=str(archive["source"]),
            )
