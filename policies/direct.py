"""The seed's own learning setting: a policy that drives the arm itself, from scratch.

The seed trained SAC, SAC + HER and DDPG + HER on a pick-and-place environment where the agent
moves the gripper by small Cartesian steps and opens or closes it (3 % and 4 % success). These
environments give our arm that interface, so that the from-scratch baselines are measured in
the seed's setting rather than through the residual's (which only corrects the supervisor):

* :class:`DirectEnv` (``adaptarm/Direct-v0``): a flat observation and a dense reward (minus the
  hand's distance to the object, minus the object's distance to its goal, a bonus per grasp and
  per delivery) — the seed's "negative distance to the goal";
* :class:`DirectGoalEnv` (``adaptarm/DirectGoal-v0``): ``observation`` / ``achieved_goal`` /
  ``desired_goal`` with the sparse reward (0 within ``goal_threshold``, else −1) and a batched
  :meth:`~DirectGoalEnv.compute_reward`, for SB3's ``HerReplayBuffer``.

One step lasts ``control_period``. The action is ``Box(-1, 1)^4``: a TCP displacement (x, y, z,
at most ``max_step`` per step) and the hand (> 0 closes with ``grip_force``, else opens). The
displacement is a TCP target for the MPC (the same :class:`~adaptarm.controller.arm.
ArmController` the supervisor uses), clipped to a box above the table, so the joint limits, the
jerk-limited references, the torque rate limiter and the safety monitor all stay in force; the
hand points down, turned to the yaw perception saw at the start (the supervisor's top grasp
without its planning).

What the policy sees is the robot's knowledge, as in the residual environment: joint encoders,
the hand's width and finger forces, the TCP by forward kinematics, and the object where the
overhead camera last saw it (perceived every ``perceive_period``; where the hand holds it — the
hand closed on something, the fingers loaded — at the TCP). The goal is the point above the bin
that takes the perceived material. Ground truth enters only the delivery, damage and drop terms
and ``info["is_success"]`` (the object in a bin that accepts it, undamaged, at the episode's
end). Episodes use the same draws as :class:`~adaptarm.policies.envs.ResidualEnv`
(:class:`~adaptarm.policies.envs.EpisodeDraws`): the same seed and options give the same world.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from adaptarm._schema import as_float, as_int
from adaptarm.controller.arm import ArmController
from adaptarm.controller.grasp import top_grasp_rotation
from adaptarm.controller.mpc import PoseTarget
from adaptarm.controller.safety import SafetyConfig, SafetyMonitor
from adaptarm.errors import AdaptarmError, ConfigError
from adaptarm.models import constants as C
from adaptarm.models.robot import RobotConfig
from adaptarm.policies.envs import (
    TRAINING_OBJECTS,
    EpisodeDraws,
    delivered,
    goal_reward,
    no_render,
)
from adaptarm.policies.observation import OBSERVATION_BOUND
from adaptarm.sim.gripper import GripperCommand

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]

#: Size of the action: TCP displacement x, y, z and the hand.
DIRECT_ACTION_SIZE = 4
#: Size of the flat observation (see :meth:`DirectEnv._features`).
DIRECT_OBSERVATION_SIZE = 36
#: Height of the goal above a bin's wall top [m]: the object is carried over the wall.
GOAL_CLEARANCE = 0.05
#: The box the TCP target is kept in (x, y, z ranges) [m].
WORKSPACE = ((-0.2, 0.8), (-0.7, 0.7), (0.01, 0.45))


@dataclass(frozen=True, kw_only=True)
class DirectConfig:
    """The direct-control environment: episodes, step length, hand and reward.

    Attributes:
        scenario: Built-in scenario name or TOML path whose layout and objects are used.
        objects: Names of the scenario's objects that episodes draw from.
        disturbances: Disturbance suite names, one drawn per reset.
        episode_time: Time limit of an episode [s] (``truncated`` when reached).
        control_period: Length of one step [s]; a whole number of MPC ticks.
        max_step: Largest TCP displacement per step and axis [m].
        grip_force: Squeeze force of a closed hand [N] (the hand's rating caps it).
        perceive_period: Period of the overhead camera's look [s].
        camera_width: Camera image width [px].
        camera_height: Camera image height [px].
        goal_threshold: Distance at which the goal counts as reached [m] (sparse reward).
        reach_scale: Dense reward per metre of hand-to-object distance, per step.
        place_scale: Dense reward per metre of object-to-goal distance, per step.
        grasp_bonus: Dense reward the first time the hand holds the object.
        delivery_bonus: Reward for the object delivered at the episode's end.
        damage_penalty: Per object crushed.
        drop_penalty: Per object dropped.
    """

    scenario: str = "default"
    objects: tuple[str, ...] = TRAINING_OBJECTS
    disturbances: tuple[str, ...] = ("nominal",)
    episode_time: float = 12.0  # [s]
    control_period: float = 0.1  # [s]
    max_step: float = 0.03  # [m]
    grip_force: float = 20.0  # [N]
    perceive_period: float = 1.0  # [s]
    camera_width: int = 320
    camera_height: int = 240
    goal_threshold: float = 0.08  # [m]
    reach_scale: float = 0.1
    place_scale: float = 0.1
    grasp_bonus: float = 0.2
    delivery_bonus: float = 1.0
    damage_penalty: float = 1.0
    drop_penalty: float = 0.5

    def __post_init__(self) -> None:
        for name in ("episode_time", "control_period", "perceive_period", "goal_threshold"):
            as_float(getattr(self, name), field=name, positive=True)
        as_float(self.max_step, field="max_step", positive=True, hi=0.05)
        as_float(self.grip_force, field="grip_force", positive=True, hi=70.0)
        as_int(self.camera_width, field="camera_width", lo=64)
        as_int(self.camera_height, field="camera_height", lo=48)
        for name in (
            "reach_scale",
            "place_scale",
            "grasp_bonus",
            "delivery_bonus",
            "damage_penalty",
            "drop_penalty",
        ):
            as_float(getattr(self, name), field=name, lo=0.0)
        if not self.objects:
            raise ConfigError(
                "at least one object", field="objects", value=self.objects, allowed="object names"
            )
        if not self.disturbances:
            raise ConfigError(
                "at least one disturbance (nominal for none)",
                field="disturbances",
                value=self.disturbances,
                allowed="names of the disturbance suite",
            )


class DirectEnv(gym.Env[Float32Array, Float32Array]):
    """The arm driven by the policy itself, one object per episode (see the module docstring).

    Args:
        config: The environment's settings.
        perception_factory: Builds the perception for a world (default: the camera pipeline,
            :class:`~adaptarm.controller.perceiver.VisionPerceiver`).
        render_mode: Not supported (None).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (Gymnasium's convention)

    def __init__(
        self,
        config: DirectConfig | None = None,
        *,
        perception_factory: Any = None,
        render_mode: str | None = None,
    ) -> None:
        no_render(render_mode)
        self.config = cfg = config or DirectConfig()
        self.draws = EpisodeDraws(cfg.scenario, cfg.objects, 1, cfg.disturbances)
        self.base = self.draws.base
        self.world = self.draws.first_world()
        dt = self.world.timestep
        self.arm = ArmController(dt, robot=RobotConfig())
        ratio = cfg.control_period / self.arm.mpc.config.tick
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                "the control period is not a whole number of MPC ticks",
                field="control_period",
                value=cfg.control_period,
                allowed=f"k × {self.arm.mpc.config.tick} s for an integer k ≥ 1",
            )
        self._steps = round(cfg.control_period / dt)
        self.safety = SafetyMonitor(
            limits=self.arm.limits, config=SafetyConfig(measured_derivatives=False)
        )
        self._perception_factory = perception_factory
        if perception_factory is None:
            from adaptarm.controller.perceiver import VisionPerceiver

            self.perception: Any = VisionPerceiver(self.base)
        else:
            self.perception = perception_factory(self.world)
        self.observation_space: gym.Space[Any] = gym.spaces.Box(
            -OBSERVATION_BOUND, OBSERVATION_BOUND, (DIRECT_OBSERVATION_SIZE,), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (DIRECT_ACTION_SIZE,), dtype=np.float32)
        self.disturbance = "nominal"
        self._grip = GripperCommand.open()
        self._closed = False
        self._rotation = top_grasp_rotation(0.0)
        self._yaw = 0.0
        self._belief: FloatArray | None = None  # where the robot believes the object is
        self._material: str | None = None
        self._goal = np.zeros(3)
        self._next_look = 0.0
        self._t_end = 0.0
        self._grasped = False
        self._tally = (0, 0)  # (damaged, dropped) so far
        self._running = False

    # ------------------------------------------------------------------ episodes
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode: draw the object and the disturbance, look at the table.

        Args:
            seed: Seeds the environment's generator (object, disturbance, world seed).
            options: ``{"disturbance": name}`` or ``{"objects": (name,)}`` fix the draw.

        Returns:
            The first observation and the info dict (``disturbance``, ``objects``,
            ``world_seed``).
        """
        super().reset(seed=seed)
        self.world, objects, name, world_seed = self.draws.draw(self.np_random, options or {})
        self.disturbance = name
        if self._perception_factory is not None:
            self.perception = self._perception_factory(self.world)
        self.perception.reset()
        self.safety.reset()
        s = self.world.sensors()
        self.arm.reset(self.world.time, s.q, s.v)
        self.arm.set_payload(0.0)
        self._grip = GripperCommand.open()
        self._closed = False
        self._grasped = False
        self._belief = None
        self._material = None
        self._goal = np.zeros(3)
        self._rotation = top_grasp_rotation(0.0)
        self._t_end = self.world.time + self.config.episode_time
        self._look()
        if self._belief is not None:
            self._rotation = top_grasp_rotation(self._yaw)
        self._tally = (0, 0)
        self._running = True
        return self._observe(), {"disturbance": name, "objects": objects, "world_seed": world_seed}

    def _look(self) -> None:
        """Perceive with the overhead camera; update the belief about the object."""
        cfg = self.config
        world = self.world
        self._next_look = world.time + cfg.perceive_period
        s = world.sensors()
        frame = world.render(C.OVERHEAD_CAMERA, cfg.camera_width, cfg.camera_height)
        scene = self.perception.perceive(frame, s.q, s.gripper_width)
        if not scene.ok or not scene.objects:
            return
        if self._belief is None:
            est = max(scene.objects, key=lambda e: e.confidence)
            self._yaw = float(est.yaw)
            self._material = str(est.material)
            for b in self.base.bins:
                if self._material in b.accepts:
                    self._goal = np.array([b.position[0], b.position[1], b.size[2]])
                    self._goal[2] += GOAL_CLEARANCE
            self._belief = np.asarray(est.position, dtype=np.float64)[:3].copy()
            return
        if self._holding(s):
            return  # the belief rides with the hand
        near = [
            e
            for e in scene.objects
            if e.material == self._material
            and np.linalg.norm(np.asarray(e.position)[:2] - self._belief[:2]) < 0.1
        ]
        if near:
            best = min(near, key=lambda e: np.linalg.norm(np.asarray(e.position) - self._belief))
            self._belief = np.asarray(best.position, dtype=np.float64)[:3].copy()

    def _holding(self, s: Any) -> bool:
        """The hand closed on something: not shut, fingers loaded (the robot's own verdict)."""
        if not self._closed or s.gripper_width < 0.003:
            return False
        if not s.fingers_valid:
            return True
        return bool(float(np.mean(s.finger_forces)) > 0.5 * self.config.grip_force)

    def step(self, action: Float32Array) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Move the TCP target by the action's displacement and set the hand; run one period.

        Args:
            action: Four numbers in [-1, 1] (clipped; NaN reads as 0).

        Returns:
            Observation, reward, terminated, truncated and info (``reward_terms``, ``holding``;
            at the episode's end ``is_success``, ``delivered``, ``error``).

        Raises:
            AdaptarmError: If called before :meth:`reset` or after the episode ended.
        """
        if not self._running:
            raise AdaptarmError("call reset() before step(), and again after an episode ends")
        cfg = self.config
        a = np.nan_to_num(np.asarray(action, dtype=np.float64).reshape(DIRECT_ACTION_SIZE))
        a = np.clip(a, -1.0, 1.0)
        world, arm = self.world, self.arm
        s = world.sensors()
        tcp = np.asarray(arm.mpc.tcp_pose(s.q, s.gripper_width).translation)
        goal = np.clip(tcp + cfg.max_step * a[:3], *np.asarray(WORKSPACE).T)
        arm.set_target(PoseTarget(position=goal, rotation=self._rotation))
        close = bool(a[3] > 0.0)
        if close != self._closed:
            self._closed = close
            self._grip = (
                GripperCommand(width=0.0, force=cfg.grip_force) if close else GripperCommand.open()
            )
        error = None
        try:
            for _ in range(self._steps):
                s = world.sensors()
                tau = arm.step(world.time, s.q, s.v, s.gripper_width, tau_measured=s.tau)
                ref = arm.reference
                if ref is not None:
                    self.safety.check_command(world.time, q=ref[0], v=ref[1], a=ref[2], tau=tau)
                self.safety.check_state(world.time, s.q, s.v)
                world.step(tau, self._grip)
        except AdaptarmError as err:
            error = f"{type(err).__name__}: {err}"
        s = world.sensors()
        holding = self._holding(s)
        if holding:
            self._belief = np.asarray(arm.mpc.tcp_pose(s.q, s.gripper_width).translation)
        elif error is None and (self._belief is None or world.time >= self._next_look):
            self._look()  # every step until the object is first seen
        truncated = error is None and world.time >= self._t_end - 0.5 * world.timestep
        done = truncated or error is not None
        terms = self._terms(s, holding, done)
        self._grasped = self._grasped or holding
        info: dict[str, Any] = {"reward_terms": terms, "holding": holding}
        if done:
            self._running = False
            delivered = self._delivered()
            info.update(
                is_success=delivered == 1,
                delivered=delivered,
                objects=1,
                timed_out=truncated,
                error=error,
                disturbance=self.disturbance,
            )
        reward = float(sum(terms.values()))
        return self._observe(), reward, error is not None, truncated, info

    def close(self) -> None:
        """Release the worlds' renderers."""
        self._running = False
        self.draws.close()

    # ------------------------------------------------------------------ observation and reward
    def _features(self) -> FloatArray:
        """The flat observation (:data:`DIRECT_OBSERVATION_SIZE` entries, roughly in [-1, 1]).

        Joint positions mapped to [-1, 1] (7), velocities over q̇max (7), TCP position (3),
        hand width / 0.08 m (1), finger forces / 20 N (2), believed object position (3), its
        offset from the TCP (3), the goal (3), the goal's offset from the object (3), object
        known, hand closed, hand holding (3), time left / episode time (1). Unknowns read 0.
        """
        s = self.world.sensors()
        lim = self.arm.limits
        lo, hi = np.asarray(lim.q_min), np.asarray(lim.q_max)
        tcp = np.asarray(self.arm.mpc.tcp_pose(s.q, s.gripper_width).translation)
        known = self._belief is not None
        obj = self._belief if self._belief is not None else np.zeros(3)
        forces = s.finger_forces if s.fingers_valid else np.zeros(2)
        left = max(self._t_end - self.world.time, 0.0) / self.config.episode_time
        return np.concatenate(
            [
                2.0 * (s.q - lo) / (hi - lo) - 1.0,
                s.v / np.asarray(lim.v_max),
                tcp,
                [s.gripper_width / 0.08],
                np.asarray(forces, dtype=np.float64) / 20.0,
                obj,
                obj - tcp if known else np.zeros(3),
                self._goal,
                self._goal - obj if known else np.zeros(3),
                [float(known), float(self._closed), float(self._holding(s))],
                [left],
            ]
        )

    def _observe(self) -> Any:
        x = self._features()
        return np.clip(x, -OBSERVATION_BOUND, OBSERVATION_BOUND).astype(np.float32)

    def _terms(self, s: Any, holding: bool, done: bool) -> dict[str, float]:
        """This step's named reward terms (dense)."""
        cfg = self.config
        tcp = np.asarray(self.arm.mpc.tcp_pose(s.q, s.gripper_width).translation)
        reach = place = 0.0
        if self._belief is not None:
            if not holding:
                reach = float(np.linalg.norm(self._belief - tcp))
            place = float(np.linalg.norm(self._goal - self._belief))
        truth = self.world.truth()
        damaged = sum(st.damaged for st in truth)
        dropped = sum(st.dropped for st in truth)
        before, self._tally = self._tally, (damaged, dropped)
        return {
            "reach": -cfg.reach_scale * reach,
            "place": -cfg.place_scale * place,
            "grasp": cfg.grasp_bonus if holding and not self._grasped else 0.0,
            "delivery": cfg.delivery_bonus * self._delivered() if done else 0.0,
            "damage": -cfg.damage_penalty * (damaged - before[0]),
            "drop": -cfg.drop_penalty * (dropped - before[1]),
        }

    def _delivered(self) -> int:
        return delivered(self.world)


class DirectGoalEnv(DirectEnv):
    """The goal-conditioned variant for SB3's ``HerReplayBuffer`` (see the module docstring).

    ``achieved_goal`` is where the robot believes the object is (the TCP until it is first
    seen), ``desired_goal`` the point above its bin; the reward is :meth:`compute_reward`.
    """

    def __init__(
        self,
        config: DirectConfig | None = None,
        *,
        perception_factory: Any = None,
        render_mode: str | None = None,
    ) -> None:
        super().__init__(config, perception_factory=perception_factory, render_mode=render_mode)
        flat = self.observation_space
        goal = gym.spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, (3,), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(
            {"observation": flat, "achieved_goal": goal, "desired_goal": goal}
        )

    def step(self, action: Float32Array) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """One period (see :meth:`DirectEnv.step`); the reward is the goal's."""
        obs, _, terminated, truncated, info = super().step(action)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def compute_reward(
        self, achieved_goal: npt.ArrayLike, desired_goal: npt.ArrayLike, info: Any
    ) -> Any:
        """Sparse goal reward, batched over leading axes: 0 when reached, else −1."""
        return goal_reward(achieved_goal, desired_goal, self.config.goal_threshold)

    def _observe(self) -> Any:
        achieved = self._belief
        if achieved is None:  # not seen yet: the hand (never the unknown goal's 0 by chance)
            s = self.world.sensors()
            achieved = np.asarray(self.arm.mpc.tcp_pose(s.q, s.gripper_width).translation)
        return {
            "observation": super()._observe(),
            "achieved_goal": achieved.astype(np.float32),
            "desired_goal": self._goal.astype(np.float32),
        }


def scripted_action(env: DirectEnv) -> Float32Array:
    """A hand-written pick-and-place through the direct interface (a sanity check of the env).

    Above the believed object, down, close, up, over the goal, open: what a policy in this
    interface must learn. Used by the tests to show the task is solvable in the interface.
    """
    s = env.world.sensors()
    tcp = np.asarray(env.arm.mpc.tcp_pose(s.q, s.gripper_width).translation)
    obj = env._belief
    step = env.config.max_step
    if obj is None:
        return np.zeros(DIRECT_ACTION_SIZE, np.float32)
    holding = env._holding(s)

    def toward(p: FloatArray) -> FloatArray:
        return np.clip((p - tcp) / step, -1.0, 1.0)

    if holding:
        above = env._goal
        if tcp[2] < above[2] - 0.01 and np.linalg.norm(tcp[:2] - above[:2]) > 0.05:
            move = toward(np.array([tcp[0], tcp[1], above[2] + 0.02]))  # up over the walls first
        else:
            move = toward(above)
        release = np.linalg.norm(tcp - above) < 0.02
        return np.array([*move, -1.0 if release else 1.0], np.float32)
    hover = np.array([obj[0], obj[1], obj[2] + 0.1])
    if np.linalg.norm(tcp[:2] - obj[:2]) > 0.01:
        target = hover if tcp[2] > obj[2] + 0.05 else np.array([tcp[0], tcp[1], hover[2]])
        return np.array([*toward(target), -1.0], np.float32)
    if tcp[2] > obj[2] + 0.005 and not env._closed:
        return np.array([*toward(obj), -1.0], np.float32)
    return np.array([0.0, 0.0, 0.0, 1.0], np.float32)


__all__ = [
    "DIRECT_ACTION_SIZE",
    "DIRECT_OBSERVATION_SIZE",
    "DirectConfig",
    "DirectEnv",
    "DirectGoalEnv",
    "scripted_action",
]
