"""armrl from Python: the robot-arm tasks of armrl (rapier physics, robots from URDF) as
Gymnasium environments, stepped by the same Rust code as `armrl train`'s actors.

Importing the package registers:

- ``armrl/Pusher-v0`` (`armrl.envs.PusherEnv`): keywords of the experiment file's
  ``env.pusher`` section, e.g. ``object="cube", control="joint_velocity", start="near",
  features="simple"``;
- ``armrl/TorqueReacher-v0`` (`armrl.envs.TorqueReacherEnv`): keywords of ``env.reacher``,
  e.g. ``observation="image", safety="reactive"``, and ``frame_stack``.

``gymnasium.make("armrl:armrl/Pusher-v0")`` imports the package on its own.

``armrl.load_policy(RUN_DIR or checkpoint)`` returns a trained policy as a callable
``obs -> action``; ``armrl.eval(RUN_DIR)`` mirrors ``armrl eval``;
``armrl.evaluate(act, env)`` runs any policy on the same evaluation seeds.
"""

import gymnasium

from ._native import __version__
from .envs import ArmrlEnv, PusherEnv, TorqueReacherEnv
from .policy import Policy, eval, evaluate, load_policy

__all__ = [
    "ArmrlEnv", "Policy", "PusherEnv", "TorqueReacherEnv", "__version__", "eval", "evaluate", "load_policy", "register_envs",
]

#: The environments this package registers with Gymnasium, by id.
ENV_IDS = {
    "armrl/Pusher-v0": "armrl.envs:PusherEnv",
    "armrl/TorqueReacher-v0": "armrl.envs:TorqueReacherEnv",
}


def register_envs() -> None:
    """Registers armrl's environments with Gymnasium (done on import; again is harmless)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            # The tasks truncate their own episodes (episode_steps): no TimeLimit on top.
            gymnasium.register(id=env_id, entry_point=entry_point)


register_envs()
