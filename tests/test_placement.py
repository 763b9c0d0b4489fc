"""Tests of where the supervisor puts objects in a bin and how it re-identifies its target.

They call the supervisor's planning steps directly on hand-made estimates (no episode runs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from oracle import OraclePerception

from adaptarm.controller.grasp import hand_clearance, plan_top_grasp
from adaptarm.controller.supervisor import Supervisor, _same_form, neighbour_of
from adaptarm.errors import InfeasibleTask
from adaptarm.models.catalog import Shape
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World


@dataclass(frozen=True)
class Est:
    """An estimate with the fields the supervisor reads."""

    shape: Shape
    size: tuple[float, ...]
    position: np.ndarray
    yaw: float = 0.0
    lying: bool = False
    material: str = "wood"
    track_id: int = -1
    confidence: float = 1.0


@pytest.fixture(scope="module")
def supervisor():
    scenario = load_scenario("default")
    world = World(scenario, seed=0)
    world.reset(seed=0)
    sup = Supervisor(scenario, OraclePerception(world))
    sup._io = world
    yield sup
    world.close()


def _box(x: float, y: float, size=(0.05, 0.05, 0.05)) -> Est:
    return Est(Shape.BOX, size, np.array([x, y, 0.5 * size[2]]))


def _grasp(est: Est):
    return plan_top_grasp(est.shape, est.size, est.position, est.yaw)


def _place(sup, est: Est, bin_name: str):
    bin_spec = next(b for b in sup.scenario.bins if b.name == bin_name)
    return bin_spec, sup._place_pose(est, bin_spec, _grasp(est))


def test_objects_placed_in_a_bin_clear_each_other_and_the_walls(supervisor):
    """Three boxes released one after another: each pose clears the earlier ones and the walls.

    The open hand keeps 5 mm from what is in the bin, the object stays inside the walls, and
    the first object goes toward a corner (packing from the corners).
    """
    sup = supervisor
    name = sup.scenario.bins[0].name
    sup._placed = {b.name: [] for b in sup.scenario.bins}
    sup._bin_seen = {}
    placed = []
    for k in range(3):
        est = _box(0.5, 0.1 * k)
        bin_spec, T = _place(sup, est, name)
        grasp = _grasp(est)
        assert hand_clearance(T, min(grasp.width + 0.01, 0.08), sup._placed[name]) >= 0.0
        inner = 0.5 * np.asarray(bin_spec.size[:2]) - bin_spec.wall
        offset = np.abs(T[:2, 3] - np.asarray(bin_spec.position))
        assert np.all(offset + 0.025 + 0.005 <= inner + 1e-9)  # 5 mm inside the walls
        if k == 0:
            assert np.linalg.norm(offset) > 0.03  # toward a corner, not the middle
        # the object rests with its bottom 2 cm over the floor (nothing under it)
        bottom = T[2, 3] - (grasp.T_grasp[2, 3] - (est.position[2] - 0.025))
        assert bottom == pytest.approx(bin_spec.wall + sup.config.place_clearance)
        sup._last_place = T
        sup._placed[name].append(sup._released_footprint(est, grasp))
        placed.append(T[:2, 3])
    assert min(np.linalg.norm(a - b) for i, a in enumerate(placed) for b in placed[:i]) > 0.05


def _fill(sup, shape: Shape, size: tuple[float, ...]):
    """Fill the first bin's corners with four objects; return the bin's name and them."""
    bin_spec = sup.scenario.bins[0]
    cx, cy = bin_spec.position
    z = 0.5 * (2 * size[0] if shape == Shape.SPHERE else size[2]) + bin_spec.wall
    fill = [
        neighbour_of(Est(shape, size, np.array([cx + dx, cy + dy, z])))
        for dx in (-0.045, 0.045)
        for dy in (-0.045, 0.045)
    ]
    sup._placed = {b.name: [] for b in sup.scenario.bins}
    sup._placed[bin_spec.name] = fill
    sup._bin_seen = {}
    return bin_spec.name, fill


def test_a_full_bin_is_reported_not_forced(supervisor):
    """Four spheres take the floor: nothing is set on a round top, the place is blocked."""
    name, _ = _fill(supervisor, Shape.SPHERE, (0.04,))
    with pytest.raises(InfeasibleTask, match="no free place") as err:
        _place(supervisor, _box(0.5, 0.0), name)
    assert err.value.code == "placement_blocked"


def test_an_object_is_stacked_on_a_flat_top(supervisor):
    """Four boxes take the floor: the new box goes on top of one, not into it."""
    name, fill = _fill(supervisor, Shape.BOX, (0.08, 0.08, 0.04))
    est = _box(0.5, 0.0)
    _, T = _place(supervisor, est, name)
    grasp = _grasp(est)
    bottom = T[2, 3] - (grasp.T_grasp[2, 3] - (est.position[2] - 0.025))
    top = max(n.top for n in fill)
    assert bottom == pytest.approx(top + supervisor.config.place_clearance)
    assert hand_clearance(T, min(grasp.width + 0.01, 0.08), fill) >= 0.0


def test_re_identification_needs_the_same_form():
    """Another form (lying, or dimensions off by more than 30 % and 1 cm) is another object."""
    upright = Est(Shape.CYLINDER, (0.022, 0.10), np.zeros(3))
    assert _same_form(upright, Est(Shape.CYLINDER, (0.024, 0.098), np.zeros(3)))
    assert not _same_form(upright, Est(Shape.CYLINDER, (0.049, 0.10), np.zeros(3), lying=True))
    assert not _same_form(upright, Est(Shape.CYLINDER, (0.049, 0.10), np.zeros(3)))
    assert not _same_form(upright, Est(Shape.SPHERE, (0.022,), np.zeros(3)))
    # a box's size is along its yaw: a quarter turn of the estimate swaps its sides
    box = Est(Shape.BOX, (0.04, 0.08, 0.06), np.zeros(3))
    assert _same_form(box, Est(Shape.BOX, (0.081, 0.041, 0.06), np.zeros(3)))
    assert not _same_form(box, Est(Shape.BOX, (0.081, 0.041, 0.09), np.zeros(3)))
    # the sliver of that box leaning on a wall is not its form
    assert not _same_form(box, Est(Shape.BOX, (0.0604, 0.0104, 0.0847), np.zeros(3)))
