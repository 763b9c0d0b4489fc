"""Tests of the object catalog (``adaptarm.models.catalog``) and its TOML validation."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest

from adaptarm.errors import ConfigError
from adaptarm.models.catalog import (
    Catalog,
    Material,
    Shape,
    footprint_radius,
    load_catalog,
    resting_half_height,
    shape_volume,
)

GOOD_MATERIAL = """
[materials.wood]
density = 600.0
friction = 0.5
crush_force = 250.0
rgba = [0.55, 0.35, 0.17, 1.0]
specular = 0.1
shininess = 0.2
reflectance = 0.0
texture = "gradient"
texture_rgb2 = [0.4, 0.24, 0.1]
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "materials.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _replace(line_start: str, new_line: str) -> str:
    """GOOD_MATERIAL with the line starting with ``line_start`` replaced by ``new_line``."""
    lines = [new_line if ln.startswith(line_start) else ln for ln in GOOD_MATERIAL.splitlines()]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def catalog() -> Catalog:
    return load_catalog()


# --- the packaged catalog ----------------------------------------------------------------------


def test_packaged_catalog_has_the_six_materials(catalog: Catalog) -> None:
    """The packaged catalog holds at least wood, metal, plastic, glass, rubber and foam."""
    assert {"wood", "metal", "plastic", "glass", "rubber", "foam"} <= set(catalog.materials)
    assert catalog.names == tuple(sorted(catalog.materials))


@pytest.mark.parametrize(
    ("name", "density", "friction", "crush"),
    [
        ("wood", (400, 900), 0.5, 250.0),
        ("metal", (2600, 2800), 0.35, 400.0),
        ("plastic", (900, 1400), 0.4, 60.0),
        ("glass", (2400, 2600), 0.3, 25.0),
        ("rubber", (900, 1300), 0.9, 150.0),
        ("foam", (20, 100), 0.7, 8.0),
    ],
)
def test_packaged_physical_values(
    catalog: Catalog, name: str, density: tuple[float, float], friction: float, crush: float
) -> None:
    """Each packaged material has a realistic density and the specified friction and crush force."""
    m = catalog.material(name)
    assert density[0] <= m.density <= density[1]
    assert m.friction == pytest.approx(friction)
    assert m.crush_force == pytest.approx(crush)


def test_packaged_looks_are_distinct(catalog: Catalog) -> None:
    """Every two materials differ clearly in colour or specularity, so a camera can tell them."""
    for a, b in itertools.combinations(catalog.materials.values(), 2):
        colour = math.dist(a.rgba[:3], b.rgba[:3])
        shine = abs(a.specular - b.specular) + abs(a.reflectance - b.reflectance)
        alpha = abs(a.rgba[3] - b.rgba[3])
        assert max(colour, shine, alpha) > 0.25, (a.name, b.name)


def test_packaged_looks_match_their_description(catalog: Catalog) -> None:
    """Metal is shiny grey, glass translucent and glossy, rubber dark matte, foam yellow matte."""
    metal, glass = catalog.material("metal"), catalog.material("glass")
    rubber, foam = catalog.material("rubber"), catalog.material("foam")
    plastic, wood = catalog.material("plastic"), catalog.material("wood")
    assert metal.specular >= 0.8 and metal.reflectance >= 0.3
    assert max(metal.rgba[:3]) - min(metal.rgba[:3]) < 0.1  # grey: no hue
    assert 0.45 <= glass.rgba[3] <= 0.65 and glass.specular >= 0.8
    assert max(rubber.rgba[:3]) < 0.15 and rubber.specular < 0.1
    assert foam.rgba[0] > 0.8 and foam.rgba[1] > 0.7 and foam.rgba[2] < 0.3 and foam.specular < 0.1
    assert plastic.rgba[2] > 0.8 and plastic.rgba[0] < 0.2  # saturated blue
    assert wood.rgba[0] > wood.rgba[1] > wood.rgba[2]  # brown


def test_default_catalog_is_cached(catalog: Catalog) -> None:
    """Loading the packaged catalog twice returns the same (immutable) object."""
    assert load_catalog() is catalog


def test_catalog_mapping_is_read_only(catalog: Catalog) -> None:
    """The materials mapping cannot be changed after loading."""
    with pytest.raises(TypeError):
        catalog.materials["steel"] = catalog.material("metal")  # type: ignore[index]


