r"""Grip-force allocation for a parallel-jaw (two-finger) grasp, as a small QP.

Each finger :math:`i \in \{1, 2\}` touches the object at a point :math:`p_i` (relative to the
object's centre of mass) and pushes with a force :math:`f_i = R_i \phi_i`, where
:math:`\phi_i = (f_{t1}, f_{t2}, f_n)` is given in the contact frame :math:`R_i = [t_1\; t_2\; n]`
whose normal :math:`n` points **into** the object. The hand carries the object through a planned
transport acceleration :math:`a` under gravity :math:`g`, so the contacts must supply

.. math::

    \sum_i f_i = s\, m (a - g) =: L, \qquad
    \sum_i p_i \times f_i + \tau_i n_i = 0

(Newton's law with the safety margin :math:`s \ge 1` on the load; no angular acceleration, and
gravity has no moment about the centre of mass). :math:`\tau_i` is the torsional friction moment
about the normal, present only when ``GripConfig.patch_radius`` > 0 (soft-finger contacts).

Friction cones :math:`\lVert f_t \rVert \le \mu f_n` are replaced by inscribed pyramids of ``k``
facets, :math:`d_j^\top f_t \le \mu \cos(\pi/k)\, f_n` with facet normals
:math:`d_j = (\cos\theta_j, \sin\theta_j)`, :math:`\theta_j = \pi/k + 2\pi j/k`. The pyramid's edge
:math:`\theta = 0` is turned along the tangential load, where the inscribed pyramid is exact. With
torsion each facet becomes :math:`d_j^\top f_t / (\mu\cos(\pi/k)) \pm \tau/\gamma \le f_n`,
:math:`\gamma = \tfrac23 \mu r` (uniform pressure on a disc of radius :math:`r`): a polytope inside
the elliptic limit surface.

The QP, over :math:`x = (\phi_1, \phi_2[, \tau_1, \tau_2])`:

.. math::

    \min_x \tfrac12 \sum_i f_{n,i}^2 + \tfrac\epsilon2 \lVert x_{\lnot n} \rVert^2
    \quad\text{s.t.}\quad A x = b,\; G x \le 0,\; 0 \le f_{n,i} \le F_\max,

with :math:`F_\max = \min(\text{crush force}, \text{gripper force limit})`. Minimising the squared
normal forces minimises the squeeze; :math:`\epsilon` keeps the Hessian positive definite.

For the common pinch, contacts on the grasp axis :math:`\hat a` at signed distances
:math:`s_1 > 0 > s_2` from the centre of mass, the minimum has a closed form
(:func:`required_squeeze_force`). The moment balance splits the tangential load
:math:`L_t = \lVert L - (L\cdot\hat a)\hat a \rVert` as :math:`f_{t,1} = -s_2 L_t/(s_1 - s_2)`,
:math:`f_{t,2} = s_1 L_t/(s_1 - s_2)`; the axial load :math:`L_a = L\cdot\hat a` is the difference
of the normals, :math:`f_{n,2} - f_{n,1} = L_a`; hence
:math:`f_{n,1} = \max(f_{t,1}/\mu,\; f_{t,2}/\mu - L_a)`, :math:`f_{n,2} = f_{n,1} + L_a`. In the
symmetric case with a purely tangential load this is
:math:`f_n = s\, m \lVert a - g \rVert / (2\mu)`.

:func:`solve_grip` uses that closed form (exactly the QP's optimum: the regularised components
are fixed by the balance or zero) for such pinches, and the QP for every other geometry.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import NamedTuple, NoReturn

import numpy as np
import numpy.typing as npt
from proxsuite import proxqp

from adaptarm._schema import as_float, as_int, as_str, set_field
from adaptarm.controller.qp import DenseQp, DenseQpSettings
from adaptarm.errors import ConfigError, InfeasibleTask, NoSolutionFound
from adaptarm.models.catalog import Material
from adaptarm.models.limits import PANDA_LIMITS

__all__ = [
    "GripConfig",
    "GripInfeasible",
    "GripProblem",
    "GripQp",
    "GripSolution",
    "GripTask",
    "build_grip_allocation",
    "required_squeeze_force",
    "solve_grip",
]

FloatArray = npt.NDArray[np.float64]

_STANDARD_GRAVITY = 9.81  # [m/s^2]
_BALANCE_TOL = 1e-6  # [N], [N m]: wrench residual accepted as balanced


class GripInfeasible(InfeasibleTask):
    """The object cannot be held: the required squeeze exceeds a limit, or no squeeze helps.

    Attributes:
        code: ``"too_fragile"`` (the crush limit binds), ``"grip_force_limit"`` (the gripper's
            force limit binds) or ``"unbalanced_moment"`` (point contacts cannot resist the
            moment of an off-axis centre of mass).
        required: Squeeze force needed per finger [N] (for ``unbalanced_moment``: the moment
            [N m] the contacts cannot balance).
        limit: The limit it exceeds [N] (0 for ``unbalanced_moment``).
    """

    def __init__(self, code: str, message: str, *, required: float, limit: float) -> None:
        self.required = required
        self.limit = limit
        super().__init__(code, message)


@dataclass(frozen=True, kw_only=True)
class GripConfig:
    """How conservatively to grip.

    Attributes:
        safety_margin: Factor ≥ 1 on the load the contacts must carry [-].
        cone_facets: Facets of each linearised friction pyramid (≥ 3; 4 or 8 are usual).
        gripper_force_max: The hand's largest squeeze force per finger [N].
        patch_radius: Radius of the soft-finger contact patch [m]; 0 gives point contacts, which
            cannot resist a moment about the line through both contacts.
        regularization: Weight ε of the tangential and torsional terms in the cost [-].
        eps_abs: proxsuite's absolute tolerance [N].
    """

    safety_margin: float = 1.5  # [-]
    cone_facets: int = 4
    gripper_force_max: float = PANDA_LIMITS.gripper_force_max  # [N]
    patch_radius: float = 0.0  # [m]
    regularization: float = 1e-6  # [-]
    eps_abs: float = 1e-9  # [N]

    def __post_init__(self) -> None:
        set_field(
            self, "safety_margin", as_float(self.safety_margin, field="safety_margin", lo=1.0)
        )
        set_field(self, "cone_facets", as_int(self.cone_facets, field="cone_facets", lo=3, hi=64))
        set_field(
            self,
            "gripper_force_max",
            as_float(self.gripper_force_max, field="gripper_force_max", positive=True),
        )
        set_field(
            self, "patch_radius", as_float(self.patch_radius, field="patch_radius", lo=0, hi=0.05)
        )
        for name in ("regularization", "eps_abs"):
            set_field(self, name, as_float(getattr(self, name), field=name, positive=True))
        # Everything of the QP that depends only on the configuration, made once here (the
        # config is frozen) and shared, read-only, by every problem built with it.
        object.__setattr__(self, "_layout", _Layout(self))


def _vector(value: npt.ArrayLike, name: str, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ConfigError(
            f"expected numbers, got {value!r}", field=name, value=value, allowed=f"shape {shape}"
        ) from err
    if arr.shape != shape:
        raise ConfigError(
            f"shape {arr.shape}, expected {shape}", field=name, value=value, allowed=f"{shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ConfigError("must be finite (NaN and Inf are not allowed)", field=name, value=value)
    arr.setflags(write=False)
    return arr


def _unit(arr: FloatArray, name: str) -> FloatArray:
    norms = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norms < 1e-9):
        raise ConfigError("must be non-zero", field=name, value=arr, allowed="‖v‖ > 0")
    out = arr / norms
    out.setflags(write=False)
    return out


# eq=False: several fields are arrays.
@dataclass(frozen=True, kw_only=True, eq=False)
class GripTask:
    """What to hold and how it will be moved; every vector in one frame (the world's).

    Attributes:
        mass: Object mass [kg], > 0.
        friction: Coulomb friction coefficient μ between the pads and the object [-], > 0.
        crush_force: Largest normal force one contact may exert on the object [N], > 0.
        width: Distance between the two contacts [m] (the object's width across the grasp).
        acceleration: Largest planned transport acceleration of the object (3) [m/s^2].
        gravity: Gravity (3) [m/s^2].
        grasp_axis: Direction from finger 2 to finger 1 (3), the gripper's y axis; normalised.
        com_offset: Centre of mass relative to the midpoint between the contacts (3) [m].
        contact_points: Optional (2, 3) contact points relative to the centre of mass [m];
            overrides ``width``/``grasp_axis``/``com_offset`` (with ``contact_normals``).
        contact_normals: Optional (2, 3) contact normals pointing into the object; normalised.
        name: Object name for messages.
    """

    mass: float  # [kg]
    friction: float  # [-]
    crush_force: float  # [N]
    width: float = 0.04  # [m]
    acceleration: FloatArray = field(default_factory=lambda: np.zeros(3))  # [m/s^2]
    gravity: FloatArray = field(
        default_factory=lambda: np.array([0.0, 0.0, -_STANDARD_GRAVITY])
    )  # [m/s^2]
    grasp_axis: FloatArray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    com_offset: FloatArray = field(default_factory=lambda: np.zeros(3))  # [m]
    contact_points: FloatArray | None = None  # [m]
    contact_normals: FloatArray | None = None
    name: str = "object"

    def __post_init__(self) -> None:
        set_field(self, "mass", as_float(self.mass, field="mass", positive=True))
        set_field(self, "friction", as_float(self.friction, field="friction", positive=True))
        set_field(
            self, "crush_force", as_float(self.crush_force, field="crush_force", positive=True)
        )
        set_field(self, "width", as_float(self.width, field="width", positive=True, hi=1.0))
        for name in ("acceleration", "gravity", "com_offset"):
            set_field(self, name, _vector(getattr(self, name), name, (3,)))
        set_field(
            self, "grasp_axis", _unit(_vector(self.grasp_axis, "grasp_axis", (3,)), "grasp_axis")
        )
        if (self.contact_points is None) != (self.contact_normals is None):
            raise ConfigError(
                "give both contact_points and contact_normals, or neither",
                field="contact_points" if self.contact_points is None else "contact_normals",
            )
        if self.contact_points is not None and self.contact_normals is not None:
            set_field(
                self, "contact_points", _vector(self.contact_points, "contact_points", (2, 3))
            )
            normals = _vector(self.contact_normals, "contact_normals", (2, 3))
            set_field(self, "contact_normals", _unit(normals, "contact_normals"))
        set_field(self, "name", as_str(self.name, field="name"))
        if self.contact_points is not None and self.contact_normals is not None:
            points, normals = self.contact_points, self.contact_normals
        else:
            half = 0.5 * self.width * self.grasp_axis
            points = np.stack([half, -half]) - self.com_offset
            normals = np.stack([-self.grasp_axis, self.grasp_axis])
        points.setflags(write=False)
        normals.setflags(write=False)
        # Derived once here (the task is frozen), read by every build.
        object.__setattr__(self, "_points", points)
        object.__setattr__(self, "_normals", normals)
        skews = np.stack([_skew(points[0]), _skew(points[1])])
        object.__setattr__(self, "_skews", skews)
        a_minus_g = self.acceleration - self.gravity
        a_minus_g.setflags(write=False)
        object.__setattr__(self, "_a_minus_g", a_minus_g)
        # The contact frames turn the pyramids' edge along the tangential load, whose direction
        # (unlike its size) does not depend on the safety margin: they, and with them the wrench
        # map of the contact forces, are fixed by the task.
        frames = _contact_frames(normals, self.mass * a_minus_g)
        frames.setflags(write=False)
        object.__setattr__(self, "_frames", frames)
        wrench = np.empty((6, 6))
        wrench[:3, 0:3] = frames[0]
        wrench[:3, 3:6] = frames[1]
        wrench[3:, :6] = np.concatenate(skews @ frames, axis=1)
        wrench.setflags(write=False)
        object.__setattr__(self, "_wrench", wrench)
        object.__setattr__(self, "_pinch", _pinch(points, normals, frames, self.mass * a_minus_g))

    @classmethod
    def from_material(cls, material: Material, mass: float, **kwargs: object) -> GripTask:
        """A task for an object of ``material`` (friction and crush force) weighing ``mass`` [kg].

        Args:
            material: Catalog material.
            mass: Object mass [kg].
            **kwargs: Further :class:`GripTask` fields; ``name`` defaults to the material's.
        """
        kwargs.setdefault("name", material.name)
        return cls(
            mass=mass,
            friction=material.friction,
            crush_force=material.crush_force,
            **kwargs,  # type: ignore[arg-type]
        )

    def contacts(self) -> tuple[FloatArray, FloatArray]:
        """Contact points relative to the centre of mass (2, 3) [m] and inward normals (2, 3)."""
        return self._points, self._normals  # type: ignore[attr-defined]

    def load(self, config: GripConfig) -> FloatArray:
        """The force the contacts must supply, s·m·(a − g) (3) [N]."""
        return config.safety_margin * self.mass * self._a_minus_g  # type: ignore[attr-defined]


class GripProblem(NamedTuple):
    r"""The allocation QP: min ½xᵀHx + cᵀx s.t. A x = b, G x ≤ h.

    Variables ``x = (f_t1, f_t2, f_n)`` of finger 1, then of finger 2, in their contact frames
    [N], then (soft fingers only) the torsion moments ``τ_1, τ_2`` [N m].

    Attributes:
        H: Hessian (n, n), diagonal, positive definite.
        c: Linear term (n,), zero.
        A: Wrench map (6, n): rows 0–2 force, rows 3–5 moment about the centre of mass.
        b: Wrench to supply (6,): ``(s·m·(a − g), 0)`` [N], [N m].
        G: Friction pyramid facets (``2k`` rows per contact with torsion, else ``k``), then two
            rows selecting the normal forces. The facets imply ``f_n ≥ 0``.
        h: Zeros for the facets, then ``force_limit`` twice [N].
        frames: Contact frames (2, 3, 3), columns ``[t1 t2 n]``, n into the object.
        points: Contact points relative to the centre of mass (2, 3) [m].
        normal_index: Indices of the two normal forces in x.
        force_limit: min(crush force, gripper force limit) [N].
        task: The task it was built from.
        config: The configuration it was built with.
    """

    H: FloatArray
    c: FloatArray
    A: FloatArray
    b: FloatArray
    G: FloatArray
    h: FloatArray
    frames: FloatArray
    points: FloatArray
    normal_index: tuple[int, int]
    force_limit: float
    task: GripTask
    config: GripConfig


class GripSolution(NamedTuple):
    """Contact forces that hold the object.

    Attributes:
        forces: Force of each finger on the object, world frame (2, 3) [N].
        normal_forces: Normal (squeeze) force of each finger (2,) [N].
        tangential_forces: Magnitude of each finger's friction force (2,) [N].
        torsion: Torsional friction moment about each normal (2,) [N m] (0 for point contacts).
        squeeze_force: Force per finger the hand must command, the larger normal force [N].
        force_limit: min(crush force, gripper force limit) [N].
        force_margin: ``force_limit / squeeze_force`` (≥ 1): headroom before a limit [-].
        friction_usage: ``‖f_t‖ / (μ f_n)`` per finger (≤ 1 inside the cone) [-].
        wrench_residual: ``‖A x − b‖_∞`` [N, N m].
        status: ``"CLOSED_FORM"`` (the on-axis pinch, solved exactly) or proxsuite's status.
    """

    forces: FloatArray
    normal_forces: FloatArray
    tangential_forces: FloatArray
    torsion: FloatArray
    squeeze_force: float
    force_limit: float
    force_margin: float
    friction_usage: FloatArray
    wrench_residual: float
    status: str


def _skew(p: FloatArray) -> FloatArray:
    """The matrix [p]× with [p]× v = p × v."""
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _contact_frame(n: list[float], load: list[float]) -> list[list[float]]:
    """Frame [t1 t2 n] (rows of the transpose) with t1 along the load's tangential part at n.

    Plain Python floats: for 3-vectors this is several times faster than numpy calls.
    """
    ln = load[0] * n[0] + load[1] * n[1] + load[2] * n[2]
    t = [load[0] - ln * n[0], load[1] - ln * n[1], load[2] - ln * n[2]]
    norm = math.sqrt(t[0] ** 2 + t[1] ** 2 + t[2] ** 2)
    if norm < 1e-9 * max(1.0, math.sqrt(load[0] ** 2 + load[1] ** 2 + load[2] ** 2)):
        # No tangential load here: any tangent; take the axis least aligned with the normal.
        j = min(range(3), key=lambda i: abs(n[i]))
        t = [-n[j] * n[0], -n[j] * n[1], -n[j] * n[2]]
        t[j] += 1.0
        norm = math.sqrt(t[0] ** 2 + t[1] ** 2 + t[2] ** 2)
    t = [t[0] / norm, t[1] / norm, t[2] / norm]
    t2 = [n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2], n[0] * t[1] - n[1] * t[0]]
    return [t, t2, n]


def _contact_frames(normals: FloatArray, load: FloatArray) -> FloatArray:
    """Frames (2, 3, 3), columns [t1 t2 n]: t1 along the load's tangential part at each contact."""
    lo = load.tolist()
    rows = [_contact_frame(n, lo) for n in normals.tolist()]
    return np.array(rows).transpose(0, 2, 1)


class _Pinch(NamedTuple):
    """What the closed form of an on-axis pinch needs, per unit safety margin.

    Attributes:
        axial: Axial load m (a − g)·â [N] (â = −n₁, from finger 2 to finger 1).
        tangential: Each finger's friction force (f_t1, f_t2) in its contact frame [N], fixed by
            the force and moment balance alone.
    """

    axial: float
    tangential: tuple[tuple[float, float], tuple[float, float]]


def _pinch(
    points: FloatArray, normals: FloatArray, frames: FloatArray, load: FloatArray
) -> _Pinch | None:
    r"""The closed form's data for contacts on one axis through the centre of mass, else None.

    With both contacts on the axis :math:`\hat a` (:math:`p_i = s_i \hat a`, :math:`s_1 > 0 > s_2`)
    and normals :math:`\mp\hat a`, the four friction components are fixed by the two tangential
    force rows and the two moment rows: :math:`f_{t,1} = -s_2 L_t / (s_1 - s_2)`,
    :math:`f_{t,2} = s_1 L_t / (s_1 - s_2)` (vectors, :math:`L_t` the load's part across the
    axis); nothing resists a moment about the axis, and none is applied.
    """
    axis = -normals[0]
    if np.max(np.linalg.norm(np.cross(points, axis), axis=1)) > 1e-9:
        return None
    if np.linalg.norm(normals[1] - axis) > 1e-9:
        return None
    s1, s2 = float(points[0] @ axis), float(points[1] @ axis)
    if not s1 > 0.0 > s2:
        return None
    axial = float(load @ axis)
    across = load - axial * axis
    shares = (-s2 / (s1 - s2), s1 / (s1 - s2))
    tangential = tuple(
        (float(c * across @ frames[i][:, 0]), float(c * across @ frames[i][:, 1]))
        for i, c in enumerate(shares)
    )
    return _Pinch(axial, tangential)  # type: ignore[arg-type]


@functools.cache
def _facets(k: int) -> FloatArray:
    """Facet normals (cos θ_j, sin θ_j, 0), θ_j = π/k + 2πj/k: edge θ = 0 along t1."""
    theta = np.pi / k + 2.0 * np.pi * np.arange(k) / k
    out = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(k)])
    out.setflags(write=False)
    return out


