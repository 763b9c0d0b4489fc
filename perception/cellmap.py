"""The cell map: the fixed parts of the work cell that the robot knows (table, bins, obstacles).

The scenario's static layout is the robot's map of its work cell: the table top (the plane
z = 0), the bins and the obstacles do not move and their geometry is known. Objects are not in
the map; perception finds them in the images. The detector uses the map to discard points that
belong to a fixture (with a margin for calibration error), and placement verification uses the
bins' inner volumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from adaptarm.sim.scenario import Scenario

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, kw_only=True)
class BoxFixture:
    """An oriented box of the cell (a bin's outer volume or an obstacle).

    Attributes:
        name: Fixture name (the scenario's bin or obstacle name).
        center: Centre (x, y, z) [m].
        half: Half extents along the box's own axes (3,) [m].
        yaw: Rotation about z [rad].
    """

    name: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0

    def contains(self, points: FloatArray, margin: float = 0.0) -> BoolArray:
        """Which points (N, 3) [m] lie inside the box grown by ``margin`` [m]."""
        p = np.asarray(points, dtype=np.float64)
        return self.contains_columns(p[:, 0], p[:, 1], p[:, 2], margin)

    def contains_columns(
        self, x: FloatArray, y: FloatArray, z: FloatArray, margin: float = 0.0
    ) -> BoolArray:
        """`contains` for points given as coordinate columns (N each) [m]."""
        hx, hy, hz = (h + margin for h in self.half)
        dx = x - self.center[0]
        dy = y - self.center[1]
        inside = np.abs(z - self.center[2]) <= hz
        if self.yaw == 0.0:  # a bin: no turn (the same numbers as the rotation by 0)
            inside &= np.abs(dx) <= hx
            inside &= np.abs(dy) <= hy
            return inside
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        inside &= np.abs(c * dx + s * dy) <= hx
        inside &= np.abs(-s * dx + c * dy) <= hy
        return inside


@dataclass(frozen=True, kw_only=True)
class BinArea:
    """A bin's inner volume, where a sorted object rests.

    Attributes:
        name: Bin name.
        center: Centre of the bin's floor on the table (x, y) [m].
        inner_half: Half extents of the inside (x, y) [m].
        floor: Height of the inner floor [m].
        wall_height: Height of the walls [m].
        accepts: Materials that belong in the bin.
    """

    name: str
    center: tuple[float, float]
    inner_half: tuple[float, float]
    floor: float
    wall_height: float
    accepts: tuple[str, ...]

    def contains_xy(self, points: FloatArray, inset: float = 0.0) -> BoolArray:
        """Which points (N, ≥2) [m] lie over the inner floor, at least ``inset`` [m] from walls."""
        return (np.abs(points[:, 0] - self.center[0]) <= self.inner_half[0] - inset) & (
            np.abs(points[:, 1] - self.center[1]) <= self.inner_half[1] - inset
        )


@dataclass(frozen=True, kw_only=True)
class CellMap:
    """The known static geometry of the work cell.

    Attributes:
        table_center: Centre of the table top (x, y) [m].
        table_half: Half extents of the table top (x, y) [m].
        fixtures: Bins (outer volumes) and obstacles, as boxes.
        bins: The bins' inner volumes.
    """

    table_center: tuple[float, float] = (0.35, 0.0)
    table_half: tuple[float, float] = (0.7, 0.8)
    fixtures: tuple[BoxFixture, ...] = ()
    bins: tuple[BinArea, ...] = ()

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> CellMap:
        """The cell map of a scenario's static layout, as the robot knows it.

        Its objects are ignored, and so are the obstacles that appear during an episode
        (:meth:`~adaptarm.sim.scenario.Scenario.known`): those must be seen.
        """
        scenario = scenario.known()
        fixtures: list[BoxFixture] = []
        bins: list[BinArea] = []
        for b in scenario.bins:
            ox, oy, oz = b.size
            fixtures.append(
                BoxFixture(
                    name=b.name,
                    center=(b.position[0], b.position[1], 0.5 * oz),
                    half=(0.5 * ox, 0.5 * oy, 0.5 * oz),
                )
            )
            bins.append(
                BinArea(
                    name=b.name,
                    center=b.position,
                    inner_half=(0.5 * ox - b.wall, 0.5 * oy - b.wall),
                    floor=b.wall,
                    wall_height=oz,
                    accepts=b.accepts,
                )
            )
        for o in scenario.obstacles:
            fixtures.append(
                BoxFixture(
                    name=o.name,
                    center=o.position,
                    half=(0.5 * o.size[0], 0.5 * o.size[1], 0.5 * o.size[2]),
                    yaw=o.yaw,
                )
            )
        table = scenario.table
        return cls(
            table_center=table.center,
            table_half=(0.5 * table.size[0], 0.5 * table.size[1]),
            fixtures=tuple(fixtures),
            bins=tuple(bins),
        )

    def on_table(self, points: FloatArray, inset: float = 0.0) -> BoolArray:
        """Which points (N, ≥2) [m] lie over the table top, ``inset`` [m] inside its edges."""
        return (np.abs(points[:, 0] - self.table_center[0]) <= self.table_half[0] - inset) & (
            np.abs(points[:, 1] - self.table_center[1]) <= self.table_half[1] - inset
        )

    def fixture_mask(self, points: FloatArray, margin: float) -> BoolArray:
        """Which points (N, 3) [m] belong to a fixture (within ``margin`` [m] of one)."""
        p = np.asarray(points, dtype=np.float64)
        x, y, z = (np.ascontiguousarray(p[:, i]) for i in range(3))
        out = np.zeros(len(p), dtype=bool)
        for f in self.fixtures:
            out |= f.contains_columns(x, y, z, margin)
        return out

    def bin(self, name: str) -> BinArea:
        """The bin called ``name``.

        Raises:
            KeyError: No such bin (the message lists the bins).
        """
        for b in self.bins:
            if b.name == name:
                return b
        raise KeyError(f"no bin {name!r} in the cell map; bins: {[b.name for b in self.bins]}")
