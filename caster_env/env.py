"""``ActiveCaster-v0``: drive an object on active casters at unmeasured positions to a goal pose."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from caster_env.config import FIXED_ESTIMATORS, EnvConfig
from caster_env.physics import CasterWorld, WorldSpec, wheel_loads
from caster_env.rewards import StepOutcome, is_success, pose_error, reward_terms, total_reward
from caster_env.scalar import all_finite
from caster_env.sensors import Encoders, PoseSensor
from caster_env.shapes import validate_casters
from estimation.base import CasterEstimator
from estimation.factory import make_estimator, with_pose_latency
from estimation.fixed import FixedPositionFilter
from estimation.kinematics import FloatArray, stacked_inverse_jacobian
from estimation.simulate import displaced_positions

RESET_OPTIONS = ("goal", "true_positions", "initial_pose", "initial_phi")
"""Per-episode overrides accepted by :meth:`ActiveCasterEnv.reset` (``options=...``)."""

REPLAY_LIMIT = 100_000
"""Actions of an episode kept for pickling it (33 min at 50 Hz); a longer episode is not
replayable, and pickling it mid-episode raises ``ValueError``."""

_PLACEMENT_TRIES = 100  # uniform placements drawn before giving up on a crowded layout


class ActiveCasterEnv(gym.Env[np.ndarray, np.ndarray]):
    """An object carried by N double-wheel active casters, driven to a goal pose.

    ## Description

    N double-wheel active casters (Ohara, Lee, Okamoto, "Parameter Estimation Experiment and
    Development of Decentralized Caster Modules") are bolted under an object of some outline at
    positions that differ from their nominal ones by an unknown placement error. A Pymunk world
    (:mod:`caster_env.physics`) simulates the object, the caster links on passive pivots and the
    wheels with friction-limited contact. The agent sees what a real system would: quantised
    encoders and a noisy, sparse external pose sensor, fused online by a caster-position
    estimator (:mod:`estimation`); it never sees the true positions. The task: bring the object
    to a goal pose within 2 cm and 2 deg.

    One env step is one control step (``control_rate``, 50 Hz by default): the action becomes
    wheel-rate commands, the world runs ``physics_rate / control_rate`` substeps (500 Hz
    physics), the encoders are read, the pose sensor delivers a sample when one is due, and the
    estimator predicts (encoders) and updates (pose sample or nothing).

    ## Action Space

    ``Box(-1, 1, (A,), float32)``. Out-of-range finite values are clipped to the box; NaN/inf
    raise ``ValueError`` naming the index, a wrong shape raises ``ValueError``.

    * ``action_mode="wheels"`` (default), ``A = 2N``: ``(theta_L_dot_0, theta_R_dot_0, ...)``
      commanded wheel rates as fractions of ``max_wheel_speed``.
    * ``action_mode="twist"``, ``A = 3``: object twist ``(vx, vy, w)`` in the object frame as
      fractions of ``(max_speed, max_speed, max_yaw_rate)``, turned into wheel rates by eq. (2)
      with the ESTIMATED positions and the MEASURED steering angles (the wheel rates are scaled
      down together when one would exceed ``max_wheel_speed``).

    ## Observation Space

    ``Box(low, high, (7 + 6N + A,), float32)``; values outside the bounds (reached only if an
    estimate diverges) are clipped to them. Everything is estimated or measured:

    | Index            | Observation                                              | Min    | Max   |
    |------------------|----------------------------------------------------------|--------|-------|
    | 0, 1             | goal position minus estimated position, object frame [m] | -2 R_a | 2 R_a |
    | 2, 3             | sin, cos of the heading error (goal - estimated)         | -1     | 1     |
    | 4, 5, 6          | estimated twist vx, vy [m/s], w [rad/s]                  | -v, -w | v, w  |
    | 7 + 2i, 8 + 2i   | sin, cos of caster i's measured steering angle           | -1     | 1     |
    | 7 + 2N + 2i, +1  | estimated position (a_i, b_i) [m]                        | -P     | P     |
    | 7 + 4N + 2i, +1  | std of the estimated position [m]                        | 0      | S     |
    | 7 + 6N + k       | previous action (clipped)                                | -1     | 1     |

    ``R_a = arena_radius``; ``v = 2 r max_wheel_speed``; ``w = v / l``; ``P`` = the object's
    radius + 1 m; ``S = 10`` times the estimator's prior std (:attr:`EnvConfig.prior_std`).

    ## Rewards

    ``sum(weight * term)`` over :data:`caster_env.rewards.REWARD_TERMS`, all on the TRUE pose:
    ``progress`` (decrease of distance + ``heading_scale`` x |heading error| [m], weight
    ``progress_weight``), ``effort`` (mean squared action, ``-effort_weight``), ``slip`` (mean
    wheel slip speed [m/s], ``-slip_weight``), ``success`` (``+success_bonus``), ``out_of_arena``
    (``-out_of_arena_penalty``). The unweighted terms are in ``info["reward_terms"]``.

    ## Starting State

    Drawn from ``np_random`` at every reset, in this order (an override in ``options`` still
    consumes its draws, so the other parameters do not move): a random outline if
    ``shape="random"`` without ``shape_seed``; the true positions (``placement``; a uniform
    draw that puts a caster off the object, makes two overlap or tips the object is redrawn);
    the start
    pose ``(0, 0, U(-pi, pi))``; each link angle ``U(-pi, pi)``; the goal at a distance
    ``U(goal_distance)`` in a direction ``U(-pi, pi)`` with heading ``start + U(goal_turn)``; the
    estimator's initial pose (the true start plus one pose-sensor noise draw, as a sensor
    reading taken before the start). Then the sensors run on ``np_random`` too.

    ``reset(options=...)`` overrides, per episode: ``goal`` ``(x, y, Phi)``, ``true_positions``
    ``(N, 2)`` (checked against the outline), ``initial_pose`` ``(x, y, Phi)``, ``initial_phi``
    ``(N,)``. Nothing else (the outline, the nominal positions and all settings are fixed by
    the config).

    ## Episode End

    Termination: success (TRUE pose within ``success_distance`` and ``success_angle`` of the
    goal) or leaving the arena (reference point farther than ``arena_radius`` from the start).
    Truncation: ``max_episode_steps`` of the registration (500 steps = 10 s).

    ## Info

    ``true_positions``, ``nominal_positions``, ``estimated_positions``, ``position_std`` (N x 2
    [m]), ``pose`` (true), ``estimated_pose``, ``estimated_twist``, ``goal``,
    ``is_success``, ``slip`` (N x 2 [m/s]), ``internal_force`` [N], ``reward_terms``,
    ``wheel_commands`` (N x 2 [rad/s]), ``encoders`` (the 3N readings the estimator got, in
    log column order [rad]), ``pose_sample`` (whether one arrived this step),
    ``time`` [s]. Everything else the world knows (true twist, wheel forces, motor power) is on
    :attr:`world`, read only when asked for, so the step stays lean. The arrays a step computes
    anew are handed out as they are, read-only (the env never changes them afterwards), and the
    episode's constants as copies; ``gym.make(..., copy_info=True)`` gives writable copies of
    all.

    ## Arguments

    ``gym.make("ActiveCaster-v0", config={...}, render_mode=None | "human" | "rgb_array",
    copy_info=False)``; ``config`` is a dict of :class:`~caster_env.config.EnvConfig` fields or
    an ``EnvConfig``. ``gym.make_vec("ActiveCaster-v0", num_envs=K, config={...})`` builds K of
    them stepped together (:class:`caster_env.vector.ActiveCasterVectorEnv`): env ``i`` of it
    reset with ``seed=s`` runs the episodes of this env reset with ``seed=s + i``.
    Pickling (and ``copy.deepcopy``) keeps the episode: the unpickled env rebuilds it from the
    random state at its reset, its options and the actions applied since, which the
    deterministic physics replays exactly (so it costs as much as the steps so far; the pygame
    window is not kept, rendering restarts on the next ``render``). The world itself cannot be
    restored mid-episode any other way. The actions are kept for :data:`REPLAY_LIMIT` steps of an
    episode: a longer one (no time limit) cannot be pickled before its next reset.

    ## Version History

    * v0: initial version.
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self, config: EnvConfig | Mapping[str, Any] | None = None, render_mode: str | None = None,
        copy_info: bool = False,
    ) -> None:
        self.config = cfg = EnvConfig.from_mapping(config)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None, human or rgb_array, got {render_mode!r}")
        if not isinstance(copy_info, bool):
            raise ValueError(f"copy_info must be True or False, got {copy_info!r}")
        self.render_mode, self.copy_info = render_mode, copy_info
        self.metadata = {**type(self).metadata, "render_fps": cfg.control_rate}
        self._geometry = cfg.geometry
        self._noise = cfg.noise_model
        self._weights = cfg.reward_weights
        self._vertices = cfg.outline(None) if cfg.fixed_outline else None
        self._nominal = cfg.nominal_for(self._vertices) if self._vertices is not None else None
        a = cfg.action_size
        self.action_space = spaces.Box(-1.0, 1.0, (a,), np.float32)
        low, high = observation_bounds(cfg, self._vertices)
        self.observation_space = spaces.Box(
            low.astype(np.float32), high.astype(np.float32), dtype=np.float32
        )
        self._obs_low, self._obs_high = self.observation_space.low, self.observation_space.high
        self._action = np.zeros(a)  # last applied (clipped) action
        self._action_floats = [0.0] * a
        self._twist_scale = np.array([cfg.max_speed, cfg.max_speed, cfg.max_yaw_rate])
        # per-step constants (config properties compute on every call)
        self._n_substeps, self._control_dt = cfg.n_substeps, cfg.control_dt
        self._steering_offset = self._noise.steering_offset  # [rad]
        self._world: CasterWorld | None = None
        self._replay: _Replay | None = None
        self._renderer: Any = None

    # ---- episode -------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: draw its parameters (see the class docstring), build the world."""
        super().reset(seed=seed)
        self._world = None  # a failed reset leaves no episode behind
        opts = check_reset_options(options)
        replay = _Replay(self.np_random.bit_generator.state, opts, self.action_space.shape[0])
        self._begin(opts)
        self._replay = replay
        info = self._info(dict.fromkeys(self._weights, 0.0), False)
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def _begin(self, opts: dict[str, Any]) -> None:
        """Draw the episode's parameters, build its world, sensors and estimator, sense once."""
        cfg, rng = self.config, self.np_random
        episode = draw_episode(cfg, rng, self._vertices, self._nominal, opts)
        self._vertices_now, self._nominal_now, self._true = (
            episode.vertices, episode.nominal, episode.true_positions)
        self._start, self._goal = episode.start, episode.goal
        self._start_floats, self._goal_floats = episode.start.tolist(), episode.goal.tolist()
        self._world = CasterWorld(episode.spec, loads=episode.loads)
        self._encoders = Encoders(cfg.counts_per_rev)
        self._pose_sensor = PoseSensor(
            rate=cfg.pose_rate, position_std=cfg.pose_position_std,
            heading_std=cfg.pose_heading_std, latency=cfg.pose_latency,
            dropout_probability=cfg.pose_dropout, outlier_probability=cfg.pose_outlier,
            outlier_scale=cfg.pose_outlier_scale, rng=rng,
        )
        self._estimator = make_env_estimator(cfg, episode.nominal, episode.true_positions,
                                             episode.estimate_start)
        self._action[:] = 0.0
        self._action_floats = [0.0] * self._action.size
        self._commands = np.zeros((cfg.n_casters, 2))  # wheel-rate commands [rad/s]
        self._sense()
        self._error = pose_error(self._pose_floats, self._goal_floats, cfg.heading_scale)

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one action for one control step."""
        world = self._world
        if world is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        self._set_action(action)
        self._replay.record(self._action)
        world.step(self._wheel_commands(), self._n_substeps)
        self._sense()
        pose = self._pose_floats
        error = pose_error(pose, self._goal_floats, cfg.heading_scale)
        success = is_success(pose, self._goal_floats, cfg.success_distance, cfg.success_angle)
        x0, y0, _ = self._start_floats
        left = math.hypot(pose[0] - x0, pose[1] - y0) > cfg.arena_radius
        outcome = StepOutcome(self._error, error, self._action_floats, world.slip_floats(),
                              success, left)
        self._error = error
        terms = reward_terms(outcome)
        reward = total_reward(terms, self._weights)
        info = self._info(terms, success)
        if self.render_mode == "human":
            self.render()
        return self._observation(), reward, success or left, False, info

    @property
    def world(self) -> CasterWorld:
        """The current episode's physics world (the truth: never give it to a controller)."""
        if self._world is None:
            raise RuntimeError("call reset() before reading the world")
        return self._world

    # ---- one step's pieces ----------------------------------------------------------------

    def _set_action(self, action: np.ndarray) -> None:
        a = np.asarray(action, dtype=float)
        if a.shape != self._action.shape:
            raise ValueError(f"action must have shape {self._action.shape}, got {a.shape}")
        flat = a.tolist()
        if not all_finite(flat):
            bad = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ValueError(f"action has a non-finite value {a[bad]} at index {bad}")
        self._action_floats = [-1.0 if v < -1.0 else (1.0 if v > 1.0 else v) for v in flat]
        self._action = np.array(self._action_floats)  # clipped

    def _wheel_commands(self) -> FloatArray:
        """Wheel-rate commands ``(N, 2)`` [rad/s] for the current action (a new array)."""
        limit = self.config.max_wheel_speed
        if self.config.action_mode == "wheels":
            self._commands = self._action.reshape(-1, 2) * limit
            return self._commands
        twist = self._action * self._twist_scale
        jinv = stacked_inverse_jacobian(self._geometry, self._est_positions, self._phi)
        rates = (jinv @ twist).reshape(-1, 3)[:, :2]
        peak = float(np.abs(rates).max())
        self._commands = rates if peak <= limit else rates * (limit / peak)
        return self._commands

    def _sense(self) -> None:
        """Read the sensors, run the estimator on what they give, keep its estimates."""
        world, est = self._world, self._estimator
        self._reading = self._encoders.read_floats(world.joint_angle_floats())
        # measured steering angles [rad], centred in their count as the estimators take them
        self._phi = self._reading[2::3] + self._steering_offset
        self._pose = world.pose  # TRUE pose, for the sensor and the reward only
        self._pose_floats = self._pose.tolist()
        sample = self._pose_sensor.sample(world.time, self._pose)
        est.predict(self._reading, self._control_dt)
        est.update(sample)
        self._pose_arrived = sample is not None
        self._est_pose, self._est_twist = est.pose, est.twist
        self._est_positions, self._est_std = est.positions, est.position_std

    def _observation(self) -> np.ndarray:
        """A fresh float32 array, clipped to the bounds after the cast (the same numbers as
        clipping before it, to the float64 bounds)."""
        gx, gy, goal_heading = self._goal_floats
        x, y, heading = self._est_pose.tolist()
        dx, dy = gx - x, gy - y
        c, s = math.cos(heading), math.sin(heading)
        turn = goal_heading - heading
        # R(-heading) (dx, dy), sin and cos of the heading error, twist, steering, positions
        values = [c * dx + s * dy, c * dy - s * dx, math.sin(turn), math.cos(turn)]
        values += self._est_twist.tolist()
        for phi in self._phi.tolist():
            values += (math.sin(phi), math.cos(phi))
        values += self._est_positions.ravel().tolist()
        values += self._est_std.ravel().tolist()
        values += self._action_floats
        obs = np.array(values, np.float32)
        return np.minimum(np.maximum(obs, self._obs_low, out=obs), self._obs_high, out=obs)

    def _info(self, terms: dict[str, float], success: bool) -> dict[str, Any]:
        """The step's info: arrays the env never changes afterwards, read-only, or writable
        copies with ``copy_info``."""
        world = self._world
        info = {
            "true_positions": self._true,
            "nominal_positions": self._nominal_now,
            "estimated_positions": self._est_positions,
            "position_std": self._est_std,
            "pose": self._pose,
            "estimated_pose": self._est_pose,
            "estimated_twist": self._est_twist,
            "goal": self._goal,
            "is_success": success,
            "slip": world.slip,
            "internal_force": world.internal_force,
            "reward_terms": terms,
            "wheel_commands": self._commands,
            "encoders": self._reading,
            "pose_sample": self._pose_arrived,
            "time": world.time,
        }
        for key in _EPISODE_ARRAYS:  # else shared by the episode's steps
            info[key] = info[key].copy()
        if self.copy_info:
            for key in (*_ENV_ARRAYS, *_ESTIMATES):
                info[key] = info[key].copy()
            return info
        for key in _ENV_ARRAYS:
            info[key].setflags(write=False)
        for key in _ESTIMATES:  # the estimator may keep its arrays: hand out read-only views
            view = info[key] = info[key].view()
            view.setflags(write=False)
        return info

    # ---- rendering, pickling --------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        """Draw the current state: an RGB array (``rgb_array``), a window (``human``), or None."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to make()")
            return None
        if self._world is None:
            raise RuntimeError("call reset() before render()")
        from caster_env.rendering import Renderer, Scene  # pygame loads only when rendering

        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, self.config.arena_radius,
                                      fps=self.metadata["render_fps"])
        scene = Scene(
            vertices=self._vertices_now, pose=self._pose, goal=self._goal,
            start=self._start, true_positions=self._true, estimated_positions=self._est_positions,
            position_std=self._est_std, estimated_pose=self._est_pose,
            joint_angles=np.array(self._world.joint_angles), geometry=self._geometry,
            arena_radius=self.config.arena_radius,
        )
        return self._renderer.draw(scene)

    def close(self) -> None:
        """Close the render window, if any (safe to call twice)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        """The config, the random state and the episode so far (its seed state, options and
        actions): enough to rebuild it exactly, as the physics is deterministic."""
        rng = None if self._np_random is None else self._np_random.bit_generator.state
        episode = None if self._world is None else self._replay.state()
        return {"config": self.config, "render_mode": self.render_mode,
                "copy_info": self.copy_info, "spec": self.spec,
                "seed": self._np_random_seed, "rng": rng, "episode": episode}

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild the env and replay the pickled episode's actions (no rendering meanwhile)."""
        self.__init__(state["config"], state["render_mode"],  # type: ignore[misc]
                      state.get("copy_info", False))
        self.spec, self._np_random_seed = state["spec"], state["seed"]
        if state["episode"] is None:
            if state["rng"] is not None:
                self._np_random = _generator(state["rng"])
            return
        rng_state, opts, actions = state["episode"]
        self._np_random = _generator(rng_state)
        self._replay = _Replay(rng_state, opts, self.action_space.shape[0])
        self._begin(opts)
        mode, self.render_mode = self.render_mode, None
        try:
            for action in actions:
                self.step(action)
        finally:
            self.render_mode = mode


