"""Policies: the Gymnasium environment over the closed loop, residual SAC, training.

Importing this package registers the environments with Gymnasium (their modules load on
``gym.make``):

* ``adaptarm/Residual-v0`` — :class:`adaptarm.policies.envs.ResidualEnv`;
* ``adaptarm/ResidualGoal-v0`` — :class:`adaptarm.policies.envs.ResidualGoalEnv`;
* ``adaptarm/Direct-v0`` — :class:`adaptarm.policies.direct.DirectEnv` (the policy drives the
  arm itself: the seed's from-scratch setting);
* ``adaptarm/DirectGoal-v0`` — :class:`adaptarm.policies.direct.DirectGoalEnv`.
"""

import gymnasium as _gym

for _id, _entry in (
    ("adaptarm/Residual-v0", "adaptarm.policies.envs:ResidualEnv"),
    ("adaptarm/ResidualGoal-v0", "adaptarm.policies.envs:ResidualGoalEnv"),
    ("adaptarm/Direct-v0", "adaptarm.policies.direct:DirectEnv"),
    ("adaptarm/DirectGoal-v0", "adaptarm.policies.direct:DirectGoalEnv"),
):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point=_entry)
