"""Policies: the Gymnasium environment over the closed loop, residual SAC, training.

Importing this package registers the environments with Gymnasium (their modules load on
``gym.make``):

* ``adaptarm/Residual-v0`` — :class:`adaptarm.policies.envs.ResidualEnv`;
* ``adaptarm/ResidualGoal-v0`` — :class:`adaptarm.policies.envs.ResidualGoalEnv`.
"""

import gymnasium as _gym

for _id, _entry in (
    ("adaptarm/Residual-v0", "adaptarm.policies.envs:ResidualEnv"),
    ("adaptarm/ResidualGoal-v0", "adaptarm.policies.envs:ResidualGoalEnv"),
):
    if _id not in _gym.registry:
        _gym.register(id=_id, entry_point=_entry)
