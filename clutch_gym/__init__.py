"""clutch-gym: an automated dry clutch in launch and upshift, with thermal effects.

Importing the package registers the Gymnasium environments::

    import gymnasium
    env = gymnasium.make("clutch_gym:ClutchGym/LaunchUpshift-v0")
    venv = gymnasium.make_vec("clutch_gym:ClutchGym/Launch-v0", num_envs=64,
                              vectorization_mode="vector_entry_point")
"""

from gymnasium.envs.registration import register, registry

from clutch_gym.params import ClutchParams, ParameterError, load_params

__version__ = "0.1.0"

#: id -> (manoeuvre, max_episode_steps at 0.01 s)
ENV_IDS = {
    "ClutchGym/Launch-v0": ("launch", 500),
    "ClutchGym/Upshift-v0": ("upshift", 300),
    "ClutchGym/LaunchUpshift-v0": ("launch_upshift", 1000),
}

for _env_id, (_manoeuvre, _steps) in ENV_IDS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="clutch_gym.envs.clutch_env:ClutchEnv",
            vector_entry_point="clutch_gym.envs.vector_env:ClutchVectorEnv",
            max_episode_steps=_steps,
            kwargs={"manoeuvre": _manoeuvre},
        )

__all__ = ["ClutchParams", "ParameterError", "load_params", "ENV_IDS", "__version__"]