_ENV_ARRAYS = ("pose", "slip", "wheel_commands", "encoders")  # new every step
_ESTIMATES = ("estimated_positions", "position_std", "estimated_pose", "estimated_twist")
_EPISODE_ARRAYS = ("true_positions", "nominal_positions", "goal")  # fixed for an episode


class Episode(NamedTuple):
    """One episode's parameters, drawn by :func:`draw_episode` (object frame, world frame)."""

    vertices: FloatArray  # (M, 2) outline [m]
    nominal: FloatArray  # (N, 2) nominal positions [m]
    true_positions: FloatArray  # (N, 2) [m]
    start: FloatArray  # (3,) start pose [m, m, rad]
    goal: FloatArray  # (3,) goal pose
    estimate_start: FloatArray  # (3,) the estimator's initial pose: start + a pose-sensor draw
    spec: WorldSpec  # the world
    loads: FloatArray  # (N, 2) its wheel loads [N]


def draw_episode(config: EnvConfig, rng: np.random.Generator, vertices: FloatArray | None,
                 nominal: FloatArray | None, options: Mapping[str, Any]) -> Episode:
    """Draw an episode's parameters from ``rng`` in the order of :class:`ActiveCasterEnv`'s
    starting state (an option overrides a value but its draws are still taken).

    Args:
        config: the env's settings.
        rng: the env's random stream.
        vertices: the outline when the config fixes one (``None``: drawn first).
        nominal: its nominal positions (with ``vertices``).
        options: :data:`RESET_OPTIONS` (checked by :func:`check_reset_options`).

    Raises:
        ValueError: an option that does not fit, or no valid placement of the casters.
    """
    cfg, n, geometry = config, config.n_casters, config.geometry
    vertices = vertices if vertices is not None else cfg.outline(rng)
    nominal = nominal if nominal is not None else cfg.nominal_for(vertices)
    placed = _draw_placement(cfg, rng, vertices, nominal)
    start = np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)])
    phi = rng.uniform(-math.pi, math.pi, n)
    distance, direction = rng.uniform(*cfg.goal_distance), rng.uniform(-math.pi, math.pi)
    turn = rng.uniform(*cfg.goal_turn)
    pose_noise = rng.normal(size=3) * cfg.noise_model.pose_covariance.diagonal() ** 0.5
    if "true_positions" in options:
        true = validate_casters(vertices, _array(options, "true_positions", (n, 2)), geometry,
                                name="true caster")
        placed = _world(cfg, vertices, true)
    if "initial_pose" in options:
        start = _array(options, "initial_pose", (3,))
    if "initial_phi" in options:
        phi = _array(options, "initial_phi", (n,))
    goal = start + [distance * math.cos(direction), distance * math.sin(direction), turn]
    if "goal" in options:
        goal = _array(options, "goal", (3,))
        if math.hypot(*(goal[:2] - start[:2])) >= cfg.arena_radius:
            raise ValueError(f"reset option goal must lie within arena_radius = "
                             f"{cfg.arena_radius} m of the start, got {goal.tolist()}")
    spec, loads = placed
    spec = spec.started(tuple(start), phi)
    true = spec.caster_positions
    for array in (vertices, nominal, true, goal):
        array.flags.writeable = False  # handed out in every info of the episode
    return Episode(vertices, nominal, true, start, goal, start + pose_noise, spec, loads)


