"""Tests of scenarios (``adaptarm.sim.scenario``): built-ins, validation, round trips, jitter."""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptarm import _schema
from adaptarm.errors import ConfigError
from adaptarm.models.catalog import Catalog, Material, Shape, load_catalog
from adaptarm.sim.scenario import (
    BinSpec,
    DisturbanceSpec,
    LightingSpec,
    LightSpec,
    ObjectSpec,
    ObstacleSpec,
    Push,
    RandomizeSpec,
    Scenario,
    SensorNoiseSpec,
    SimSpec,
    TableSpec,
    _penetration,
    dump_scenario,
    list_scenarios,
    load_scenario,
    scenario_from_dict,
)

BUILTINS = ["blocked", "cluttered", "default", "dim-light", "infeasible", "moving", "worn-arm"]
SHOULDER = np.array([0.0, 0.0, 0.333])  # [m] Panda joint 2 axis above the base
REACH = 0.8  # [m] from the shoulder
GRIPPER_OPENING = 0.08  # [m]
PAYLOAD = 3.0  # [kg]
G = 9.81  # [m/s^2]
INFEASIBLE = {"far_block", "heavy_block", "wide_box", "fragile_glass"}


@pytest.fixture(scope="module")
def catalog() -> Catalog:
    return load_catalog()


@pytest.fixture(scope="module")
def default() -> Scenario:
    return load_scenario("default")


@pytest.fixture
def data(default: Scenario) -> dict[str, Any]:
    """A fresh, mutable mapping of the default scenario."""
    return copy.deepcopy(default.to_dict())


def _box(name: str, x: float, y: float, *, material: str = "wood", **kw: Any) -> dict[str, Any]:
    return {
        "name": name,
        "shape": "box",
        "material": material,
        "size": [0.05, 0.05, 0.05],
        "position": [x, y],
        **kw,
    }


def _only(data: dict[str, Any], *objects: dict[str, Any]) -> dict[str, Any]:
    """``data`` with its objects replaced by ``objects``."""
    data["objects"] = list(objects)
    return data


def _max_horizontal_distance_from_shoulder(obj: ObjectSpec) -> float:
    top = np.array([*obj.position, 2.0 * obj.half_height()])
    return float(np.linalg.norm(top - SHOULDER))


def _grasp_width(obj: ObjectSpec) -> float:
    """Narrowest horizontal extent [m] the parallel gripper could close across."""
    if obj.shape is Shape.BOX:
        return min(obj.size[0], obj.size[1])
    return 2.0 * obj.size[0]


# --- built-ins ---------------------------------------------------------------------------------


def test_list_scenarios() -> None:
    """The built-in scenarios are the seven files in sim/scenarios, sorted."""
    assert list_scenarios() == BUILTINS


@pytest.mark.parametrize("name", BUILTINS)
def test_builtins_load(name: str, catalog: Catalog) -> None:
    """Each built-in loads, is named like its file, and records the real file as its source."""
    s = load_scenario(name)
    assert s.name == name
    assert s.description
    assert s.source is not None and s.source.name == f"{name}.toml" and s.source.is_file()
    s.check_catalog(catalog)


@pytest.mark.parametrize("name", BUILTINS)
def test_builtins_within_reach(name: str) -> None:
    """Every bin and every object but the out-of-reach one lies within the Panda's reach."""
    s = load_scenario(name)
    for b in s.bins:
        drop = np.array([*b.position, b.size[2] + 0.1])  # release 0.1 m above the rim
        assert np.linalg.norm(drop - SHOULDER) < REACH, b.name
    for obj in s.objects:
        if obj.name != "far_block":
            assert _max_horizontal_distance_from_shoulder(obj) < REACH, obj.name


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_objects_are_graspable(name: str, catalog: Catalog) -> None:
    """Objects other than the deliberately infeasible ones fit the gripper, payload and strength."""
    for obj in load_scenario(name).objects:
        if obj.name in INFEASIBLE:
            continue
        assert _grasp_width(obj) <= 0.06 or (obj.shape is not Shape.BOX and obj.size[0] <= 0.035)
        assert 0.03 <= 2.0 * obj.half_height() <= 0.12, obj.name
        if obj.shape is Shape.CYLINDER:
            assert obj.size[0] <= 0.03, obj.name
        if obj.shape is Shape.SPHERE:
            assert obj.size[0] <= 0.035, obj.name
        mass = obj.mass_kg(catalog)
        assert mass < PAYLOAD
        mu = catalog.material(obj.material).friction
        assert mass * G / (2.0 * mu) < obj.crush_limit(catalog), obj.name


def test_default_contents(default: Scenario, catalog: Catalog) -> None:
    """`default` has six objects of all six materials and three shapes in the pick area."""
    assert len(default.objects) == 6
    assert {o.material for o in default.objects} == set(catalog.names)
    assert {o.shape for o in default.objects} == set(Shape)
    for o in default.objects:
        assert 0.35 <= o.position[0] <= 0.65 and -0.2 <= o.position[1] <= 0.2, o.name
    assert 3 <= len(default.bins) <= 4
    assert all(1 <= len(b.accepts) <= 2 for b in default.bins)
    assert default.randomize == RandomizeSpec(position=0.02, yaw=0.5)


