"""The Python API of closed-loop runs: ``adaptarm.run(...)`` and the :class:`Session` under it.

A run plays ``episodes`` episodes of a scenario with one controller and writes, into ``out``:

* ``config.toml`` — the fully resolved configuration (scenario, supervisor, seed, controller);
* ``events.jsonl`` — one line per phase transition, report, correction, fault and grading
  result, with simulated time, flushed line by line;
* ``episodes.jsonl`` — one line per finished episode with everything the metrics are computed
  from, flushed line by line: a run killed part-way is continued with ``resume=True``
  (``adaptarm run --resume DIR``), which checks that the configuration matches, skips the
  episodes already recorded and recomputes the metrics from every line;
* ``metrics.json`` — the run's metrics, rewritten atomically after every episode (a run that
  fails part-way still leaves the metrics of what it did);
* ``report.html`` with PNG plots (per-phase success, per-episode outcome, reaction latencies,
  grip forces against crush limits, joint-limit margins).

Nothing is written before every argument, the scenario and the controller are validated: a bad
configuration leaves an earlier run's files in ``out`` untouched.

A scenario's ``[[faults]]`` are injected by :mod:`adaptarm.sim.faults`, and the watchdogs of
:mod:`adaptarm.controller.watchdog` stand between the supervisor and the robot in every run;
``metrics.json`` counts faults by kind, detections by code, recoveries and safe stops.

Grading uses the simulator's ground truth (which bin holds which object, damage, drops); the
robot's decisions never do.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import tomli_w

from adaptarm.errors import AdaptarmError, ConfigError, SafeStop, SimulationError
from adaptarm.runlog import (
    EventLog,
    atomic_write_json,
    atomic_write_text,
    code_version,
    read_events,
    truncate_after,
)

CONTROLLERS = ("mpc", "mpc+rl")
#: The files a run writes into its folder.
RUN_FILES = (
    "config.toml",
    "episodes.jsonl",
    "scenario.toml",
    "events.jsonl",
    "metrics.json",
    "report.html",
    "phases.png",
    "episodes.png",
    "latency.png",
    "grip.png",
    "margins.png",
    "online.json",
    "online_policy.pt",
)


@dataclass
class PhaseCount:
    """Attempts and successes of one phase over a run."""

    attempts: int = 0
    successes: int = 0

    @property
    def rate(self) -> float:
        """Success rate (NaN before any attempt)."""
        return self.successes / self.attempts if self.attempts else math.nan


@dataclass
class EpisodeRecord:
    """Graded outcome of one episode (ground truth)."""

    episode: int
    seed: int
    objects: int
    delivered: int
    correct_reports: int
    wrong_reports: int
    damaged: int
    dropped: int
    safety_violations: int
    sim_time: float
    wall_time: float
    timed_out: bool
    error: str | None = None
    safe_stop: str | None = None
    faults: dict[str, int] = field(default_factory=dict)
    detections: dict[str, int] = field(default_factory=dict)
    recoveries: int = 0


@dataclass
class RunResult:
    """Everything a run measured (the fields of ``metrics.json``).

    Attributes:
        episodes: Episodes played.
        success_rate: Objects handled correctly (delivered to the right bin, or reported with
            the expected code) over all objects.
        delivered_rate: Objects delivered to the right bin over all objects.
        phases: Attempts and successes of grasp, transport and delivery.
        infeasible: Every report: episode, object (ground-truth name of the nearest object),
            code, message, and whether the code is the expected one.
        damaged_objects: Objects crushed.
        dropped_objects: Objects dropped.
        safety_violations: Limit violations counted by the safety monitor.
        safety_by_kind: The same, per kind.
        reaction_latency_ms: p50 and p99 of change-to-corrected-command latency [ms], graded
            from ground truth (see :class:`_Recorder`).
        reactions: Corrections graded.
        missed_changes: Changes of the handled object's position (beyond the supervisor's
            threshold) that were never followed by a corrected command.
        real_time_factor: Simulated seconds per wall second.
        wall_time_s: Wall time [s].
        mpc_solve_ms: p50 and p99 of the MPC solve time [ms].
        faults_by_kind: Injected faults (activations) per kind.
        detections_by_code: Watchdog detections (onsets) per code.
        recoveries: Fallbacks that worked and streams that became healthy again.
        safe_stops: Episodes ended by a safe stop.
        safe_stops_by_code: The same, per code.
        episodes_detail: One :class:`EpisodeRecord` per episode.
        out: The output folder, if any.
    """

    episodes: int = 0
    success_rate: float = math.nan
    delivered_rate: float = math.nan
    phases: dict[str, PhaseCount] = field(
        default_factory=lambda: {p: PhaseCount() for p in ("grasp", "transport", "delivery")}
    )
    infeasible: list[dict[str, Any]] = field(default_factory=list)
    damaged_objects: int = 0
    dropped_objects: int = 0
    safety_violations: int = 0
    safety_by_kind: dict[str, int] = field(default_factory=dict)
    reaction_latency_ms: dict[str, float] = field(
        default_factory=lambda: {"p50": math.nan, "p99": math.nan}
    )
    reactions: int = 0
    missed_changes: int = 0
    real_time_factor: float = math.nan
    wall_time_s: float = 0.0
    mpc_solve_ms: dict[str, float] = field(
        default_factory=lambda: {"p50": math.nan, "p99": math.nan}
    )
    faults_by_kind: dict[str, int] = field(default_factory=dict)
    detections_by_code: dict[str, int] = field(default_factory=dict)
    recoveries: int = 0
    safe_stops: int = 0
    safe_stops_by_code: dict[str, int] = field(default_factory=dict)
    episodes_detail: list[EpisodeRecord] = field(default_factory=list)
    out: Path | None = None

    def to_dict(self) -> dict[str, Any]:
        """The metrics as a JSON-ready mapping (the ``metrics.json`` schema)."""
        return {
            "episodes": self.episodes,
            "success_rate": self.success_rate,
            "delivered_rate": self.delivered_rate,
            "phases": {
                k: {"attempts": v.attempts, "successes": v.successes, "rate": v.rate}
                for k, v in self.phases.items()
            },
            "infeasible": self.infeasible,
            "damaged_objects": self.damaged_objects,
            "dropped_objects": self.dropped_objects,
            "safety_violations": self.safety_violations,
            "safety_by_kind": self.safety_by_kind,
            "reaction_latency_ms": self.reaction_latency_ms,
            "reactions": self.reactions,
            "missed_changes": self.missed_changes,
            "real_time_factor": self.real_time_factor,
            "wall_time_s": self.wall_time_s,
            "mpc_solve_ms": self.mpc_solve_ms,
            "faults_by_kind": self.faults_by_kind,
            "detections_by_code": self.detections_by_code,
            "recoveries": self.recoveries,
            "safe_stops": self.safe_stops,
            "safe_stops_by_code": self.safe_stops_by_code,
            "episodes_detail": [dataclasses.asdict(e) for e in self.episodes_detail],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunResult:
        """The result a ``metrics.json`` holds (the inverse of :meth:`to_dict`).

        Keys this version does not know are ignored and missing ones keep their defaults, so
        the metrics of runs made by older versions read too.
        """
        names = {f.name for f in dataclasses.fields(cls)} - {"phases", "episodes_detail", "out"}
        result = cls(**{k: _nan_for_none(v) for k, v in data.items() if k in names})
        for key, count in data.get("phases", {}).items():
            result.phases[key] = PhaseCount(int(count["attempts"]), int(count["successes"]))
        known = {f.name for f in dataclasses.fields(EpisodeRecord)}
        result.episodes_detail = [
            EpisodeRecord(**{k: v for k, v in e.items() if k in known})
            for e in data.get("episodes_detail", [])
        ]
        return result


def _nan_for_none(value: Any) -> Any:
    """A metric read back from JSON, where a NaN was written as null."""
    if value is None:
        return math.nan
    if isinstance(value, dict) and set(value) == {"p50", "p99"}:
        return {k: math.nan if v is None else v for k, v in value.items()}
    return value


def _percentiles(values: Any, scale: float = 1.0) -> dict[str, float]:
    if not len(values):
        return {"p50": math.nan, "p99": math.nan}
    arr = np.asarray(values) * scale
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99))}


class Session:
    """A multi-episode closed-loop run of one scenario (what :func:`run` drives).

    Everything is validated and built before anything is written: a bad argument, scenario or
    controller setting raises :class:`~adaptarm.errors.ConfigError` and leaves ``out`` as it was.

    Args:
        scenario: Built-in name, a path to a TOML file, or a :class:`Scenario`.
        seed: Seed of episode ``k`` is ``seed + k``.
        controller: ``"mpc"`` or ``"mpc+rl"``.
        out: Output folder (None: nothing written).
        perception_factory: Builds the perception for a world; default: the camera pipeline
            of :mod:`adaptarm.perception`. (Tests pass a ground-truth oracle to test the
            controller alone.)
        supervisor_config: A :class:`~adaptarm.controller.supervisor.SupervisorConfig`, or a
            mapping of overrides of its fields.
        video: Path of an mp4 of the overhead camera, or None.
        viewer: Open MuJoCo's passive viewer when a display exists.
        resume: Continue the run recorded in ``out`` (its configuration must match): the
            episodes in ``out/episodes.jsonl`` are kept and :meth:`done` lists them.
        episodes: The number of episodes planned (saved in ``config.toml``), or None.
        learn_online: Keep training the residual on the run's episodes
            (:class:`~adaptarm.policies.online.OnlineResidual`; ``mpc+rl`` only, not with
            ``resume``): True for the default settings, or an
            :class:`~adaptarm.policies.online.OnlineConfig`. The learned policy is written to
            ``out/online_policy.pt`` and what was learned to ``out/online.json``.
    """

    def __init__(
        self,
        scenario: Any = "default",
        *,
        seed: int = 0,
        controller: str = "mpc",
        out: str | Path | None = None,
        perception_factory: Callable[[Any], Any] | None = None,
        supervisor_config: Any = None,
        video: str | Path | None = None,
        viewer: bool = False,
        resume: bool = False,
        episodes: int | None = None,
        learn_online: Any = False,
    ) -> None:
        from adaptarm.controller.supervisor import Supervisor
        from adaptarm.controller.watchdog import (
            GuardedIk,
            GuardedPerception,
            GuardedRobot,
            Watchdog,
        )
        from adaptarm.sim.faults import CommandFaults, FaultInjector, SensorFaults
        from adaptarm.sim.scenario import Scenario, load_scenario
        from adaptarm.sim.world import World

        if controller not in CONTROLLERS:
            raise ConfigError(
                f"unknown controller {controller!r}",
                field="controller",
                value=controller,
                allowed=" or ".join(CONTROLLERS),
            )
        if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**31):
            raise ConfigError(
                "seed must be an integer", field="seed", value=seed, allowed="0…2³¹−1"
            )
        if not isinstance(resume, bool):
            raise ConfigError(
                f"expected true or false, got {resume!r}",
                field="resume",
                value=resume,
                allowed="True or False",
            )
        online_config = None
        if not isinstance(learn_online, bool):
            from adaptarm.policies.online import OnlineConfig

            if not isinstance(learn_online, OnlineConfig):
                raise ConfigError(
                    f"expected true, false or an OnlineConfig, got {learn_online!r}",
                    field="learn_online",
                    value=learn_online,
                    allowed="True, False or adaptarm.policies.online.OnlineConfig",
                )
            online_config, learn_online = learn_online, True
        if learn_online and controller != "mpc+rl":
            raise ConfigError(
                "online learning trains the residual policy: it needs the mpc+rl controller",
                field="learn_online",
                value=learn_online,
                allowed="True only with controller='mpc+rl'",
            )
        if learn_online and resume:
            raise ConfigError(
                "an online learner's critic and replay buffer are not saved, so a run that "
                "learns online cannot be resumed",
                field="learn_online",
                value=learn_online,
                allowed="False with resume",
            )
        if resume and out is None:
            raise ConfigError(
                "resume needs the folder of the run to continue",
                field="out",
                value=None,
                allowed="the output folder of an earlier run",
            )
        for name, value in (("perception_factory", perception_factory),):
            if value is not None and not callable(value):
                raise ConfigError(
                    f"expected a callable, got {type(value).__name__}",
                    field=name,
                    value=value,
                    allowed="a function of the world, or None",
                )
        self.out = None if out is None else _check_out(out)
        self.video = None if video is None else _check_video(video)
        if not isinstance(viewer, bool):
            raise ConfigError(
                f"expected true or false, got {viewer!r}",
                field="viewer",
                value=viewer,
                allowed="True or False",
            )
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.seed = seed
        self.controller = controller
        self.planned_episodes = episodes
        self.supervisor_config = _supervisor_config(supervisor_config)
        self.residual: Any = None
        if controller == "mpc+rl":
            try:
                from adaptarm.policies.residual import load_default_policy
            except ImportError as err:
                raise ConfigError(
                    "the mpc+rl controller needs the policies package (torch and "
                    "stable-baselines3)",
                    field="controller",
                    value=controller,
                    allowed="mpc",
                ) from err
            policy = load_default_policy()
            self.residual = policy
            if learn_online:
                from adaptarm.policies.online import OnlineConfig, OnlineResidual

                online_config = online_config or OnlineConfig(seed=seed)
                self.residual = OnlineResidual(policy, online_config)
            if policy.adapt_grip:
                # It was trained over the online grip memory: it runs with it.
                self.supervisor_config = dataclasses.replace(
                    self.supervisor_config, adapt_grip=True
                )
        _check_periods(self.supervisor_config, self.scenario.sim.timestep)
        self.world = World(self.scenario, seed=seed)
        self.events: EventLog | None = None
        self._records: EventLog | None = None
        faults = self.scenario.faults
        self.injector = FaultInjector(faults, on_event=self._log) if faults else None
        robot: Any = self.world
        if self.injector is not None:
            robot = SensorFaults(self.world, self.injector)
        self.robot = robot
        self.watchdog = Watchdog(
            self.world.limits.tau_max, on_event=self._log, clock=lambda: self.world.time
        )
        self.guarded = GuardedRobot(robot, self.watchdog)
        self.io: Any = self.guarded
        if self.injector is not None:
            self.io = CommandFaults(self.guarded, self.injector)
        if perception_factory is None:
            perception_factory = _default_perception
        self.perception = perception_factory(self.world)
        self.supervisor = Supervisor(
            self.scenario,
            GuardedPerception(self.perception, self.watchdog),
            config=self.supervisor_config,
            physics_dt=self.world.timestep,
            on_event=self._log,
        )
        self.watchdog.bind(self.supervisor.arm)
        self.learn_online = learn_online
        if learn_online:
            self.residual.attach(self.supervisor)
        if self.injector is not None:
            self.injector.install_controller_faults(
                self.supervisor.arm, self.supervisor.ik, lambda: self.world.time
            )
        # Above the injected faults: a solver failure is retried, then stops safely (it is
        # never an object's out_of_reach). GuardedIk is a duck-typed IkSolver (same solve()).
        self.supervisor.ik = GuardedIk(self.supervisor.ik, self.watchdog)  # type: ignore[assignment]
        self.result = RunResult(out=self.out)
        self._latencies: list[float] = []
        self._graded_obstacles: set[str] = set()
        self._grips: list[tuple[float, float]] = []
        # float32 per episode: a long run keeps every solve time (tens of thousands per
        # default episode), and a list of Python floats cost 32 bytes each (the soak's
        # memory growth); 4 bytes keep the percentiles exact to the microsecond.
        self._solve_times: list[npt.NDArray[np.float32]] = []
        self._io: _Recorder | None = None
        self._episode_events: dict[str, Any] = {}
        self._done: set[int] = set()
        # The models, solvers and renderers built above are tens of thousands of long-lived
        # objects; frozen, the garbage collector no longer walks them (a full collection took
        # 18-30 ms, several MPC ticks' worth, while they were tracked).
        gc.freeze()
        # Only now, with everything valid, the output folder is touched.
        if self.out is not None:
            if resume:
                self._resume()
            else:
                self.out.mkdir(parents=True, exist_ok=True)
                # A new run replaces an earlier run's files in the same folder.
                for name in RUN_FILES:
                    (self.out / name).unlink(missing_ok=True)
                self.write_config()
            self.events = EventLog(self.out / "events.jsonl")
            self._records = EventLog(self.out / "episodes.jsonl")
            if resume:
                self.events.write(
                    {"t": 0.0, "event": "resumed", "episodes_done": sorted(self._done)}
                )
        self._viewer = open_viewer(self.world) if viewer else None

    def done(self) -> set[int]:
        """The episodes already recorded (by an interrupted run that this one resumes)."""
        return set(self._done)

    def _log(self, event: dict[str, Any]) -> None:
        if event.get("event") == "target_moved" and self._io is not None:
            latency = self._io.corrected(float(event["t"]))
            if latency is not None:
                self._latencies.append(latency)
                event = {**event, "reaction_latency_graded": latency}
        elif event.get("event") == "obstacle_seen":
            # Graded from the world's truth: the first look that saw an obstacle after it
            # appeared (from then on every plan avoids it, and a path it blocks is stopped).
            t = float(event["t"])
            due = [
                (name, t0)
                for name, t0 in self.world.appeared.items()
                if name not in self._graded_obstacles and t0 <= t
            ]
            if due:
                self._graded_obstacles.update(name for name, _ in due)
                latency = t - min(t0 for _, t0 in due)
                self._latencies.append(latency)
                event = {**event, "reaction_latency_graded": latency}
        kind = event.get("event")
        counts = self._episode_events
        if kind == "fault_injected":
            faults = counts.setdefault("faults", {})
            faults[event["kind"]] = faults.get(event["kind"], 0) + 1
        elif kind == "fault_detected":
            found = counts.setdefault("detections", {})
            found[event["code"]] = found.get(event["code"], 0) + 1
        elif kind == "recovered":
            counts["recoveries"] = counts.get("recoveries", 0) + 1
        if self.events is not None:
            self.events.write(event)

    def _config_text(self) -> str:
        from adaptarm.sim.scenario import dump_scenario

        run = {
            "seed": self.seed,
            "controller": self.controller,
            **({"learn_online": self.residual.summary()["config"]} if self.learn_online else {}),
            "supervisor": {
                k: v for k, v in dataclasses.asdict(self.supervisor_config).items() if v is not None
            },
        }
        if self.planned_episodes is not None:
            run["episodes"] = self.planned_episodes
        text = "# adaptarm run configuration (fully resolved)\n"
        text += tomli_w.dumps({"run": run}) + "\n# --- scenario ---\n"
        return text + dump_scenario(self.scenario)

    def write_config(self) -> None:
        """Write ``config.toml``: the resolved scenario and every setting of the run."""
        if self.out is None:
            return
        from adaptarm.sim.scenario import dump_scenario

        atomic_write_text(self.out / "config.toml", self._config_text())
        # The scenario alone, loadable again: `adaptarm run --scenario <out>/scenario.toml`.
        atomic_write_text(self.out / "scenario.toml", dump_scenario(self.scenario))

    def _resume(self) -> None:
        """Check the stored configuration, load the recorded episodes, drop a torn tail."""
        import tomllib

        assert self.out is not None
        path = self.out / "config.toml"
        if not path.is_file():
            raise ConfigError(
                f"nothing to resume in {self.out}: no config.toml",
                field="resume",
                value=str(self.out),
                allowed="the output folder of an earlier run",
            )
        try:
            stored = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise ConfigError(
                f"cannot read {path}: {err}",
                field="resume",
                value=str(path),
                allowed="a config.toml written by adaptarm",
            ) from err
        wanted = tomllib.loads(self._config_text())
        stored.get("run", {}).pop("episodes", None)
        wanted.get("run", {}).pop("episodes", None)
        difference = _first_difference(stored, wanted)
        if difference is not None:
            key, old, new = difference
            raise ConfigError(
                f"the run in {self.out} was made with {key} = {old!r}, not {new!r}; resume "
                "with the same settings (or start a new run in another folder)",
                field=key,
                value=new,
                allowed=repr(old),
            )
        records = self.out / "episodes.jsonl"
        lines: list[dict[str, Any]] = []
        if records.is_file():
            truncate_after(records, lambda e: True)  # a torn last line goes
            lines = read_events(records)
        for line in lines:
            self._absorb(line)
        self._done = {int(line["record"]["episode"]) for line in lines}
        if lines:
            self.supervisor_state(lines[-1].get("supervisor_stats"))
        events = self.out / "events.jsonl"
        if events.is_file():
            # Events after the last recorded episode belong to the one that was interrupted:
            # it is played again, so they go (no episode's events appear twice).
            done = self._done
            truncate_after(
                events,
                lambda e: e.get("event") == "graded" and e.get("episode") in done,
                keep_prefix_only=True,
            )
        self.result.episodes_detail.sort(key=lambda r: r.episode)

    def supervisor_state(self, stats: Any) -> None:
        """Restore the supervisor's per-phase statistics (the seed's rolling windows)."""
        from collections import deque

        from adaptarm.controller.supervisor import Phase

        if not isinstance(stats, dict):
            return
        for phase in Phase:
            entry = stats.get(phase.value)
            if isinstance(entry, dict):
                st = self.supervisor.stats[phase]
                st.attempts = int(entry.get("attempts", 0))
                st.successes = int(entry.get("successes", 0))
                st.window = deque(bool(x) for x in entry.get("window", []))

    def run_episode(self, k: int) -> EpisodeRecord:
        """Play and grade episode ``k`` (seed ``seed + k``); record it in ``episodes.jsonl``."""
        from adaptarm.controller.supervisor import Phase

        world, sup = self.world, self.supervisor
        seed = self.seed + k
        self._episode_events = {}
        self._graded_obstacles.clear()
        self.robot.reset(seed=seed, episode=k)
        self.watchdog.reset(k)
        before = {p: (sup.stats[p].attempts, sup.stats[p].successes) for p in Phase}
        latencies_before = len(self._latencies)
        wall0 = time.perf_counter()
        t0 = world.time
        error = None
        safe_stop = None
        outcome = None
        io = _Recorder(world, sup, self.video, k, self._viewer, io=self.io)
        self._io = io
        gen = sup.episode(io, k)
        try:
            action = None
            while True:
                point = gen.send(action)
                action = self.residual.act(point) if self.residual is not None else None
        except StopIteration as stop:
            outcome = stop.value
        except SafeStop as err:
            error = f"SafeStop: {err}"
            safe_stop = err.code
            self.watchdog.safe_hold(self.guarded, sup.arm, err)
        except SimulationError as err:
            # MuJoCo has reset the diverged state already: nothing is left to hold.
            error = f"SimulationError: {err}"
            safe_stop = f"W_SIM_{(err.reason or 'error').upper()}"
            self.watchdog.counters.safe_stops += 1
            self._log(
                {
                    # the diverged step's time: MuJoCo's reset restarted the world's clock
                    "t": err.time if math.isfinite(err.time) else world.time,
                    "episode": k,
                    "event": "safe_stop",
                    "code": safe_stop,
                    "reason": str(err),
                    "outcome": "episode ended (the simulation state was lost)",
                }
            )
        except AdaptarmError as err:
            error = f"{type(err).__name__}: {err}"
            self._log({"t": world.time, "episode": k, "event": "episode_error", "error": error})
        finally:
            io.close()
            self._io = None
            self.watchdog.finish()
            if self.injector is not None:
                self.robot.finish()
            if self.learn_online:
                self.residual.end_episode(timed_out=outcome is None or outcome.timed_out)
        wall = time.perf_counter() - wall0
        for event in world.counters.events:  # the world's own events: pushes, crushes, drops
            self._log({"episode": k, "source": "world", **event})
        infeasible: list[dict[str, Any]] = []
        record = self._grade(k, seed, outcome, error, world.time - t0, wall, infeasible)
        counts = self._episode_events
        record.safe_stop = safe_stop
        record.faults = dict(counts.get("faults", {}))
        record.detections = dict(counts.get("detections", {}))
        record.recoveries = int(counts.get("recoveries", 0))
        phases = {}
        for phase, key in (
            (Phase.GRASP, "grasp"),
            (Phase.TRANSPORT, "transport"),
            (Phase.DELIVERY, "delivery"),
        ):
            phases[key] = [
                sup.stats[phase].attempts - before[phase][0],
                sup.stats[phase].successes - before[phase][1],
            ]
        line = {
            "code": code_version(),
            "record": dataclasses.asdict(record),
            "phases": phases,
            "infeasible": infeasible,
            "latencies": self._latencies[latencies_before:],
            "grips": [list(g) for g in outcome.grip_forces] if outcome is not None else [],
            "solve_times": [round(x, 7) for x in sup.arm.counters.solve_times],
            "safety_by_kind": dict(sup.safety.report.counts),
            "missed_changes": io.missed_changes,
            "supervisor_stats": {
                p.value: {
                    "attempts": sup.stats[p].attempts,
                    "successes": sup.stats[p].successes,
                    "window": list(sup.stats[p].window),
                }
                for p in Phase
            },
        }
        del self._latencies[latencies_before:]  # _absorb adds them back, as on resume
        self._log({"t": world.time, "episode": k, "event": "graded", **dataclasses.asdict(record)})
        if self._records is not None:
            self._records.write(line)
        self._absorb(line)
        self._done.add(k)
        return record

    def _absorb(self, line: dict[str, Any]) -> None:
        """Add one recorded episode to the run's totals (also for episodes read on resume)."""
        fields = {f.name for f in dataclasses.fields(EpisodeRecord)}
        record = EpisodeRecord(**{k: v for k, v in line["record"].items() if k in fields})
        r = self.result
        r.episodes_detail.append(record)
        for key, (attempts, successes) in line.get("phases", {}).items():
            count = r.phases.setdefault(key, PhaseCount())
            count.attempts += int(attempts)
            count.successes += int(successes)
        r.infeasible += line.get("infeasible", [])
        self._latencies += [float(x) for x in line.get("latencies", [])]
        self._grips += [(float(a), float(b)) for a, b in line.get("grips", [])]
        self._solve_times.append(np.asarray(line.get("solve_times", []), dtype=np.float32))
        for kind, n in line.get("safety_by_kind", {}).items():
            r.safety_by_kind[kind] = r.safety_by_kind.get(kind, 0) + int(n)
        r.missed_changes += int(line.get("missed_changes", 0))
        for kind, n in record.faults.items():
            r.faults_by_kind[kind] = r.faults_by_kind.get(kind, 0) + int(n)
        for code, n in record.detections.items():
            r.detections_by_code[code] = r.detections_by_code.get(code, 0) + int(n)
        r.recoveries += record.recoveries
        if record.safe_stop is not None:
            r.safe_stops += 1
            r.safe_stops_by_code[record.safe_stop] = (
                r.safe_stops_by_code.get(record.safe_stop, 0) + 1
            )

    def _grade(
        self,
        k: int,
        seed: int,
        outcome: Any,
        error: str | None,
        sim_time: float,
        wall: float,
        infeasible: list[dict[str, Any]],
    ) -> EpisodeRecord:
        world = self.world
        truth = world.truth()
        objects = world.active_scenario.objects
        delivered = sum(
            1
            for st, spec in zip(truth, objects, strict=True)
            if st.bin is not None
            and spec.material in self.scenario_bin(st.bin).accepts
            and not st.damaged
        )
        correct = wrong = 0
        reports = outcome.reports if outcome is not None else []
        for r in reports:
            name, expected = self._nearest_truth(r.position, truth, objects)
            ok = expected is not None and expected == r.code
            correct += int(ok)
            wrong += int(not ok)
            infeasible.append(
                {
                    "episode": k,
                    "object": name,
                    "code": r.code,
                    "message": r.message,
                    "expected": expected,
                    "correct": ok,
                }
            )
        violations = int(self.supervisor.safety.report.total)
        return EpisodeRecord(
            episode=k,
            seed=seed,
            objects=len(objects),
            delivered=delivered,
            correct_reports=correct,
            wrong_reports=wrong,
            damaged=sum(st.damaged for st in truth),
            dropped=sum(st.dropped for st in truth),
            safety_violations=violations,
            sim_time=sim_time,
            wall_time=wall,
            timed_out=bool(outcome.timed_out) if outcome is not None else False,
            error=error,
        )

    def scenario_bin(self, name: str) -> Any:
        """The bin called ``name``."""
        return next(b for b in self.scenario.bins if b.name == name)

    @staticmethod
    def _nearest_truth(position: Any, truth: list[Any], objects: Any) -> tuple[str, str | None]:
        if position is None or not np.any(position):
            return "scene", None
        p = np.asarray(position, dtype=np.float64)
        d = [float(np.linalg.norm(st.position[:2] - p[:2])) for st in truth]
        i = int(np.argmin(d))
        return truth[i].name, objects[i].expected

    def finish(self) -> RunResult:
        """Aggregate the episodes into the run's metrics."""
        r = self.result
        eps = r.episodes_detail
        r.episodes = len(eps)
        total = sum(e.objects for e in eps)
        if total:
            r.delivered_rate = sum(e.delivered for e in eps) / total
            r.success_rate = sum(e.delivered + e.correct_reports for e in eps) / total
        r.damaged_objects = sum(e.damaged for e in eps)
        r.dropped_objects = sum(e.dropped for e in eps)
        r.safety_violations = sum(e.safety_violations for e in eps)
        r.reaction_latency_ms = _percentiles(self._latencies, 1e3)
        r.reactions = len(self._latencies)
        solves = np.concatenate(self._solve_times) if self._solve_times else np.zeros(0)
        r.mpc_solve_ms = _percentiles(solves.astype(np.float64), 1e3)
        sim = sum(e.sim_time for e in eps)
        r.wall_time_s = sum(e.wall_time for e in eps)
        r.real_time_factor = sim / r.wall_time_s if r.wall_time_s > 0 else math.nan
        return r

    def write_metrics(self) -> None:
        """Write ``metrics.json`` atomically (after every episode, and at the end).

        A run that learns online also writes ``online.json`` and ``online_policy.pt``.
        """
        if self.out is None:
            return
        atomic_write_json(self.out / "metrics.json", self.finish().to_dict())
        if self.learn_online:
            from adaptarm.policies.residual import save_policy

            atomic_write_json(self.out / "online.json", self.residual.summary())
            save_policy(self.residual.policy(), self.out / "online_policy.pt")

    def close(self) -> None:
        """Release the renderers and the viewer, and close the event log."""
        if self._viewer is not None:
            self._viewer.close()
        self.world.close()
        if self.events is not None:
            self.events.close()
        if self._records is not None:
            self._records.close()
        # Hand the frozen objects back to the collector: left in the permanent generation,
        # the planner's OMPL objects outlived the interpreter and nanobind printed ~50 lines
        # of "leaked instance" warnings at every exit.
        gc.unfreeze()


