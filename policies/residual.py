"""The residual SAC policy: SB3's SAC started at the MPC, and the policy the supervisor runs.

Training (:mod:`adaptarm.policies.train`) uses Stable-Baselines3's SAC with two changes that make
a *residual* policy start as the base controller (Silver et al. 2018, "Residual Policy
Learning"):

* :func:`zero_init_actor` sets the actor's mean layer to zero — the mean action is 0, which the
  environment maps to ``Residual()``, the MPC alone — and biases its log-std layer low, so that
  exploration starts as small corrections rather than SAC's unit-variance noise;
* :class:`FreezeActorCallback` keeps the actor fixed for the first steps while the critic
  learns (SB3's own ``learning_starts`` would instead act *uniformly at random*, far from the
  MPC, so it is kept short).

At run time (``adaptarm run --controller mpc+rl``), :class:`ResidualPolicy` builds the
observation with the environment's own :class:`~adaptarm.policies.observation.ObservationBuilder`
and maps the deterministic action through the same
:class:`~adaptarm.policies.action.ActionConfig`. Its weights file (:func:`save_policy`) is a
``torch.save`` of tensors, numbers and strings only, read back with
``torch.load(weights_only=True)`` — never a pickle of code — and validated key by key.
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

from adaptarm.controller.supervisor import DecisionPoint, Residual
from adaptarm.errors import ConfigError
from adaptarm.policies.action import ActionConfig
from adaptarm.policies.envs import EnvConfig
from adaptarm.policies.observation import ACTION_SIZE, ObservationBuilder

#: The ``format`` entry of a policy file.
POLICY_FORMAT = "adaptarm-residual-policy"
POLICY_VERSION = 1
#: The shipped policy, inside the package.
DEFAULT_POLICY = "residual.pt"
#: Initial log standard deviation of the actor (σ ≈ 0.3 of the action range, before tanh).
LOG_STD_INIT = -1.2


# ------------------------------------------------------------------------------ SB3 training
def zero_init_actor(model: Any, log_std: float = LOG_STD_INIT) -> None:
    """Make an SB3 SAC actor output the zero action with a small spread.

    Args:
        model: An SB3 ``SAC`` (its ``actor`` has ``mu`` and ``log_std`` linear layers).
        log_std: Bias of the log-std layer (its weights are zeroed) [-].

    Raises:
        ConfigError: If the actor has no plain ``mu`` / ``log_std`` layers (gSDE policies).
    """
    actor = model.actor
    mu, log_std_layer = getattr(actor, "mu", None), getattr(actor, "log_std", None)
    if not (isinstance(mu, nn.Linear) and isinstance(log_std_layer, nn.Linear)):
        raise ConfigError(
            "the residual needs SAC's plain Gaussian actor (mu and log_std linear layers)",
            field="policy",
            value=type(actor).__name__,
            allowed="SAC with use_sde=False",
        )
    with torch.no_grad():
        mu.weight.zero_()
        mu.bias.zero_()
        log_std_layer.weight.zero_()
        log_std_layer.bias.fill_(log_std)


class FreezeActorCallback(BaseCallback):
    """Keep the SAC actor fixed for the first ``steps`` environment steps (critic burn-in).

    The actor's parameters stop requiring gradients, so SAC's actor loss moves nothing while
    the critic learns the value of the base controller; from ``steps`` on (counted with the
    model's ``num_timesteps``, so a resumed run keeps its place) they learn again.

    Args:
        steps: Environment steps of critic-only learning.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = int(steps)
        self._frozen: bool | None = None

    def _set(self, frozen: bool) -> None:
        if frozen == self._frozen:
            return
        actor: nn.Module = getattr(self.model, "actor")  # noqa: B009 (SAC's, not BaseAlgorithm's)
        for p in actor.parameters():
            p.requires_grad_(not frozen)
        self._frozen = frozen
        if self.verbose:
            print(f"actor {'frozen' if frozen else 'learning'} at {self.num_timesteps} steps")

    def _on_training_start(self) -> None:
        self._set(self.model.num_timesteps < self.steps)

    def _on_step(self) -> bool:
        self._set(self.model.num_timesteps < self.steps)
        return True


# ------------------------------------------------------------------------------ the run-time policy
class _Actor(nn.Module):
    """SB3's SAC actor at inference: an MLP, the mean layer, then tanh."""

    def __init__(self, obs_size: int, net_arch: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        last = obs_size
        for width in net_arch:
            layers += [nn.Linear(last, width), nn.ReLU()]
            last = width
        self.latent_pi = nn.Sequential(*layers)
        self.mu = nn.Linear(last, ACTION_SIZE)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mu(self.latent_pi(obs)))


class ResidualPolicy:
    """A trained residual: decision points in, bounded :class:`Residual` out.

    Args:
        actor_state: The actor's ``latent_pi.*`` and ``mu.*`` tensors (SB3 names).
        net_arch: Hidden layer widths.
        action: The action scaling the policy was trained with.
        materials: The material one-hot order it was trained with.
        action_repeat: Decision points each action is held for, as in the environment it was
            trained in (``EnvConfig.action_repeat``).
        adapt_grip: It was trained over the supervisor's online grip memory
            (``EnvConfig.adapt_grip``), so it runs with the memory on.

    Raises:
        ConfigError: If the tensors do not fit the architecture.
    """

    def __init__(
        self,
        actor_state: dict[str, torch.Tensor],
        *,
        net_arch: tuple[int, ...],
        action: ActionConfig,
        materials: tuple[str, ...],
        action_repeat: int = 1,
        adapt_grip: bool = False,
    ) -> None:
        if not (isinstance(action_repeat, int) and action_repeat >= 1):
            raise ConfigError(
                "a whole number ≥ 1", field="action_repeat", value=action_repeat, allowed="≥ 1"
            )
        self.action_repeat = action_repeat
        self.adapt_grip = bool(adapt_grip)
        self.builder = ObservationBuilder(materials)
        self.action = action
        self.net_arch = tuple(net_arch)
        self._actor = _Actor(self.builder.size, self.net_arch)
        try:
            self._actor.load_state_dict(actor_state, strict=True)
        except (RuntimeError, KeyError) as err:
            raise ConfigError(
                f"the policy's weights do not fit a {self.builder.size}-input actor with hidden "
                f"layers {list(self.net_arch)}: {err}",
                field="state_dict",
                allowed="weights saved by adaptarm.policies.residual.save_policy",
            ) from err
        self._actor.eval()
        self._last = np.zeros(ACTION_SIZE)
        self._last_time = -math.inf
        self._held = 0

    @classmethod
    def from_sb3(
        cls, model: Any, action: ActionConfig, action_repeat: int = 1, adapt_grip: bool = False
    ) -> ResidualPolicy:
        """The run-time policy of an SB3 SAC model trained on :class:`ResidualEnv`.

        Args:
            model: The SB3 ``SAC``.
            action: The environment's action scaling.
            action_repeat: The environment's action repeat.
            adapt_grip: The environment's ``adapt_grip``.

        Returns:
            The policy (a copy of the actor's weights).
        """
        state = {
            k: v.detach().cpu().clone()
            for k, v in model.actor.state_dict().items()
            if k.startswith(("latent_pi.", "mu."))
        }
        arch = tuple(int(m.out_features) for m in model.actor.latent_pi if isinstance(m, nn.Linear))
        return cls(
            state,
            net_arch=arch,
            action=action,
            materials=ObservationBuilder().materials,
            action_repeat=action_repeat,
            adapt_grip=adapt_grip,
        )

    def reset(self) -> None:
        """Forget the last action (a new episode)."""
        self._last = np.zeros(ACTION_SIZE)
        self._last_time = -math.inf
        self._held = 0

    def action_at(self, point: DecisionPoint) -> npt.NDArray[np.float64]:
        """The deterministic action (6) in [-1, 1] at ``point`` (and remember it).

        Each action is held for ``action_repeat`` decision points, as in the environment the
        policy was trained in.
        """
        if point.time < self._last_time:
            self.reset()  # simulated time went back: a new episode
        self._last_time = point.time
        if self._held > 0:
            self._held -= 1
            return self._last
        self._held = self.action_repeat - 1
        obs = self.builder.build(point, self._last)
        with torch.no_grad():
            a = self._actor(torch.as_tensor(obs).unsqueeze(0))[0].numpy().astype(np.float64)
        self._last = a
        return a

    def act(self, point: DecisionPoint) -> Residual:
        """The residual to apply from ``point`` on."""
        return self.action.residual(self.action_at(point))

    def actor_state(self) -> dict[str, torch.Tensor]:
        """A copy of the actor's weights, named as SB3's SAC actor's (``latent_pi.*``, ``mu.*``)."""
        return {k: v.detach().clone() for k, v in self._actor.state_dict().items()}

    def env_config(self, config: EnvConfig) -> EnvConfig:
        """``config`` made the environment this policy's actions were trained for.

        :meth:`action_at` gives one action a decision point in ``[-1, 1]``; the environment
        scales it, so playing the policy through :class:`~adaptarm.policies.envs.ResidualEnv`
        needs the policy's own action scaling (another would move the dimensions it was
        trained without — an offset the policy never learned to keep at zero), one decision
        point a step (the policy holds its action ``action_repeat`` points itself) and the
        grip memory on where the policy was trained over it.

        Args:
            config: The environment's settings (objects, disturbances, time limit, ...).

        Returns:
            The settings with this policy's ``action``, ``action_repeat=1`` and
            ``adapt_grip`` (kept on where ``config`` has it on).
        """
        return dataclasses.replace(
            config,
            action=self.action,
            action_repeat=1,
            adapt_grip=config.adapt_grip or self.adapt_grip,
        )


# ------------------------------------------------------------------------------ files
def save_policy(policy: ResidualPolicy, path: str | Path) -> Path:
    """Write ``policy`` as a safe-to-load weights file.

    Args:
        policy: The policy.
        path: Output file (``.pt``).

    Returns:
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": POLICY_FORMAT,
        "version": POLICY_VERSION,
        "obs_size": policy.builder.size,
        "net_arch": list(policy.net_arch),
        "materials": list(policy.builder.materials),
        "action": dataclasses.asdict(policy.action),
        "action_repeat": policy.action_repeat,
        "adapt_grip": policy.adapt_grip,
        "state_dict": {k: v.clone() for k, v in policy._actor.state_dict().items()},
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def load_policy(path: str | Path) -> ResidualPolicy:
    """Read a policy written by :func:`save_policy` (tensors and plain values only).

    Args:
        path: The weights file.

    Returns:
        The policy.

    Raises:
        ConfigError: If the file is missing, truncated, not a policy file, of another version,
            or its weights do not fit its declared architecture.
    """
    path = Path(path)
    fix = "retrain with `adaptarm train` or restore the file"
    if not path.is_file():
        raise ConfigError(f"no policy file at {path}; {fix}", field="policy", value=str(path))
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises RuntimeError, EOFError, UnpicklingError, ...
        raise ConfigError(
            f"{path} is not a readable policy file (truncated, or not written by "
            f"save_policy): {type(err).__name__}: {err}; {fix}",
            field="policy",
            value=str(path),
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise ConfigError(
            f"{path} is not an adaptarm residual policy (no format {POLICY_FORMAT!r}); {fix}",
            field="policy",
            value=str(path),
        )
    if payload.get("version") != POLICY_VERSION:
        raise ConfigError(
            f"{path}: policy file version {payload.get('version')!r} is not supported",
            field="version",
            value=payload.get("version"),
            allowed=str(POLICY_VERSION),
        )
    try:
        net_arch = tuple(int(w) for w in payload["net_arch"])
        materials = tuple(str(m) for m in payload["materials"])
        action = ActionConfig(**{k: float(v) for k, v in payload["action"].items()})
        state = payload["state_dict"]
        if not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise TypeError("state_dict holds something other than tensors")
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(
            f"{path}: malformed policy file ({type(err).__name__}: {err}); {fix}",
            field="policy",
            value=str(path),
        ) from err
    size = ObservationBuilder(materials).size
    if size != payload.get("obs_size"):
        raise ConfigError(
            f"{path}: the policy observes {payload.get('obs_size')} numbers, this version "
            f"builds {size}; {fix}",
            field="obs_size",
            value=payload.get("obs_size"),
            allowed=str(size),
        )
    return ResidualPolicy(
        state,
        net_arch=net_arch,
        action=action,
        materials=materials,
        action_repeat=int(payload.get("action_repeat", 1)),
        adapt_grip=bool(payload.get("adapt_grip", False)),
    )


def default_policy_path() -> Path:
    """Where the shipped policy lies (inside the installed package)."""
    return Path(str(resources.files("adaptarm.policies") / "weights" / DEFAULT_POLICY))


def load_default_policy() -> ResidualPolicy:
    """The shipped residual policy that ``--controller mpc+rl`` runs.

    Returns:
        The policy.

    Raises:
        ConfigError: If the shipped file is missing or invalid (the message says how to fix it).
    """
    return load_policy(default_policy_path())
