"""adaptarm: a simulated autonomous, adaptive robot arm.

The import package ``adaptarm`` has one subpackage per layer, each a top-level folder of the
repository: :mod:`adaptarm.models` (robot and object catalog) ← :mod:`adaptarm.sim` (MuJoCo world)
and :mod:`adaptarm.perception` ← :mod:`adaptarm.controller` ← :mod:`adaptarm.policies` ←
:mod:`adaptarm.benchmarks`, the Python API and the CLI. Imports go one way.
"""

import os as _os

# MuJoCo picks its OpenGL backend when it is first imported. Headless EGL (Mesa's software
# rasteriser on CI) is the default here; a user may still choose `glfw` or `osmesa` explicitly.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

# The environment must be set before anything imports mujoco.
from adaptarm.errors import (
    AdaptarmError,
    ConfigError,
    InfeasibleTask,
    NoSolutionFound,
    PerceptionError,
    RenderError,
    SafeStop,
    SafetyViolation,
    SimulationError,
)

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    # The run API pulls in the whole stack; import it on first use, not with the package.
    if name in ("run", "Session", "RunResult"):
        from adaptarm import api

        return getattr(api, name)
    raise AttributeError(f"module 'adaptarm' has no attribute {name!r}")


__all__ = [
    "AdaptarmError",
    "ConfigError",
    "InfeasibleTask",
    "NoSolutionFound",
    "PerceptionError",
    "RenderError",
    "RunResult",
    "SafeStop",
    "SafetyViolation",
    "Session",
    "SimulationError",
    "__version__",
    "run",
]