class _Layout:
    """The parts of the QP fixed by a :class:`GripConfig` (shapes, H, the facets' pattern)."""

    def __init__(self, config: GripConfig) -> None:
        self.soft = soft = config.patch_radius > 0.0
        self.n = n = 8 if soft else 6
        k = self.k = config.cone_facets
        self.cos_half = math.cos(math.pi / k)  # inscribed pyramid: μ_c = μ cos(π/k)
        self.signs = signs = (1.0, -1.0) if soft else (1.0,)
        rows = k * len(signs)  # facet rows per contact
        self.normal_index = (2, 5)
        G = np.zeros((2 * rows + 2, n))
        mu_entries: list[int] = []  # flat indices of the −μ_c entries (the f_n columns)
        torsion_entries: list[int] = []  # flat indices of the ±μ_c/γ entries (the τ columns)
        torsion_signs: list[float] = []
        facet = _facets(k)
        # (cos θ_j, sin θ_j) as floats, for the closed form's support function of the pyramid.
        self.facet_dirs = [(float(c), float(d)) for c, d, _ in facet.tolist()]
        for i in range(2):
            for j, sign in enumerate(signs):
                block = range(i * rows + j * k, i * rows + (j + 1) * k)
                G[block.start : block.stop, 3 * i : 3 * i + 2] = facet[:, :2]
                mu_entries += [r * n + 3 * i + 2 for r in block]
                if soft:
                    torsion_entries += [r * n + 6 + i for r in block]
                    torsion_signs += [sign] * k
        G[-2, self.normal_index[0]] = G[-1, self.normal_index[1]] = 1.0
        self.G = G
        self.mu_entries = np.array(mu_entries)
        self.torsion_entries = np.array(torsion_entries, dtype=np.int64)
        self.torsion_signs = np.array(torsion_signs)
        H = np.full(n, config.regularization)
        H[list(self.normal_index)] = 1.0
        self.H = np.diag(H)
        self.c = np.zeros(n)
        self.b = np.zeros(6)
        self.h = np.zeros(2 * rows + 2)
        for arr in (self.G, self.mu_entries, self.torsion_entries, self.torsion_signs):
            arr.setflags(write=False)
        for arr in (self.H, self.c, self.b, self.h):
            arr.setflags(write=False)


