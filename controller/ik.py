r"""Differential inverse kinematics of the TCP as a small QP, solved with DAQP.

One step finds the joint displacement :math:`\Delta q \in \mathbb{R}^7` of the arm (the fingers
stay at a given width) that minimises

.. math::

    \tfrac12 \lVert J_e \Delta q - e \rVert_W^2
    + \tfrac12 w_p \lVert N (\Delta q - (q_\mathrm{nom} - q)) \rVert^2
    + \tfrac12 \lambda \lVert \Delta q \rVert^2
    \quad \text{s.t.} \quad G \Delta q \le h

with

* the pose error :math:`e = \log_6(T_\mathrm{tcp}^{-1} T_\mathrm{target}) = (v, \omega)`, a twist
  in the TCP's **LOCAL** frame (linear part first) that takes the TCP to the target in unit time;
* its Jacobian :math:`J_e = J_{\log}(T_\mathrm{target}^{-1} T_\mathrm{tcp})\, J_\mathrm{tcp}`
  (``pin.Jlog6`` times the LOCAL frame Jacobian), so that
  :math:`e(q + \Delta q) \approx e(q) - J_e \Delta q`; far from the target this Newton step is
  better than the usual :math:`J_\mathrm{tcp} \Delta q = e`, and the two agree at the target;
* :math:`W = \operatorname{diag}(w_\mathrm{pos} I_3, w_\mathrm{ori} I_3)` the task weights;
* a posture task toward :math:`q_\mathrm{nom}` projected on the task's null space,
  :math:`N = I - J_e^\top (J_e J_e^\top + \epsilon I)^{-1} J_e`. Without the projection any posture
  weight biases the fixed point: the TCP would stop short of the target by an error proportional to
  :math:`w_p`; with it the posture only moves the redundant (elbow) degree of freedom;
* Levenberg–Marquardt damping :math:`\lambda = \lambda_0 + \lambda_\mathrm{LM} e^\top W e`, large
  far from the target or near singularities, vanishing at convergence;
* the limits, both boxes on :math:`\Delta q` (``G = [I; -I]`` each): joint positions
  :math:`q_\min + m \le q + \Delta q \le q_\max - m` (margin :math:`m`) and joint speeds
  :math:`|\Delta q| \le \dot q_\max\, \Delta t`. Their intersection is handed to the solver as
  simple bounds ``lower ≤ Δq ≤ upper``.

Expanding the cost gives the QP :math:`\min \tfrac12 \Delta q^\top H \Delta q + c^\top \Delta q`
with :math:`H = J_e^\top W J_e + w_p N^\top N + \lambda I` (symmetric positive definite since
:math:`\lambda \ge \lambda_0 > 0`) and :math:`c = -J_e^\top W e - w_p N^\top N (q_\mathrm{nom}-q)`.

:class:`IkSolver` iterates steps to a converged configuration and, from several seeds, decides
whether a pose is reachable at all (grasp, pre-grasp and place poses are checked with it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import daqp
import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.linalg.lapack import dposv as _dposv

from adaptarm._schema import as_float, as_int, set_field
from adaptarm.controller.qp import Constraint, Objective
from adaptarm.errors import ConfigError, NoSolutionFound
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits
from adaptarm.models.robot import Q_READY, arm_velocity_indices, build_pinocchio_model

__all__ = [
    "Constraint",
    "IkConfig",
    "IkProblem",
    "IkQp",
    "IkResult",
    "IkSolver",
    "Objective",
    "build_ik",
    "pose_error",
    "solve_ik",
]

FloatArray = npt.NDArray[np.float64]

_NULLSPACE_EPS = 1e-6  # [-] damping of the null-space projector's 6×6 inverse (singularities)
# A seed whose tolerance-scaled residual fell by less than 1 % over 20 steps is abandoned.
_STALL_WINDOW = 20
_STALL_RATIO = 0.99


@dataclass(frozen=True, kw_only=True)
class IkConfig:
    """Weights, limits and stopping rules of the differential IK.

    Attributes:
        position_weight: Weight of the TCP position error [1/m^2].
        orientation_weight: Weight of the TCP orientation error [1/rad^2].
        posture_weight: Weight of the (null-space) posture task toward ``q_nominal`` [1/rad^2].
        damping: Constant Tikhonov damping λ0 on Δq [1/rad^2]; > 0 keeps H positive definite.
        lm_damping: Levenberg–Marquardt damping, multiplied by the weighted squared error [-].
        dt: Step duration [s]; bounds each step by ``v_max · dt``.
        limit_margin: Distance kept from the joint position limits [rad].
        position_tolerance: Convergence threshold on the TCP position error [m].
        orientation_tolerance: Convergence threshold on the TCP orientation error [rad].
        max_iterations: Steps per seed in :meth:`IkSolver.solve`.
        restarts: Extra seeds tried by :meth:`IkSolver.solve` after the first one fails.
        seed: Seed of the random restart configurations (deterministic).
        eps_abs: The IK QP's primal feasibility tolerance on the bounds [rad].
        q_nominal: Posture the null-space task drifts toward (7) [rad]; ``Q_READY`` by default.
        limits: Joint limits.
    """

    position_weight: float = 1.0  # [1/m^2]
    orientation_weight: float = 0.1  # [1/rad^2]
    posture_weight: float = 1e-6  # [1/rad^2]
    damping: float = 1e-4  # [1/rad^2]
    lm_damping: float = 1e-3  # [-]
    dt: float = 0.05  # [s]
    limit_margin: float = 0.025  # [rad] (beyond the MPC's 15 mrad inset: see MpcConfig.q_margin)
    position_tolerance: float = 1e-4  # [m]
    orientation_tolerance: float = 1e-3  # [rad]
    max_iterations: int = 200
    restarts: int = 8
    seed: int = 0
    eps_abs: float = 1e-7  # [rad]
    q_nominal: tuple[float, ...] = tuple(float(x) for x in Q_READY)  # [rad]
    limits: PandaLimits = PANDA_LIMITS

    def __post_init__(self) -> None:
        for name in ("position_weight", "orientation_weight", "damping", "dt"):
            set_field(self, name, as_float(getattr(self, name), field=name, positive=True))
        for name in ("posture_weight", "lm_damping"):
            set_field(self, name, as_float(getattr(self, name), field=name, lo=0.0))
        for name in ("position_tolerance", "orientation_tolerance", "eps_abs"):
            set_field(self, name, as_float(getattr(self, name), field=name, positive=True))
        half_range = float(np.min(self.limits.q_max - self.limits.q_min)) / 2
        set_field(
            self,
            "limit_margin",
            as_float(self.limit_margin, field="limit_margin", lo=0.0, hi=half_range),
        )
        set_field(self, "max_iterations", as_int(self.max_iterations, field="max_iterations", lo=1))
        set_field(self, "restarts", as_int(self.restarts, field="restarts", lo=0))
        set_field(self, "seed", as_int(self.seed, field="seed", lo=0))
        q_nom = np.asarray(self.q_nominal, dtype=np.float64)
        if q_nom.shape != (7,) or not np.all(np.isfinite(q_nom)):
            raise ConfigError(
                "must be 7 finite joint positions [rad]",
                field="q_nominal",
                value=self.q_nominal,
                allowed="shape (7,)",
            )
        if np.any(q_nom < self.limits.q_min) or np.any(q_nom > self.limits.q_max):
            raise ConfigError(
                "must lie inside the joint limits",
                field="q_nominal",
                value=self.q_nominal,
                allowed=f"[{self.limits.q_min}, {self.limits.q_max}] rad",
            )
        set_field(self, "q_nominal", tuple(float(x) for x in q_nom))


class IkProblem(NamedTuple):
    r"""One IK step's QP: minimise ½ Δqᵀ H Δq + cᵀ Δq s.t. G Δq ≤ h, i.e. lower ≤ Δq ≤ upper.

    Attributes:
        H: Hessian (7, 7), symmetric positive definite.
        c: Linear term (7,).
        G: Stacked limit rows (28, 7): position limits ``[I; -I]`` then velocity limits ``[I; -I]``.
        h: Right-hand side (28,) [rad].
        lower: Element-wise lower bound on Δq (7,) [rad], the intersection of both limits.
        upper: Element-wise upper bound on Δq (7,) [rad].
        q: Arm configuration the step starts from (7) [rad].
        error: Pose error twist ``log6(T_tcp⁻¹ T_target)`` (6,), LOCAL frame, linear part first.
        jacobian: Error Jacobian J_e (6, 7).
        position_error: TCP position error ‖p_target − p_tcp‖ [m].
        orientation_error: TCP orientation error, angle of R_tcpᵀ R_target [rad].
    """

    H: FloatArray
    c: FloatArray
    G: FloatArray
    h: FloatArray
    lower: FloatArray
    upper: FloatArray
    q: FloatArray
    error: FloatArray
    jacobian: FloatArray
    position_error: float
    orientation_error: float


class IkResult(NamedTuple):
    """Outcome of :meth:`IkSolver.solve`.

    Attributes:
        q: Arm configuration (7) [rad].
        position_error: TCP position error [m].
        orientation_error: TCP orientation error [rad].
        iterations: Steps taken, summed over all seeds tried.
        converged: Whether both errors are within the configured tolerances.
    """

    q: FloatArray
    position_error: float
    orientation_error: float
    iterations: int
    converged: bool


# Each NumPy call costs 0.3–1 µs of overhead on these machines and a step runs every control tick,
# so the checks and the step below use as few calls as possible: small scalar work is done on
# Python floats (a 3×3 determinant or a 6-vector norm), constants are made once per
# configuration (:class:`_Workspace`), and the 6×6 solve calls LAPACK directly.


def _as_se3(T_target: pin.SE3 | npt.ArrayLike) -> pin.SE3:
    """Accept a ``pin.SE3`` or a 4×4 homogeneous matrix; reject non-finite or non-rigid input."""
    if isinstance(T_target, pin.SE3):
        M = T_target.homogeneous
    else:
        M = np.asarray(T_target, dtype=np.float64)
        if M.shape != (4, 4):
            raise ConfigError(
                "must be a pin.SE3 or a 4×4 matrix",
                field="T_target",
                value=M.shape,
                allowed="(4, 4)",
            )
    (a, b, c, x), (d, e, f, y), (g, h, i, z), (l0, l1, l2, l3) = M.tolist()
    norm_R = a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i
    rest = x * x + y * y + z * z + l0 * l0 + l1 * l1 + l2 * l2 + l3 * l3
    if not math.isfinite(norm_R + rest):  # NaN or Inf anywhere (or values beyond 1e154)
        raise ConfigError("must be finite", field="T_target", value=M, allowed="finite")
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    # ‖R‖²_F = Σσ² ≥ 3 (Πσ)^(2/3) = 3 when det R = 1 (AM–GM), with equality only if every singular
    # value is 1: both equalities hold iff R is a rotation. The full test runs only when they fail.
    if abs(norm_R - 3.0) > 1e-10 or abs(det - 1.0) > 1e-10:
        R = M[:3, :3]
        RtR = R.T @ R
        if not np.allclose(RtR, np.eye(3), atol=1e-6) or abs(det - 1.0) > 1e-5:
            raise ConfigError(
                "rotation part is not a rotation matrix",
                field="T_target",
                value=R,
                allowed="RᵀR = I, det R = +1",
            )
    if isinstance(T_target, pin.SE3):
        return T_target
    return pin.SE3(M[:3, :3].copy(), M[:3, 3].copy())


def _as_arm_q(q: npt.ArrayLike, field: str = "q") -> FloatArray:
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (7,) or not math.isfinite(float(arr @ arr)):
        raise ConfigError(
            "must be 7 finite arm joint positions [rad]", field=field, value=q, allowed="(7,)"
        )
    return arr


def pose_error(T_tcp: pin.SE3, T_target: pin.SE3) -> tuple[float, float]:
    """Return the position error [m] and the orientation error [rad] between two poses.

    Args:
        T_tcp: Current TCP pose in the world.
        T_target: Target TCP pose in the world.

    Returns:
        ``(‖p_target − p_tcp‖, angle of R_tcpᵀ R_target)``.
    """
    T_err = T_tcp.actInv(T_target)
    # arccos of the trace loses precision near 0; the log map does not.
    return _norm(T_err.translation), _norm(pin.log3(T_err.rotation))


def _norm(v: FloatArray) -> float:
    # np.linalg.norm costs ~2 µs of overhead on a 3-vector; this inner loop runs at 1 kHz.
    return math.sqrt(float(v @ v))


class _Workspace:
    """What every step of one configuration shares: constant arrays made once, read-only."""

    def __init__(self, config: IkConfig) -> None:
        lim, m = config.limits, config.limit_margin
        self.config = config
        self.w = np.repeat([config.position_weight, config.orientation_weight], 3)
        self.w_list = self.w.tolist()
        self.q_nominal = np.asarray(config.q_nominal, dtype=np.float64)
        self.q_hi = lim.q_max - m
        self.q_lo = lim.q_min + m
        self.eye = np.eye(7)
        self.eye_w = config.posture_weight * self.eye
        self.eps_eye6 = _NULLSPACE_EPS * np.eye(6)
        self.G_box = np.vstack([self.eye, -self.eye])
        self.dq_max = lim.v_max * config.dt
        self.G = np.vstack([self.G_box, self.G_box])
        self.no_posture = Objective(np.zeros((7, 7)), np.zeros(7))
        # h = h0 + S q: [q_hi − q, q − q_lo, dq_max, dq_max] (position rows, then velocity rows).
        self.h0 = np.concatenate([self.q_hi, -self.q_lo, self.dq_max, self.dq_max])
        self.S = np.vstack([-self.eye, self.eye, np.zeros((14, 7))])
        for arr in (
            self.w,
            self.q_nominal,
            self.q_hi,
            self.q_lo,
            self.eye,
            self.eye_w,
            self.eps_eye6,
            self.G,
            self.h0,
            self.S,
            *self.no_posture,
        ):
            arr.setflags(write=False)


def _pose_objective(
    J_tcp: FloatArray, T_tcp: pin.SE3, T_target: pin.SE3, ws: _Workspace
) -> tuple[Objective, FloatArray, FloatArray, pin.SE3]:
    r"""The pose task ½‖J_e Δq − e‖²_W, i.e. H = J_eᵀ W J_e and c = −J_eᵀ W e.

    Returns:
        The objective, the error e (6,), its Jacobian J_e (6, 7) and T_tcp⁻¹ T_target.
    """
    T_err = T_tcp.actInv(T_target)  # T_tcp⁻¹ T_target
    error = pin.log6(T_err).vector
    # d/dq log6(T_target⁻¹ T_tcp(q)) = Jlog6(T_target⁻¹ T_tcp) J_tcp (LOCAL) and
    # e = −log6(T_target⁻¹ T_tcp), so e(q + Δq) ≈ e − J_e Δq.
    J_e = pin.Jlog6(T_err.inverse()) @ J_tcp
    JtW = J_e.T * ws.w
    return Objective(JtW @ J_e, -JtW @ error), error, J_e, T_err


def _posture_objective(J_e: FloatArray, q: FloatArray, ws: _Workspace) -> Objective:
    r"""The null-space posture task ½ w_p (Δq − Δq_nom)ᵀ N (Δq − Δq_nom), Δq_nom = q_nom − q.

    That is H = w_p N and c = −w_p N Δq_nom, with the damped projector
    N = I − J_eᵀ (J_e J_eᵀ + εI)⁻¹ J_e: symmetric, eigenvalues in (0, 1], and ≈ NᵀN (an exact
    projector is idempotent), so the cost is ≈ ½ w_p ‖N(Δq − Δq_nom)‖².
    """
    w_p = ws.config.posture_weight
    if w_p == 0.0:
        return ws.no_posture
    # J_e J_eᵀ + εI is symmetric positive definite: a Cholesky solve straight from LAPACK
    # (≈ 1.5 µs; np.linalg.solve costs ≈ 8 µs here, nearly all of it overhead).
    _, X, info = _dposv(J_e @ J_e.T + ws.eps_eye6, J_e)
    if info != 0:  # not positive definite: only non-finite input gets here
        raise NoSolutionFound(
            f"IK null-space projector: LAPACK dposv info {info}", status=f"dposv {info}"
        )
    wN = ws.eye_w - (w_p * J_e.T) @ X
    return Objective(wN, wN @ (q - ws.q_nominal))


def _limits(q: FloatArray, ws: _Workspace) -> tuple[FloatArray, FloatArray]:
    """Both joint limits as G Δq ≤ h: ``(G, h)``, G (28, 7), h = h0 + S q in one product.

    Rows 0–13: the joint range with margin m, q_min + m ≤ q + Δq ≤ q_max − m, as [I; −I]. Rows
    14–27: the joint speed, |Δq| ≤ v_max·dt, as [I; −I].
    """
    return ws.G, ws.h0 + ws.S @ q


def build_ik(
    model: pin.Model,
    data: pin.Data,
    q: npt.ArrayLike,
    T_target: pin.SE3 | npt.ArrayLike,
    config: IkConfig,
    *,
    finger_width: float = 0.0,
) -> IkProblem:
    """Build the QP of one differential IK step from arm configuration ``q`` toward ``T_target``.

    Args:
        model: Pinocchio model of the Panda (nq = nv = 9, from ``build_pinocchio_model``).
        data: Its data (overwritten: forward kinematics and Jacobians at ``q``).
        q: Arm joint positions (7) [rad].
        T_target: Target pose of the TCP frame ``panda_hand_tcp`` in the world (``pin.SE3`` or
            4×4).
        config: Weights and limits.
        finger_width: Opening between the fingers [m] (held fixed; it does not move the TCP).

    Returns:
        The step's QP, with the pose error at ``q``.

    Raises:
        ConfigError: If ``q`` or ``T_target`` is malformed or not finite.
    """
    q = _as_arm_q(q)
    target = _as_se3(T_target)
    q_full = np.empty(model.nq)
    arm = arm_velocity_indices(model)  # = configuration indices: revolute joints, fixed base
    q_full[arm] = q
    q_full[-2:] = 0.5 * finger_width
    frame_id = model.getFrameId(C.TCP_FRAME)
    return _build(model, data, q, q_full, _as_slice(arm), frame_id, target, _Workspace(config))


def _as_slice(index: npt.NDArray[np.int64]) -> slice | npt.NDArray[np.int64]:
    """A contiguous index array as a slice (basic indexing is ≈ 1 µs cheaper than fancy)."""
    if index.size and np.array_equal(index, np.arange(index[0], index[0] + index.size)):
        return slice(int(index[0]), int(index[0]) + index.size)
    return index


def _build(
    model: pin.Model,
    data: pin.Data,
    q: FloatArray,
    q_full: FloatArray,
    arm: slice | npt.NDArray[np.int64],
    frame_id: int,
    target: pin.SE3,
    ws: _Workspace,
) -> IkProblem:
    """:func:`build_ik` without the input checks (the inner loop of :class:`IkSolver`)."""
    pin.computeJointJacobians(model, data, q_full)  # also runs forward kinematics
    pin.updateFramePlacement(model, data, frame_id)
    J_tcp = pin.getFrameJacobian(model, data, frame_id, pin.LOCAL)[:, arm]
    pose, error, J_e, T_err = _pose_objective(J_tcp, data.oMf[frame_id], target, ws)
    posture = _posture_objective(J_e, q, ws)
    H = pose.H + posture.H
    e0, e1, e2, e3, e4, e5 = error.tolist()
    w0, w1, w2, w3, w4, w5 = ws.w_list
    weighted = w0 * e0 * e0 + w1 * e1 * e1 + w2 * e2 * e2
    weighted += w3 * e3 * e3 + w4 * e4 * e4 + w5 * e5 * e5
    diagonal = H.ravel()[::8]  # a view: H is a fresh contiguous 7×7
    np.add(diagonal, ws.config.damping + ws.config.lm_damping * weighted, out=diagonal)
    G, h = _limits(q, ws)
    # Both limits are boxes; their intersection is what the solver sees. With
    # h = [q_hi − q, q − q_lo, dq_max, dq_max]: upper = min(q_hi − q, dq_max) and
    # lower = max(q_lo − q, −dq_max) = −min(q − q_lo, dq_max).
    bounds = np.minimum(h[:14], h[14:])
    upper, lower = bounds[:7], bounds[7:]
    np.negative(lower, out=lower)
    # From outside the margin band (a measured q), move back inward as fast as allowed.
    np.minimum(lower, upper, out=lower)
    t = T_err.translation.tolist()
    return IkProblem(
        H=H,
        c=pose.c + posture.c,
        G=G,
        h=h,
        lower=lower,
        upper=upper,
        q=q,
        error=error,
        jacobian=J_e,
        position_error=math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]),
        # The angular part of log6 is log3 of R.
        orientation_error=math.sqrt(e3 * e3 + e4 * e4 + e5 * e5),
    )


#: DAQP's exit flags (its documentation's "exitflag" table), by value.
_DAQP_STATUS = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "initial working set overdetermined",
}


class IkQp:
    """The IK step's QP (simple bounds only), solved exactly with DAQP's dual active set.

    DAQP (Arnström, Bemporad and Axehill, IEEE TAC 2022) ends on the exact optimum of this
    strictly convex 7-variable problem after a few active-set changes, about 5 µs, and gives the
    same bits for the same problem. proxsuite, used here before, gave results that differed in
    the last bits from one solver object to the next (it depends on where its buffers lie in
    memory: 37 of 50 recorded IK problems differed between two fresh objects), so that two
    episodes run with the same seed in one process parted after their first IK call; and it
    stopped at its tolerance, ≈ 1e-7 from the optimum, where DAQP's answer satisfies the KKT
    conditions to rounding.

    Args:
        eps_abs: Primal feasibility tolerance on the bounds [rad].
    """

    def __init__(self, eps_abs: float = 1e-7) -> None:
        self.eps_abs = eps_abs
        self._A = np.zeros((0, 7))
        self._sense = np.zeros(7, dtype=np.int32)

    def solve(
        self, H: FloatArray, c: FloatArray, lower: FloatArray, upper: FloatArray
    ) -> tuple[FloatArray, str]:
        """Solve ``min ½ xᵀHx + cᵀx s.t. lower ≤ x ≤ upper``.

        Returns:
            The solution and DAQP's status (``"optimal"`` on success).
        """
        x, _, flag, _ = daqp.solve(
            H, c, self._A, upper, lower, self._sense, primal_tol=self.eps_abs
        )
        return np.asarray(x, dtype=np.float64), _DAQP_STATUS.get(int(flag), f"exit flag {flag}")


def solve_ik(problem: IkProblem, *, qp: IkQp | None = None) -> FloatArray:
    """Solve one IK step's QP.

    Args:
        problem: From :func:`build_ik`.
        qp: Solver to re-use between calls (``IkSolver`` keeps one); a fresh one if ``None``.

    Returns:
        The joint displacement Δq (7) [rad], within ``problem.lower``/``upper`` to ``eps_abs``.

    Raises:
        NoSolutionFound: If DAQP does not report the QP as solved.
    """
    qp = qp or IkQp()
    dq, status = qp.solve(problem.H, problem.c, problem.lower, problem.upper)
    if status != "optimal" or not math.isfinite(float(dq @ dq)):
        raise NoSolutionFound(
            f"IK step QP not solved: DAQP status {status}", problem=problem, status=status
        )
    return dq


class IkSolver:
    """Differential IK of the TCP with its model, data and QP solver kept between calls.

    Args:
        config: Weights, limits and stopping rules.
        model: Pinocchio model (nq = 9); built with ``build_pinocchio_model()`` if ``None``.
        finger_width: Opening between the fingers [m], held fixed.
    """

    def __init__(
        self,
        config: IkConfig | None = None,
        model: pin.Model | None = None,
        finger_width: float = 0.0,
    ) -> None:
        self.config = config or IkConfig()
        self.model = model if model is not None else build_pinocchio_model()
        self.data = self.model.createData()
        self.finger_width = as_float(
            finger_width, field="finger_width", lo=0.0, hi=self.config.limits.gripper_width_max
        )
        self.qp = IkQp(self.config.eps_abs)
        self._arm = _as_slice(arm_velocity_indices(self.model))
        self._frame = self.model.getFrameId(C.TCP_FRAME)
        self._q_full = np.zeros(self.model.nq)
        self._q_full[-2:] = 0.5 * self.finger_width
        self._ws = _Workspace(self.config)

    def tcp_pose(self, q: npt.ArrayLike) -> pin.SE3:
        """Forward kinematics: the TCP pose in the world at arm configuration ``q`` (7) [rad]."""
        self._q_full[self._arm] = _as_arm_q(q)
        pin.framesForwardKinematics(self.model, self.data, self._q_full)
        return self.data.oMf[self._frame].copy()

    def build(self, q: npt.ArrayLike, T_target: pin.SE3 | npt.ArrayLike) -> IkProblem:
        """Build one step's QP (see :func:`build_ik`) with this solver's model and data."""
        return self._build(_as_arm_q(q), _as_se3(T_target))

    def _build(self, q: FloatArray, target: pin.SE3) -> IkProblem:
        """:meth:`build` for inputs already checked."""
        self._q_full[self._arm] = q
        return _build(
            self.model,
            self.data,
            q,
            self._q_full,
            self._arm,
            self._frame,
            target,
            self._ws,
        )

    def step(self, q: npt.ArrayLike, T_target: pin.SE3 | npt.ArrayLike) -> FloatArray:
        """One differential IK step: return ``q + Δq`` (7) [rad].

        Raises:
            ConfigError: If ``q`` or ``T_target`` is malformed.
            NoSolutionFound: If the step's QP is not solved.
        """
        problem = self.build(q, T_target)
        return problem.q + solve_ik(problem, qp=self.qp)

    def _seeds(self, q0: FloatArray | None, target: pin.SE3) -> list[FloatArray]:
        """Start configurations: q0, Q_READY turned toward the target, Q_READY, then random."""
        lim, m = self.config.limits, self.config.limit_margin
        seeds = [] if q0 is None else [q0]
        toward = np.array(Q_READY)
        p = target.translation
        toward[0] = np.clip(math.atan2(p[1], p[0]), lim.q_min[0] + m, lim.q_max[0] - m)
        seeds += [toward, np.array(Q_READY)]
        rng = np.random.default_rng(self.config.seed)
        while len(seeds) < 1 + self.config.restarts:
            seeds.append(rng.uniform(lim.q_min + 0.2, lim.q_max - 0.2))
        return seeds[: 1 + self.config.restarts]

    def _score(self, problem: IkProblem) -> float:
        """The residual in units of the tolerances: ≤ 1 means converged."""
        return max(
            problem.position_error / self.config.position_tolerance,
            problem.orientation_error / self.config.orientation_tolerance,
        )

    def solve(
        self,
        T_target: pin.SE3 | npt.ArrayLike,
        q0: npt.ArrayLike | None = None,
        max_iters: int | None = None,
    ) -> IkResult:
        """Iterate steps until the TCP reaches ``T_target``, restarting from other seeds if needed.

        Args:
            T_target: Target TCP pose in the world.
            q0: First seed (7) [rad]; then the configured restarts (Q_READY turned toward the
                target, Q_READY, seeded random configurations).
            max_iters: Steps per seed; ``config.max_iterations`` if ``None``.

        Returns:
            The first converged result.

        Raises:
            ConfigError: If an input is malformed.
            NoSolutionFound: If no seed converges: the pose is unreachable (or too close to the
                joint limits); the message gives the smallest residual reached. ``problem`` holds
                the last step's QP of the best attempt, ``status`` is ``"unreachable"``.
        """
        target = _as_se3(T_target)
        start = None if q0 is None else _as_arm_q(q0, field="q0")
        if start is not None:
            lim = self.config.limits
            start = np.clip(start, lim.q_min, lim.q_max)
        n_iters = (
            self.config.max_iterations
            if max_iters is None
            else as_int(max_iters, field="max_iters", lo=1)
        )
        cfg = self.config
        total = 0
        seeds = self._seeds(start, target)
        attempts: list[IkProblem] = []  # the last step of each seed
        for seed in seeds:
            q = seed
            history: list[float] = []
            for k in range(n_iters + 1):
                problem = self._build(q, target)  # q and target checked above
                if (
                    problem.position_error <= cfg.position_tolerance
                    and problem.orientation_error <= cfg.orientation_tolerance
                ):
                    return IkResult(
                        q=q,
                        position_error=problem.position_error,
                        orientation_error=problem.orientation_error,
                        iterations=total,
                        converged=True,
                    )
                if k == n_iters:
                    break
                dq = solve_ik(problem, qp=self.qp)
                total += 1
                q = q + dq
                # Stuck (a joint limit or a local minimum): try the next seed.
                score = self._score(problem)
                history.append(score)
                if len(history) > _STALL_WINDOW and score > _STALL_RATIO * history[-_STALL_WINDOW]:
                    break
            attempts.append(problem)
        best = min(attempts, key=self._score)
        raise NoSolutionFound(
            f"pose unreachable: residual {best.position_error:.3g} m, "
            f"{best.orientation_error:.3g} rad after {total} iterations from "
            f"{len(seeds)} seeds (tolerance {cfg.position_tolerance:g} m, "
            f"{cfg.orientation_tolerance:g} rad)",
            problem=best,
            status="unreachable",
        )