class _Recorder:
    """A :class:`World` wrapper for the run: video, viewer, and the grader's change watch.

    The change watch is ground truth, for grading only: every physics step it compares the true
    position of the object the supervisor is handling with the estimate the supervisor acts on;
    the first step at which they differ by more than the supervisor's ``moved_threshold`` is the
    moment a correction became necessary. The supervisor's next ``target_moved`` event closes
    it: the difference is the reaction latency.
    """

    FPS = 10

    def __init__(
        self,
        world: Any,
        supervisor: Any,
        path: Path | None,
        episode: int,
        viewer: Any = None,
        io: Any = None,
    ) -> None:
        self.world = world
        #: What the supervisor drives: the world behind its fault injection and watchdogs.
        self.io = world if io is None else io
        self.supervisor = supervisor
        self.viewer = viewer
        self._writer = None
        if path is not None:
            import cv2

            stem = path.with_suffix("")
            self.path = path if episode == 0 else stem.with_name(f"{stem.name}_{episode}.mp4")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), self.FPS, (640, 480)
            )
        self._next = world.time
        self._threshold = supervisor.config.moved_threshold
        self._watched: Any = None
        self._body = -1
        self.change_time: float | None = None
        self.missed_changes = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.io, name)

    @property
    def time(self) -> float:
        """Simulation time [s] (forwarded without ``__getattr__``: it is read every step)."""
        return float(self.io.time)

    def _watch(self) -> None:
        target = self.supervisor.target
        if target is not self._watched:
            if self.change_time is not None:
                self.missed_changes += 1  # the belief changed without a correction event
            self._watched = target
            self.change_time = None
            self._body = -1
            if target is not None:
                p = np.asarray(target.position)
                truth = self.world.truth()
                k = int(np.argmin([np.linalg.norm(st.position[:2] - p[:2]) for st in truth]))
                self._body = self.world.index.object_bodies[k]
        if self._body >= 0 and self.change_time is None:
            true_p = self.world.data.xpos[self._body]
            belief = np.asarray(self._watched.position)
            if np.linalg.norm(true_p[:2] - belief[:2]) > self._threshold:
                self.change_time = self.world.time

    def corrected(self, t: float) -> float | None:
        """The supervisor corrected its target at ``t``: the latency [s], if a change was due."""
        if self.change_time is None:
            return None
        latency = t - self.change_time
        self.change_time = None
        self._watched = self.supervisor.target
        return latency

    def step(self, tau: Any, gripper: Any = None, n: int = 1) -> None:
        """Step the world; every 1/FPS s of simulated time add a video frame / sync the viewer."""
        self.io.step(tau, gripper, n)
        self._watch()
        if self.world.time < self._next:
            return
        self._next += 1.0 / self.FPS
        if self._writer is not None:
            import cv2

            frame = self.world.render("overhead", 640, 480)
            self._writer.write(cv2.cvtColor(frame.colour(), cv2.COLOR_RGB2BGR))
        if self.viewer is not None and self.viewer.is_running():
            self.viewer.sync()

    def close(self) -> None:
        """Finish the video file."""
        if self._writer is not None:
            self._writer.release()


