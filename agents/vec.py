"""A Gymnasium vector env as a Stable-Baselines3 ``VecEnv``: :func:`to_sb3`.

::

    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
    from agents.vec import to_sb3

    venv = VecNormalize(VecMonitor(to_sb3(gym.make_vec("ActiveCaster-v0", num_envs=64))))
    PPO("MlpPolicy", venv).learn(100_000)

The vector env steps all its envs in one call (``ActiveCaster-v0``'s native
:class:`~caster_env.vector.ActiveCasterVectorEnv`), where SB3's ``DummyVecEnv`` and
``SubprocVecEnv`` step single envs one by one or in processes. Gymnasium's ``SAME_STEP``
autoreset is SB3's convention: the step that ends an episode returns the next episode's first
observation, the last one goes into that env's ``info["terminal_observation"]``, its step info
(Gymnasium's ``final_info``) is the env's info and the new episode's reset info its
``reset_infos`` entry. Each env gets its own info dict, built from the vector env's arrays (an
array entry is that env's row of the step's array, never shared with another env or step), with
``TimeLimit.truncated`` as SB3 expects.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)


def to_sb3(vector_env: gym.vector.VectorEnv,
           info_keys: Iterable[str] | None = None) -> GymnasiumVecEnv:
    """``vector_env`` as an SB3 ``VecEnv`` (:class:`GymnasiumVecEnv`).

    Args:
        vector_env: a Gymnasium vector env with ``SAME_STEP`` autoreset (``NEXT_STEP`` would
            hand SB3 a step that is no step).
        info_keys: the info keys copied into each env's info dict (default: all); SB3's own
            keys (``terminal_observation``, ``TimeLimit.truncated``) are always there.
    """
    return GymnasiumVecEnv(vector_env, info_keys)


class GymnasiumVecEnv(VecEnv):
    """SB3's ``VecEnv`` interface over a Gymnasium vector env (module docstring).

    Args:
        vector_env: the vector env, autoreset ``SAME_STEP``.
        info_keys: as :func:`to_sb3`'s.
    """

    def __init__(self, vector_env: gym.vector.VectorEnv,
                 info_keys: Iterable[str] | None = None) -> None:
        mode = vector_env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"to_sb3 needs a vector env with SAME_STEP autoreset (SB3's "
                             f"terminal_observation), got metadata autoreset_mode={mode!r}")
        self.vector_env = vector_env
        self.info_keys = None if info_keys is None else tuple(info_keys)
        self.metadata = vector_env.metadata
        super().__init__(vector_env.num_envs, vector_env.single_observation_space,
                         vector_env.single_action_space)
        self._actions: np.ndarray | None = None

    # ---- the VecEnv interface ------------------------------------------------------------

    def reset(self) -> VecEnvObs:
        """Reset every env with the seeds and options set by :meth:`seed` and
        :meth:`set_options` (used once)."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options
        if any(o != options[0] for o in options):
            raise ValueError("set_options: a vector env resets its envs with one set of options")
        obs, info = self.vector_env.reset(seed=seeds, options=dict(options[0]) or None)
        self.reset_infos = self._split(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, terminated, truncated, info = self.vector_env.step(self._actions)
        dones = np.logical_or(terminated, truncated)
        infos = self._split(info, self.num_envs)
        if dones.any():
            final = self._split(info["final_info"], self.num_envs)
            for env in np.flatnonzero(dones).tolist():
                self.reset_infos[env] = infos[env]
                infos[env] = final[env]
                infos[env]["terminal_observation"] = info["final_obs"][env]
        cut = (truncated & ~terminated).tolist()
        for env, entry in enumerate(infos):
            entry["TimeLimit.truncated"] = cut[env]
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.vector_env.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next reset: env ``k`` gets ``seed + k`` (a random base when
        ``None``)."""
        return super().seed(seed)

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each env's frame, where the vector env draws envs one by one (``render_env``)."""
        draw = getattr(self.vector_env.unwrapped, "render_env", None)
        if draw is None or self.render_mode != "rgb_array":
            return [None] * self.num_envs
        return [draw(env) for env in range(self.num_envs)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The vector env's attribute, once per env asked for (the envs share their settings)."""
        value = getattr(self.vector_env, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the vector env (so of every env: they share their settings)."""
        if list(self._get_indices(indices)) != list(range(self.num_envs)):
            raise ValueError("set_attr of some envs only: a vector env's envs share their "
                             "attributes")
        setattr(self.vector_env, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of the vector env once, its result given for every env asked for."""
        result = getattr(self.vector_env, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        """``False``: the envs of a vector env carry no single-env wrappers."""
        return [False for _ in self._get_indices(indices)]

    # ---- info ----------------------------------------------------------------------------

    def _split(self, info: dict[str, Any], count: int) -> list[dict[str, Any]]:
        """Gymnasium's dict of arrays (with ``_key`` masks) as one dict per env."""
        out: list[dict[str, Any]] = [{} for _ in range(count)]
        keys = info.keys() if self.info_keys is None else self.info_keys
        for key in keys:
            if key.startswith("_") or key in ("final_obs", "final_info") or key not in info:
                continue
            value = info[key]
            mask = info.get("_" + key)
            envs = range(count) if mask is None else _true_rows(mask)
            if isinstance(value, dict):
                parts = GymnasiumVecEnv._split(_All(), value, count)
                for env in envs:
                    out[env][key] = parts[env]
            elif isinstance(value, np.ndarray) and value.ndim > 1:
                for env in envs:
                    out[env][key] = value[env]
            else:
                items = value.tolist() if isinstance(value, np.ndarray) else list(value)
                for env in envs:
                    out[env][key] = items[env]
        return out


def _true_rows(mask: np.ndarray) -> Sequence[int]:
    """The envs a ``_key`` mask marks (in Python: cheaper than numpy for a few envs)."""
    flags = mask.tolist()
    return range(len(flags)) if all(flags) else [env for env, on in enumerate(flags) if on]


class _All:
    """What :meth:`GymnasiumVecEnv._split` reads of nested dicts: every key."""

    info_keys = None