def _world(config: EnvConfig, vertices: FloatArray,
           true: FloatArray) -> tuple[WorldSpec, FloatArray]:
    """The world of the config with casters at ``true`` and its wheel loads (``ValueError``
    for casters off the object, overlapping, or an object that tips over)."""
    cfg = config
    spec = WorldSpec(
        vertices=vertices, caster_positions=true, geometry=cfg.geometry, mass=cfg.mass,
        link_mass=cfg.link_mass, mu=cfg.mu, pivot_friction=cfg.pivot_friction,
        max_wheel_speed=cfg.max_wheel_speed, max_wheel_torque=cfg.max_wheel_torque,
        physics_dt=cfg.physics_dt,
    )
    return spec, wheel_loads(spec)


def _draw_placement(config: EnvConfig, rng: np.random.Generator, vertices: FloatArray,
                    nominal: FloatArray) -> tuple[WorldSpec, FloatArray]:
    """The world with the true positions of the config's placement, and its wheel loads (a
    uniform draw that does not fit is drawn again)."""
    cfg = config
    if cfg.placement == "exact":
        return _world(cfg, vertices, nominal.copy())
    if cfg.placement == "paper":
        return _world(cfg, vertices, cfg.paper_positions(nominal))
    for _ in range(_PLACEMENT_TRIES):
        true = displaced_positions(nominal, cfg.placement_error, rng)
        try:
            return _world(cfg, vertices, true)
        except ValueError:  # a caster off the object, two overlapping, or the object tips
            continue
    raise ValueError(f"placement_error = {cfg.placement_error} m: no valid true positions in "
                     f"{_PLACEMENT_TRIES} draws (casters off the object, overlapping, or the "
                     f"object tipping over)")