def _poses(s: Scenario) -> list[tuple[Any, ...]]:
    return [(o.name, o.shape, o.material, o.size, o.position, o.yaw, o.lying) for o in s.objects]


@pytest.mark.parametrize("name", ["moving", "dim-light", "worn-arm", "blocked"])
def test_variants_share_the_default_objects(name: str, default: Scenario) -> None:
    """`moving`, `dim-light`, `worn-arm` and `blocked` use the default objects, bins, jitter."""
    s = load_scenario(name)
    assert _poses(s) == _poses(default)
    assert s.bins == default.bins
    assert s.randomize == default.randomize


def test_blocked_hides_its_boards_from_the_robot() -> None:
    """`blocked`: two boards appear 0.9 s after the first lift; the robot's cell lacks them."""
    s = load_scenario("blocked")
    assert [o.name for o in s.obstacles] == ["board_left", "board_right"]
    assert all(o.appear_on_lift and o.appear_time == 0.9 for o in s.obstacles)
    assert s.known().obstacles == ()


def test_moving_contents() -> None:
    """`moving` sets 2-3 objects moving at 0.02-0.05 m/s, with pushes between 3 and 10 s."""
    s = load_scenario("moving")
    movers = [o for o in s.objects if o.pushes or o.velocity != (0.0, 0.0)]
    assert 2 <= len(movers) <= 3
    for o in movers:
        speeds = [math.hypot(*p.velocity) for p in o.pushes]
        if o.velocity != (0.0, 0.0):
            speeds.append(math.hypot(*o.velocity))
        assert all(0.02 <= v <= 0.05 for v in speeds), o.name
        assert all(3.0 <= p.time <= 10.0 for p in o.pushes), o.name


def test_dim_light_contents() -> None:
    """`dim-light` has ambient 0.05, no headlight and every light at diffuse 0.12."""
    light = load_scenario("dim-light").lighting
    assert (light.ambient, light.headlight) == (0.05, 0.0)
    assert light.lights and all(lt.diffuse == 0.12 for lt in light.lights)


def test_cluttered_contents() -> None:
    """`cluttered` packs 8-10 objects closely and has 1-2 obstacles, one a 0.12-0.2 m wall."""
    s = load_scenario("cluttered")
    assert 8 <= len(s.objects) <= 10
    assert 1 <= len(s.obstacles) <= 2
    assert any(0.12 <= ob.size[2] <= 0.2 for ob in s.obstacles)
    # Closely packed: every object has a neighbour within 2 cm, and some pairs touch.
    gaps = {
        (a.name, b.name): -_penetration(a._footprint(), b._footprint())
        for a in s.objects
        for b in s.objects
        if a is not b
    }
    for a in s.objects:
        assert min(g for (n, _), g in gaps.items() if n == a.name) < 0.02, a.name
    assert sum(abs(g) < 1e-9 for g in gaps.values()) >= 2 * 3


def test_worn_arm_contents() -> None:
    """`worn-arm` triples joint friction and damping, scales gain by 0.8, from episode 5."""
    d = load_scenario("worn-arm").disturbances
    assert (d.joint_friction_scale, d.joint_damping_scale, d.actuator_gain_scale) == (3, 3, 0.8)
    assert d.wear_onset_episode == 5
    assert not d.wear_active(4) and d.wear_active(5)


def test_infeasible_contents(catalog: Catalog) -> None:
    """`infeasible` has exactly one object per reason, each infeasible by the numbers."""
    s = load_scenario("infeasible")
    names = {o.name for o in s.objects}
    assert names >= INFEASIBLE and len(names - INFEASIBLE) >= 1
    far = s.object("far_block")
    assert _max_horizontal_distance_from_shoulder(far) > REACH + 0.1
    heavy = s.object("heavy_block")
    assert heavy.mass is None and heavy.mass_kg(catalog) > PAYLOAD  # visible: density × volume
    wide = s.object("wide_box")
    assert wide.shape is Shape.BOX and min(wide.size[:2]) >= 0.10 > GRIPPER_OPENING
    fragile = s.object("fragile_glass")
    mu = catalog.material(fragile.material).friction
    assert fragile.material in ("glass", "foam") and fragile.crush_force is None
    # margin 1.5 and 2 m/s² of transport acceleration, as the supervisor plans it
    load = fragile.mass_kg(catalog) * (G**2 + 2.0**2) ** 0.5
    assert 1.5 * load / (2.0 * mu) > fragile.crush_limit(catalog)
    expected = {o.name: o.expected for o in s.objects}
    assert expected == {
        "far_block": "out_of_reach",
        "heavy_block": "too_heavy",
        "wide_box": "too_wide",
        "fragile_glass": "too_fragile",
        **{n: None for n in names - INFEASIBLE},
    }


# --- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTINS)
def test_to_dict_round_trip(name: str) -> None:
    """scenario_from_dict(s.to_dict()) equals s (the source is not compared)."""
    s = load_scenario(name)
    again = scenario_from_dict(s.to_dict())
    assert again == s
    assert again.source is None


