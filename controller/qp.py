r"""What the controller's small QPs share: typed cost and constraint terms, and a kept solver.

The differential IK (:mod:`adaptarm.controller.ik`) and the grip-force allocation
(:mod:`adaptarm.controller.grip`) are both tiny dense QPs (6–9 variables) solved every control
tick, where proxsuite's set-up costs more than its iterations. :class:`DenseQp` therefore keeps
one ``proxsuite.proxqp.dense.QP`` per problem shape, initialised once, and afterwards only
``update()``\ s its matrices and ``solve()``\ s. Both solve

.. math::

    \min_x \tfrac12 x^\top H x + c^\top x \quad \text{s.t.} \quad
    A x = b,\quad C x \le u,\quad \text{lower} \le x \le \text{upper}

with any of the three constraint groups left out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
from proxsuite import proxqp

__all__ = ["Constraint", "DenseQp", "DenseQpSettings", "Objective"]

FloatArray = npt.NDArray[np.float64]

_NO_LOWER = -1e20  # proxsuite's "no lower bound" on C x


class Objective(NamedTuple):
    r"""A quadratic cost :math:`\tfrac12 x^\top H x + c^\top x`."""

    H: FloatArray
    c: FloatArray


class Constraint(NamedTuple):
    r"""Linear inequalities :math:`G x \le h`; an empty ``Constraint()`` is inactive."""

    G: FloatArray | None = None
    h: FloatArray | None = None


@dataclass(frozen=True, kw_only=True)
class DenseQpSettings:
    """proxsuite settings that differ from its defaults (``None`` keeps proxsuite's own).

    Attributes:
        eps_abs: Absolute tolerance on the residuals [units of the problem].
        max_iter: Iteration cap.
        initial_guess: proxsuite's initial-guess strategy.
        default_mu_in: Proximal parameter of the inequalities [-].
        default_mu_eq: Proximal parameter of the equalities [-].
        eps_primal_inf: Primal-infeasibility detection threshold; 0 switches detection off.
        box: Whether the problem has box constraints ``lower ≤ x ≤ upper``.
    """

    eps_abs: float
    max_iter: int | None = None
    initial_guess: proxqp.InitialGuess = proxqp.InitialGuess.NO_INITIAL_GUESS
    default_mu_in: float | None = None
    default_mu_eq: float | None = None
    eps_primal_inf: float | None = None
    box: bool = False


class DenseQp:
    """A proxsuite dense QP per problem shape, initialised once and then only updated.

    Re-using the solver object (``update`` + ``solve``) avoids proxsuite's set-up: about
    34 µs per 7-variable IK QP against about 60 µs through qpsolvers (FIELD-NOTES). The relative
    tolerance is 0: these problems are solved to ``eps_abs``.

    Args:
        settings: Tolerances and proxsuite options.
    """

    def __init__(self, settings: DenseQpSettings) -> None:
        self.settings = settings
        self.eps_abs = settings.eps_abs
        # (n, n_eq, n_in) → the solver and its lower bounds on C x (all -1e20).
        self._qps: dict[tuple[int, int, int], tuple[proxqp.dense.QP, FloatArray | None]] = {}

    def _create(
        self,
        shape: tuple[int, int, int],
        H: FloatArray,
        c: FloatArray,
        A: FloatArray | None,
        b: FloatArray | None,
        C: FloatArray | None,
        u: FloatArray | None,
        lower: FloatArray | None,
        upper: FloatArray | None,
    ) -> proxqp.dense.QP:
        s = self.settings
        qp = proxqp.dense.QP(*shape, s.box)
        qp.settings.eps_abs = s.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.initial_guess = s.initial_guess
        if s.max_iter is not None:
            qp.settings.max_iter = s.max_iter
        if s.eps_primal_inf is not None:
            qp.settings.eps_primal_inf = s.eps_primal_inf
        if s.default_mu_in is not None:
            qp.settings.default_mu_in = s.default_mu_in
        if s.default_mu_eq is not None:
            qp.settings.default_mu_eq = s.default_mu_eq
        l_in = None if u is None else np.full(len(u), _NO_LOWER)
        if s.box:
            qp.init(H, c, A, b, C, l_in, u, lower, upper)
        else:
            qp.init(H, c, A, b, C, l_in, u)
        self._qps[shape] = (qp, l_in)
        return qp

    def solve(
        self,
        H: FloatArray,
        c: FloatArray,
        A: FloatArray | None = None,
        b: FloatArray | None = None,
        C: FloatArray | None = None,
        u: FloatArray | None = None,
        lower: FloatArray | None = None,
        upper: FloatArray | None = None,
    ) -> tuple[FloatArray, str]:
        """Solve ``min ½xᵀHx + cᵀx s.t. Ax = b, Cx ≤ u, lower ≤ x ≤ upper``.

        Every array is read in this call (nothing is kept by reference between calls).

        Returns:
            The solution (a copy) and proxsuite's status name (``"PROXQP_SOLVED"`` on success).
        """
        shape = (len(c), 0 if b is None else len(b), 0 if u is None else len(u))
        entry = self._qps.get(shape)
        if entry is None:
            qp = self._create(shape, H, c, A, b, C, u, lower, upper)
        else:
            qp, l_in = entry
            if self.settings.box:
                qp.update(H=H, g=c, A=A, b=b, C=C, l=l_in, u=u, l_box=lower, u_box=upper)
            else:
                qp.update(H=H, g=c, A=A, b=b, C=C, l=l_in, u=u)
        qp.solve()
        results = qp.results
        return results.x.copy(), results.info.status.name