def check_reset_options(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """The reset options as a dict, ``ValueError`` naming an unknown one."""
    opts = dict(options or {})
    unknown = sorted(set(opts) - set(RESET_OPTIONS))
    if unknown:
        allowed = ", ".join(RESET_OPTIONS)
        raise ValueError(f"unknown reset option {unknown[0]!r}; allowed: {allowed}")
    return opts


def make_env_estimator(config: EnvConfig, nominal: FloatArray, true: FloatArray,
                       initial_pose: FloatArray) -> CasterEstimator:
    """The config's estimator for one episode (``none`` and ``oracle`` hold the nominal or the
    true positions and track the pose only)."""
    # the pose sensor's latency is part of its spec, like its noise: every estimator fuses a
    # sample at the time it was captured and carries its pose to now (DelayedPose)
    name, latency, noise = config.estimator, config.pose_latency, config.noise_model
    if name in FIXED_ESTIMATORS:
        fixed = nominal if name == "none" else true
        return with_pose_latency(
            FixedPositionFilter(config.geometry, fixed, noise, initial_pose), latency)
    return make_estimator(name, config.geometry, nominal, noise, initial_pose,
                          pose_latency=latency)


def observation_bounds(config: EnvConfig, vertices: FloatArray | None) -> tuple[FloatArray,
                                                                                FloatArray]:
    """``(low, high)`` of the observation (the class docstring's table); ``vertices`` the fixed
    outline, ``None`` for random ones."""
    cfg, n = config, config.n_casters
    v = 2.0 * cfg.wheel_radius * cfg.max_wheel_speed  # [m/s] twice the wheel surface speed
    if vertices is not None:
        extent = float(np.hypot(*vertices.T).max())  # [m]
    else:
        extent = max(cfg.shape_size)  # twice a random outline's radius, centroid shift included
    high = np.concatenate([
        [2 * cfg.arena_radius] * 2, [1.0, 1.0], [v, v, v / cfg.link_length],
        np.ones(2 * n), np.full(2 * n, extent + 1.0),
        np.full(2 * n, 10 * cfg.prior_std), np.ones(cfg.action_size),
    ])
    low = -high
    low[7 + 4 * n : 7 + 6 * n] = 0.0
    return low, high


class _Replay:
    """The episode as pickling rebuilds it: the random state at its reset, its options and the
    actions applied since (at most :data:`REPLAY_LIMIT`, in a buffer that grows by doubling)."""

    def __init__(self, rng_state: dict[str, Any], options: dict[str, Any], size: int) -> None:
        self.rng_state, self.options = rng_state, options
        self._actions = np.empty((64, size))
        self._count = 0

    def record(self, action: FloatArray) -> None:
        if self._count >= REPLAY_LIMIT:
            self._count = REPLAY_LIMIT + 1  # past the limit: not replayable
            return
        if self._count == self._actions.shape[0]:
            self._actions = np.concatenate([self._actions, np.empty_like(self._actions)])
        self._actions[self._count] = action
        self._count += 1

    def state(self) -> tuple[dict[str, Any], dict[str, Any], FloatArray]:
        if self._count > REPLAY_LIMIT:
            raise ValueError(f"an episode of more than REPLAY_LIMIT = {REPLAY_LIMIT} steps cannot "
                             "be pickled mid-episode; pickle it after a reset")
        return self.rng_state, self.options, self._actions[:self._count].copy()


def _generator(state: dict[str, Any]) -> np.random.Generator:
    """A numpy Generator restored from ``bit_generator.state``."""
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def _array(options: Mapping[str, Any], key: str, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.array(options[key], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"reset option {key} must be numbers of shape {shape}") from None
    if arr.shape != shape:
        raise ValueError(f"reset option {key} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr.ravel()))[0])
        raise ValueError(f"reset option {key} has a non-finite value at flat index {bad}")
    return arr