def test_unknown_material_lists_known_names(catalog: Catalog) -> None:
    """Looking up an unknown material raises ConfigError listing the known ones."""
    with pytest.raises(
        ConfigError, match=r"unknown material 'steel'; known materials: foam, glass"
    ):
        catalog.material("steel")


# --- loading files -----------------------------------------------------------------------------


def test_load_catalog_from_file(tmp_path: Path) -> None:
    """A valid file loads, and each material's name is its table key."""
    cat = load_catalog(_write(tmp_path, GOOD_MATERIAL))
    assert cat.names == ("wood",)
    assert cat.material("wood").texture_rgb2 == (0.4, 0.24, 0.1)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (GOOD_MATERIAL + "colour = 1\n", r"materials\.wood\.colour: unknown key 'colour'"),
        (
            "version = 1\n" + GOOD_MATERIAL,
            r"version: unknown key 'version'; allowed keys: materials",
        ),
        ("", r"missing required key 'materials'"),
        ("[materials]\n", r"materials: the catalog has no materials"),
        ("materials = 3\n", r"materials: expected a table"),
        (GOOD_MATERIAL.replace("[materials.wood]", "[materials.Wood]"), r"does not match"),
        (_replace("density", "density = true"), r"density: expected a number, got bool"),
        (_replace("density", 'density = "600"'), r"density: expected a number, got str"),
        (_replace("density", "density = nan"), r"density: nan is not finite"),
        (_replace("density", "density = inf"), r"density: inf is not finite"),
        (_replace("density", "density = -600.0"), r"density: -600 is out of range; allowed 0 < x"),
        (_replace("density", "density = 0"), r"density: 0 is out of range"),
        (
            _replace("friction", "friction = 0.0"),
            r"friction: 0 is out of range; allowed 0 < x <= 2",
        ),
        (_replace("friction", "friction = 2.5"), r"friction: 2.5 is out of range"),
        (_replace("crush_force", "crush_force = 0.0"), r"crush_force: 0 is out of range"),
        (_replace("rgba", "rgba = [0.5, 0.5, 0.5]"), r"rgba: has 3 items; expected a list of 4"),
        (_replace("rgba", "rgba = [0.5, 0.5, 1.5, 1.0]"), r"rgba\[2\]: 1.5 is out of range"),
        (_replace("rgba", 'rgba = "red"'), r"rgba: expected a list, got str"),
        (_replace("specular", "specular = -0.1"), r"specular: -0.1 is out of range"),
        (_replace("texture =", 'texture = "marble"'), r"texture: unknown value 'marble'"),
        (_replace("texture =", "texture = 1"), r"texture: expected a string"),
        (_replace("density", ""), r"missing required key 'density'"),
        (GOOD_MATERIAL + 'name = "oak"\n', r"the name is the table key"),
        ("[materials]\nwood = 1\n", r"materials\.wood: expected a table"),
    ],
)
def test_bad_catalog_files_raise(tmp_path: Path, text: str, match: str) -> None:
    """Each kind of mistake in a catalog file raises ConfigError naming the file and the field."""
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as info:
        load_catalog(path)
    assert info.value.source == str(path)


def test_missing_catalog_file_raises(tmp_path: Path) -> None:
    """A catalog path that does not exist raises ConfigError, not FileNotFoundError."""
    with pytest.raises(ConfigError, match=r"file not found"):
        load_catalog(tmp_path / "nope.toml")


def test_malformed_catalog_file_raises(tmp_path: Path) -> None:
    """Malformed TOML raises ConfigError carrying tomllib's message."""
    with pytest.raises(ConfigError, match=r"malformed TOML: .*line 1"):
        load_catalog(_write(tmp_path, "[materials.wood\n"))


def test_error_carries_field_value_and_allowed(tmp_path: Path) -> None:
    """The error's attributes name the field, the value and the allowed range."""
    with pytest.raises(ConfigError, match=r"friction") as info:
        load_catalog(_write(tmp_path, _replace("friction", "friction = 3.0")))
    err = info.value
    assert (err.field, err.value, err.allowed) == ("materials.wood.friction", 3.0, "0 < x <= 2")


# --- Python construction -----------------------------------------------------------------------