_DEFAULT_CONFIG = GripConfig()


def build_grip_allocation(task: GripTask, config: GripConfig | None = None) -> GripProblem:
    """Build the grip-force QP for ``task`` (see the module docstring for the model).

    The configuration's fixed parts (H, the facets' pattern) and the task's (contact frames and
    wrench map) are made once, when those objects are created; a build fills in the friction
    coefficient, the load and the force limit.

    Args:
        task: Object, contacts and motion.
        config: Margins and limits; defaults to :class:`GripConfig`'s.

    Returns:
        The QP, ready for :func:`solve_grip`. ``H`` and ``c`` are shared, read-only arrays.
    """
    config = config or _DEFAULT_CONFIG
    layout: _Layout = config._layout  # type: ignore[attr-defined]
    load = task.load(config)
    if layout.soft:
        _, normals = task.contacts()
        A = np.zeros((6, 8))
        A[:, :6] = task._wrench  # type: ignore[attr-defined]
        A[3:, 6:8] = normals.T
    else:
        A = task._wrench.copy()  # type: ignore[attr-defined]
    b = layout.b.copy()
    b[:3] = load

    mu_c = task.friction * layout.cos_half  # inscribed pyramid
    G = layout.G.copy()
    G_flat = G.ravel()  # a view: G is a fresh contiguous copy
    G_flat[layout.mu_entries] = -mu_c
    if layout.soft:
        gamma = 2.0 / 3.0 * task.friction * config.patch_radius  # [m]
        G_flat[layout.torsion_entries] = layout.torsion_signs * mu_c / gamma
    force_limit = min(task.crush_force, config.gripper_force_max)
    h = layout.h.copy()
    h[-2:] = force_limit
    return GripProblem(
        H=layout.H,
        c=layout.c,
        A=A,
        b=b,
        G=G,
        h=h,
        frames=task._frames,  # type: ignore[attr-defined]
        points=task.contacts()[0],
        normal_index=layout.normal_index,
        force_limit=force_limit,
        task=task,
        config=config,
    )


