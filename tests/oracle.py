"""Ground-truth perception for testing the controller on its own (never used by the package).

It answers from the simulator's truth what the real perception answers from images, so a
controller test fails only for the controller's own reasons.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from adaptarm.controller.supervisor import Supervisor, SupervisorConfig
from adaptarm.models.catalog import Shape
from adaptarm.sim.scenario import Scenario
from adaptarm.sim.world import World


@dataclass(frozen=True)
class OracleEstimate:
    """An object as the oracle sees it (the fields the supervisor reads)."""

    track_id: int
    shape: Shape
    material: str
    lying: bool
    position: np.ndarray
    yaw: float
    size: tuple[float, ...]
    confidence: float = 1.0


@dataclass(frozen=True)
class OracleScene:
    """A perception result: always ok."""

    ok: bool = True
    reason: str = ""
    objects: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class OracleVerdict:
    """A verification answer."""

    ok: bool
    reason: str


class OraclePerception:
    """Reads object poses and classes from the world; skips objects in bins or held."""

    def __init__(self, world: World, bias: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.world = world
        #: Added to every perceived position [m] (a calibration error, for tests).
        self.bias = np.asarray(bias, dtype=np.float64)

    def reset(self) -> None:
        """Nothing to forget."""

    def perceive(self, frame: Any, q: np.ndarray, gripper_width: float = 0.08) -> OracleScene:
        """Every object on the table (not in a bin, not held, not on the floor) from the truth.

        An object dropped back onto the table is seen again, as a camera would see it.
        """
        return OracleScene(objects=self._seen(lambda state: state.bin is None))

    def objects_in_bins(
        self, frame: Any, q: np.ndarray, gripper_width: float = 0.08
    ) -> list[OracleEstimate]:
        """Every object at rest in a bin (as the cameras' look into the bins sees it)."""
        return self._seen(lambda state: state.bin is not None)

    def _seen(self, where: Callable[[Any], bool]) -> list[OracleEstimate]:
        objects = []
        for k, (state, spec) in enumerate(
            zip(self.world.truth(), self.world.active_scenario.objects, strict=True)
        ):
            if state.held or state.position[2] < -0.05 or not where(state):
                continue
            R = Rotation.from_quat(state.quat[[1, 2, 3, 0]])
            if spec.shape == Shape.CYLINDER and spec.lying:
                axis = R.apply([0.0, 0.0, 1.0])
                yaw = float(np.arctan2(axis[1], axis[0]))
            else:
                yaw = float(R.as_euler("xyz")[2])
            objects.append(
                OracleEstimate(
                    track_id=k,
                    shape=spec.shape,
                    material=spec.material,
                    lying=spec.lying,
                    position=state.position + self.bias,
                    yaw=yaw,
                    size=tuple(spec.size),
                )
            )
        return objects

    def verify(self, frame: Any, estimate: Any, bin_spec: Any, q: np.ndarray) -> OracleVerdict:
        """In that bin, at rest (truth's bin needs rest) and undamaged."""
        state = self.world.truth()[estimate.track_id]
        ok = state.bin == bin_spec.name and not state.damaged
        return OracleVerdict(ok=ok, reason=f"in {state.bin}, damaged={state.damaged}")


@contextlib.contextmanager
def supervised_episode(
    scenario: Scenario,
    config: SupervisorConfig,
    *,
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0),
    seed: int = 0,
    setup: Callable[[World], None] | None = None,
) -> Iterator[tuple[Supervisor, list[dict], World]]:
    """Play one episode of a supervisor with oracle perception; yields (supervisor, events, world).

    ``setup`` changes the world after its reset (moves an object, say). The world stays open
    inside the ``with`` block (for asserts on its truth) and is closed after it.
    """
    world = World(scenario, seed=seed)
    try:
        world.reset(seed=seed, episode=0)
        if setup is not None:
            setup(world)
        events: list[dict] = []
        sup = Supervisor(
            scenario,
            OraclePerception(world, bias=bias),
            config=config,
            on_event=events.append,
            physics_dt=world.timestep,
        )
        gen = sup.episode(world, 0)
        with contextlib.suppress(StopIteration):
            while True:
                next(gen)
        yield sup, events, world
    finally:
        world.close()
