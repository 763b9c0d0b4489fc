r"""Nonlinear MPC of the Panda's TCP on Pinocchio's rigid-body dynamics, solved with CasADi + HPIPM.

Formulation
-----------
State :math:`x = (q, \dot q) \in \mathbb{R}^{14}`, input the joint acceleration
:math:`u = \ddot q \in \mathbb{R}^{7}`, piecewise constant over :math:`N` intervals of
:math:`\Delta t`. Torques are an *output*, mapped through Pinocchio's inverse dynamics,
:math:`\tau = \mathrm{RNEA}(q, \dot q, \ddot q) + D \dot q` (plus the model's viscous damping
:math:`D`). Why accelerations rather than torques as the input:

* the dynamics of the decision variables are then exactly linear (a double integrator,
  integrated exactly for constant acceleration), so the real-time iteration carries no dynamics
  defects from linearisation and the QP's equality rows never change;
* the torque limits stay *hard* constraints, linearised at every node with Pinocchio's
  analytical derivatives (``computeRNEADerivatives``: ∂τ/∂q, ∂τ/∂q̇ and M(q) = ∂τ/∂q̈);
* the acceleration limits are simple bounds, and the one-way map τ = ID(q, q̇, q̈) is what the
  inner loop feeds forward, so plan and command use the same model.

Each control tick solves one QP (real-time iteration, RTI) linearised around the previous plan
resampled at the new node times:

.. math::

    \min_{x, u} \; \sum_{k=1}^{N} \Big( \tfrac12 \lVert e(q_k) \rVert^2_{W_k}
        + \tfrac12 w_{v,k} \lVert \dot q_k \rVert^2
        + \tfrac12 w_p \lVert q_k - q_\mathrm{post} \rVert^2 \Big)
        + \sum_{k=0}^{N-1} \tfrac12 w_a \lVert u_k \rVert^2
        + \tfrac12 w_s \lVert u_0 - \ddot q_\mathrm{prev} \rVert^2

subject to :math:`x_0 = \hat x` (the measured state), :math:`x_{k+1} = A x_k + B u_k`, bounds on
:math:`q, \dot q, \ddot q` (fractions of libfranka's), :math:`|u_0 - \ddot q_\mathrm{prev}| \le
\dddot q_\max T_\mathrm{tick}` (jerk between ticks), and
:math:`|\tau_k| \le \tau_\max` linearised. The pose error
:math:`e = (p - p^\star,\ \log_3(R^{\star\top} R))` is linearised with the frame Jacobian and
``Jlog3`` (Gauss–Newton); :math:`W_N = w_\mathrm{terminal} W` and :math:`w_{v,N}` make the
terminal cost. HPIPM exploits the stage structure (variables ``[x0 u0 x1 u1 … xN]``, dynamics
rows ``A x_k + B u_k − x_{k+1}`` followed by stage k's torque rows).

All of this is built once as one CasADi function whose inputs are only what changes per tick
(the node linearisations, the measured state and the warm start): converting numbers between
NumPy and CasADi costs ≈ 50 ns each here, so the constant parts never cross that boundary.

Between ticks a joint impedance (:mod:`adaptarm.controller.impedance`) tracks the plan at the
physics rate with RNEA feed-forward. A failed solve never sends garbage: the result is checked
(finite, dynamics and bounds satisfied), and on failure the last good plan is used (status
``SHIFTED``); after ``max_failures`` failures in a row the controller holds the measured
position (status ``HOLD``). ``MpcConfig.max_iter`` caps HPIPM's iterations, which bounds a
tick's time: a tick stopped there uses the last iterate, its states recomputed through the exact
dynamics, if it keeps every bound and torque row (status ``INEXACT``).
"""

from __future__ import annotations

import enum
import gc
import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.models.limits import PandaLimits
from adaptarm.models.robot import RobotConfig, arm_velocity_indices, build_pinocchio_model

FloatArray = npt.NDArray[np.float64]

NQ = 7  # arm joints
NX = 2 * NQ  # state (q, v)
NU = NQ  # input: joint acceleration
FEASIBILITY_TOL = 1e-5  # largest accepted constraint violation of a QP solution
_HPIPM_MAX_ITER = 1  # HPIPM's return status "maximum number of iterations reached"
_BAND_SLACK = 0.002  # [rad] past the braking distance, how far a bound inside the band may lie
_LIMIT_INSET = 0.015  # [rad] the closest a planned node may come to a joint limit (3× the
# safety monitor's 5 mrad margin, leaving the rest for tracking)


class MpcStatus(enum.Enum):
    """Outcome of one MPC tick."""

    OK = "ok"  #: the QP was solved; the new plan is used
    #: HPIPM stopped at ``max_iter``; its last iterate, rolled out through the exact dynamics,
    #: keeps every bound and torque row and is used (a feasible, not yet optimal plan)
    INEXACT = "inexact"
    SHIFTED = "shifted"  #: the QP failed; the last good plan (in time) is used
    HOLD = "hold"  #: too many failures in a row; the arm holds its measured position