def required_squeeze_force(task: GripTask, config: GripConfig | None = None) -> float | None:
    r"""Closed-form squeeze force per finger [N] for contacts on the grasp axis.

    Valid when both contacts lie on one line through the centre of mass with opposite inward
    normals along it (the default pinch with ``com_offset`` along ``grasp_axis``); see the
    module docstring for the formula. Independent of the pyramid: its edge is turned along the
    tangential load, where it touches the true cone.

    Returns:
        ``max(f_n,1, f_n,2)`` [N], or ``None`` when the geometry is not of that kind.
    """
    config = config or GripConfig()
    points, normals = task.contacts()
    axis = -normals[0]
    on_axis = np.linalg.norm(np.cross(points, axis), axis=1)
    if np.max(on_axis) > 1e-9 or np.linalg.norm(normals[1] - axis) > 1e-9:
        return None
    s1, s2 = float(points[0] @ axis), float(points[1] @ axis)
    if not s1 > 0.0 > s2:
        return None
    load = task.load(config)
    L_a = float(load @ axis)
    L_t = float(np.linalg.norm(load - L_a * axis))
    mu = task.friction
    f_t1, f_t2 = -s2 * L_t / (s1 - s2), s1 * L_t / (s1 - s2)
    f_n1 = max(f_t1 / mu, f_t2 / mu - L_a, 0.0)
    return max(f_n1, f_n1 + L_a)