def open_viewer(world: Any) -> Any:
    """MuJoCo's passive viewer on ``world``, or None (with the reason on stderr) without one."""
    import os
    import sys

    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        print(
            "adaptarm: --viewer needs a display (DISPLAY is not set); running headless",
            file=sys.stderr,
        )
        return None
    # MuJoCo's viewer takes the whole process down when GLFW cannot open the display (its
    # error surfaces in the viewer's thread), so a throw-away process tries GLFW first.
    import subprocess

    probe = "import glfw, sys; sys.exit(0 if glfw.init() else 3)"
    try:
        ok = subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as err:
        print(f"adaptarm: the viewer could not open ({err}); running headless", file=sys.stderr)
        return None
    if ok.returncode != 0:
        display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        print(
            f"adaptarm: the viewer could not open (GLFW cannot use display {display!r}); "
            "running headless",
            file=sys.stderr,
        )
        return None
    try:
        import mujoco.viewer

        return mujoco.viewer.launch_passive(world.model, world.data)
    except Exception as err:  # GLFW and display errors come as several types
        print(f"adaptarm: the viewer could not open ({err}); running headless", file=sys.stderr)
        return None


def _default_perception(world: Any) -> Any:
    from adaptarm.controller.perceiver import VisionPerceiver

    return VisionPerceiver(world.scenario)


