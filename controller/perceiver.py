"""The supervisor's view of perception: camera frames in, tracked object estimates out.

:class:`VisionPerceiver` joins :class:`~adaptarm.perception.pipeline.Perception` (detection,
classification, pose), the :class:`~adaptarm.perception.tracking.Tracker` (identities across
frames) and the :class:`~adaptarm.perception.verify.PlacementVerifier` (the phase-4 check) into
the calls the supervisor makes: ``perceive``, ``verify``, ``reset`` and ``calibrate``. "Cannot
perceive" becomes a result with ``ok = False`` and the reason, never a guess.

``calibrate`` runs the extrinsic self-check (:func:`~adaptarm.perception.calibration.
check_camera`) on a frame: a trusted offset of that camera's believed position is subtracted
from every later frame's camera model until the next check or ``reset`` (a new episode checks
again).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from adaptarm.models.catalog import Shape
from adaptarm.perception.calibration import CalibrationConfig, CameraCheck, check_camera, shifted
from adaptarm.perception.obstacles import PerceivedObstacle
from adaptarm.perception.pipeline import CannotPerceive, ObjectEstimate, Perception
from adaptarm.perception.tracking import Tracker
from adaptarm.perception.verify import PlacementVerifier
from adaptarm.sim.render import Frame
from adaptarm.sim.scenario import BinSpec, Scenario

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Percept:
    """A tracked object estimate, in the form the supervisor reads.

    Attributes:
        track_id: Identity kept across frames by the tracker.
        shape: Box, cylinder or sphere.
        material: Material name.
        lying: A cylinder on its side.
        position: Centre in the world (3) [m].
        yaw: Yaw [rad] (0 for shapes without one: spheres, upright cylinders).
        size: Catalog size convention [m].
        confidence: In [0, 1].
        estimate: The perception pipeline's estimate it came from.
    """

    track_id: int
    shape: Shape
    material: str
    lying: bool
    position: FloatArray
    yaw: float
    size: tuple[float, ...]
    confidence: float
    estimate: ObjectEstimate


@dataclass(frozen=True)
class Scene:
    """One perception result: ``ok`` False means "cannot perceive", with the reason."""

    ok: bool
    reason: str = ""
    objects: list[Percept] = field(default_factory=list)
    uncertain: list[Percept] = field(default_factory=list)
    #: Things taller than any object that the cell map does not know (to avoid, not sort).
    obstacles: list[PerceivedObstacle] = field(default_factory=list)


@dataclass(frozen=True)
class Verdict:
    """The placement check: ``ok`` when the object lies in the expected bin, upright, undamaged."""

    ok: bool
    reason: str


class VisionPerceiver:
    """Camera-based perception for the supervisor.

    Args:
        scenario: The work cell (bins, table, obstacles) whose static geometry perception may
            use; the objects are *not* read from it.
        perception: A ready pipeline (default: the shipped classifier weights).
    """

    def __init__(
        self,
        scenario: Scenario,
        perception: Perception | None = None,
        calibration: CalibrationConfig | None = None,
    ) -> None:
        self.perception = perception or Perception.from_scenario(scenario)
        self.verifier = PlacementVerifier(self.perception)
        self.tracker = Tracker()
        self.calibration = calibration or CalibrationConfig()
        #: Per camera, the correction [m] subtracted from its believed position.
        self.corrections: dict[str, FloatArray] = {}
        self._width = 0.08

    @property
    def min_confidence(self) -> float:
        """The pipeline's confidence [0, 1] below which an object is uncertain."""
        return float(self.perception.config.min_confidence)

    def reset(self) -> None:
        """Forget every track and camera correction (a new episode)."""
        self.tracker = Tracker()
        self.corrections = {}

    def calibrate(self, frame: Frame) -> CameraCheck:
        """Check ``frame``'s camera against the cell's bins; keep the correction if trusted.

        An untrusted check drops that camera's correction: its frames are then used as the
        robot believes them.
        """
        check = check_camera(frame, self.perception.cell, self.calibration)
        if np.any(check.correction):  # zeros unless trusted and beyond the deadband
            self.corrections[frame.camera.name] = check.correction
        else:
            self.corrections.pop(frame.camera.name, None)
        return check

    def _corrected(self, frame: Frame) -> Frame:
        correction = self.corrections.get(frame.camera.name)
        if correction is None:
            return frame
        return dataclasses.replace(frame, camera=shifted(frame.camera, correction))

    def _percept(self, track_id: int, est: ObjectEstimate) -> Percept:
        yaw = float(est.yaw) if math.isfinite(est.yaw) else 0.0
        return Percept(
            track_id=track_id,
            shape=est.shape,
            material=est.material,
            lying=bool(est.lying),
            position=np.asarray(est.position, dtype=np.float64),
            yaw=yaw,
            size=tuple(float(x) for x in est.size),
            confidence=float(est.confidence),
            estimate=est,
        )

    def perceive(self, frame: Frame, q: FloatArray, gripper_width: float = 0.08) -> Scene:
        """Detect, classify, locate and track the objects in one frame."""
        return self._scene(frame, q, gripper_width, mirrored=False)

    def inspect(self, frame: Frame, q: FloatArray, gripper_width: float = 0.08) -> Scene:
        """As :meth:`perceive`, each crop also classified mirrored (the two answers averaged).

        The supervisor's last look before it reports objects it cannot act on; twice the
        classifier's work.
        """
        return self._scene(frame, q, gripper_width, mirrored=True)

    def _scene(self, frame: Frame, q: FloatArray, gripper_width: float, *, mirrored: bool) -> Scene:
        frame = self._corrected(frame)
        try:
            observation = self.perception.perceive(frame, q, gripper_width, mirrored=mirrored)
        except CannotPerceive as err:
            return Scene(ok=False, reason=str(err))
        objects = []
        if frame.camera.name == "overhead":
            # Identities come from the overhead view, which sees the whole table; wrist frames
            # are close-ups of one object and would confuse the tracker's motion model.
            tracks = self.tracker.update(observation.objects, frame.time)
            by_estimate = {id(t.estimate): t for t in tracks}
            for est in observation.objects:
                track = by_estimate.get(id(est))
                objects.append(self._percept(track.id if track else -1, est))
        else:
            objects = [self._percept(-1 - i, est) for i, est in enumerate(observation.objects)]
        uncertain = [self._percept(-100 - i, e) for i, e in enumerate(observation.uncertain)]
        return Scene(
            ok=True, objects=objects, uncertain=uncertain, obstacles=list(observation.obstacles)
        )

    def objects_in_bins(
        self, frame: Frame, q: FloatArray, gripper_width: float = 0.08
    ) -> list[Percept]:
        """Every object ``frame`` shows inside a bin (none from an unusable frame).

        The placement check's segmentation of the bins' inner volumes
        (:meth:`~adaptarm.perception.verify.PlacementVerifier.objects_in_bins`); the table's
        detection leaves the bins out. The percepts carry no track (ids -200, -201, ...).
        """
        try:
            found = self.verifier.objects_in_bins(self._corrected(frame), q, gripper_width)
        except CannotPerceive:
            return []
        return [self._percept(-200 - i, est) for i, (_, est, _) in enumerate(found)]

    def verify(self, frame: Frame, estimate: Any, bin_spec: BinSpec, q: FloatArray) -> Verdict:
        """Whether the object picked as ``estimate`` lies in ``bin_spec``, upright, undamaged."""
        picked = estimate.estimate if isinstance(estimate, Percept) else estimate
        frame = self._corrected(frame)
        try:
            check = self.verifier.verify(frame, q, picked)
        except CannotPerceive as err:
            return Verdict(ok=False, reason=f"cannot perceive: {err}")
        # Found in the right bin is the verdict; class and material seen again in the bin (its
        # floor, walls and shadow change the colours) are reported, not required: a second
        # look at the same object must not turn a delivery into a failure.
        ok = check.bin == bin_spec.name
        reason = ", ".join(check.reasons) or f"in {check.bin}"
        return Verdict(ok=ok, reason=reason if ok or check.bin else "not found in any bin")
