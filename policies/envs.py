"""Gymnasium environments over the closed loop: one step is one decision point of the supervisor.

The supervisor (:class:`~adaptarm.controller.supervisor.Supervisor`) runs an episode as a
generator that yields a :class:`~adaptarm.controller.supervisor.DecisionPoint` every
``decision_period`` and receives a :class:`~adaptarm.controller.supervisor.Residual`. These
environments drive that generator:

* :class:`ResidualEnv` (``adaptarm/Residual-v0``): a flat observation
  (:class:`~adaptarm.policies.observation.ObservationBuilder`: only what the robot knows) and a
  reward of named terms (:class:`RewardConfig`), each logged in ``info["reward_terms"]``;
* :class:`ResidualGoalEnv` (``adaptarm/ResidualGoal-v0``): the goal-conditioned variant for
  SB3's ``HerReplayBuffer`` — ``observation`` / ``achieved_goal`` (where the robot believes the
  object is) / ``desired_goal`` (the release point in its bin), a sparse reward and a batched
  :meth:`~ResidualGoalEnv.compute_reward`.

The action is a ``Box(-1, 1)`` of six numbers scaled inside
(:class:`~adaptarm.policies.action.ActionConfig`); the zero action reproduces the MPC alone
exactly. An episode is short by design (``objects_per_episode`` objects drawn from ``objects``,
a 320×240 camera) and each reset draws one disturbance of the suite
(:mod:`adaptarm.policies.disturbances`): domain randomisation.

Ground truth (``World.truth()``) enters only the reward and ``info["is_success"]``; the
observation never reads it. ``terminated`` is True when the supervisor ends the episode itself
(nothing left to sort) or the episode fails with an error; ``truncated`` when its time limit
is reached.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from adaptarm._schema import as_bool, as_float, as_int
from adaptarm.controller.supervisor import (
    DecisionPoint,
    EpisodeGenerator,
    EpisodeOutcome,
    Phase,
    PhaseStats,
    Supervisor,
    SupervisorConfig,
)
from adaptarm.errors import AdaptarmError, ConfigError
from adaptarm.policies.action import ActionConfig
from adaptarm.policies.disturbances import disturbance
from adaptarm.policies.observation import ACTION_SIZE, OBSERVATION_BOUND, ObservationBuilder
from adaptarm.sim.scenario import Scenario, load_scenario
from adaptarm.sim.world import World

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]

#: Objects of the ``default`` scenario that training episodes draw from.
TRAINING_OBJECTS = ("wood_block", "metal_cylinder", "plastic_box")
#: Height of the release goal above a bin's floor [m] (the goal-conditioned variant).
GOAL_HEIGHT = 0.03


@dataclass(frozen=True, kw_only=True)
class RewardConfig:
    r"""Scales of the reward's named terms; the reward is their sum.

    .. math::

        r = s_\mathrm{delivery} n_\mathrm{delivered} + s_\mathrm{grasp} n_\mathrm{grasped}
          + s_\mathrm{transport} n_\mathrm{carried} - s_\mathrm{time} \Delta t
          - s_\mathrm{effort} \overline{a^2} - s_\mathrm{force\_margin} \Delta e
          - s_\mathrm{damage} n_\mathrm{crushed} - s_\mathrm{drop} n_\mathrm{dropped}
          - s_\mathrm{safety} n_\mathrm{violations}

    with the counts those of this step, :math:`\Delta t` the simulated time of the step [s],
    :math:`\overline{a^2}` the mean squared action and :math:`\Delta e` the growth this step of
    :math:`\sum_\mathrm{objects} \max(0, F_\mathrm{peak} / F_\mathrm{crush} - m)`, ``m`` being
    ``force_margin_fraction``. Deliveries, crushes and drops are graded from ground truth;
    grasps and transports are the supervisor's own verdicts.

    Attributes:
        delivery: Per object delivered to the right bin, undamaged (at the episode's end).
        grasp: Per successful grasp.
        transport: Per successful transport.
        time: Per second of simulated time [1/s].
        effort: Per decision point, times the mean squared action.
        force_margin: Per unit of peak contact force beyond the margin of the crush limit.
        force_margin_fraction: Fraction of the crush limit where that penalty starts.
        damage: Per object crushed.
        drop: Per object dropped.
        safety: Per safety-monitor violation.
    """

    delivery: float = 1.0
    grasp: float = 0.2
    transport: float = 0.3
    time: float = 0.01  # [1/s]
    effort: float = 0.01
    force_margin: float = 1.0
    force_margin_fraction: float = 0.8
    damage: float = 1.0
    drop: float = 0.5
    safety: float = 0.05

    def __post_init__(self) -> None:
        # A scale is ≥ 0: the sign is the term's.
        for f in dataclasses.fields(self):
            as_float(getattr(self, f.name), field=f.name, lo=0.0)
        as_float(self.force_margin_fraction, field="force_margin_fraction", lo=0.0, hi=1.0)


@dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """The environment: which episodes, at which decision rate, with which camera.

    Attributes:
        scenario: Built-in scenario name or TOML path whose layout and objects are used.
        objects: Names of the scenario's objects that episodes draw from (empty: all).
        objects_per_episode: Objects on the table per episode (drawn without replacement).
        disturbances: Names from :data:`~adaptarm.policies.disturbances.DISTURBANCE_NAMES`;
            each reset draws one uniformly (domain randomisation).
        episode_time: Time limit of an episode [s] (``truncated`` when reached).
        decision_period: Period of the supervisor's decision points [s].
        action_repeat: Decision points per environment step (the action is held for them):
            a step lasts ``action_repeat × decision_period``, while the supervisor's own
            monitoring (slip, loss) keeps its rate.
        camera_width: Camera image width [px].
        camera_height: Camera image height [px].
        goal_threshold: Distance at which the goal variant counts the goal reached [m].
        action: Scaling of the action.
        reward: Reward scales.
        adapt_grip: The supervisor learns each material's mass and friction online
            (:class:`~adaptarm.controller.adaptation.GripMemory`), kept across this
            environment's episodes while the disturbance stays the same, forgotten where
            it changes (each disturbance is a world the robot works in for its episodes).
        world_episodes: Episodes in a row that keep the drawn disturbance (the world): with
            ``adapt_grip``, the memory then meets a world it has already learned from, as
            in a run of many episodes. 1: a new draw every episode.
    """

    scenario: str = "default"
    objects: tuple[str, ...] = TRAINING_OBJECTS
    objects_per_episode: int = 1
    disturbances: tuple[str, ...] = ("nominal",)
    episode_time: float = 25.0  # [s]
    decision_period: float = 0.04  # [s]
    action_repeat: int = 1
    camera_width: int = 320
    camera_height: int = 240
    goal_threshold: float = 0.08  # [m]
    action: ActionConfig = field(default_factory=ActionConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    adapt_grip: bool = False
    world_episodes: int = 1

    def __post_init__(self) -> None:
        as_bool(self.adapt_grip, field="adapt_grip")
        as_int(self.world_episodes, field="world_episodes", lo=1)
        for name in ("episode_time", "decision_period", "goal_threshold"):
            as_float(getattr(self, name), field=name, positive=True)
        as_int(self.action_repeat, field="action_repeat", lo=1)
        as_int(
            self.objects_per_episode,
            field="objects_per_episode",
            lo=1,
            hi=len(self.objects) if self.objects else None,
        )
        if not self.disturbances:
            raise ConfigError(
                "at least one disturbance (nominal for none)",
                field="disturbances",
                value=self.disturbances,
                allowed="names of the disturbance suite",
            )
        for name in self.disturbances:
            disturbance(name)  # raises for an unknown name

    def supervisor_config(self) -> SupervisorConfig:
        """The supervisor's settings for these episodes."""
        return SupervisorConfig(
            decision_period=self.decision_period,
            camera_width=self.camera_width,
            camera_height=self.camera_height,
            episode_time=self.episode_time,
            adapt_grip=self.adapt_grip,
        )


def delivered(world: World) -> int:
    """Objects resting in a bin that accepts them, undamaged (ground truth, for grading)."""
    bins = {b.name: b for b in world.scenario.bins}
    return sum(
        1
        for st, spec in zip(world.truth(), world.active_scenario.objects, strict=True)
        if st.bin is not None and spec.material in bins[st.bin].accepts and not st.damaged
    )


def goal_reward(achieved: npt.ArrayLike, desired: npt.ArrayLike, threshold: float) -> Any:
    """Sparse goal reward, batched over leading axes: 0 within ``threshold`` [m], else −1."""
    d = np.linalg.norm(
        np.asarray(achieved, dtype=np.float64) - np.asarray(desired, dtype=np.float64), axis=-1
    )
    return -(d > threshold).astype(np.float32)


def no_render(render_mode: str | None) -> None:
    """Reject a render mode: these environments do not render (Gymnasium's ``render_mode``)."""
    if render_mode is not None:
        raise ConfigError(
            "rendering is not supported", field="render_mode", value=render_mode, allowed="None"
        )


class EpisodeDraws:
    """The episodes an environment draws: which objects, which disturbance, which world seed.

    Shared by the residual and the direct-control environments, so that the same seed and
    options give the same world in both (the benchmark plays every method on the same
    episodes). Each (objects, disturbance) world is built once and reused.

    Args:
        scenario: Built-in scenario name or TOML path whose layout and objects are used.
        objects: Names of the scenario's objects that episodes draw from (empty: all).
        objects_per_episode: Objects on the table per episode (drawn without replacement).
        disturbances: Names of the disturbance suite drawn from, one per episode.

    Raises:
        ConfigError: If the scenario has no object of a name in ``objects``.
    """

    def __init__(
        self,
        scenario: str,
        objects: tuple[str, ...],
        objects_per_episode: int,
        disturbances: tuple[str, ...],
    ) -> None:
        self.base = load_scenario(scenario)
        names = [o.name for o in self.base.objects]
        for name in objects:
            if name not in names:
                raise ConfigError(
                    f"scenario {self.base.name!r} has no object {name!r}",
                    field="objects",
                    value=name,
                    allowed=", ".join(names),
                )
        self.object_names = objects or tuple(names)
        self.per_episode = objects_per_episode
        self.disturbances = disturbances
        self._worlds: dict[tuple[tuple[str, ...], str], World] = {}

    def scenario(self, objects: tuple[str, ...], disturbance_name: str) -> Scenario:
        """The scenario of these objects (in the base's order) under this disturbance."""
        chosen = tuple(o for o in self.base.objects if o.name in objects)
        return disturbance(disturbance_name).apply(dataclasses.replace(self.base, objects=chosen))

    def world(self, objects: tuple[str, ...], disturbance_name: str) -> World:
        """The world of these objects under this disturbance (built once, then reused)."""
        key = (objects, disturbance_name)
        if key not in self._worlds:
            self._worlds[key] = World(self.scenario(*key), seed=0)
        return self._worlds[key]

    def first_world(self) -> World:
        """The world of the first objects, undisturbed (before any reset)."""
        return self.world(self.object_names[: self.per_episode], "nominal")

    def draw(
        self, rng: np.random.Generator, options: dict[str, Any]
    ) -> tuple[World, tuple[str, ...], str, int]:
        """Draw an episode and reset its world: (world, objects, disturbance, world seed).

        ``options`` may fix ``objects``, ``disturbance`` and ``episode`` (the world's episode
        index, for wear); the generator is drawn from the same way whatever they fix.
        """
        pick = rng.choice(len(self.object_names), self.per_episode, replace=False)
        objects = tuple(self.object_names[i] for i in sorted(int(i) for i in pick))
        name = self.disturbances[int(rng.integers(len(self.disturbances)))]
        world_seed = int(rng.integers(2**31 - 1))
        objects = tuple(options.get("objects", objects))
        name = str(options.get("disturbance", name))
        world = self.world(objects, name)
        world.reset(seed=world_seed, episode=int(options.get("episode", 0)))
        return world, objects, name, world_seed

    def close(self) -> None:
        """Release the worlds' renderers."""
        for world in self._worlds.values():
            world.close()
        self._worlds.clear()


@dataclass
class _Tally:
    """Counters whose growth during a step gives that step's reward terms."""

    grasps: int = 0
    transports: int = 0
    violations: int = 0
    damaged: int = 0
    dropped: int = 0
    excess: float = 0.0


class ResidualEnv(gym.Env[Float32Array, Float32Array]):
    """The closed loop as an environment for a residual policy (see the module docstring).

    Args:
        config: The environment's settings.
        perception_factory: Builds the supervisor's perception for a world (default: the
            camera pipeline). The observation stays the robot's: whatever perceives, its
            estimates are all the policy sees of the objects.
        render_mode: Not supported (None).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (Gymnasium's convention)

    def __init__(
        self,
        config: EnvConfig | None = None,
        *,
        perception_factory: Any = None,
        render_mode: str | None = None,
    ) -> None:
        no_render(render_mode)
        self.config = config or EnvConfig()
        self.draws = EpisodeDraws(
            self.config.scenario,
            self.config.objects,
            self.config.objects_per_episode,
            self.config.disturbances,
        )
        self.base = self.draws.base
        self.builder = ObservationBuilder()
        self.observation_space: gym.Space[Any] = gym.spaces.Box(
            -OBSERVATION_BOUND, OBSERVATION_BOUND, (self.builder.size,), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_SIZE,), dtype=np.float32)
        self._perception_factory = perception_factory
        self.world: World = self.draws.first_world()
        if perception_factory is None:
            from adaptarm.controller.perceiver import VisionPerceiver

            perception = VisionPerceiver(self.base)
        else:
            perception = perception_factory(self.world)
        self.supervisor = Supervisor(
            self.base,
            perception,
            config=self.config.supervisor_config(),
            physics_dt=self.world.timestep,
        )
        self.disturbance = "nominal"
        self._same_world = 0  # episodes the drawn disturbance is still kept for
        self._gen: EpisodeGenerator | None = None
        self._point: DecisionPoint | None = None
        self._last_action = np.zeros(ACTION_SIZE)
        self._tally = _Tally()
        self._time = 0.0
        self.outcome: EpisodeOutcome | None = None

    # ------------------------------------------------------------------ episodes
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode: draw objects and a disturbance, reset the world, run to a decision.

        Args:
            seed: Seeds the environment's generator (objects, disturbance, world seed).
            options: ``{"disturbance": name}`` or ``{"objects": (names, ...)}`` fix the draw.

        Returns:
            The first observation and the info dict (``disturbance``, ``objects`` and
            ``world_seed``, the seed the world was reset with).
        """
        super().reset(seed=seed)
        self._close_episode()
        options = dict(options or {})
        if self._same_world > 0 and "disturbance" not in options:
            options["disturbance"] = self.disturbance
            self._same_world -= 1
        else:
            self._same_world = self.config.world_episodes - 1
        self.world, objects, name, world_seed = self.draws.draw(self.np_random, options)
        if name != self.disturbance:
            self.supervisor.grip_memory.reset()  # another world: what was learned is moot
        self.disturbance = name
        if self._perception_factory is not None:
            self.supervisor.perception = self._perception_factory(self.world)
        # Every episode starts the supervisor afresh: the seed's rolling success rule would
        # otherwise carry one episode's luck into the next (the MDP would not be Markov).
        self.supervisor.stats = {phase: PhaseStats() for phase in Phase}
        self._gen = self.supervisor.episode(self.world, 0)
        self._last_action = np.zeros(ACTION_SIZE)
        self.outcome = None
        try:
            self._point = next(self._gen)
        except StopIteration as err:
            raise AdaptarmError(
                "the episode ended before its first decision point; check the scenario"
            ) from err
        # Counted once the episode has begun: it resets the safety monitor's report first.
        self._tally = self._count()
        self._time = self._point.time
        return self._observe(), {"disturbance": name, "objects": objects, "world_seed": world_seed}

    def _close_episode(self) -> None:
        if self._gen is not None:
            self._gen.close()
            self._gen = None

    def step(self, action: Float32Array) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply the residual for ``action_repeat`` decision points.

        Args:
            action: Six numbers in [-1, 1] (clipped).

        Returns:
            Observation, reward, terminated, truncated and info (``reward_terms``, ``phase``;
            at the episode's end ``is_success``, ``delivered``, ``objects``, ``timed_out``,
            ``error``).

        Raises:
            AdaptarmError: If called before :meth:`reset` or after the episode ended.
        """
        if self._gen is None or self._point is None:
            raise AdaptarmError("call reset() before step(), and again after an episode ends")
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(ACTION_SIZE), -1.0, 1.0)
        residual = self.config.action.residual(a)
        self._last_action = a
        done = False
        error = None
        repeats = 0
        try:
            for _ in range(self.config.action_repeat):
                self._point = self._gen.send(residual)
                repeats += 1
        except StopIteration as stop:
            self.outcome = stop.value
            done = True
        except AdaptarmError as err:
            error = f"{type(err).__name__}: {err}"
            done = True
        now = self.world.time
        terms = self._terms(a, now - self._time, done, max(repeats, 1))
        self._time = now
        reward = float(sum(terms.values()))
        phase = self._point.phase.value
        info: dict[str, Any] = {"reward_terms": terms, "phase": phase}
        truncated = done and self.outcome is not None and self.outcome.timed_out
        terminated = done and not truncated
        if done:
            self._gen = None
            delivered = self._delivered()
            n = len(self.world.active_scenario.objects)
            info.update(
                is_success=delivered == n,
                delivered=delivered,
                objects=n,
                timed_out=bool(truncated),
                error=error,
                disturbance=self.disturbance,
            )
        return self._observe(), reward, terminated, truncated, info

    def close(self) -> None:
        """Release the worlds' renderers."""
        self._close_episode()
        self.draws.close()

    # ------------------------------------------------------------------ observation and reward
    def _observe(self) -> Any:
        assert self._point is not None
        return self.builder.build(self._point, self._last_action)

    def _count(self) -> _Tally:
        sup, world = self.supervisor, self.world
        truth = world.truth()
        crush = [o.crush_limit(world.catalog) for o in world.active_scenario.objects]
        m = self.config.reward.force_margin_fraction
        excess = sum(
            max(0.0, st.peak_force / float(c) - m) for st, c in zip(truth, crush, strict=True)
        )
        return _Tally(
            grasps=sup.stats[Phase.GRASP].successes,
            transports=sup.stats[Phase.TRANSPORT].successes,
            violations=int(sup.safety.report.total),
            damaged=sum(st.damaged for st in truth),
            dropped=sum(st.dropped for st in truth),
            excess=float(excess),
        )

    def _delivered(self) -> int:
        return delivered(self.world)

    def _terms(
        self, action: FloatArray, dt: float, done: bool, points: int = 1
    ) -> dict[str, float]:
        """This step's reward terms (``_reward_<term>`` of the module docstring)."""
        s = self.config.reward
        now = self._count()
        before, self._tally = self._tally, now
        return {
            "delivery": s.delivery * self._delivered() if done else 0.0,
            "grasp": s.grasp * (now.grasps - before.grasps),
            "transport": s.transport * (now.transports - before.transports),
            "time": -s.time * dt,
            "effort": -s.effort * points * float(np.mean(action**2)),
            "force_margin": -s.force_margin * max(now.excess - before.excess, 0.0),
            "damage": -s.damage * (now.damaged - before.damaged),
            "drop": -s.drop * (now.dropped - before.dropped),
            "safety": -s.safety * (now.violations - before.violations),
        }


class ResidualGoalEnv(ResidualEnv):
    """The goal-conditioned variant for SB3's ``HerReplayBuffer`` (see the module docstring).

    ``achieved_goal`` is where the robot believes the handled object is: the TCP while the hand
    holds it (forward kinematics of the measured joints), else the perceived target, else the
    last belief. ``desired_goal`` is the release point of the bin that takes the perceived
    target's material (the origin until a target is perceived). The reward is
    :meth:`compute_reward`: 0 within ``goal_threshold`` of the goal, else −1.
    """

    def __init__(
        self,
        config: EnvConfig | None = None,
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
        self._achieved = np.zeros(3)
        self._desired = np.zeros(3)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode (see :meth:`ResidualEnv.reset`)."""
        self._achieved = np.zeros(3)
        self._desired = np.zeros(3)
        return super().reset(seed=seed, options=options)

    def step(self, action: Float32Array) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply the residual (see :meth:`ResidualEnv.step`); the reward is the goal's."""
        obs, _, terminated, truncated, info = super().step(action)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def compute_reward(
        self, achieved_goal: npt.ArrayLike, desired_goal: npt.ArrayLike, info: Any
    ) -> Any:
        """Sparse goal reward, batched over leading axes: 0 when reached, else −1.

        Args:
            achieved_goal: Believed object positions (..., 3) [m].
            desired_goal: Goal positions (..., 3) [m].
            info: Unused (HER passes the transitions' info dicts).

        Returns:
            Rewards of shape ``(...)`` (a float for a single pair).
        """
        return goal_reward(achieved_goal, desired_goal, self.config.goal_threshold)

    def _observe(self) -> Any:
        point = self._point
        assert point is not None
        s = point.sensors
        target = point.target
        carrying = point.phase in (Phase.TRANSPORT, Phase.DELIVERY) and s.gripper_width > 0.003
        if carrying:
            mpc = self.supervisor.arm.mpc
            self._achieved = np.asarray(mpc.tcp_pose(s.q, s.gripper_width).translation)
        elif target is not None:
            self._achieved = np.asarray(target.position, dtype=np.float64)[:3]
        if target is not None:
            for b in self.base.bins:
                if target.material in b.accepts:
                    self._desired = np.array([b.position[0], b.position[1], b.wall + GOAL_HEIGHT])
        return {
            "observation": super()._observe(),
            "achieved_goal": self._achieved.astype(np.float32),
            "desired_goal": self._desired.astype(np.float32),
        }