def test_material_validates_in_python() -> None:
    """A Material built in Python is validated too, with the field named and no source."""
    with pytest.raises(ConfigError, match=r"^crush_force: -1 is out of range") as info:
        Material(name="x", density=1.0, friction=0.5, crush_force=-1.0, rgba=(0, 0, 0, 1))
    assert info.value.source is None


def test_material_normalises_numbers() -> None:
    """Integers become floats and lists become tuples."""
    m = Material(name="x", density=1000, friction=1, crush_force=5, rgba=[0, 0, 0, 1])  # type: ignore[arg-type]
    assert isinstance(m.density, float) and m.rgba == (0.0, 0.0, 0.0, 1.0)


def test_catalog_rejects_bad_entries(catalog: Catalog) -> None:
    """A Catalog must map names to Materials of that name and may not be empty."""
    wood = catalog.material("wood")
    with pytest.raises(ConfigError, match=r"differs from the material's name"):
        Catalog({"oak": wood})
    with pytest.raises(ConfigError, match=r"expected Material"):
        Catalog({"wood": 1})  # type: ignore[dict-item]
    with pytest.raises(ConfigError, match=r"no materials"):
        Catalog({})
    with pytest.raises(ConfigError, match=r"expected a table"):
        Catalog([wood])  # type: ignore[arg-type]


# --- geometry ----------------------------------------------------------------------------------


def test_shape_values() -> None:
    """Shape members are the MuJoCo geom type names."""
    assert [s.value for s in Shape] == ["box", "cylinder", "sphere"]
    assert Shape("cylinder") is Shape.CYLINDER


def test_shape_volume_formulas() -> None:
    """Volumes are x y z, π r² h and 4/3 π r³."""
    assert shape_volume(Shape.BOX, (0.1, 0.2, 0.3)) == pytest.approx(0.006)
    assert shape_volume("cylinder", (0.02, 0.1)) == pytest.approx(math.pi * 0.02**2 * 0.1)
    assert shape_volume(Shape.SPHERE, (0.03,)) == pytest.approx(4 / 3 * math.pi * 0.03**3)


def test_resting_half_height() -> None:
    """The centre rests at half the vertical extent: z/2, h/2, or the radius when lying/round."""
    assert resting_half_height(Shape.BOX, (0.1, 0.2, 0.06)) == pytest.approx(0.03)
    assert resting_half_height(Shape.CYLINDER, (0.02, 0.1)) == pytest.approx(0.05)
    assert resting_half_height(Shape.CYLINDER, (0.02, 0.1), lying=True) == pytest.approx(0.02)
    assert resting_half_height(Shape.SPHERE, (0.03,)) == pytest.approx(0.03)


def test_footprint_radius() -> None:
    """The footprint radius is half the box diagonal, the radius, or hypot(h/2, r) when lying."""
    assert footprint_radius(Shape.BOX, (0.06, 0.08, 0.1)) == pytest.approx(0.05)
    assert footprint_radius(Shape.CYLINDER, (0.02, 0.1)) == pytest.approx(0.02)
    assert footprint_radius(Shape.CYLINDER, (0.02, 0.1), lying=True) == pytest.approx(
        math.hypot(0.05, 0.02)
    )
    assert footprint_radius(Shape.SPHERE, (0.03,)) == pytest.approx(0.03)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: shape_volume(Shape.BOX, (0.1, 0.2)), r"size: has 2 items; expected a list of 3"),
        (lambda: shape_volume(Shape.SPHERE, (0.0,)), r"size\[0\]: 0 is out of range"),
        (lambda: shape_volume("cone", (0.1,)), r"shape: unknown value 'cone'"),
        (lambda: resting_half_height(Shape.BOX, (0.1, 0.1, 0.1), lying=True), r"only a cylinder"),
        (lambda: footprint_radius(Shape.SPHERE, (0.1,), lying=True), r"only a cylinder"),
        (lambda: footprint_radius(Shape.CYLINDER, (0.1, float("nan"))), r"not finite"),
    ],
)
def test_geometry_rejects_bad_input(call: object, match: str) -> None:
    """The geometry helpers raise ConfigError for bad shapes, sizes and `lying`."""
    with pytest.raises(ConfigError, match=match):
        call()  # type: ignore[operator]
