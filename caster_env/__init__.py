"""The simulated caster world and the Gymnasium env ``ActiveCaster-v0``.

``import caster_env`` registers ``ActiveCaster-v0``, a single env and its native vector form::

    import gymnasium as gym
    import caster_env

    env = gym.make("ActiveCaster-v0", config={"n_casters": 4, "estimator": "coupled"})
    envs = gym.make_vec("ActiveCaster-v0", num_envs=64, config={"n_casters": 4})

``make_vec`` builds :class:`caster_env.vector.ActiveCasterVectorEnv` (K worlds stepped
together); ``vectorization_mode="sync"`` or ``"async"`` gives Gymnasium's vector envs of single
ones instead. The env modules (and with them pymunk) are loaded only when an env is made.
"""

from gymnasium.envs.registration import register, registry

from caster_env.config import EnvConfig

ENV_ID = "ActiveCaster-v0"
MAX_EPISODE_STEPS = 500  # 10 s at the default 50 Hz control rate

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="caster_env.env:ActiveCasterEnv",
        vector_entry_point="caster_env.vector:ActiveCasterVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "EnvConfig"]