class GripQp:
    """The grip QP's proxsuite dense solver (equalities and inequalities), kept between calls.

    One solver per shape (:class:`~adaptarm.controller.qp.DenseQp`): the relaxed and the limited
    QP differ by two rows. Settings that differ from proxsuite's defaults, each for a reason seen
    on this problem:

    * ``eps_primal_inf`` = 0 (infeasibility detection off): with the default 1e-4 proxsuite 0.8
      declared about 4 % of feasible random grasps primal infeasible after a few iterations, and
      still 0.25–1 % with 1e-12. Infeasibility is diagnosed here instead (:func:`solve_grip`);
    * ``default_mu_in`` = 1e-4, ``default_mu_eq`` = 1e-6 (proximal parameters): 6 iterations
      instead of 10, and no failure on 800 random grasps (4 and 8 facets);
    * no initial guess: warm-starting from the previous, different grasp made things worse;
    * no box constraints (the bounds are rows of ``G``): boxes with infinite entries cost
      2× the time.

    Args:
        eps_abs: Absolute tolerance [N].
        max_iter: Iteration cap (reached only when the QP has no solution).
    """

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = 200) -> None:
        self.eps_abs = eps_abs
        self.max_iter = max_iter
        self._qp = DenseQp(
            DenseQpSettings(
                eps_abs=eps_abs,
                max_iter=max_iter,
                initial_guess=proxqp.InitialGuess.NO_INITIAL_GUESS,
                default_mu_in=1e-4,
                default_mu_eq=1e-6,
                eps_primal_inf=0.0,
            )
        )

    def solve(
        self,
        H: FloatArray,
        c: FloatArray,
        A: FloatArray,
        b: FloatArray,
        G: FloatArray,
        h: FloatArray,
    ) -> tuple[FloatArray, str]:
        """Solve ``min ½xᵀHx + cᵀx s.t. Ax = b, Gx ≤ h``.

        Returns:
            The solution and proxsuite's status name (``"PROXQP_SOLVED"`` on success).
        """
        return self._qp.solve(H, c, A, b, G, h)