@pytest.mark.parametrize("name", BUILTINS)
def test_dump_load_round_trip(name: str, tmp_path: Path) -> None:
    """dump_scenario writes TOML that load_scenario reads back to an equal scenario."""
    s = load_scenario(name)
    path = tmp_path / "copy.toml"
    path.write_text(dump_scenario(s), encoding="utf-8")
    again = load_scenario(path)
    assert again == s
    assert again.source == path
    assert load_scenario(str(path)) == s


def test_empty_scenario_is_valid() -> None:
    """A scenario with no objects and no bins (an empty table) is valid, with default settings."""
    s = scenario_from_dict({"name": "empty"})
    assert s.objects == () and s.bins == ()
    assert s.sim == SimSpec() and s.table == TableSpec() and len(s.lighting.lights) == 2
    assert scenario_from_dict(s.to_dict()) == s


# --- randomization -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["default", "cluttered"])
def test_randomized_is_valid_and_bounded(name: str) -> None:
    """Jittered scenarios pass validation and move each object by at most the jitter."""
    s = load_scenario(name)
    spread, spin = s.randomize.position, s.randomize.yaw
    for seed in range(20):
        r = s.randomized(np.random.default_rng(seed))
        assert scenario_from_dict(r.to_dict()) == r
        for a, b in zip(s.objects, r.objects, strict=True):
            assert a.name == b.name
            assert abs(a.position[0] - b.position[0]) <= spread + 1e-12
            assert abs(a.position[1] - b.position[1]) <= spread + 1e-12
            dyaw = math.remainder(b.yaw - a.yaw, 2.0 * math.pi)
            assert abs(dyaw) <= spin + 1e-9


def test_randomized_is_deterministic(default: Scenario) -> None:
    """The same seed gives the same scenario; different seeds give different ones."""
    a = default.randomized(np.random.default_rng(7))
    b = default.randomized(np.random.default_rng(7))
    c = default.randomized(np.random.default_rng(8))
    assert a == b
    assert a != c
    assert a != default


def test_randomized_without_jitter_is_identity(data: dict[str, Any]) -> None:
    """With zero jitter, randomized returns the scenario itself."""
    data["randomize"] = {"position": 0.0, "yaw": 0.0}
    s = scenario_from_dict(data)
    assert s.randomized(np.random.default_rng(0)) is s


def test_randomized_keeps_blocked_object_in_place(data: dict[str, Any]) -> None:
    """An object boxed in by touching neighbours cannot move and keeps its nominal pose."""
    # A box with touching boxes on all four sides: any x, y jitter overlaps one of them.
    boxes = [
        _box("mid", 0.5, 0.0),
        _box("left", 0.45, 0.0),
        _box("right", 0.55, 0.0),
        _box("front", 0.5, -0.05),
        _box("back", 0.5, 0.05),
    ]
    data = _only(data, *boxes)
    data["randomize"] = {"position": 0.02, "yaw": 0.0}
    s = scenario_from_dict(data)
    r = s.randomized(np.random.default_rng(3))
    assert r.object("mid").position == s.object("mid").position


# --- geometry of the validation -----------------------------------------------------------------


def test_table_contains() -> None:
    """TableSpec.contains accepts the edges, honours the margin and rejects points off the top."""
    t = TableSpec()
    assert t.contains(1.05, 0.8) and t.contains(-0.35, -0.8)
    assert not t.contains(1.06, 0.0)
    assert not t.contains(1.0, 0.0, margin=0.06) and t.contains(1.0, 0.0, margin=0.05)


def test_touching_objects_are_fine(data: dict[str, Any]) -> None:
    """Two boxes side by side that touch (or overlap by under 1 mm) are valid."""
    scenario_from_dict(_only(data, _box("a", 0.4, 0.0), _box("b", 0.45, 0.0)))
    scenario_from_dict(_only(data, _box("a", 0.4, 0.0), _box("b", 0.4495, 0.0)))


def test_rotated_box_overlap_is_found(data: dict[str, Any]) -> None:
    """A box turned by 45° reaches 10 mm further along x: the separating-axis test sees it."""
    scenario_from_dict(_only(data, _box("a", 0.4, 0.0), _box("b", 0.456, 0.0)))
    with pytest.raises(ConfigError, match=r"object 'b': overlaps object 'a' by 4\.4 mm"):
        scenario_from_dict(_only(data, _box("a", 0.4, 0.0), _box("b", 0.456, 0.0, yaw=math.pi / 4)))


def test_rotated_boxes_apart_diagonally_are_fine(data: dict[str, Any]) -> None:
    """Two boxes whose bounding circles overlap but whose rectangles do not are valid."""
    scenario_from_dict(_only(data, _box("a", 0.4, 0.0), _box("b", 0.452, 0.052)))


