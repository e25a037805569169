"""``gym.make_vec("ActiveCaster-v0", num_envs=K)``: K envs stepped together, natively.

:class:`ActiveCasterVectorEnv` is the registered ``vector_entry_point`` of ``ActiveCaster-v0``.
Env ``k`` of it runs the episodes of :class:`~caster_env.env.ActiveCasterEnv`: reset with
``seed=s`` it gives, under the same actions, the observations, rewards and episode ends of
``gym.make("ActiveCaster-v0")`` reset with ``seed=s + k`` (to rounding in the batched
estimator's sums; ``tests/caster_env/test_vector.py`` checks whole episodes). What it batches:

* the physics: all K worlds in one pymunk Space (:class:`~caster_env.physics.CasterWorlds`),
  every body written and read in one ``pymunk.batch`` call each way per control step;
* the encoders, the observation, the rewards and the episode ends, in numpy over the envs;
* the online estimator, through its batched form where it has one (the default ``steering``,
  :class:`~estimation.steering_batch.BatchedSteeringEstimator`, and ``coupled``), else a loop
  over K single ones (:class:`~estimation.batched.LoopedEstimators`: ``paper``,
  ``decentralized``, ``none``, ``oracle``, any registered estimator, and every estimator under
  a pose latency);
* the pose sensors' due times; only the due sensors draw, each from its own env's stream.

Each env's random stream is its own (``reset(seed=s)`` seeds env ``k`` with ``s + k``), drawn in
the single env's order. The time limit is the env's own (``max_episode_steps``, the
registration's 500 by default), since ``make_vec`` gives a vector entry point no wrappers.
Autoreset is Gymnasium's ``SAME_STEP``: the step that ends an episode returns the next
episode's first observation, with ``info["final_obs"]`` and ``info["final_info"]`` of the one
that ended (the convention of ``SyncVectorEnv(autoreset_mode=SAME_STEP)``, and SB3's
``terminal_observation``: :func:`agents.vec.to_sb3`). ``info`` is a dict of arrays with an env
axis and a ``_key`` mask per key, the single env's keys, the truth included.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from caster_env import MAX_EPISODE_STEPS
from caster_env.config import EnvConfig
from caster_env.env import (
    check_reset_options,
    draw_episode,
    make_env_estimator,
    observation_bounds,
)
from caster_env.physics import CasterWorlds
from caster_env.rewards import StepOutcome, reward_terms, total_reward
from caster_env.sensors import PoseSensors
from estimation.base import finite_array
from estimation.batched import BatchedEstimator, LoopedEstimators, batched_form
from estimation.kinematics import FloatArray, inverse_jacobian, wrap_angle
from estimation.sensor_model import read_encoders


class ActiveCasterVectorEnv(VectorEnv):
    """K ``ActiveCaster-v0`` envs of one config, stepped together (module docstring).

    Args:
        num_envs: K, at least 1.
        config: a dict of :class:`~caster_env.config.EnvConfig` fields or an ``EnvConfig``.
        render_mode: ``None``, ``"rgb_array"`` or ``"human"`` (env 0 in a window).
        max_episode_steps: the time limit [control steps]; ``None``: none.
        render_envs: ``rgb_array`` frames show env 0 (1) or the first ``render_envs`` envs in a
            grid.
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 50,
                                "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self, num_envs: int = 1, config: EnvConfig | Mapping[str, Any] | None = None,
        render_mode: str | None = None, max_episode_steps: int | None = MAX_EPISODE_STEPS,
        render_envs: int = 1,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or (
                num_envs < 1):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (isinstance(max_episode_steps, bool) or not isinstance(
                max_episode_steps, (int, np.integer)) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be an integer >= 1 or None, "
                             f"got {max_episode_steps!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None, human or rgb_array, got {render_mode!r}")
        if isinstance(render_envs, bool) or not isinstance(render_envs, (int, np.integer)) or not (
                1 <= render_envs <= num_envs):
            raise ValueError(f"render_envs must be an integer in 1..num_envs, got {render_envs!r}")
        self.config = cfg = EnvConfig.from_mapping(config)
        self.num_envs = k = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode, self.render_envs = render_mode, int(render_envs)
        self.metadata = {**type(self).metadata, "render_fps": cfg.control_rate}
        self._geometry, self._noise = cfg.geometry, cfg.noise_model
        self._weights = cfg.reward_weights
        self._vertices = cfg.outline(None) if cfg.fixed_outline else None
        self._nominal = cfg.nominal_for(self._vertices) if self._vertices is not None else None
        n, a = self.n_casters, self.action_size = cfg.n_casters, cfg.action_size
        low, high = observation_bounds(cfg, self._vertices)
        self.single_observation_space = spaces.Box(low.astype(np.float32),
                                                   high.astype(np.float32), dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (a,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, k)
        self.action_space = batch_space(self.single_action_space, k)
        self._obs_low = self.single_observation_space.low
        self._obs_high = self.single_observation_space.high
        self._n_substeps, self._control_dt = cfg.n_substeps, cfg.control_dt
        self._steering_offset = self._noise.steering_offset  # [rad]
        self._twist_scale = np.array([cfg.max_speed, cfg.max_speed, cfg.max_yaw_rate])
        self._rngs: list[np.random.Generator | None] = [None] * k
        self._sensors = PoseSensors(
            k, rate=cfg.pose_rate, position_std=cfg.pose_position_std,
            heading_std=cfg.pose_heading_std, latency=cfg.pose_latency,
            dropout_probability=cfg.pose_dropout, outlier_probability=cfg.pose_outlier,
            outlier_scale=cfg.pose_outlier_scale)
        self._estimators = self._make_estimators()
        # per env: the episode's constants and the state of its step
        self._vertices_now: list[FloatArray | None] = [None] * k
        self._true, self._nominal_now = np.zeros((k, n, 2)), np.zeros((k, n, 2))
        self._start, self._goal = np.zeros((k, 3)), np.zeros((k, 3))
        self._action, self._commands = np.zeros((k, a)), np.zeros((k, n, 2))
        self._error, self._steps = np.zeros(k), np.zeros(k, dtype=np.int64)
        self._reading, self._phi = np.zeros((k, 3 * n)), np.zeros((k, n))
        self._pose, self._arrived = np.zeros((k, 3)), np.zeros(k, bool)
        self._worlds: CasterWorlds | None = None
        self._renderer: Any = None
        self._frames: Any = None  # render_env's canvas

    def _make_estimators(self) -> BatchedEstimator:
        """The config's estimator for every env: its batched form, else a loop of single ones."""
        cfg = self.config
        form = batched_form(cfg.estimator) if cfg.pose_latency == 0 else None
        if form is not None:
            return form(cfg.geometry, self.num_envs, cfg.n_casters, self._noise)

        def make(env: int, nominal: FloatArray, initial_pose: FloatArray):
            return make_env_estimator(cfg, nominal, self._true[env], initial_pose)

        return LoopedEstimators(make, self.num_envs, cfg.n_casters)

    # ---- episodes ------------------------------------------------------------------------

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start episodes: in every env, or in those of ``options["reset_mask"]`` (K bools).

        Args:
            seed: env ``k`` is seeded with ``seed + k`` (an int), or with ``seed[k]`` (a list;
                ``None`` keeps that env's stream); ``None`` keeps every stream (fresh streams
                on the first reset).
            options: the single env's reset options (:data:`~caster_env.env.RESET_OPTIONS`),
                for every env reset, and ``reset_mask``.
        """
        opts = dict(options or {})
        mask = np.asarray(opts.pop("reset_mask", np.ones(self.num_envs, bool)))
        if mask.shape != (self.num_envs,) or mask.dtype != bool:
            raise ValueError(f"reset_mask must be {self.num_envs} bools, got {mask!r}")
        opts = check_reset_options(opts)
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [None if seed is None else int(seed) + k for k in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must be an int or {self.num_envs} seeds, got {seed!r}")
        if self._worlds is None and not mask.all():
            raise ValueError("the first reset must reset every env (reset_mask all True)")
        envs = np.flatnonzero(mask)
        for k in envs.tolist():
            if seeds[k] is not None or self._rngs[k] is None:
                self._rngs[k], _ = seeding.np_random(seeds[k])
        self._begin(envs, opts)
        obs = self._observation()
        info = self._info(self._no_terms(), np.zeros(self.num_envs, bool), mask)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _begin(self, envs: np.ndarray, opts: dict[str, Any]) -> None:
        """New episodes in the envs ``envs``: draw them, build their worlds, sense once."""
        cfg = self.config
        episodes = [draw_episode(cfg, self._rngs[k], self._vertices, self._nominal, opts)
                    for k in envs.tolist()]
        specs, loads = [e.spec for e in episodes], [e.loads for e in episodes]
        if self._worlds is None:
            self._worlds = CasterWorlds(specs)
        else:
            self._worlds.replace(envs.tolist(), specs, loads)
        for k, episode in zip(envs.tolist(), episodes, strict=True):
            self._vertices_now[k] = episode.vertices
            self._true[k], self._nominal_now[k] = episode.true_positions, episode.nominal
            self._start[k], self._goal[k] = episode.start, episode.goal
        self._sensors.restart(envs.tolist(), [self._rngs[k] for k in envs.tolist()])
        self._estimators.start(envs.tolist(), self._nominal_now[envs],
                               np.array([e.estimate_start for e in episodes]))
        self._action[envs] = 0.0
        self._commands[envs] = 0.0
        self._steps[envs] = 0
        self._sense(envs)
        self._error[envs] = _pose_error(self._pose[envs], self._goal[envs], cfg.heading_scale)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, FloatArray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Apply one action per env for one control step; envs whose episode ends start the
        next one (``SAME_STEP`` autoreset)."""
        worlds = self._worlds
        if worlds is None:
            raise RuntimeError("call reset() before step()")
        cfg, k = self.config, self.num_envs
        self._set_actions(actions)
        worlds.step(self._wheel_commands(), self._n_substeps)
        self._sense(slice(None))
        pose, goal = self._pose, self._goal
        distance, heading = _goal_error(pose, goal)  # [m], [rad]
        turn = np.abs(heading)  # [rad] the heading error's size
        error = distance + cfg.heading_scale * turn
        success = (distance <= cfg.success_distance) & (turn <= cfg.success_angle)
        start = self._start
        left = _hypot(pose[:, 0] - start[:, 0], pose[:, 1] - start[:, 1]) > cfg.arena_radius
        slip = worlds.slip.reshape(k, -1)
        outcome = StepOutcome(self._error, error, self._action, slip, success, left)
        self._error = error
        terms = reward_terms(outcome)
        rewards = total_reward(terms, self._weights)
        self._steps += 1
        terminated = success | left
        truncated = (np.zeros(k, bool) if self.max_episode_steps is None
                     else self._steps >= self.max_episode_steps)
        info = self._info(terms, success, np.ones(k, bool), slip)
        obs = self._observation()
        done = terminated | truncated
        if done.any():
            envs = np.flatnonzero(done)
            final_obs = np.full(k, None, dtype=object)
            for env in envs.tolist():
                final_obs[env] = obs[env].copy()
            final_info = _copy_info(info, done)
            self._begin(envs, {})
            obs[envs] = self._observation()[envs]
            _reset_rows(info, self._info(self._no_terms(), np.zeros(k, bool), done), envs)
            info.update(final_obs=final_obs, _final_obs=done.copy(), final_info=final_info,
                        _final_info=done.copy())
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminated, truncated, info

    def _no_terms(self) -> dict[str, FloatArray]:
        """The reward terms of a reset: zeros."""
        return {name: np.zeros(self.num_envs) for name in self._weights}

    @property
    def worlds(self) -> CasterWorlds:
        """Every env's physics world (the truth: never give it to a controller)."""
        if self._worlds is None:
            raise RuntimeError("call reset() before reading the worlds")
        return self._worlds

    # ---- one step's pieces ----------------------------------------------------------------

    def _set_actions(self, actions: np.ndarray) -> None:
        a = np.asarray(actions, dtype=float)
        if a.shape != self._action.shape:
            raise ValueError(f"actions must have shape {self._action.shape}, got {a.shape}")
        if not finite_array(a):
            env, index = (int(v[0]) for v in np.nonzero(~np.isfinite(a)))
            raise ValueError(f"actions has a non-finite value {a[env, index]} at env {env}, "
                             f"index {index}")
        self._action = np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip, in fewer calls

    def _wheel_commands(self) -> FloatArray:
        """Wheel-rate commands ``(K, N, 2)`` [rad/s] of the current actions (a new array)."""
        limit, k = self.config.max_wheel_speed, self.num_envs
        if self.config.action_mode == "wheels":
            self._commands = self._action.reshape(k, -1, 2) * limit
            return self._commands
        twist = self._action * self._twist_scale
        positions = self._estimates[2]
        jinv = inverse_jacobian(self._geometry, positions[..., 0], positions[..., 1], self._phi)
        rates = np.einsum("knij,kj->kni", jinv, twist)[..., :2]
        peak = np.abs(rates).reshape(k, -1).max(axis=1)
        scale = np.where(peak <= limit, 1.0, limit / np.where(peak > 0, peak, 1.0))
        self._commands = np.where((peak <= limit)[:, None, None], rates,
                                  rates * scale[:, None, None])
        return self._commands

    def _sense(self, envs: np.ndarray | slice) -> None:
        """Read the sensors of the envs ``envs``, run their estimators on what they give."""
        worlds, est = self._worlds, self._estimators
        angles = worlds.joint_angles[envs].reshape(-1, 3 * self.n_casters)
        if not finite_array(angles):
            raise ValueError("joint_angles must be finite")
        reading = read_encoders(angles, self.config.counts_per_rev)
        self._reading[envs] = reading
        # measured steering angles [rad], centred in their count as the estimators take them
        self._phi[envs] = reading[:, 2::3] + self._steering_offset
        pose = worlds.pose[envs]  # TRUE pose, for the sensor and the reward only
        self._pose[envs] = pose
        samples, arrived = self._sensors.sample(worlds.time[envs], pose, envs)
        est.predict(reading, self._control_dt, envs)
        est.update(samples, arrived, envs)
        self._arrived[envs] = arrived
        self._estimates = est.views()

    def _observation(self) -> np.ndarray:
        """``(K, 7 + 6N + A)`` float32, as :meth:`ActiveCasterEnv._observation` computes each
        row (the same operations, the same bits)."""
        n = self.n_casters
        pose, twist, positions, std = self._estimates
        x, y, heading = pose[:, 0], pose[:, 1], pose[:, 2]
        dx, dy = self._goal[:, 0] - x, self._goal[:, 1] - y
        c, s = np.cos(heading), np.sin(heading)
        turn = self._goal[:, 2] - heading
        obs = np.empty((self.num_envs, self._obs_low.size))
        obs[:, 0], obs[:, 1] = c * dx + s * dy, c * dy - s * dx
        obs[:, 2], obs[:, 3] = np.sin(turn), np.cos(turn)
        obs[:, 4:7] = twist
        obs[:, 7:7 + 2 * n:2], obs[:, 8:7 + 2 * n:2] = np.sin(self._phi), np.cos(self._phi)
        obs[:, 7 + 2 * n:7 + 4 * n] = positions.reshape(self.num_envs, -1)
        obs[:, 7 + 4 * n:7 + 6 * n] = std.reshape(self.num_envs, -1)
        obs[:, 7 + 6 * n:] = self._action
        out = obs.astype(np.float32)
        return np.minimum(np.maximum(out, self._obs_low, out=out), self._obs_high, out=out)

    def _info(self, terms: Mapping[str, FloatArray], success: np.ndarray, mask: np.ndarray,
              slip: FloatArray | None = None) -> dict[str, Any]:
        """The single env's info of every env, as arrays with an env axis and ``_key`` masks
        (``mask``: the envs it is for)."""
        worlds, k = self._worlds, self.num_envs
        slip = worlds.slip.reshape(k, -1) if slip is None else slip
        pose, twist, positions, std = self._estimates
        info: dict[str, Any] = {
            "true_positions": self._true.copy(),
            "nominal_positions": self._nominal_now.copy(),
            "estimated_positions": positions.copy(),  # kept by the estimator until they change
            "position_std": std.copy(),
            "pose": self._pose.copy(),
            "estimated_pose": pose,  # new every step
            "estimated_twist": twist,
            "goal": self._goal.copy(),
            "is_success": success,
            "slip": slip.reshape(k, -1, 2),
            "internal_force": worlds.internal_force,
            "reward_terms": {name: np.asarray(value, float) for name, value in terms.items()},
            "wheel_commands": self._commands.copy(),
            "encoders": self._reading.copy(),
            "pose_sample": self._arrived.copy(),
            "time": worlds.time.copy(),
        }
        return _with_masks(info, mask)

    # ---- rendering -----------------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        """Env 0 (``human``: in a window), or with ``render_envs > 1`` (``rgb_array``) a grid of
        the first ``render_envs`` envs, row by row."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to make_vec()")
            return None
        if self._worlds is None:
            raise RuntimeError("call reset() before render()")
        from caster_env.rendering import WINDOW_SIZE, Renderer  # pygame loads only when rendering

        shown = 1 if self.render_mode == "human" else self.render_envs
        columns = math.ceil(math.sqrt(shown))
        rows = math.ceil(shown / columns)
        if self._renderer is None:
            size = WINDOW_SIZE if shown == 1 else max(WINDOW_SIZE // columns, 150)
            self._renderer = Renderer(self.render_mode, self.config.arena_radius,
                                      fps=self.metadata["render_fps"], size=size)
        frames = [self._renderer.draw(self._scene(env)) for env in range(shown)]
        if self.render_mode == "human":
            return None
        if shown == 1:
            return frames[0]
        size = frames[0].shape[0]
        grid = np.full((rows * size, columns * size, 3), 255, dtype=np.uint8)
        for env, frame in enumerate(frames):
            row, column = divmod(env, columns)
            grid[row * size:(row + 1) * size, column * size:(column + 1) * size] = frame
        return grid

    def render_env(self, env: int) -> np.ndarray:
        """Env ``env``'s frame as an RGB array (whatever the render mode)."""
        from caster_env.rendering import Renderer  # pygame loads only when rendering

        if self._worlds is None:
            raise RuntimeError("call reset() before render_env()")
        if not 0 <= env < self.num_envs:
            raise ValueError(f"env must lie in 0..{self.num_envs - 1}, got {env!r}")
        if self._frames is None:
            self._frames = Renderer("rgb_array", self.config.arena_radius)
        return self._frames.draw(self._scene(env))

    def _scene(self, env: int) -> Any:
        from caster_env.rendering import Scene

        pose, _, positions, std = self._estimates
        return Scene(
            vertices=self._vertices_now[env], pose=self._pose[env], goal=self._goal[env],
            start=self._start[env], true_positions=self._true[env],
            estimated_positions=positions[env], position_std=std[env],
            estimated_pose=pose[env], joint_angles=self._worlds.joint_angles[env],
            geometry=self._geometry, arena_radius=self.config.arena_radius,
        )

    def close(self, **kwargs: Any) -> None:
        """Close the render window, if any (safe to call twice)."""
        for renderer in (self._renderer, self._frames):
            if renderer is not None:
                renderer.close()
        self._renderer = self._frames = None
        self.closed = True

    def __reduce__(self) -> Any:
        raise TypeError("an ActiveCasterVectorEnv cannot be pickled (its worlds live in "
                        "Chipmunk); make a new one")


def _goal_error(pose: FloatArray, goal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`caster_env.rewards.goal_error` of every row: distances [m], wrapped heading
    errors [rad]."""
    return (_hypot(goal[:, 0] - pose[:, 0], goal[:, 1] - pose[:, 1]),
            wrap_angle(goal[:, 2] - pose[:, 2]))


def _pose_error(pose: FloatArray, goal: FloatArray, heading_scale: float) -> FloatArray:
    """:func:`caster_env.rewards.pose_error` of every row [m]."""
    distance, heading = _goal_error(pose, goal)
    return distance + heading_scale * np.abs(heading)


def _hypot(x: FloatArray, y: FloatArray) -> FloatArray:
    """``math.hypot`` of every pair, to rounding (numpy's ``hypot`` may differ in the last
    bit)."""
    return np.hypot(x, y)


def _with_masks(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """``info`` with a ``_key`` mask beside every key (nested dicts too), Gymnasium's vector
    convention (the masks are rows of one new array)."""
    masks = np.empty((len(info), mask.size), bool)
    masks[:] = mask
    out: dict[str, Any] = {}
    for row, (key, value) in enumerate(info.items()):
        out[key] = _with_masks(value, mask) if isinstance(value, dict) else value
        out["_" + key] = masks[row]
    return out


def _copy_info(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """A copy of ``info`` whose masks are ``mask`` (the ``final_info`` of the envs that ended)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            out[key] = mask.copy()
        elif isinstance(value, dict):
            out[key] = _copy_info(value, mask)
        else:
            out[key] = value.copy()
    return out


def _reset_rows(info: dict[str, Any], reset: dict[str, Any], envs: np.ndarray) -> None:
    """Put the rows ``envs`` of the reset info ``reset`` into ``info`` (in place)."""
    for key, value in reset.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            _reset_rows(info[key], value, envs)
        else:
            info[key][envs] = value[envs]