def _describe(task: GripTask, config: GripConfig) -> str:
    accel = float(np.linalg.norm(task.acceleration))
    return (
        f"to hold {task.mass:g} kg at μ {task.friction:g} with margin {config.safety_margin:g} "
        f"and {accel:g} m/s² transport acceleration"
    )


def _solution(problem: GripProblem, x: FloatArray, status: str, balance: float) -> GripSolution:
    i1, i2 = problem.normal_index
    # f_i = R_i φ_i for both contacts in one product: (2, 3, 3) @ (2, 3, 1).
    forces = (problem.frames @ x[:6].reshape(2, 3, 1)).reshape(2, 3)
    xs = x.tolist()
    normal = [xs[i1], xs[i2]]
    tangential = [math.hypot(xs[0], xs[1]), math.hypot(xs[3], xs[4])]
    mu = problem.task.friction
    usage = [t / (mu * f) if f > 0 else 0.0 for t, f in zip(tangential, normal, strict=True)]
    squeeze = max(normal)
    torsion = xs[6:8] if len(xs) == 8 else [0.0, 0.0]
    # One array for the four per-finger pairs (its rows are independent views): one NumPy call.
    pairs = np.array([normal, tangential, torsion, usage])
    return GripSolution(
        forces=forces,
        normal_forces=pairs[0],
        tangential_forces=pairs[1],
        torsion=pairs[2],
        squeeze_force=squeeze,
        force_limit=problem.force_limit,
        force_margin=problem.force_limit / squeeze if squeeze > 0 else math.inf,
        friction_usage=pairs[3],
        wrench_residual=balance,
        status=status,
    )


