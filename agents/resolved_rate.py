"""Model-based resolved-rate control: pose error -> object twist -> wheel rates through eq. (2).

Each control step, from the observation only (estimates and measurements, never the truth):

1. Desired object twist from the goal error: the linear part points at the goal (object frame)
   and the angular part turns towards the goal heading, each with a speed profile
   ``min(max, gain * error, sqrt(2 * braking * error))`` (proportional near the goal, a constant
   deceleration before it, saturated far away), then limited to ``max_acceleration`` /
   ``max_angular_acceleration`` away from the estimated twist, so the wheels are never asked
   for a jump the friction cannot deliver.
2. Wheel rates from the stacked inverse Jacobian, eq. (2) of Ohara, Lee, Okamoto
   (:func:`estimation.kinematics.stacked_inverse_jacobian`), at the caster positions in the
   observation and the measured steering angles. A caster whose link points away from where its
   pivot must go swivels first: eq. (2)'s third row gives its ``phi_dot``, and the rates are
   evaluated at the link angle predicted for the middle of the control step
   (``phi + phi_dot dt / 2``), since the command is held while the link turns.
3. Common-ratio scaling, which keeps the twist's direction: while a link would swivel faster
   than ``max_swivel_rate`` the whole twist shrinks so that it does not (a link turning by
   ``phi_dot dt`` within one held command makes every wheel's rate stale by as much, and the
   wheels slip), and when a wheel would exceed ``wheel_speed_fraction * max_wheel_speed`` all
   rates shrink by the same factor. A misaligned caster therefore swivels at a bounded rate
   while the object creeps, and the object speeds up once the links trail their pivots.

Which kinematics the controller uses is the env's choice, not the agent's: it reads the caster
positions from the observation, so the same agent runs with the true positions (env
``estimator="oracle"``), the online estimate (``"steering"``, the default, ...) or the nominal
positions (``"none"``); see :mod:`agents.registry`.

In ``action_mode="twist"`` the env maps the twist itself (through its estimate), and the agent
outputs the twist of step 1, scaled as in step 3, as fractions of the env's ``max_speed`` /
``max_yaw_rate``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from agents.base import Agent
from agents.observation import ObservationLayout
from caster_env.config import ACTION_MODES, EnvConfig
from estimation.kinematics import CasterGeometry, FloatArray, stacked_inverse_jacobian


class ResolvedRateAgent(Agent):
    """Resolved-rate controller over the kinematics the observation carries.

    Args:
        geometry: caster dimensions ``r, l, alpha``.
        n_casters: number of casters ``N``.
        max_wheel_speed: the motors' speed limit, full scale of a ``"wheels"`` action [rad/s].
        control_dt: one control step [s] (the command is held that long).
        action_mode: ``"wheels"`` (2N normalised wheel rates) or ``"twist"`` (normalised twist).
        twist_scale: full scale ``(max_speed, max_yaw_rate)`` of a ``"twist"`` action
            [m/s, rad/s].
        position_gain: proportional gain of the linear speed near the goal [1/s].
        heading_gain: proportional gain of the yaw rate near the goal heading [1/s].
        max_speed: largest commanded linear speed [m/s].
        max_yaw_rate: largest commanded yaw rate [rad/s].
        braking: planned linear deceleration towards the goal [m/s^2].
        angular_braking: planned angular deceleration towards the goal heading [rad/s^2].
        max_acceleration: largest change of the linear twist per unit time [m/s^2].
        max_angular_acceleration: largest change of the yaw rate per unit time [rad/s^2].
        wheel_speed_fraction: share of ``max_wheel_speed`` a command may use, in (0, 1].
        max_swivel_rate: largest link swivel rate ``|phi_dot|`` a command may ask for [rad/s].
    """

    def __init__(
        self,
        geometry: CasterGeometry,
        n_casters: int,
        *,
        max_wheel_speed: float,
        control_dt: float,
        action_mode: str = "wheels",
        twist_scale: tuple[float, float] = (0.5, 1.0),
        position_gain: float = 3.0,
        heading_gain: float = 3.0,
        max_speed: float = 0.4,
        max_yaw_rate: float = 1.0,
        braking: float = 1.0,
        angular_braking: float = 2.0,
        max_acceleration: float = 2.0,
        max_angular_acceleration: float = 4.0,
        wheel_speed_fraction: float = 0.95,
        max_swivel_rate: float = 6.0,
    ) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {', '.join(ACTION_MODES)}, "
                             f"got {action_mode!r}")
        for name, value in (("max_wheel_speed", max_wheel_speed), ("control_dt", control_dt),
                            ("position_gain", position_gain), ("heading_gain", heading_gain),
                            ("max_speed", max_speed), ("max_yaw_rate", max_yaw_rate),
                            ("braking", braking), ("angular_braking", angular_braking),
                            ("max_acceleration", max_acceleration),
                            ("max_angular_acceleration", max_angular_acceleration),
                            ("wheel_speed_fraction", wheel_speed_fraction),
                            ("max_swivel_rate", max_swivel_rate),
                            ("twist_scale[0]", twist_scale[0]), ("twist_scale[1]", twist_scale[1])):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if wheel_speed_fraction > 1:
            raise ValueError(f"wheel_speed_fraction must lie in (0, 1], got {wheel_speed_fraction}")
        self.geometry = geometry
        self.layout = ObservationLayout(n_casters, 2 * n_casters if action_mode == "wheels" else 3)
        self.action_mode = action_mode
        self.max_wheel_speed = float(max_wheel_speed)
        self.control_dt = float(control_dt)
        self._twist_scale = np.array([twist_scale[0], twist_scale[0], twist_scale[1]], float)
        self._gain = np.array([position_gain, heading_gain], float)  # [1/s]
        self._max = np.array([max_speed, max_yaw_rate], float)  # [m/s, rad/s]
        self._braking = np.array([braking, angular_braking], float)  # [m/s^2, rad/s^2]
        self._step = np.array([max_acceleration, max_angular_acceleration]) * self.control_dt
        self._wheel_limit = wheel_speed_fraction * self.max_wheel_speed  # [rad/s]
        self._swivel_limit = float(max_swivel_rate)  # [rad/s]

    @classmethod
    def from_config(cls, config: EnvConfig, **gains: float) -> ResolvedRateAgent:
        """The controller for an env built from ``config`` (geometry, limits, action mode);
        ``gains`` are the keyword arguments of the class."""
        return cls(config.geometry, config.n_casters, max_wheel_speed=config.max_wheel_speed,
                   control_dt=config.control_dt, action_mode=config.action_mode,
                   twist_scale=(config.max_speed, config.max_yaw_rate), **gains)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Normalised wheel rates (or twist) for each observation; see the module docstring.

        The action depends on the observation alone (the previous twist is the estimated one in
        it), so ``state`` is passed through untouched and ``episode_start`` needs no handling.
        """
        layout = self.layout
        obs, single = layout.batch(observation)
        twists = self.desired_twist(layout.goal_error(obs), layout.heading_error(obs),
                                    layout.twist(obs))
        mapped = [self.wheel_rates(t, p, f) for t, p, f in
                  zip(twists, layout.positions(obs), layout.steering_angles(obs), strict=True)]
        if self.action_mode == "twist":  # the env maps it; scaled as its wheel rates would be
            actions = twists * np.array([[scale] for _, scale in mapped]) / self._twist_scale
            peak = np.abs(actions).max(axis=1, keepdims=True)
            actions /= np.maximum(peak, 1.0)  # within the action box, in the same direction
        else:
            actions = np.stack([rates.ravel() for rates, _ in mapped]) / self.max_wheel_speed
        actions = np.clip(actions, -1.0, 1.0).astype(np.float32)
        return (actions[0] if single else actions), state

    def desired_twist(
        self, goal_error: ArrayLike, heading_error: ArrayLike, twist: ArrayLike
    ) -> FloatArray:
        """Object twist to command, step 1 of the module docstring.

        Args:
            goal_error: ``(B, 2)`` goal position minus position, object frame [m].
            heading_error: ``(B,)`` goal heading minus heading, wrapped [rad].
            twist: ``(B, 3)`` current (estimated) twist ``(vx, vy, w)``.

        Returns:
            ``(B, 3)`` commanded twist [m/s, m/s, rad/s].
        """
        goal_error = np.asarray(goal_error, float)
        heading_error = np.asarray(heading_error, float)
        twist = np.asarray(twist, float)
        distance = np.column_stack([np.hypot(goal_error[:, 0], goal_error[:, 1]),
                                    np.abs(heading_error)])  # [m, rad]
        speed = np.minimum(np.minimum(self._max, self._gain * distance),
                           np.sqrt(2.0 * self._braking * distance))
        linear = goal_error * (speed[:, :1] / np.maximum(distance[:, :1], 1e-12))
        angular = np.sign(heading_error) * speed[:, 1]
        # acceleration limit around the current twist: |dv| <= a dt, |dw| <= alpha dt
        change = linear - twist[:, :2]
        size = np.hypot(change[:, 0], change[:, 1])[:, None]
        linear = twist[:, :2] + change * np.minimum(1.0, self._step[0] / np.maximum(size, 1e-12))
        angular = twist[:, 2] + np.clip(angular - twist[:, 2], -self._step[1], self._step[1])
        return np.column_stack([linear, angular])

    def wheel_rates(
        self, twist: ArrayLike, positions: ArrayLike, phi: ArrayLike
    ) -> tuple[FloatArray, float]:
        """Wheel rates realising ``twist`` with casters at ``positions``, steps 2-3 of the module
        docstring.

        Args:
            twist: ``(3,)`` object twist ``(vx, vy, w)`` [m/s, m/s, rad/s].
            positions: ``(N, 2)`` caster positions the controller believes [m].
            phi: ``(N,)`` measured link angles at the start of the step [rad].

        Returns:
            ``(rates, scale)``: ``(N, 2)`` commanded ``(theta_L_dot, theta_R_dot)`` [rad/s] and the
            common ratio applied to the twist (1 when no swivel or wheel limit was reached).
        """
        twist = np.asarray(twist, float)
        phi = np.asarray(phi, float)
        # eq. (2) third row: how fast each link turns under this twist, then eq. (2) at mid-step
        phi_dot = (stacked_inverse_jacobian(self.geometry, positions, phi) @ twist)[2::3]
        swivel = float(np.abs(phi_dot).max())
        scale = 1.0 if swivel <= self._swivel_limit else self._swivel_limit / swivel
        phi_mid = phi + 0.5 * self.control_dt * scale * phi_dot
        rates = (stacked_inverse_jacobian(self.geometry, positions, phi_mid) @ twist)
        rates = rates.reshape(-1, 3)[:, :2] * scale
        peak = float(np.abs(rates).max())
        if peak > self._wheel_limit:
            rates *= self._wheel_limit / peak
            scale *= self._wheel_limit / peak
        return rates, scale
