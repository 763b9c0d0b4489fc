r"""Tracking: a constant-velocity Kalman filter per object, and a "moved" flag for re-planning.

Each track's state is the planar position and velocity :math:`x = (p_x, p_y, v_x, v_y)` [m, m/s]
with the constant-velocity model

.. math::

    x_{k+1} = F x_k + w_k,\quad F = \begin{bmatrix} I & \Delta t\, I \\ 0 & I \end{bmatrix},\quad
    Q = q_a \begin{bmatrix} \Delta t^4/4\, I & \Delta t^3/2\, I \\
    \Delta t^3/2\, I & \Delta t^2\, I \end{bmatrix}

(white acceleration noise of spectral density ``q_a = accel_std²``) and the measurement
:math:`z = H x + v`, :math:`H = [I\ 0]`, :math:`R = σ_z^2 I`. The height comes from the latest
estimate (objects rest on the table).

Association, per frame: detections and predicted tracks are paired by the Hungarian method
(``scipy.optimize.linear_sum_assignment``) on the planar distance, allowed within ``gate``
and only between the same shape class. A track left without a detection may then take an
unpaired detection of its class and material anywhere within ``jump_gate``: an object that was
picked up and put down elsewhere, or pushed far between frames, is found at its new place in
that same frame, and its filter restarts there (no lag from the old velocity).

A track is flagged ``moved`` when its position has left its anchor (where it was when the
controller last acknowledged it) by more than ``moved_threshold``; the controller re-plans and
calls :meth:`Tracker.acknowledge`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from adaptarm.errors import ConfigError
from adaptarm.perception.pipeline import ObjectEstimate

FloatArray = npt.NDArray[np.float64]
_FAR = 1e6


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    """Tracker parameters.

    Attributes:
        accel_std: Standard deviation of the unmodelled acceleration [m/s²].
        measurement_std: Standard deviation of a position measurement [m].
        gate: Largest distance between a prediction and its detection [m].
        jump_gate: Largest jump of a re-found object between frames [m].
        moved_threshold: Displacement from the anchor that flags a track as moved [m].
        max_missed: Frames a track may go unseen before it is dropped.
    """

    accel_std: float = 0.5  # [m/s^2]
    measurement_std: float = 0.002  # [m]
    gate: float = 0.04  # [m]
    jump_gate: float = 0.5  # [m]
    moved_threshold: float = 0.01  # [m]
    max_missed: int = 5

    def __post_init__(self) -> None:
        for name in ("accel_std", "measurement_std", "gate", "jump_gate", "moved_threshold"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(
                    f"{name} must be positive, got {value}", field=name, value=value, allowed="> 0"
                )


@dataclass(eq=False)
class Track:
    """One tracked object.

    Attributes:
        id: Track number (unique per tracker).
        estimate: The latest estimate associated with it.
        x: Filter state ``(px, py, vx, vy)`` [m, m/s].
        P: State covariance (4×4).
        time: Time of the state [s].
        anchor: Planar position when last acknowledged [m].
        moved: Displaced from the anchor by more than the threshold.
        missed: Consecutive frames without a detection.
        jumped: Re-found far from its prediction in the last update.
    """

    id: int
    estimate: ObjectEstimate
    x: FloatArray
    P: FloatArray
    time: float
    anchor: FloatArray
    moved: bool = False
    missed: int = 0
    jumped: bool = False
    history: list[tuple[float, FloatArray]] = field(default_factory=list)

    @property
    def position(self) -> FloatArray:
        """Filtered 3-D position [m] (height from the latest estimate)."""
        return np.array([self.x[0], self.x[1], self.estimate.position[2]])

    @property
    def velocity(self) -> FloatArray:
        """Filtered planar velocity (2,) [m/s]."""
        return self.x[2:].copy()

    def displacement(self) -> float:
        """Distance from the anchor [m]."""
        return float(np.hypot(*(self.x[:2] - self.anchor)))


class Tracker:
    """Multi-object tracker over :class:`~adaptarm.perception.pipeline.ObjectEstimate` lists.

    Args:
        config: Tracker parameters.
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.tracks: list[Track] = []
        self._next_id = 0
        self._H = np.hstack([np.eye(2), np.zeros((2, 2))])

    def _new_track(self, est: ObjectEstimate) -> Track:
        sigma = self.config.measurement_std
        P = np.diag([sigma**2, sigma**2, 0.1**2, 0.1**2])
        track = Track(
            id=self._next_id,
            estimate=est,
            x=np.array([est.position[0], est.position[1], 0.0, 0.0]),
            P=P,
            time=est.time,
            anchor=est.position[:2].copy(),
        )
        self._next_id += 1
        return track

    def _predict(self, track: Track, t: float) -> None:
        dt = max(0.0, t - track.time)
        if dt == 0.0:
            return
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        qa = self.config.accel_std**2
        G = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) * qa
        Q = np.kron(G, np.eye(2))
        track.x = F @ track.x
        track.P = F @ track.P @ F.T + Q
        track.time = t

    def _correct(self, track: Track, est: ObjectEstimate) -> None:
        H = self._H
        R = np.eye(2) * self.config.measurement_std**2
        S = H @ track.P @ H.T + R
        K = track.P @ H.T @ np.linalg.inv(S)
        track.x = track.x + K @ (est.position[:2] - H @ track.x)
        track.P = (np.eye(4) - K @ H) @ track.P
        track.estimate = est
        track.missed = 0

    def update(self, estimates: list[ObjectEstimate], time: float) -> list[Track]:
        """Predict every track to ``time`` and correct it with this frame's estimates.

        Args:
            estimates: Confident estimates of one frame (``Observation.objects``).
            time: The frame's time [s].

        Returns:
            The current tracks.
        """
        cfg = self.config
        for track in self.tracks:
            self._predict(track, time)
            track.jumped = False
        n_t, n_e = len(self.tracks), len(estimates)
        cost = np.full((n_t, n_e), _FAR)
        for i, track in enumerate(self.tracks):
            for j, est in enumerate(estimates):
                if est.shape_class != track.estimate.shape_class:
                    continue
                d = float(np.hypot(*(est.position[:2] - track.x[:2])))
                if d <= cfg.gate:
                    cost[i, j] = d
        used_t: set[int] = set()
        used_e: set[int] = set()
        if n_t and n_e:
            rows, cols = linear_sum_assignment(cost)
            for i, j in zip(rows, cols, strict=True):
                if cost[i, j] < _FAR:
                    self._correct(self.tracks[i], estimates[j])
                    used_t.add(int(i))
                    used_e.add(int(j))
        # Second pass: a lost track takes an unpaired detection of its class far away.
        for i, track in enumerate(self.tracks):
            if i in used_t:
                continue
            best, best_d = -1, cfg.jump_gate
            for j, est in enumerate(estimates):
                if j in used_e or est.shape_class != track.estimate.shape_class:
                    continue
                if est.material != track.estimate.material:
                    continue
                d = float(np.hypot(*(est.position[:2] - track.x[:2])))
                if d < best_d:
                    best, best_d = j, d
            if best >= 0:
                est = estimates[best]
                anchor, tid = track.anchor, track.id
                fresh = self._new_track(est)
                self._next_id -= 1
                fresh.id, fresh.anchor, fresh.jumped = tid, anchor, True
                self.tracks[i] = fresh
                used_t.add(i)
                used_e.add(best)
        for i, track in enumerate(self.tracks):
            if i not in used_t:
                track.missed += 1
        self.tracks = [t for t in self.tracks if t.missed <= cfg.max_missed]
        for j, est in enumerate(estimates):
            if j not in used_e:
                self.tracks.append(self._new_track(est))
        for track in self.tracks:
            track.moved = track.displacement() > cfg.moved_threshold
            track.history.append((time, track.x[:2].copy()))
            del track.history[:-50]
        return list(self.tracks)

    def moved(self) -> list[Track]:
        """Tracks displaced from their anchors by more than the threshold."""
        return [t for t in self.tracks if t.moved]

    def acknowledge(self, track_id: int | None = None) -> None:
        """Reset the anchor of one track (or all) to its current position; clears ``moved``."""
        for t in self.tracks:
            if track_id is None or t.id == track_id:
                t.anchor = t.x[:2].copy()
                t.moved = False