def solve_grip(
    problem: GripProblem, *, qp: GripQp | None = None, closed_form: bool = True
) -> GripSolution:
    """Solve the grip-force QP, or explain why the object cannot be held.

    For the parallel-jaw pinch (both contacts on one axis through the centre of mass, inward
    normals along it: the default geometry) the QP's optimum is computed in closed form
    (:func:`_closed_form`), exactly and without an iterative solver; its wrench balance and
    facets are still checked, and the QP decides should they ever fail.

    Otherwise the QP is first solved without the two force-limit rows: if that optimum stays
    under ``force_limit`` it is also the optimum of the limited problem, so the common case costs
    one solve. Otherwise, for contacts on one axis through the centre of mass, that optimum's
    squeeze is also the least possible largest normal force (the other finger's force is fixed by
    the axial balance), so no squeeze under the limit exists; for other geometries the limited QP
    is tried before giving up.

    Args:
        problem: From :func:`build_grip_allocation`. The closed form reads its task,
            configuration and force limit; the QP its matrices.
        qp: Solver to re-use between calls; a fresh one if ``None``.
        closed_form: Use the closed form where the geometry allows it; ``False`` always solves
            the QP (the reference the tests compare the closed form with).

    Returns:
        The contact forces; ``status`` is ``"CLOSED_FORM"`` or proxsuite's status.

    Raises:
        GripInfeasible: ``too_fragile`` or ``grip_force_limit`` when the required squeeze per
            finger exceeds the crush or the gripper's limit; ``unbalanced_moment`` when point
            contacts cannot balance the load's moment whatever the squeeze.
        NoSolutionFound: If proxsuite fails for another reason.
    """
    pinch: _Pinch | None = problem.task._pinch if closed_form else None  # type: ignore[attr-defined]
    if pinch is not None:
        x = _closed_form(problem, pinch)
        balance, facets = _residual(problem, x)
        if max(balance, facets) <= _BALANCE_TOL:
            i1, i2 = problem.normal_index
            required = max(float(x[i1]), float(x[i2]))
            if required <= problem.force_limit * (1.0 + 1e-9):
                return _solution(problem, x, "CLOSED_FORM", balance)
            _raise_limit(problem, required)
    qp = qp or GripQp(problem.config.eps_abs)
    i1, i2 = problem.normal_index
    args = (problem.H, problem.c, problem.A, problem.b)
    x, status = qp.solve(*args, problem.G[:-2], problem.h[:-2])
    balance, facets = _residual(problem, x)
    if status != "PROXQP_SOLVED" or max(balance, facets) > _BALANCE_TOL:
        _raise_unbalanced(problem, status)
    required = max(float(x[i1]), float(x[i2]))
    if required <= problem.force_limit * (1.0 + 1e-9):
        return _solution(problem, x, status, balance)
    if required_squeeze_force(problem.task, problem.config) is None:
        x_b, status_b = qp.solve(*args, problem.G, problem.h)
        balance_b, facets_b = _residual(problem, x_b)
        if status_b == "PROXQP_SOLVED" and max(balance_b, facets_b) <= _BALANCE_TOL:
            return _solution(problem, x_b, status_b, balance_b)
    _raise_limit(problem, required)


