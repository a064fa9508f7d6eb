"""LeRobot env plugin: the progressor-lerobot sim tasks as ``--env.type=progressor_sim``.

LeRobot's CLIs import this package (its distribution name starts with ``lerobot_env_``) before
parsing arguments. Importing it registers the env config with draccus and the gym id
``lerobot_env_progressor_sim/SimTask-v0``; both are cheap (MuJoCo and Meta-World load only when
an env is configured or built). The registration also runs in AsyncVectorEnv workers, which import
this package when they unpickle the env factory.
"""

from gymnasium.envs.registration import register, registry

from lerobot_env_progressor_sim.configuration_progressor_sim import ENV_TYPE, GYM_ID, ProgressorSimEnvConfig

if GYM_ID not in registry:
    register(id=GYM_ID, entry_point="lerobot_env_progressor_sim.gym_env:make_sim_env")

__all__ = ["ENV_TYPE", "GYM_ID", "ProgressorSimEnvConfig"]
