"""The exception hierarchy: one root, one subclass per kind of failure.

Every exception carries the data that explains it (``.field``, ``.value``, ...) and a message that
says what went wrong, the offending value, what is allowed and, where there is one, the fix.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class AdaptarmError(Exception):
    """Root of every error raised on purpose by adaptarm."""


class ConfigError(AdaptarmError, ValueError):
    """A configuration, scenario or catalog value is invalid.

    Attributes:
        source: File the value came from, or ``None`` for values given in Python.
        field: Dotted path of the offending field (``"objects[2].size"``), or ``""``.
        value: The offending value.
        allowed: Human-readable description of what is allowed.
    """

    def __init__(
        self,
        message: str,
        *,
        source: str | Path | None = None,
        field: str = "",
        value: Any = None,
        allowed: str = "",
    ) -> None:
        self.source = None if source is None else str(source)
        self.field = field
        self.value = value
        self.allowed = allowed
        prefix = f"{self.source}: " if self.source else ""
        where = f"{field}: " if field else ""
        # Every message says what is allowed; most callers already wrote it into the sentence.
        tail = f" (allowed: {allowed})" if allowed and allowed not in message else ""
        super().__init__(f"{prefix}{where}{message}{tail}")


class SimulationError(AdaptarmError, RuntimeError):
    """The physics simulation cannot go on (non-finite state, divergence, bad command).

    Attributes:
        time: Simulation time [s] at which the problem was detected.
        reason: Short machine-readable reason (``"badqacc"``, ``"nonfinite_state"``, ...).
    """

    def __init__(self, message: str, *, time: float = float("nan"), reason: str = "") -> None:
        self.time = time
        self.reason = reason
        super().__init__(message)


class RenderError(AdaptarmError, RuntimeError):
    """Offscreen rendering is not available or failed."""


class NoSolutionFound(AdaptarmError, RuntimeError):
    # Named as in qpsolvers and mink (not ...Error), so users of those recognise it.
    """A solver returned without a usable solution.

    Attributes:
        problem: The problem object handed to the solver (inspectable in tests).
        status: The solver's own status, as a string.
    """

    def __init__(self, message: str, *, problem: Any = None, status: str = "") -> None:
        self.problem = problem
        self.status = status
        super().__init__(message)


class InfeasibleTask(AdaptarmError):
    """A task cannot be done; carries a machine-readable code and a sentence with the numbers.

    Attributes:
        code: Machine-readable reason (``"out_of_reach"``, ``"too_heavy"``, ...).
    """

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        super().__init__(message)


class PerceptionError(AdaptarmError, RuntimeError):
    """Perception cannot produce an estimate it is confident in (with the reason)."""


class SafetyViolation(AdaptarmError, RuntimeError):
    """A command or a measured state broke a safety limit (raised in strict mode)."""


class SafeStop(AdaptarmError, RuntimeError):
    """A watchdog stopped the episode: the arm is held at zero velocity, the hand unchanged.

    Attributes:
        code: Machine-readable reason (``"W_COMMAND_INVALID"``, ``"W_TRACKING"``, ...).
        time: Simulation time [s] of the decision.
    """

    def __init__(self, code: str, message: str, *, time: float = float("nan")) -> None:
        self.code = code
        self.time = time
        super().__init__(message)