def _closed_form(problem: GripProblem, pinch: _Pinch) -> FloatArray:
    r"""The grip QP's exact optimum for an on-axis pinch (see :func:`_pinch`).

    Written out by hand because no QP library exploits this structure: with the friction
    components fixed by the balance, :math:`f_{n,2} = f_{n,1} + L_a` leaves one free variable,
    and the QP becomes :math:`\min 	frac12 (f_{n,1}^2 + (f_{n,1} + L_a)^2)` over
    :math:`f_{n,1} \ge \ell_1,\ f_{n,1} + L_a \ge \ell_2` with
    :math:`\ell_i = \max(0, \max_j d_j^	op f_{t,i}) / (\mu\cos(\pi/k))` (the facets; the
    torsion, whose only cost is :math:`\epsilon	au^2` and which only tightens the facets, is 0).
    Its minimum is :math:`f_{n,1} = \max(\ell_1,\ \ell_2 - L_a,\ -L_a/2)`. The regularisation
    :math:`\epsilon` changes nothing: the components it weighs are fixed or zero.

    Returns:
        The QP's variables ``x`` (the layout of :class:`GripProblem`) [N], [N m].
    """
    config = problem.config
    layout: _Layout = config._layout  # type: ignore[attr-defined]
    margin = config.safety_margin
    mu_c = problem.task.friction * layout.cos_half
    axial = margin * pinch.axial  # [N]
    x = [0.0] * layout.n
    lows = []
    for i, (u, w) in enumerate(pinch.tangential):
        u, w = margin * u, margin * w  # [N]
        support = max(c * u + d * w for c, d in layout.facet_dirs)
        lows.append(max(support, 0.0) / mu_c)
        x[3 * i], x[3 * i + 1] = u, w
    f_n1 = max(lows[0], lows[1] - axial, -0.5 * axial)
    x[2], x[5] = f_n1, f_n1 + axial
    return np.array(x)


def _raise_limit(problem: GripProblem, required: float) -> NoReturn:
    """Raise that ``required`` [N] per finger exceeds the crush or the gripper's force limit."""
    task, config = problem.task, problem.config
    if task.crush_force <= config.gripper_force_max:
        code, what = "too_fragile", f"its crush limit is {task.crush_force:g} N"
    else:
        code, what = (
            "grip_force_limit",
            f"the gripper's force limit is {config.gripper_force_max:g} N",
        )
    raise GripInfeasible(
        code,
        f"{task.name} needs {required:.1f} N per finger {_describe(task, config)}, but {what}",
        required=required,
        limit=problem.force_limit,
    )


def _residual(problem: GripProblem, x: FloatArray) -> tuple[float, float]:
    """Largest wrench-balance error [N, N m] and largest friction-facet violation [N]."""
    gap = problem.A @ x
    gap -= problem.b
    # ndarray methods skip np.max's dispatch (≈ 1 µs a call here).
    return float(np.abs(gap).max()), float((problem.G[:-2] @ x).max())


def _raise_unbalanced(problem: GripProblem, status: str) -> NoReturn:
    """Raise why the balance failed: an unresolvable moment, or a solver failure."""
    # Least squares without the cones: what no contact force at all can supply.
    x, *_ = np.linalg.lstsq(problem.A, problem.b, rcond=None)
    gap = problem.A @ x - problem.b
    if float(np.max(np.abs(gap))) > _BALANCE_TOL:
        moment = float(np.linalg.norm(gap[3:]))
        task = problem.task
        raise GripInfeasible(
            "unbalanced_moment",
            f"{task.name}: point contacts cannot balance a {moment:.3g} N m moment "
            f"{_describe(task, problem.config)} (centre of mass off the line through the "
            "contacts); grasp through the centre of mass or model soft fingers "
            "(GripConfig.patch_radius > 0)",
            required=moment,
            limit=0.0,
        )
    raise NoSolutionFound(
        f"grip-force QP not solved: proxsuite status {status}", problem=problem, status=status
    )