def run(
    scenario: Any = "default",
    *,
    episodes: int = 1,
    seed: int = 0,
    controller: str = "mpc",
    out: str | Path | None = None,
    video: str | Path | None = None,
    viewer: bool = False,
    progress: Callable[[int, EpisodeRecord], None] | None = None,
    perception_factory: Callable[[Any], Any] | None = None,
    supervisor_config: Any = None,
    resume: bool = False,
    learn_online: Any = False,
) -> RunResult:
    """Play ``episodes`` closed-loop episodes of ``scenario`` and return their metrics.

    Args:
        scenario: Built-in name (``adaptarm scenarios`` lists them), a TOML path or a
            :class:`~adaptarm.sim.scenario.Scenario`.
        episodes: Number of episodes (≥ 1).
        seed: Seed of the first episode; episode k uses ``seed + k``.
        controller: ``"mpc"`` (the model-based stack) or ``"mpc+rl"`` (with the residual policy).
        out: Folder for ``config.toml``, ``events.jsonl``, ``episodes.jsonl``, ``metrics.json``
            and ``report.html``.
        video: Write an mp4 of the overhead camera here.
        viewer: Open MuJoCo's passive viewer (needs a display).
        progress: Called after each episode with its index and record.
        perception_factory: Replace the camera perception (testing the controller alone).
        supervisor_config: Supervisor settings (a ``SupervisorConfig`` or a mapping of
            overrides).
        resume: Continue the interrupted run in ``out``: the settings must match the stored
            ``config.toml``; recorded episodes are not played again.
        learn_online: Keep training the residual on the run's episodes (``mpc+rl`` only;
            see :class:`Session`).

    Returns:
        The run's :class:`RunResult`; the same numbers are in ``out/metrics.json``.

    Raises:
        ConfigError: For a bad argument (named in the message), or a resume whose settings
            differ from the stored run's.
    """
    if not (isinstance(episodes, int) and not isinstance(episodes, bool) and episodes >= 1):
        raise ConfigError(
            "must be a whole number ≥ 1", field="episodes", value=episodes, allowed="≥ 1"
        )
    if progress is not None and not callable(progress):
        raise ConfigError(
            f"expected a callable, got {type(progress).__name__}",
            field="progress",
            value=progress,
            allowed="a function (episode, record), or None",
        )
    code_version()  # read now, while the checkout holds the code this process imported
    session = Session(
        scenario,
        seed=seed,
        controller=controller,
        out=out,
        perception_factory=perception_factory,
        supervisor_config=supervisor_config,
        video=video,
        viewer=viewer,
        resume=resume,
        episodes=episodes,
        learn_online=learn_online,
    )
    done = session.done()
    try:
        for k in range(episodes):
            if k in done:
                continue
            record = session.run_episode(k)
            session.write_metrics()
            if progress is not None:
                progress(k, record)
    finally:
        result = session.finish()
        session.write_metrics()
        if session.out is not None:
            from adaptarm.report import write_report

            write_report(session.out, result, session)
        session.close()
    return result