def test_lying_cylinder_footprint_follows_yaw(data: dict[str, Any]) -> None:
    """A lying cylinder's footprint is its length along the yaw direction, its diameter across."""
    roller = {
        "name": "roller",
        "shape": "cylinder",
        "material": "wood",
        "size": [0.02, 0.10],
        "position": [0.5, 0.0],
        "lying": True,
    }
    ball = {
        "name": "ball",
        "shape": "sphere",
        "material": "wood",
        "size": [0.03],
        "position": [0.5, 0.05],
    }
    scenario_from_dict(_only(data, roller, ball))  # axis along x: 0.02 + 0.03 = 0.05 apart
    with pytest.raises(ConfigError, match=r"overlaps object 'roller'"):
        scenario_from_dict(_only(data, {**roller, "yaw": math.pi / 2}, ball))


def test_sphere_inside_box_footprint_overlaps(data: dict[str, Any]) -> None:
    """A sphere whose centre lies inside a box's footprint overlaps it."""
    ball = {
        "name": "ball",
        "shape": "sphere",
        "material": "wood",
        "size": [0.01],
        "position": [0.4, 0.0],
    }
    with pytest.raises(ConfigError, match=r"object 'ball': overlaps object 'box' by 35\.0 mm"):
        scenario_from_dict(_only(data, _box("box", 0.4, 0.0), ball))


def test_object_methods(catalog: Catalog) -> None:
    """mass_kg uses the override or density × volume; crush_limit the override or the material's."""
    obj = ObjectSpec(
        name="c", shape=Shape.CYLINDER, material="glass", size=(0.02, 0.1), position=(0.5, 0.0)
    )
    glass = catalog.material("glass")
    assert obj.mass_kg(catalog) == pytest.approx(glass.density * math.pi * 0.02**2 * 0.1)
    assert obj.crush_limit(catalog) == glass.crush_force
    assert obj.half_height() == pytest.approx(0.05)
    heavy = dataclasses.replace(obj, mass=4.0, crush_force=2.0)
    assert heavy.mass_kg(catalog) == 4.0 and heavy.crush_limit(catalog) == 2.0


