"""The simulated caster world and the Gymnasium env ``ActiveCaster-v0``.

``import caster_env`` registers ``ActiveCaster-v0``::

    import gymnasium as gym
    import caster_env

    env = gym.make("ActiveCaster-v0", config={"n_casters": 4, "estimator": "coupled"})

The env module (and with it pymunk) is loaded only when an env is made.
"""

from gymnasium.envs.registration import register, registry

from caster_env.config import EnvConfig

ENV_ID = "ActiveCaster-v0"
MAX_EPISODE_STEPS = 500  # 10 s at the default 50 Hz control rate

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="caster_env.env:ActiveCasterEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "EnvConfig"]