@dataclass(frozen=True, kw_only=True)
class MpcConfig:
    """Horizon, weights, margins and solver options of the MPC.

    Attributes:
        horizon: Number of intervals N (≥ 20).
        dt: Interval length [s]; horizon × dt ≥ 0.5 s.
        tick: Control period of the MPC [s] (the jerk bound between ticks uses it).
        w_position: Weight of the TCP position error on nodes 1…N [1/m²].
        w_orientation: Weight of the TCP orientation error on nodes 1…N [1/rad²].
        w_terminal: Multiplier of the pose weights at node N.
        w_velocity: Weight of joint speed on nodes 1…N−1 (damping).
        w_velocity_terminal: Weight of joint speed at node N (come to rest at the target).
        w_acceleration: Weight of joint acceleration (effort).
        w_smooth: Weight of the change of acceleration from the last tick (smoothness).
        w_posture: Weight pulling toward the posture (redundancy resolution).
        q_margin: Margin kept from the joint position limits [rad]; where the arm already is
            inside it, the bound is widened to its braking distance (+ 2 mrad) past it, never
            within 15 mrad of a limit.
        limit_fraction: Fraction of libfranka's velocity, acceleration, jerk and torque limits
            used as hard bounds (tracking between ticks needs the rest).
        max_failures: Failed solves in a row before the controller holds position.
        max_iter: HPIPM iteration limit per solve: it bounds a tick's time. A tick that reaches
            it uses HPIPM's last iterate if that is feasible (status ``INEXACT``), otherwise
            the last good plan (``SHIFTED``).
    """

    horizon: int = 20
    dt: float = 0.025  # [s]
    tick: float = 0.01  # [s]
    w_position: float = 2.0e3  # [1/m²]
    w_orientation: float = 2.0e2  # [1/rad²]
    w_terminal: float = 10.0
    w_velocity: float = 1.0
    w_velocity_terminal: float = 20.0
    w_acceleration: float = 1.0e-2
    w_smooth: float = 1.0e-2
    w_posture: float = 1.0e-2
    q_margin: float = 0.05  # [rad]
    limit_fraction: float = 0.8
    max_failures: int = 5
    max_iter: int = 10

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 20 <= self.horizon <= 200):
            raise ConfigError(
                "horizon must be an integer", field="horizon", value=self.horizon, allowed="20…200"
            )
        if not (math.isfinite(self.dt) and 0.005 <= self.dt <= 0.1):
            raise ConfigError("node spacing", field="dt", value=self.dt, allowed="[0.005, 0.1] s")
        if self.horizon * self.dt < 0.5 - 1e-12:
            raise ConfigError(
                f"the horizon covers {self.horizon * self.dt:.3f} s",
                field="dt",
                value=self.dt,
                allowed="horizon × dt ≥ 0.5 s",
            )
        if not (math.isfinite(self.tick) and 0.001 <= self.tick <= self.dt):
            raise ConfigError(
                "control period",
                field="tick",
                value=self.tick,
                allowed=f"[0.001, dt = {self.dt}] s",
            )
        for name in (
            "w_position",
            "w_orientation",
            "w_terminal",
            "w_velocity",
            "w_velocity_terminal",
            "w_acceleration",
            "w_smooth",
            "w_posture",
            "q_margin",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError("must be finite and ≥ 0", field=name, value=value, allowed="≥ 0")
        if not (0 < self.limit_fraction <= 1):
            raise ConfigError(
                "fraction of the limits",
                field="limit_fraction",
                value=self.limit_fraction,
                allowed="(0, 1]",
            )
        for name in ("max_failures", "max_iter"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError("must be an integer ≥ 1", field=name, value=value, allowed="≥ 1")

    @property
    def duration(self) -> float:
        """Time covered by the horizon [s]."""
        return self.horizon * self.dt


@dataclass(frozen=True)
class PoseTarget:
    """Where the TCP should go.

    Attributes:
        position: Target TCP position in the world (3) [m].
        rotation: Target TCP orientation in the world (3×3).
    """

    position: FloatArray
    rotation: FloatArray

    def positions(self, times: npt.ArrayLike) -> FloatArray:
        """The reference position at each time (n, 3) [m]: constant for a fixed target."""
        return np.tile(self.position, (np.size(times), 1))

    @staticmethod
    def from_matrix(T: npt.ArrayLike) -> PoseTarget:
        """Build from a 4×4 homogeneous transform (validated: finite, proper rotation)."""
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError("target must be a finite 4×4 transform", field="target", value=T)
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError("target rotation is not a rotation matrix", field="target", value=R)
        return PoseTarget(position=T[:3, 3].copy(), rotation=R.copy())


class PoseReference(Protocol):
    """A TCP reference that moves in time: positions at given times, one orientation.

    :class:`PoseTarget` is the constant case; :class:`adaptarm.controller.cartesian.LinearMove`
    a jerk-limited straight line.
    """

    @property
    def position(self) -> FloatArray:
        """The final position (3) [m]."""
        ...

    @property
    def rotation(self) -> FloatArray:
        """The orientation (3×3)."""
        ...

    def positions(self, times: npt.ArrayLike) -> FloatArray:
        """Reference positions (n, 3) [m] at ``times`` [s]."""
        ...


@dataclass
class MpcPlan:
    """A planned joint trajectory: node states and the constant acceleration between them.

    Attributes:
        t0: Time of node 0 [s].
        dt: Node spacing [s].
        x: Node states (N+1, 14): q [rad], v [rad/s].
        u: Acceleration per interval (N, 7) [rad/s²].
    """

    t0: float
    dt: float
    x: FloatArray
    u: FloatArray

    def sample(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Exact (q, v, a) of the double integrator at time ``t`` [s]; at rest past the end."""
        n = len(self.u)
        s = (t - self.t0) / self.dt
        if s >= n:
            return self.x[-1, :NQ].copy(), self.x[-1, NQ:].copy(), np.zeros(NQ)
        k = max(int(s), 0)
        tau = max(t - self.t0 - k * self.dt, 0.0)
        q, v, a = self.x[k, :NQ], self.x[k, NQ:], self.u[k]
        return q + tau * v + 0.5 * tau**2 * a, v + tau * a, a.copy()

    def sample_many(self, times: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`sample` at many times at once: arrays (len(times), 7) of q, v, a."""
        n = len(self.u)
        times = np.asarray(times)
        s = (times - self.t0) / self.dt
        # np.minimum/np.maximum rather than np.clip: the same numbers, ≈ 3 µs less each here.
        k = np.minimum(np.maximum(s.astype(np.int64), 0), n - 1)
        past = s >= n
        tau = np.maximum(times - self.t0 - k * self.dt, 0.0)[:, None]
        q0, v0 = self.x[k, :NQ], self.x[k, NQ:]
        a = self.u[k]  # fancy indexing: already a copy
        q = q0 + tau * v0 + 0.5 * tau**2 * a
        v = v0 + tau * a
        q[past], v[past], a[past] = self.x[-1, :NQ], self.x[-1, NQ:], 0.0
        return q, v, a


@dataclass(frozen=True)
class MpcResult:
    """One MPC tick.

    Attributes:
        status: What the controller did.
        plan: The plan now in force.
        solve_time: Wall time of linearisation + solve [s].
        iterations: HPIPM iterations.
        solver_status: HPIPM's own status string, or why the solution was rejected.
        position_error: Current TCP position error [m].
        orientation_error: Current TCP orientation error [rad].
    """

    status: MpcStatus
    plan: MpcPlan
    solve_time: float
    iterations: int
    solver_status: str
    position_error: float
    orientation_error: float


@dataclass
class MpcCounters:
    """Per-run counts: solves, inexact solves, failures (plan shifted), holds, solve times [s]."""

    solves: int = 0
    inexact: int = 0
    failures: int = 0
    holds: int = 0
    solve_times: list[float] = field(default_factory=list)


def double_integrator(dt: float) -> tuple[FloatArray, FloatArray]:
    """Exact discretisation of q̈ = u over one interval of ``dt`` [s]: x⁺ = A x + B u."""
    eye = np.eye(NQ)
    A = np.block([[eye, dt * eye], [np.zeros((NQ, NQ)), eye]])
    B = np.vstack([0.5 * dt**2 * eye, dt * eye])
    return A, B


class TcpMpc:
    """Real-time-iteration MPC of the TCP pose with hard joint and torque limits.

    Everything is built once here: the Pinocchio model, the HPIPM solver inside one CasADi
    function, and the index maps. The control loop (:meth:`solve`) only evaluates Pinocchio
    and calls that function.

    Args:
        config: Horizon, weights and margins.
        robot: The robot's nominal parameters (the controller's model of the arm).
    """

    def __init__(self, config: MpcConfig | None = None, robot: RobotConfig | None = None) -> None:
        self.config = cfg = config or MpcConfig()
        self.robot = robot or RobotConfig()
        limits: PandaLimits = self.robot.limits
        self.model = build_pinocchio_model(self.robot)
        self.data = self.model.createData()
        if not np.array_equal(arm_velocity_indices(self.model), np.arange(NQ)):
            raise ConfigError("the arm joints must come first in the Pinocchio model")
        self._frame = self.model.getFrameId(C.TCP_FRAME)
        self._damping = np.asarray(self.robot.damping)
        self._damping_matrix = np.diag(self._damping)
        self._upper = np.triu(np.ones((NQ, NQ), dtype=bool))
        self._q9 = pin.neutral(self.model)
        self._v9 = np.zeros(self.model.nv)
        self._a9 = np.zeros(self.model.nv)
        self.N = cfg.horizon
        self.A, self.B = double_integrator(cfg.dt)
        frac = cfg.limit_fraction
        self._q_hard = (
            np.asarray(limits.q_min) + _LIMIT_INSET,
            np.asarray(limits.q_max) - _LIMIT_INSET,
        )
        self.x_lb = np.concatenate([limits.q_min + cfg.q_margin, -frac * limits.v_max])
        self.x_ub = np.concatenate([limits.q_max - cfg.q_margin, frac * limits.v_max])
        self.a_bound = frac * limits.a_max
        self.jerk_step = frac * limits.j_max * cfg.tick  # largest change of u_0 per tick
        self.tau_bound = frac * limits.tau_max
        self.posture = np.asarray(limits.q_mid)
        self._build_qp()
        # Work arrays of linearize() and solve(), allocated once.
        nq9, nv9 = self.model.nq, self.model.nv
        self._node_offsets = cfg.dt * np.arange(self.N + 1, dtype=np.float64)
        self._q9_nodes = np.tile(pin.neutral(self.model), (self.N + 1, 1))
        self._v9_nodes = np.zeros((self.N, nv9))
        self._a9_nodes = np.zeros((self.N, nv9))
        self._tau9 = np.empty((self.N, nv9))
        self._dq9 = np.empty((self.N, nv9, nv9))
        self._dv9 = np.empty((self.N, nv9, nv9))
        self._M9 = np.empty((self.N, nv9, nv9))
        self._Jw9 = np.empty((self.N, 6, nv9))
        self._R9 = np.empty((self.N, 3, 3))
        self._p9 = np.empty((self.N, 3))
        self._Jlog = np.empty((self.N, 3, 3))
        w_pose = np.array([cfg.w_position] * 3 + [cfg.w_orientation] * 3)
        w_node = np.ones(self.N)
        w_node[-1] = cfg.w_terminal
        self._pose_weights = w_pose[None, :, None] * w_node[:, None, None]  # (N, 6, 1)
        if nq9 != nv9:
            raise ConfigError("the Pinocchio model must have nq = nv (revolute joints only)")
        self.counters = MpcCounters()
        self.plan: MpcPlan | None = None
        self._a_prev = np.zeros(NQ)
        self._failures = 0

    # ------------------------------------------------------------------ build (once)
    def _build_qp(self) -> None:
        """Build the solver (``self._qp``), its zero-copy buffer and the per-tick data arrays.

        The constant nonzeros (the dynamics rows, constant weights and bounds) are written once;
        a tick only overwrites the entries that change (:meth:`_load_qp`).
        """
        cfg, N = self.config, self.N
        stride = NX + NU
        n_var = N * stride + NX
        xi = [k * stride for k in range(N + 1)]
        ui = [k * stride + NX for k in range(N)]
        self._ui, self._n_var = ui, n_var
        self._x_idx = np.concatenate([np.arange(NX) + i for i in xi])
        self._u_idx = np.concatenate([np.arange(NU) + i for i in ui])
        self._gq_idx = np.concatenate([np.arange(NQ) + i for i in xi[1:]])

        # Hessian pattern: per node the full state block, per input a diagonal.
        h_rows, h_cols = [], []
        for k in range(N + 1):
            r, c = np.meshgrid(np.arange(NX) + xi[k], np.arange(NX) + xi[k], indexing="ij")
            h_rows.append(r.ravel())
            h_cols.append(c.ravel())
            if k < N:
                h_rows.append(np.arange(NU) + ui[k])
                h_cols.append(np.arange(NU) + ui[k])
        Hsp = ca.Sparsity.triplet(
            n_var, n_var, np.concatenate(h_rows).tolist(), np.concatenate(h_cols).tolist()
        )
        # Constraint rows, stage by stage as HPIPM's interface wants them: stage k's dynamics
        # rows (A x_k + B u_k − x_{k+1}), then its torque rows (C_k x_k + D_k u_k).
        a_rows, a_cols = [], []
        dyn_rows, tau_rows = [], []
        row = 0
        for k in range(N):
            dyn_rows.append(row)
            r, c = np.meshgrid(np.arange(NX) + row, np.arange(stride) + xi[k], indexing="ij")
            a_rows += [r.ravel(), np.arange(NX) + row]
            a_cols += [c.ravel(), np.arange(NX) + xi[k + 1]]
            row += NX
            tau_rows.append(row)
            r, c = np.meshgrid(np.arange(NQ) + row, np.arange(stride) + xi[k], indexing="ij")
            a_rows.append(r.ravel())
            a_cols.append(c.ravel())
            row += NQ
        n_con = row
        Asp = ca.Sparsity.triplet(
            n_con, n_var, np.concatenate(a_rows).tolist(), np.concatenate(a_cols).tolist()
        )
        h_of = self._lookup(Hsp, n_var, n_var)
        a_of = self._lookup(Asp, n_con, n_var)

        # Constant nonzeros: Hessian terms that never change, the dynamics rows.
        h_const = np.zeros(Hsp.nnz())
        for k in range(1, N + 1):
            w_v = cfg.w_velocity_terminal if k == N else cfg.w_velocity
            idx = np.arange(NQ) + xi[k]
            h_const[h_of[idx, idx]] += cfg.w_posture + 1e-8
            idx = np.arange(NQ, NX) + xi[k]
            h_const[h_of[idx, idx]] += w_v + 1e-8
        h_const[h_of[np.arange(NX), np.arange(NX)]] += 1e-6  # x0 is fixed; keep it regular
        for k in range(N):
            idx = np.arange(NU) + ui[k]
            h_const[h_of[idx, idx]] += cfg.w_acceleration + (cfg.w_smooth if k == 0 else 0.0)
        a_const = np.zeros(Asp.nnz())
        for k in range(N):
            blk = a_of[np.ix_(np.arange(NX) + dyn_rows[k], np.arange(stride) + xi[k])]
            a_const[blk.ravel()] = np.hstack([self.A, self.B]).ravel()
            a_const[a_of[np.arange(NX) + dyn_rows[k], np.arange(NX) + xi[k + 1]]] = -1.0
        # Where the per-tick values go.
        hq_idx = np.concatenate(
            [
                h_of[np.ix_(np.arange(NQ) + xi[k], np.arange(NQ) + xi[k])].ravel()
                for k in range(1, N + 1)
            ]
        )
        tau_idx = np.concatenate(
            [
                a_of[np.ix_(np.arange(NQ) + tau_rows[k], np.arange(stride) + xi[k])].ravel()
                for k in range(N)
            ]
        )

        # Per-tick data live in NumPy arrays allocated once and bound to the solver through
        # ``Function.buffer()``: HPIPM reads and writes them in place. Converting NumPy to
        # ``casadi.DM`` costs ≈ 53 ns per number here (≈ 0.4 ms per tick for this QP's
        # 15 000 nonzeros and bounds); the buffer costs nothing per number.
        self._h_nz = h_const.copy()  # Hessian nonzeros, CCS order of Hsp
        self._hq_idx = hq_idx
        self._h_const_hq = h_const[hq_idx]
        self._a_nz = a_const.copy()  # constraint-matrix nonzeros, CCS order of Asp
        self._tau_idx = tau_idx
        self._a_const_tau = a_const[tau_idx]
        self._g = np.zeros(n_var)
        # Bounds on [x0 u0 x1 u1 … xN]: x0 fixed to the measured state, u0 within the jerk
        # step, nodes 1…N within the position and (speed-scaled) velocity limits.
        self._lbx, self._ubx = np.empty(n_var), np.empty(n_var)
        for bound, x_b, a_b in (
            (self._lbx, self.x_lb, -self.a_bound),
            (self._ubx, self.x_ub, self.a_bound),
        ):
            stages = bound[: N * stride].reshape(N, stride)
            stages[:, :NX] = x_b
            stages[:, NX:] = a_b
            bound[N * stride :] = x_b
        self._v_idx = np.concatenate([np.arange(NQ, NX) + i for i in xi[1:]])
        self._v_lb = self._lbx[self._v_idx].copy()
        self._v_ub = self._ubx[self._v_idx].copy()
        self._lba, self._uba = np.zeros(n_con), np.zeros(n_con)
        self._tau_row_idx = np.concatenate([np.arange(NQ) + r for r in tau_rows])
        self._neg_tau_bound = np.tile(-self.tau_bound, N)
        self._pos_tau_bound = np.tile(self.tau_bound, N)
        self._w0 = np.zeros(n_var)  # the warm start
        self._lam_x0, self._lam_a0 = np.zeros(n_var), np.zeros(n_con)
        self._sol_x, self._sol_cost = np.zeros(n_var), np.zeros(1)
        self._sol_lam_a, self._sol_lam_x = np.zeros(n_con), np.zeros(n_var)

        opts: dict[str, Any] = {
            "N": N,
            "nx": [NX] * (N + 1),
            "nu": [NU] * N + [0],
            "ng": [NQ] * N + [0],
            "print_problem": False,
            "print_time": False,
            "error_on_fail": False,
            "hpipm": {
                "mode": "speed",
                "iter_max": cfg.max_iter,
                "warm_start": 1,
                "res_g_max": 1e-6,
                "res_b_max": 1e-7,
                "res_d_max": 1e-7,
                "res_m_max": 1e-7,
            },
        }
        self._qp = ca.conic("tcp_mpc_qp", "hpipm", {"h": Hsp, "a": Asp}, opts)
        bound_in = {
            "h": self._h_nz,
            "g": self._g,
            "a": self._a_nz,
            "lba": self._lba,
            "uba": self._uba,
            "lbx": self._lbx,
            "ubx": self._ubx,
            "x0": self._w0,
            "lam_x0": self._lam_x0,
            "lam_a0": self._lam_a0,
        }
        bound_out = {
            "x": self._sol_x,
            "cost": self._sol_cost,
            "lam_a": self._sol_lam_a,
            "lam_x": self._sol_lam_x,
        }
        self._qp_args: list[tuple[int, memoryview]] = []
        for i, name in enumerate(self._qp.name_in()):
            if self._qp.sparsity_in(i).nnz() == 0:
                continue  # 'q' and 'p' (quadratic constraints): unused by a plain QP
            arr = bound_in[name]
            if arr.size != self._qp.sparsity_in(i).nnz():
                raise ConfigError(f"internal: QP input {name!r} has the wrong size")
            self._qp_args.append((i, arr.data))  # ndarray.data: a memoryview of the buffer
        self._qp_res = [(i, bound_out[name].data) for i, name in enumerate(self._qp.name_out())]

    @staticmethod
    def _lookup(sp: ca.Sparsity, nrow: int, ncol: int) -> npt.NDArray[np.int64]:
        rows, cols = sp.get_triplet()
        table = np.full((nrow, ncol), -1, dtype=np.int64)
        table[np.asarray(rows), np.asarray(cols)] = np.arange(sp.nnz())
        return table

    # ------------------------------------------------------------------ model evaluations
    def _set(self, q: FloatArray, width: float) -> FloatArray:
        self._q9[:NQ] = q
        self._q9[NQ:] = 0.5 * width
        return self._q9

    def tcp_pose(self, q: npt.ArrayLike, width: float = 0.08) -> pin.SE3:
        """TCP placement at arm configuration ``q`` (Pinocchio)."""
        pin.framesForwardKinematics(self.model, self.data, self._set(np.asarray(q), width))
        return self.data.oMf[self._frame].copy()

    def pose_error(
        self, q: npt.ArrayLike, target: PoseReference, width: float = 0.08
    ) -> FloatArray:
        """The 6-D error (p − p*, log₃(R*ᵀ R)) [m, rad] at ``q`` to the target's final pose."""
        T = self.tcp_pose(q, width)
        return np.concatenate(
            [T.translation - target.position, pin.log3(target.rotation.T @ T.rotation)]
        )

    def torque(
        self, q: npt.ArrayLike, v: npt.ArrayLike, a: npt.ArrayLike, width: float = 0.08
    ) -> FloatArray:
        """Joint torques (7) [N m] the MPC's model needs for acceleration ``a``: RNEA + D v."""
        v = np.asarray(v, dtype=np.float64)
        self._v9[:NQ] = v
        self._a9[:NQ] = a
        tau = pin.rnea(self.model, self.data, self._set(np.asarray(q), width), self._v9, self._a9)
        return np.asarray(tau[:NQ] + self._damping * v)

    def linearize(
        self,
        x: FloatArray,
        u: FloatArray,
        target: PoseReference,
        width: float = 0.08,
        ref_positions: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Pose error and Jacobian at nodes 1…N, torque and its derivatives at stages 0…N−1.

        Args:
            x: Node states (N+1, 14) to linearise at.
            u: Accelerations (N, 7) to linearise at.
            target: TCP target (its orientation, and its final position by default).
            width: Finger opening [m].
            ref_positions: Reference TCP position at each node 1…N (N, 3) [m].

        Returns:
            ``e`` (N, 6) and ``J`` (N, 6, 7) of the pose error at nodes 1…N; ``tau`` (N, 7)
            and ``dtau`` (N, 7, 21) = [∂τ/∂q, ∂τ/∂q̇, M] at stages 0…N−1.
        """
        N = self.N
        model, data, fid = self.model, self.data, self._frame
        # The loop only calls Pinocchio and copies its results into stacks; everything else is
        # done once on the stacks (one NumPy call costs ≈ 0.3–1 µs, a Pinocchio call 0.3–6 µs).
        q9, v9, a9 = self._q9_nodes, self._v9_nodes, self._a9_nodes
        q9[:, :NQ] = x[:, :NQ]
        q9[:, NQ:] = 0.5 * width
        v9[:, :NQ] = x[:N, NQ:]
        a9[:, :NQ] = u
        tau9, dq9, dv9, M9 = self._tau9, self._dq9, self._dv9, self._M9
        Jw9, R9, p9 = self._Jw9, self._R9, self._p9
        rnea_derivatives, frame_jacobian = pin.computeRNEADerivatives, pin.computeFrameJacobian
        frame = pin.LOCAL_WORLD_ALIGNED
        for k in range(N):
            rnea_derivatives(model, data, q9[k], v9[k], a9[k])
            tau9[k] = data.tau
            dq9[k] = data.dtau_dq
            dv9[k] = data.dtau_dv
            M9[k] = data.M  # Pinocchio fills the upper triangle
            Jw9[k] = frame_jacobian(model, data, q9[k + 1], fid, frame)
            T = data.oMf[fid]
            R9[k] = T.rotation
            p9[k] = T.translation
        tau = tau9[:, :NQ] + self._damping * x[:N, NQ:]
        dtau = np.empty((N, NQ, NX + NU))
        dtau[:, :, :NQ] = dq9[:, :NQ, :NQ]
        dtau[:, :, NQ:NX] = dv9[:, :NQ, :NQ] + self._damping_matrix
        M = M9[:, :NQ, :NQ]
        dtau[:, :, NX:] = np.where(self._upper, M, M.transpose(0, 2, 1))
        R_err = target.rotation.T @ R9
        e = np.empty((N, 6))
        e[:, :3] = p9 - (target.position if ref_positions is None else ref_positions)
        Jlog = self._Jlog
        log3, jlog3 = pin.log3, pin.Jlog3
        for k in range(N):
            R_k = R_err[k]
            e[k, 3:] = log3(R_k)
            Jlog[k] = jlog3(R_k)
        J = np.empty((N, 6, NQ))
        J[:, :3] = Jw9[:, :3, :NQ]
        J[:, 3:] = Jlog @ R9.transpose(0, 2, 1) @ Jw9[:, 3:, :NQ]
        return e, J, tau, dtau

    # ------------------------------------------------------------------ the tick
    def reset(self, q: npt.ArrayLike, v: npt.ArrayLike | None = None, t: float = 0.0) -> None:
        """Start at ``q`` (at rest, or with ``v``): the first guess holds the configuration."""
        x = np.zeros(NX)
        x[:NQ] = np.asarray(q, dtype=np.float64)
        if v is not None:
            x[NQ:] = np.asarray(v, dtype=np.float64)
        self.plan = MpcPlan(
            t0=t, dt=self.config.dt, x=np.tile(x, (self.N + 1, 1)), u=np.zeros((self.N, NU))
        )
        self._a_prev = np.zeros(NQ)
        self._failures = 0
        self.counters = MpcCounters()

    def _guess(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The plan in force resampled at the new node times (the RTI warm start)."""
        if self.plan is None:
            raise ConfigError("call reset(q) before the first solve", field="plan")
        q, v, a = self.plan.sample_many(t + self._node_offsets)
        x = np.empty((self.N + 1, NX))
        x[:, :NQ] = q
        x[:, NQ:] = v
        return x, a[:-1]

    def _check(self, w: FloatArray, x0: FloatArray, lb0: FloatArray, ub0: FloatArray) -> str:
        """Why the solution ``w`` is unusable, or "" if it is fine."""
        # w·w is finite iff every entry is finite and none is huge; only then is the test needed.
        if not math.isfinite(float(w @ w)) and not np.all(np.isfinite(w)):
            return "non-finite solution"
        x = w[self._x_idx].reshape(-1, NX)
        u = w[self._u_idx].reshape(-1, NU)
        defect = x[1:] - x[:-1] @ self.A.T - u @ self.B.T
        # ndarray.max() rather than np.max(..., initial=0): ≈ 2 µs less per call here.
        worst = max(
            float(np.abs(defect).max()),
            float(np.abs(x[0] - x0).max()),
            # against this tick's bounds (the position band may be widened, see solve)
            float((x[1:] - self._ubx[self._x_idx].reshape(-1, NX)[1:]).max()),
            float((self._lbx[self._x_idx].reshape(-1, NX)[1:] - x[1:]).max()),
            float((np.abs(u) - self.a_bound).max()),
            float((u[0] - ub0).max()),
            float((lb0 - u[0]).max()),
            0.0,
        )
        return f"constraint violation {worst:.2e}" if worst > FEASIBILITY_TOL else ""

    def _feasible_iterate(self, w: FloatArray, x0: FloatArray, dtau: FloatArray) -> str:
        """Make HPIPM's last iterate ``w`` dynamically exact in place; why it is unusable, or "".

        An interior-point iterate stopped early keeps its inequalities only approximately and
        its dynamics rows not at all. The states are therefore recomputed from ``x0`` and the
        iterate's accelerations through the exact double integrator (so the plan the inner loop
        tracks has no defects), and then every bound of the QP (including the speed-scaled
        velocities and the jerk step of u_0) and every linearised torque row must hold to
        ``FEASIBILITY_TOL``.
        """
        if not math.isfinite(float(w @ w)):
            return "iteration limit: non-finite iterate"
        N, dt = self.N, self.config.dt
        u = w[self._u_idx].reshape(N, NU)
        x = np.empty((N + 1, NX))
        x[0] = x0
        # v_{k+1} = v_k + dt u_k and q_{k+1} = q_k + dt v_k + dt²/2 u_k, summed in closed form.
        np.cumsum(dt * u, axis=0, out=x[1:, NQ:])
        x[1:, NQ:] += x0[NQ:]
        np.cumsum(dt * x[:-1, NQ:] + (0.5 * dt**2) * u, axis=0, out=x[1:, :NQ])
        x[1:, :NQ] += x0[:NQ]
        w[self._x_idx] = x.ravel()
        rows = np.einsum("nij,nj->ni", dtau, np.concatenate([x[:-1], u], axis=1)).ravel()
        lba, uba = self._lba[self._tau_row_idx], self._uba[self._tau_row_idx]
        worst = max(
            float((self._lbx - w).max()),
            float((w - self._ubx).max()),
            float((lba - rows).max()),
            float((rows - uba).max()),
        )
        if worst > FEASIBILITY_TOL:
            return f"iteration limit: iterate violates a constraint by {worst:.2e}"
        return ""

    def _solve_qp(self) -> tuple[FloatArray, dict[str, Any]]:
        """Run HPIPM on the loaded data: the solution (a copy) and the solver's statistics."""
        # A fresh buffer per tick (≈ 16 µs): casadi 3.8.2's HPIPM interface needs a zeroed work
        # vector. Re-evaluating one buffer gave wrong solutions from its second call on (seen
        # here: x off by up to 5.9 on the second tick of a reach); a new buffer allocates a
        # zeroed work vector, as a plain ``Function`` call does.
        buffer, evaluate = self._qp.buffer()
        # casadi's stubs list the byte size too; the SWIG typemap takes it from the memoryview.
        for i, view in self._qp_args:
            buffer.set_arg(i, view)  # type: ignore[call-arg]
        for i, view in self._qp_res:
            buffer.set_res(i, view)  # type: ignore[call-arg]
        evaluate()
        return self._sol_x.copy(), buffer.stats()

    def solve(
        self,
        t: float,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        target: PoseReference,
        width: float = 0.08,
        *,
        speed: float = 1.0,
    ) -> MpcResult:
        """Run one MPC tick at time ``t`` [s] from the measured state (q, v).

        Args:
            t: Current time [s].
            q: Measured arm positions (7) [rad].
            v: Measured arm velocities (7) [rad/s].
            target: The TCP pose to reach, fixed or moving (its positions at the node times
                are the reference of nodes 1…N).
            width: Measured finger opening [m].
            speed: Scale in [0.05, 1] of the velocity bounds (slow approach near objects).

        Returns:
            The tick's result; ``result.plan`` is what the inner loop must track from ``t``.
        """
        # Python's cyclic garbage collector is kept out of the tick: a full collection of this
        # process (≈ 50 000 tracked objects from MuJoCo, Pinocchio and CasADi) takes 18–30 ms,
        # ten ticks' worth, and once every few thousand ticks it fell inside one. The tick
        # allocates few tracked objects, so the collection merely runs after it. (An
        # application can make those collections cheap with ``gc.freeze()`` after start-up.)
        collecting = gc.isenabled()
        gc.disable()
        try:
            return self._tick(t, q, v, target, width, speed)
        finally:
            if collecting:
                gc.enable()

    def _tick(
        self,
        t: float,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        target: PoseReference,
        width: float,
        speed: float,
    ) -> MpcResult:
        """:meth:`solve` without the garbage collector's state handling."""
        t_start = time.perf_counter()
        cfg, N = self.config, self.N
        q = np.asarray(q, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        x_bar, u_bar = self._guess(t)
        x_bar[0, :NQ], x_bar[0, NQ:] = q, v
        x0 = x_bar[0].copy()
        node_times = t + self._node_offsets[1:]
        e, J, tau, dtau = self.linearize(x_bar, u_bar, target, width, target.positions(node_times))

        # Cost: Gauss–Newton pose blocks and gradient on nodes 1…N (the data below go straight
        # into the arrays bound to the solver).
        JW = J * self._pose_weights
        hq = np.einsum("nki,nkj->nij", JW, J)
        self._h_nz[self._hq_idx] = self._h_const_hq + hq.ravel()
        gq = np.einsum("nki,nk->ni", JW, e - np.einsum("nkj,nj->nk", J, x_bar[1:, :NQ]))
        gq -= cfg.w_posture * self.posture
        g = self._g
        g[self._gq_idx] = gq.ravel()
        g[self._ui[0] : self._ui[0] + NU] = -cfg.w_smooth * self._a_prev
        # Torque rows C_k x_k + D_k u_k within ±τmax − (τ̄ − ∂τ/∂z z̄).
        z_bar = np.concatenate([x_bar[:-1], u_bar], axis=1)  # (N, 21)
        tau_off = (tau - np.einsum("nij,nj->ni", dtau, z_bar)).ravel()
        self._a_nz[self._tau_idx] = self._a_const_tau + dtau.ravel()
        self._lba[self._tau_row_idx] = self._neg_tau_bound - tau_off
        self._uba[self._tau_row_idx] = self._pos_tau_bound - tau_off
        # Bounds: x0 fixed, u0 within the jerk step, velocities scaled.
        u0_lb = np.maximum(self._a_prev - self.jerk_step, -self.a_bound)
        u0_ub = np.minimum(self._a_prev + self.jerk_step, self.a_bound)
        v_scale = min(max(speed, 0.05), 1.0)
        lbx, ubx = self._lbx, self._ubx
        lbx[:NX] = ubx[:NX] = x0
        lbx[NX : NX + NU] = u0_lb
        ubx[NX : NX + NU] = u0_ub
        lbx[self._v_idx] = v_scale * self._v_lb
        ubx[self._v_idx] = v_scale * self._v_ub
        # Position bounds: the band ``q_margin`` inside the limits, widened to where the arm is
        # when a planned path (the planner and IK keep only 0.01 rad) or a push has brought it
        # into the band: to the braking distance past it (+ _BAND_SLACK), never closer than
        # _LIMIT_INSET to the limits. With the band fixed, node 1 is then infeasible and every
        # tick fails until the arm is held.
        q0, v0 = x0[:NQ], x0[NQ:]
        stop = v0 * v0 / (2.0 * self.a_bound) + _BAND_SLACK  # room to brake, and a little more
        q_lo = np.maximum(self._q_hard[0], np.minimum(self.x_lb[:NQ], q0 - stop))
        q_hi = np.minimum(self._q_hard[1], np.maximum(self.x_ub[:NQ], q0 + stop))
        lbx[self._gq_idx] = np.tile(q_lo, N)
        ubx[self._gq_idx] = np.tile(q_hi, N)
        w0 = self._w0
        w0[self._x_idx] = x_bar.ravel()
        w0[self._u_idx] = u_bar.ravel()

        w, stats = self._solve_qp()
        iterations = int(stats.get("iter_count", 0) or 0)
        capped = False
        if stats.get("success", False):
            problem = self._check(w, x0, u0_lb, u0_ub)
        elif stats.get("return_status") == _HPIPM_MAX_ITER:
            capped = True
            problem = self._feasible_iterate(w, x0, dtau)
        else:
            problem = str(stats.get("return_status", "failed"))
        self.counters.solves += 1
        if not problem:
            x = w[self._x_idx].reshape(-1, NX)
            u = w[self._u_idx].reshape(-1, NU)
            self.plan = MpcPlan(t0=t, dt=cfg.dt, x=x, u=u)
            self._failures = 0
            status = MpcStatus.INEXACT if capped else MpcStatus.OK
            self.counters.inexact += capped
        else:
            self._failures += 1
            self.counters.failures += 1
            if self._failures >= cfg.max_failures:
                status = MpcStatus.HOLD
                self.counters.holds += 1
                hold = np.concatenate([q, np.zeros(NQ)])
                self.plan = MpcPlan(
                    t0=t, dt=cfg.dt, x=np.tile(hold, (N + 1, 1)), u=np.zeros((N, NU))
                )
            else:
                status = MpcStatus.SHIFTED  # the plan in force stays: it is sampled at t
        plan = self.plan
        if plan is None:  # unreachable after reset(); keeps the type checker honest
            raise ConfigError("call reset(q) before the first solve", field="plan")
        self._a_prev = plan.sample(t + cfg.tick)[2]
        elapsed = time.perf_counter() - t_start
        self.counters.solve_times.append(elapsed)
        err = self.pose_error(q, target, width)
        return MpcResult(
            status=status,
            plan=plan,
            solve_time=elapsed,
            iterations=iterations,
            solver_status=problem or ("iteration limit" if capped else "success"),
            position_error=_norm(err[:3]),
            orientation_error=_norm(err[3:]),
        )


def _norm(v: FloatArray) -> float:
    # np.linalg.norm costs ≈ 2 µs of overhead on a 3-vector.
    return math.sqrt(float(v @ v))