# --- every validation error --------------------------------------------------------------------


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """A mutation setting the dotted path (``objects.0.size``) to ``value``."""

    def mutate(data: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        node: Any = data
        for key in parents:
            node = node[int(key)] if key.isdigit() else node[key]
        if last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value

    return mutate


def _delete(path: str) -> Callable[[dict[str, Any]], None]:
    def mutate(data: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        node: Any = data
        for key in parents:
            node = node[int(key)] if key.isdigit() else node[key]
        del node[last]

    return mutate


def _objects(*objects: dict[str, Any]) -> Callable[[dict[str, Any]], None]:
    def mutate(data: dict[str, Any]) -> None:
        _only(data, *objects)

    return mutate


BAD = [
    # unknown keys at each level
    ("top unknown key", _set("colour", 1), r"^colour: unknown key 'colour'; allowed keys: bins"),
    ("sim unknown key", _set("sim.dt", 0.01), r"^sim\.dt: unknown key 'dt'"),
    ("object unknown key", _set("objects.2.colour", "red"), r"^objects\[2\]\.colour: unknown key"),
    ("push unknown key", _set("objects.0.pushes", [{"time": 1.0, "velocity": [0, 0], "x": 1}]),
     r"^objects\[0\]\.pushes\[0\]\.x: unknown key"),
    ("sensor unknown key", _set("disturbances.sensors.gps_std", 1.0),
     r"^disturbances\.sensors\.gps_std: unknown key"),
    ("light unknown key", _set("lighting.lights.1.color", 1), r"^lighting\.lights\[1\]\.color"),
    # wrong types
    ("string number", _set("sim.timestep", "fast"), r"sim\.timestep: expected a number, got str"),
    ("bool number", _set("sim.timestep", True), r"sim\.timestep: expected a number, got bool"),
    ("bool size", _set("objects.0.size", [0.05, True, 0.05]), r"objects\[0\]\.size\[1\]: .*bool"),
    ("section not table", _set("sim", [1]), r"^sim: expected a table, got list"),
    ("list not list", _set("bins", {"a": 1}), r"^bins: expected a list, got dict"),
    ("int not float episode", _set("disturbances.wear_onset_episode", 2.0),
     r"wear_onset_episode: expected an integer, got float"),
    ("lying not bool", _set("objects.0.lying", 1), r"objects\[0\]\.lying: expected true or false"),
    ("shape unknown", _set("objects.0.shape", "cone"), r"objects\[0\]\.shape: unknown value"),
    ("material not str", _set("objects.0.material", 3), r"objects\[0\]\.material: expected a str"),
    ("name pattern", _set("objects.0.name", "Wood Block"), r"objects\[0\]\.name: 'Wood Block'"),
    ("scenario name", _set("name", "a b"), r"^name: 'a b' does not match"),
    ("description type", _set("description", 1), r"^description: expected a string"),
    # NaN, Inf, huge
    ("nan", _set("objects.0.position", [math.nan, 0.0]), r"position\[0\]: nan is not finite"),
    ("inf", _set("sim.episode_time", math.inf), r"sim\.episode_time: inf is not finite"),
    ("huge int", _set("objects.0.yaw", 10**400), r"objects\[0\]\.yaw: number too large"),
    # ranges
    ("negative mass", _set("objects.1.mass", -1.0), r"objects\[1\]\.mass: -1 is out of range"),
    ("zero mass", _set("objects.1.mass", 0), r"objects\[1\]\.mass: 0 is out of range"),
    ("zero size", _set("objects.0.size", [0.05, 0.0, 0.05]), r"size\[1\]: 0 is out of range"),
    ("too big", _set("objects.0.size", [0.6, 0.05, 0.05]), r"size\[0\]: 0.6 is out of range"),
    ("size length", _set("objects.0.size", [0.05, 0.05]),
     r"objects\[0\]\.size: a box's size is \(x, y, z\): 3 numbers, got 2"),
    ("size type", _set("objects.0.size", 0.05), r"objects\[0\]\.size: expected a list"),
    ("zero timestep", _set("sim.timestep", 0.0), r"sim\.timestep: 0 is out of range"),
    ("big timestep", _set("sim.timestep", 0.01), r"allowed 0.0002 <= x <= 0.002"),
    ("crush zero", _set("objects.0.crush_force", 0.0), r"objects\[0\]\.crush_force: 0 is out"),
    ("gain", _set("disturbances.actuator_gain_scale", 2.0), r"actuator_gain_scale: 2 is out"),
    ("payload", _set("disturbances.payload_mass_scale", 0.0), r"payload_mass_scale: 0 is out"),
    ("friction scale", _set("disturbances.friction_scale", 5.0), r"friction_scale: 5 is out"),
    ("wear onset", _set("disturbances.wear_onset_episode", -1), r"wear_onset_episode: -1 is out"),
    ("noise", _set("disturbances.sensors.rgb_std", -1.0), r"sensors\.rgb_std: -1 is out of range"),
    ("dropout", _set("disturbances.sensors.dropout_probability", 1.5), r"dropout_probability"),
    ("jitter", _set("randomize.position", 0.5), r"randomize\.position: 0.5 is out of range"),
    ("ambient", _set("lighting.ambient", 2.0), r"lighting\.ambient: 2 is out of range"),
    ("speed", _set("objects.0.velocity", [5.0, 0.0]), r"objects\[0\]\.velocity\[0\]: 5 is out"),
    ("bin wall", _set("bins.0.wall", 0.1), r"bins\[0\]\.wall: 0.1 is out of range"),
    ("light dir", _set("lighting.lights.0.direction", [0, 0, 0]), r"direction: the direction is"),
    ("table size", _set("table.size", [0.05, 1.0]), r"table\.size\[0\]: 0.05 is out of range"),
    # missing keys
    ("missing shape", _delete("objects.3.shape"), r"objects\[3\]\.shape: missing required key"),
    ("missing time", _set("objects.0.pushes", [{"velocity": [0, 0]}]), r"pushes\[0\]\.time: miss"),
    # geometry
    ("off table", _objects(_box("far", 1.04, 0.0)), r"objects\[0\]: object 'far': footprint is n"),
    ("off table y", _objects(_box("side", 0.5, -0.79)), r"footprint is not fully on the table"),
    ("overlap", _objects(_box("a", 0.4, 0.0), _box("b", 0.43, 0.0)),
     r"^objects\[1\]: object 'b': overlaps object 'a' by 20\.0 mm"),
    ("in bin", _objects(_box("a", 0.35, 0.5)), r"object 'a': overlaps bin 'bin_metal'"),
    ("on base", _objects(_box("a", 0.1, 0.0)), r"object 'a': overlaps the robot base"),
    ("bin off table", _set("bins.0.position", [0.35, 0.75]), r"bins\[0\]\.position: bin 'bin_m"),
    ("bins overlap", _set("bins.1.position", [0.35, 0.45]), r"bin 'bin_wood_rubber' overlaps bin"),
    ("bin on base", _set("bins.0.position", [0.0, 0.1]), r"bin 'bin_metal' overlaps the robot"),
    ("obstacle off", _set("obstacles", [{"name": "w", "position": [1.1, 0, 0.1],
                                         "size": [0.1] * 3}]),
     r"obstacles\[0\]\.position: obstacle 'w' is not fully on the table"),
    ("obstacle sunk", _set("obstacles", [{"name": "w", "position": [0.8, 0, 0],
                                          "size": [0.1] * 3}]),
     r"obstacles\[0\]\.position: the obstacle reaches -0.050 m below the table"),
    ("obstacle bin", _set("obstacles", [{"name": "w", "position": [0.35, 0.5, 0.05],
                                         "size": [0.1] * 3}]), r"obstacle 'w' overlaps bin"),
    ("obstacle base", _set("obstacles", [{"name": "w", "position": [0.0, 0.0, 0.05],
                                          "size": [0.1] * 3}]), r"obstacle 'w' overlaps the robot"),
    ("obstacle object", _set("obstacles", [{"name": "w", "position": [0.40, -0.12, 0.05],
                                            "size": [0.1] * 3}]), r"overlaps obstacle 'w'"),
    ("table off base", _set("table.center", [2.0, 0.0]), r"^table: the robot base at the origin"),
    # names
    ("dup object", _set("objects.1.name", "wood_block"), r"objects\[1\]\.name: duplicate name"),
    ("dup across", _set("objects.1.name", "bin_metal"), r"duplicate name 'bin_metal' \(also bins"),
    ("dup light", _set("lighting.lights.1.name", "key"), r"duplicate light name 'key'"),
    ("too many lights", _set("lighting.lights", [{"name": f"l{i}", "position": [0, 0, 2],
                                                  "direction": [0, 0, -1]} for i in range(9)]),
     r"lighting\.lights: has 9 items"),
    # materials and bins
    ("unknown material", _set("objects.0.material", "steel"),
     r"objects\[0\]\.material: object 'wood_block' has unknown material 'steel'; known: foam"),
    ("bin unknown material", _set("bins.0.accepts", ["metal", "gold"]),
     r"bins\[0\]\.accepts\[1\]: bin 'bin_metal' accepts unknown material 'gold'"),
    ("two bins", _set("bins.0.accepts", ["metal", "wood"]),
     r"material 'wood' is accepted by 2 bins \('bin_metal', 'bin_wood_rubber'\)"),
    ("no bin", _set("bins.0.accepts", ["plastic"]), r"material 'metal' is accepted by 0 bins"),
    ("dup accepts", _set("bins.0.accepts", ["metal", "metal"]), r"'metal' is listed twice"),
    ("empty accepts", _set("bins.0.accepts", []), r"bins\[0\]\.accepts: has 0 items"),
    # pushes and shapes
    ("lying box", _set("objects.0.lying", True), r"objects\[0\]\.lying: only a cylinder"),
    ("push order", _set("objects.0.pushes", [{"time": 5.0, "velocity": [0, 0]},
                                             {"time": 4.0, "velocity": [0, 0]}]),
     r"pushes\[1\]\.time: push at 4 s starts before the previous one ends \(6 s\)"),
    ("push overlap", _set("objects.0.pushes", [{"time": 5.0, "velocity": [0, 0], "duration": 2},
                                               {"time": 6.0, "velocity": [0, 0]}]),
     r"pushes\[1\]\.time: push at 6 s starts before the previous one ends \(7 s\)"),
    ("push off table",
     _set("objects.0.pushes", [{"time": 1.0, "velocity": [0.5, 0], "duration": 5}]),
     r"objects\[0\]\.pushes: object 'wood_block': its pushes carry it off the table"),
    ("bad expected code", _set("objects.0.expected", "too_shiny"),
     r"objects\[0\]\.expected"),
    ("push duration", _set("objects.0.pushes", [{"time": 1.0, "velocity": [0, 0], "duration": 0}]),
     r"pushes\[0\]\.duration"),
    ("push late", _set("objects.0.pushes", [{"time": 100.0, "velocity": [0, 0]}]),
     r"objects\[0\]\.pushes\[0\]\.time: push at 100 s comes after the episode ends"),
]  # fmt: skip


@pytest.mark.parametrize(("mutate", "match"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_invalid_scenarios_raise(
    data: dict[str, Any], mutate: Callable[[dict[str, Any]], None], match: str
) -> None:
    """Each kind of mistake raises ConfigError whose message names the field and the fix."""
    mutate(data)
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict(data)


@pytest.mark.parametrize(
    ("mutate", "match"), [b[1:] for b in BAD[:12]], ids=[b[0] for b in BAD[:12]]
)
def test_invalid_files_name_the_file(
    tmp_path: Path, data: dict[str, Any], mutate: Callable[[dict[str, Any]], None], match: str
) -> None:
    """The same mistakes in a file raise ConfigError whose source is that file."""
    import tomli_w

    mutate(data)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    with pytest.raises(ConfigError, match=match.removeprefix("^")) as info:
        load_scenario(path)
    assert info.value.source == str(path)
    assert str(info.value).startswith(f"{path}: ")


def test_error_attributes(data: dict[str, Any]) -> None:
    """The error carries the dotted field path, the offending value and the allowed range."""
    data["objects"][2]["size"] = [0.04, 0.08, -0.06]
    with pytest.raises(ConfigError, match=r"size\[2\]") as info:
        scenario_from_dict(data, source="here.toml")
    err = info.value
    assert (err.source, err.field, err.value) == ("here.toml", "objects[2].size[2]", -0.06)
    assert err.allowed == "0 < x <= 0.5"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[sim]\ntimestep = nan\n", r"sim\.timestep: nan is not finite"),
        ("[sim]\nepisode_time = inf\n", r"sim\.episode_time: inf is not finite"),
        ("[[objects]]\nsize = [0.1, -inf]\n", r"objects\[0\]\.size\[1\]: -inf is not finite"),
        ("[sim\n", r"malformed TOML"),
        ('name = "x"\nname = "y"\n', r"malformed TOML: .*"),
    ],
)
def test_bad_toml_files_raise(tmp_path: Path, text: str, match: str) -> None:
    """NaN/Inf anywhere in a file, and malformed TOML, raise ConfigError naming the file."""
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=match) as info:
        load_scenario(path)
    assert info.value.source == str(path)


def test_non_utf8_file_raises(tmp_path: Path) -> None:
    """A file that is not UTF-8 raises ConfigError (malformed TOML), not UnicodeDecodeError."""
    path = tmp_path / "latin1.toml"
    path.write_bytes('description = "caf\u00e9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=r"malformed TOML"):
        load_scenario(path)


def test_missing_file_raises(tmp_path: Path) -> None:
    """A path that does not exist raises ConfigError, not FileNotFoundError."""
    with pytest.raises(ConfigError, match=r"nope\.toml: file not found"):
        load_scenario(tmp_path / "nope.toml")


def test_directory_raises(tmp_path: Path) -> None:
    """A directory given as the file raises ConfigError saying it cannot be read."""
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    with pytest.raises(ConfigError, match=r"cannot read file"):
        load_scenario(folder)


def test_unknown_builtin_lists_builtins() -> None:
    """An unknown built-in name raises ConfigError listing the built-in names."""
    with pytest.raises(ConfigError, match=r"unknown scenario 'defualt'; built-in scenarios: bloc"):
        load_scenario("defualt")


def test_custom_catalog_is_used(default: Scenario, catalog: Catalog) -> None:
    """Material names are checked against the catalog passed in, not only the packaged one."""
    small = Catalog({"wood": catalog.material("wood")})
    with pytest.raises(ConfigError, match=r"accepts unknown material 'metal'; known: wood"):
        scenario_from_dict(default.to_dict(), catalog=small)
    with pytest.raises(ConfigError, match=r"accepts unknown material"):
        load_scenario("default", catalog=small)
    extra = Catalog(
        {**catalog.materials, "steel": dataclasses.replace(catalog.material("metal"), name="steel")}
    )
    data = default.to_dict()
    data["bins"][0]["accepts"] = ["metal", "steel"]
    data["objects"][1]["material"] = "steel"
    assert scenario_from_dict(data, catalog=extra).objects[1].material == "steel"
    assert isinstance(extra.material("steel"), Material)


def test_lookups_raise_for_unknown_names(default: Scenario) -> None:
    """Scenario.object and Scenario.bin_for raise ConfigError listing what there is."""
    assert default.bin_for("glass").name == "bin_fragile"
    with pytest.raises(ConfigError, match=r"no object 'cup' in scenario 'default'; objects: wood"):
        default.object("cup")
    with pytest.raises(ConfigError, match=r"no bin in scenario 'default' accepts material 'gold'"):
        default.bin_for("gold")


# --- Python construction -----------------------------------------------------------------------


def test_specs_validate_in_python() -> None:
    """Specs built in Python are validated in __post_init__ and name the field, without a source."""
    with pytest.raises(ConfigError, match=r"^timestep: 0.1 is out of range") as info:
        SimSpec(timestep=0.1)
    assert info.value.source is None
    with pytest.raises(ConfigError, match=r"^size\[0\]: 0 is out of range"):
        ObjectSpec(name="a", shape=Shape.SPHERE, material="wood", size=(0.0,), position=(0.5, 0))
    with pytest.raises(ConfigError, match=r"^velocity: has 3 items"):
        Push(time=1.0, velocity=(0.0, 0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"^lights\[0\]: expected LightSpec, got dict"):
        LightingSpec(lights=({"name": "a"},))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"^sensors: expected SensorNoiseSpec"):
        DisturbanceSpec(sensors={})  # type: ignore[arg-type]
    loose: dict[str, Any] = {  # what a caller might pass without reading the types
        "name": "a",
        "shape": "box",
        "material": "wood",
        "size": [0.05, 0.05, 0.05],
        "position": [1, 0],
    }
    with pytest.raises(ConfigError, match=r"^pushes\[0\]: expected Push"):
        ObjectSpec(**{**loose, "pushes": ({"time": 1},)})
    with pytest.raises(ConfigError, match=r"^objects\[0\]: expected ObjectSpec"):
        Scenario(objects=("box",))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"^sim: expected SimSpec"):
        Scenario(sim=None)  # type: ignore[arg-type]


def test_specs_normalise_values() -> None:
    """Strings become Shapes, lists tuples and integers floats, so equality is by value."""
    loose: dict[str, Any] = {
        "name": "a",
        "shape": "box",
        "material": "wood",
        "size": [0.05, 0.05, 0.05],
        "position": [1, 0],
    }
    a = ObjectSpec(**loose)
    assert a.shape is Shape.BOX and a.size == (0.05, 0.05, 0.05) and a.position == (1.0, 0.0)
    assert isinstance(a.position[0], float)
    light = LightSpec(name="l", position=(0, 0, 1), direction=[0, 0, -1])  # type: ignore[arg-type]
    assert light.direction == (0.0, 0.0, -1.0)
    b = BinSpec(name="b", position=(0.4, 0.5), accepts=["wood"])  # type: ignore[arg-type]
    assert b.accepts == ("wood",)
    o = ObstacleSpec(name="o", position=(0.5, 0.3, 0.05), size=(0.1, 0.1, 0.1))
    assert o.z_range() == pytest.approx((0.0, 0.1))
    assert SensorNoiseSpec(ft_force_bias=[1, 0, 0]).ft_force_bias == (1.0, 0.0, 0.0)  # type: ignore[arg-type]


# --- the schema helpers directly ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: _schema.as_float(None, field="f"), r"^f: expected a number, got NoneType"),
        (lambda: _schema.as_float(3, field="f", lo=5), r"^f: 3 is out of range; allowed x >= 5"),
        (lambda: _schema.as_float(3, field="f", hi=2), r"allowed x <= 2"),
        (lambda: _schema.as_int(True, field="n"), r"^n: expected an integer, got bool"),
        (lambda: _schema.as_int(7, field="n", lo=0, hi=5), r"^n: 7 is out of range; allowed 0 <="),
        (lambda: _schema.as_bool("yes", field="b"), r"^b: expected true or false"),
        (lambda: _schema.as_str(b"x", field="s"), r"^s: expected a string, got bytes"),
        (lambda: _schema.as_str("c", field="s", choices=("a", "b")), r"allowed one of 'a', 'b'"),
        (lambda: _schema.as_list("abc", field="l"), r"^l: expected a list, got str"),
        (lambda: _schema.as_list([1], field="l", min_length=2), r"at least 2 items"),
        (lambda: _schema.as_vector([1, 2], 3, field="v"), r"^v: has 2 items; expected a list of 3"),
        (lambda: _schema.as_mapping([], field="m"), r"^m: expected a table"),
        (lambda: _schema.check_keys({"b": 1}, ("a",), field="t"), r"^t\.b: unknown key 'b'"),
        (lambda: _schema.check_keys({}, ("a",), field="", required=("a",)), r"^a: missing req"),
        (lambda: _schema.reject_nonfinite({"a": [1.0, math.nan]}), r"^a\[1\]: nan is not finite"),
    ],
)
def test_schema_helpers_raise(call: Callable[[], object], match: str) -> None:
    """Each schema check raises ConfigError naming the field, the value and what is allowed."""
    with pytest.raises(ConfigError, match=match):
        call()