def _check_out(out: Any) -> Path:
    if not isinstance(out, str | Path) or not str(out).strip():
        raise ConfigError(
            f"expected a folder path, got {type(out).__name__} {out!r}",
            field="out",
            value=out,
            allowed="a path (str or Path) of a folder, or None",
        )
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ConfigError(
            f"{path} exists and is not a folder",
            field="out",
            value=str(path),
            allowed="a folder, or a path that does not exist yet",
        )
    return path


def _check_video(video: Any) -> Path:
    if not isinstance(video, str | Path) or not str(video).endswith(".mp4"):
        raise ConfigError(
            f"expected the path of an .mp4 file, got {video!r}",
            field="video",
            value=video,
            allowed="a path ending in .mp4, or None",
        )
    path = Path(video)
    if path.is_dir():
        raise ConfigError(
            f"{path} is a folder", field="video", value=str(path), allowed="a file path"
        )
    return path


def _supervisor_config(value: Any) -> Any:
    from adaptarm._schema import build
    from adaptarm.controller.supervisor import SupervisorConfig

    if value is None:
        return SupervisorConfig()
    if isinstance(value, SupervisorConfig):
        return value
    if isinstance(value, Mapping):
        return build(SupervisorConfig, value, field="supervisor")
    raise ConfigError(
        f"expected a SupervisorConfig or a mapping, got {type(value).__name__}",
        field="supervisor_config",
        value=value,
        allowed="a SupervisorConfig, a mapping of its fields, or None",
    )


def _check_periods(config: Any, dt: float) -> None:
    """Every period of the supervisor is a whole number of physics steps (never rounded)."""
    for name in ("decision_period", "perception_period", "perception_delay", "view_settle"):
        value = getattr(config, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise ConfigError(
                "must be a finite number ≥ 0",
                field=f"supervisor.{name}",
                value=value,
                allowed=f"k × {dt:g} s for an integer k ≥ 0",
            )
        ratio = value / dt
        if abs(ratio - round(ratio)) > 1e-6 or (name == "decision_period" and ratio < 0.5):
            raise ConfigError(
                f"{value:g} s is not a whole multiple of the physics step {dt:g} s",
                field=f"supervisor.{name}",
                value=value,
                allowed=f"k × {dt:g} s for an integer k ≥ 1",
            )


def _first_difference(old: Any, new: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first key (dotted path) where two parsed TOML documents differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            where = f"{path}.{key}" if path else str(key)
            if key not in old or key not in new:
                return where, old.get(key), new.get(key)
            found = _first_difference(old[key], new[key], where)
            if found is not None:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            found = _first_difference(a, b, f"{path}[{i}]")
            if found is not None:
                return found
        return None
    return None if old == new else (path, old, new)