def test_schema_helpers_accept_and_normalise() -> None:
    """Valid values pass through normalised: int → float, list → tuple, StrEnum → str."""
    assert _schema.as_float(2, field="f", positive=True, hi=2) == 2.0
    assert _schema.as_int(np.int64(3), field="n") == 3
    assert _schema.as_vector([1, 2.5], 2, field="v") == (1.0, 2.5)
    assert _schema.as_vector(np.array([1.0, 2.0]), 2, field="v") == (1.0, 2.0)
    with pytest.raises(ConfigError, match=r"^v: expected a list, got ndarray"):
        _schema.as_vector(np.zeros((2, 2)), 2, field="v")
    assert type(_schema.as_str(Shape.BOX, field="s", choices=("box",))) is str
    assert _schema.join("objects", 2) == "objects[2]" and _schema.join("", "sim") == "sim"


# --- fuzzing -----------------------------------------------------------------------------------

_BASE = load_scenario("default").to_dict()

_JUNK = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**6), max_value=10**6),
    st.just(10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([-1.0, 0.0, -0.0, 1e300, -1e-300, 1e-12]),
    st.text(max_size=6),
    st.lists(st.floats(min_value=-1.0, max_value=1.0), max_size=4),
    st.lists(st.text(max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
    st.lists(
        st.dictionaries(st.sampled_from(["name", "time", "x"]), st.integers(), max_size=2),
        max_size=2,
    ),
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path (keys and indices) to a node of a nested structure, the root included."""
    found = [prefix]
    if isinstance(node, dict):
        for key, value in node.items():
            found += _paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found += _paths(value, (*prefix, i))
    return found


def _get(node: Any, path: tuple[Any, ...]) -> Any:
    for key in path:
        node = node[key]
    return node


@st.composite
def _mutated(draw: st.DrawFn) -> dict[str, Any]:
    data = copy.deepcopy(_BASE)
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        path = draw(st.sampled_from(_paths(data)))
        kind = draw(st.sampled_from(["delete", "add", "replace", "scale"]))
        target = _get(data, path)
        if kind == "add" and isinstance(target, dict):
            target[draw(st.text(min_size=1, max_size=8))] = draw(_JUNK)
        elif not path:
            continue
        elif kind == "delete":
            del _get(data, path[:-1])[path[-1]]
        elif kind == "scale" and type(target) in (int, float) and abs(target) < 1e18:
            factor = draw(st.sampled_from([-1.0, 0.0, 0.5, 1.001, 2.0, 1e6]))
            _get(data, path[:-1])[path[-1]] = target * factor
        else:
            _get(data, path[:-1])[path[-1]] = draw(_JUNK)
    return data


@settings(max_examples=200, deadline=None)
@given(_mutated())
def test_fuzzed_scenarios_load_or_raise_config_error(data: dict[str, Any]) -> None:
    """Random mutations of a valid scenario either load or raise ConfigError, nothing else."""
    try:
        s = scenario_from_dict(data)
    except ConfigError as err:
        assert str(err)
    else:
        assert scenario_from_dict(tomllib.loads(dump_scenario(s))) == s
