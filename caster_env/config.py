"""Settings of ``ActiveCaster-v0``: one frozen dataclass, fixed when the env is built.

Every field is checked in ``__post_init__``; a bad value raises a ``ValueError`` naming the field
and its allowed range. Unknown keys raise too (:meth:`EnvConfig.from_mapping`). Derived values
(substeps, caster geometry, the estimators' noise model, ...) are properties.

Example::

    config = EnvConfig.from_mapping({"n_casters": 6, "shape": "table", "estimator": "paper"})
    env = gym.make("ActiveCaster-v0", config=config)   # or config={...} directly
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from caster_env.shapes import (
    SHAPES,
    check_polygon,
    default_nominal,
    named_shape,
    random_polygon,
    validate_casters,
)
from estimation import defaults
from estimation.base import DrivenWheels, NoiseModel
from estimation.factory import DEFAULT_ESTIMATOR, estimator_names
from estimation.kinematics import CasterGeometry, FloatArray
from estimation.sensor_model import SensorSpec

FIXED_ESTIMATORS: tuple[str, ...] = ("none", "oracle")
"""The env's own position "estimators": ``none`` (the nominal positions, fixed) and ``oracle``
(the true positions, fixed)."""


def env_estimators() -> tuple[str, ...]:
    """Estimators the env can run: every registered online estimator
    (:func:`estimation.estimator_names`) and :data:`FIXED_ESTIMATORS`."""
    return (*estimator_names(online=True), *FIXED_ESTIMATORS)


PLACEMENTS: tuple[str, ...] = ("uniform", "paper", "exact")
ACTION_MODES: tuple[str, ...] = ("wheels", "twist")
REWARD_FIELDS: tuple[str, ...] = ("progress_weight", "heading_scale", "effort_weight",
                                  "slip_weight", "success_bonus", "out_of_arena_penalty")
"""Fields that shape only the reward: the task (episodes, physics, sensors, success) is the same
whatever their values, so a policy trained with other weights is judged on the default env."""
MAX_CASTERS = defaults.MAX_CASTERS
EXACT_PRIOR_STD = 1e-4  # [m] prior std of an exact placement: mounting play
MAX_LENGTH = 100.0
"""Largest object size and prior std [m]: beyond any platform on casters, and far below the
scale where the estimators' float64 arithmetic loses the pose sensor's millimetres."""

_SENSORS = SensorSpec()  # the sensor defaults

Point = tuple[float, float]

# field -> (low, high, unit): closed interval unless the bound is written as an open one below.
_RANGES: dict[str, tuple[float, float, str]] = {
    "mass": (0.0, math.inf, "kg"),
    "link_mass": (0.0, math.inf, "kg"),
    "wheel_radius": (0.0, math.inf, "m"),
    "link_length": (0.0, math.inf, "m"),
    "link_angle": (0.0, math.pi / 2, "rad"),
    "placement_error": (0.0, math.inf, "m"),
    "mu": (0.0, math.inf, ""),
    "pivot_friction": (0.0, math.inf, "N m"),
    "max_wheel_speed": (0.0, math.inf, "rad/s"),
    "max_wheel_torque": (0.0, math.inf, "N m"),
    "physics_rate": (0.0, math.inf, "Hz"),
    "control_rate": (0.0, math.inf, "Hz"),
    "pose_rate": (0.0, math.inf, "Hz"),
    "pose_position_std": (0.0, math.inf, "m"),
    "pose_heading_std": (0.0, math.inf, "rad"),
    "pose_latency": (0.0, math.inf, "s"),
    "pose_dropout": (0.0, 1.0, ""),
    "pose_outlier": (0.0, 1.0, ""),
    "pose_outlier_scale": (0.0, math.inf, "m"),
    "slip_allowance": (0.0, math.inf, "rad/s"),
    "max_speed": (0.0, math.inf, "m/s"),
    "max_yaw_rate": (0.0, math.inf, "rad/s"),
    "arena_radius": (0.0, math.inf, "m"),
    "success_distance": (0.0, math.inf, "m"),
    "success_angle": (0.0, math.pi, "rad"),
    "progress_weight": (0.0, math.inf, "1/m"),
    "heading_scale": (0.0, math.inf, "m/rad"),
    "effort_weight": (0.0, math.inf, ""),
    "slip_weight": (0.0, math.inf, "s/m"),
    "success_bonus": (0.0, math.inf, ""),
    "out_of_arena_penalty": (0.0, math.inf, ""),
}
# Fields that must be strictly above their low bound (the others may equal it).
_OPEN_LOW = {"mass", "link_mass", "wheel_radius", "link_length", "link_angle", "mu",
             "max_wheel_speed", "max_wheel_torque", "physics_rate", "control_rate", "pose_rate",
             "pose_position_std", "pose_heading_std", "position_prior_std", "max_speed",
             "max_yaw_rate", "arena_radius", "success_distance", "success_angle"}
_OPEN_HIGH = {"link_angle", "pose_dropout"}


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an ``ActiveCaster-v0`` env; SI units, angles in rad.

    Object:
        shape: outline, one of :data:`~caster_env.shapes.SHAPES` or ``"random"`` (an irregular
            polygon reaching ``max(shape_size) / 2`` from its centre).
        shape_size: bounding box ``(length, width)`` of a named outline [m], each at most
            :data:`MAX_LENGTH` (as is the extent of ``vertices``).
        shape_seed: seed of the random outline; ``None`` draws a new one every episode.
        vertices: the user's own outline ``((x, y), ...)`` [m] in the object frame; overrides
            ``shape``.
        mass: object mass [kg]. link_mass: mass of each caster link [kg].

    Casters:
        n_casters: number of casters, 1..8.
        wheel_radius, link_length, link_angle: ``r`` [m], ``l`` [m], ``alpha`` [rad].
        nominal: nominal positions ``((a*, b*), ...)`` [m]; default
            :func:`~caster_env.shapes.default_nominal`.
        placement: how the true positions differ from the nominal ones: ``"uniform"`` (a random
            offset of up to ``placement_error`` in any direction, every episode), ``"paper"``
            (``a = delta_a a*``, ``b = delta_b b*`` with ``paper_delta``, the paper's
            simulation), ``"exact"`` (true = nominal).
        placement_error: largest offset of a true position from its nominal one [m].
        paper_delta: ``(delta_a, delta_b)`` of the ``"paper"`` placement, each in (0, 2].

    World:
        mu: wheel-ground friction coefficient. pivot_friction: passive pivot torque [N m].
        max_wheel_speed: wheel speed limit [rad/s], full scale of a ``"wheels"`` action; a wheel
            may roll at most ``link_length`` per physics substep.
        max_wheel_torque: motor torque limit [N m].
        physics_rate: physics substep rate [Hz]. control_rate: policy rate [Hz]; their ratio
            must be a whole number of substeps.

    Sensors (encoders are read once per control step):
        counts_per_rev: encoder resolution [counts/rev].
        pose_rate: external pose sensor rate [Hz], at most the control rate.
        pose_position_std [m], pose_heading_std [rad]: Gaussian noise of the pose sensor.
        pose_latency: age of a pose sample when it arrives [s]. The estimator knows it, as it
            knows the noise: it fuses each sample at its capture time and carries its pose to
            the present (:class:`estimation.latency.DelayedPose`).
        pose_dropout: chance a due sample is missing. pose_outlier: chance it is a gross error
            of about ``pose_outlier_scale`` [m].

    Estimator:
        estimator: one of :func:`env_estimators`.
        position_prior_std: the estimator's prior std of each caster coordinate [m]; ``None``
            (default): the spread the placement gives (:attr:`prior_std`), what a user who
            knows the mounting tolerance would state.
        slip_allowance: white wheel-rate noise the estimators assume on top of quantisation
            (``NoiseModel.wheel_rate_std``) [rad/s]: the weight of the wheel rows the filter
            accepts. Which modules roll is the estimator's to decide: the env's noise model
            declares the wheels driven (:class:`~estimation.base.DrivenWheels`).

    Actions:
        action_mode: ``"wheels"`` (2N wheel-rate commands, ``[-1, 1]`` x ``max_wheel_speed``)
            or ``"twist"`` (object twist ``[-1, 1]`` x ``(max_speed, max_speed, max_yaw_rate)``
            mapped to wheel rates with the ESTIMATED positions and the measured steering angles).
        max_speed [m/s], max_yaw_rate [rad/s]: full scale of a ``"twist"`` action.

    Task:
        goal_distance: range of the goal's distance from the start [m].
        goal_turn: range of the goal heading relative to the start heading [rad].
        arena_radius: the episode ends when the object's reference point leaves this disc
            around the start [m].
        success_distance [m], success_angle [rad]: success tolerance on the TRUE pose.

    Reward (terms in :mod:`caster_env.rewards`):
        progress_weight [1/m], heading_scale [m/rad] (pose error = distance + heading_scale x
        |heading error|), effort_weight, slip_weight [s/m], success_bonus,
        out_of_arena_penalty.
    """

    shape: str = "rectangle"
    shape_size: Point = defaults.OBJECT_SIZE  # [m]
    shape_seed: int | None = None
    vertices: tuple[Point, ...] | None = None  # [m]
    mass: float = defaults.OBJECT_MASS  # [kg]
    link_mass: float = defaults.LINK_MASS  # [kg]
    n_casters: int = defaults.N_CASTERS
    wheel_radius: float = defaults.WHEEL_RADIUS  # r [m]
    link_length: float = defaults.LINK_LENGTH  # l [m]
    link_angle: float = defaults.LINK_ANGLE  # alpha [rad]
    nominal: tuple[Point, ...] | None = None  # [m]
    placement: str = "uniform"
    placement_error: float = defaults.PLACEMENT_ERROR  # [m]
    paper_delta: Point = (0.3, 0.4)
    mu: float = defaults.FRICTION
    pivot_friction: float = 0.0  # [N m]
    max_wheel_speed: float = defaults.MAX_WHEEL_SPEED  # [rad/s]
    max_wheel_torque: float = defaults.MAX_WHEEL_TORQUE  # [N m]
    physics_rate: float = defaults.PHYSICS_RATE  # [Hz]
    control_rate: float = 50.0  # [Hz]
    counts_per_rev: int = _SENSORS.counts_per_rev  # [counts/rev]
    pose_rate: float = _SENSORS.pose_rate  # [Hz]
    pose_position_std: float = _SENSORS.pose_position_std  # [m]
    pose_heading_std: float = _SENSORS.pose_heading_std  # [rad]
    pose_latency: float = 0.0  # [s]
    pose_dropout: float = _SENSORS.dropout_probability
    pose_outlier: float = _SENSORS.outlier_probability
    pose_outlier_scale: float = _SENSORS.outlier_scale  # [m]
    estimator: str = DEFAULT_ESTIMATOR
    position_prior_std: float | None = None  # [m]
    slip_allowance: float = 2.0  # [rad/s]
    action_mode: str = "wheels"
    max_speed: float = 0.5  # [m/s]
    max_yaw_rate: float = 1.0  # [rad/s]
    goal_distance: Point = (0.2, 1.0)  # [m]
    goal_turn: Point = (-math.pi / 2, math.pi / 2)  # [rad]
    arena_radius: float = 2.5  # [m]
    success_distance: float = defaults.SUCCESS_DISTANCE  # [m]
    success_angle: float = defaults.SUCCESS_ANGLE  # [rad]
    progress_weight: float = 10.0  # [1/m]
    heading_scale: float = 0.5  # [m/rad]
    effort_weight: float = 0.05
    slip_weight: float = 1.0  # [s/m]
    success_bonus: float = 10.0
    out_of_arena_penalty: float = 10.0

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | EnvConfig | None) -> EnvConfig:
        """Build from a dict (``None``: defaults); an unknown key raises ``ValueError``."""
        if mapping is None:
            return cls()
        if isinstance(mapping, EnvConfig):
            return mapping
        if not isinstance(mapping, Mapping):
            kind = type(mapping).__name__
            raise ValueError(f"config must be a mapping or an EnvConfig, got {kind}")
        known = [f.name for f in fields(cls)]
        for key in mapping:
            if key not in known:
                close = difflib.get_close_matches(str(key), known, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"unknown config key {key!r}{hint}")
        return cls(**mapping)

    def __post_init__(self) -> None:
        for name, (low, high, unit) in _RANGES.items():
            _check_number(name, getattr(self, name), low, high, unit)
        if self.position_prior_std is not None:
            _check_number("position_prior_std", self.position_prior_std, 0.0, MAX_LENGTH, "m")
        _check_choice("shape", self.shape, (*SHAPES, "random"))
        _check_choice("placement", self.placement, PLACEMENTS)
        _check_choice("estimator", self.estimator, env_estimators())
        _check_choice("action_mode", self.action_mode, ACTION_MODES)
        _check_int("n_casters", self.n_casters, 1, MAX_CASTERS)
        _check_int("counts_per_rev", self.counts_per_rev, 1, 2**31 - 1)
        if self.shape_seed is not None:
            _check_int("shape_seed", self.shape_seed, 0, 2**63 - 1)
        self._set("shape_size", _pair("shape_size", self.shape_size, 0.0, MAX_LENGTH, "m", True))
        self._set("paper_delta", _pair("paper_delta", self.paper_delta, 0.0, 2.0, "", True))
        distance = _interval("goal_distance", self.goal_distance, 0.0, math.inf, "m")
        self._set("goal_distance", distance)
        self._set("goal_turn", _interval("goal_turn", self.goal_turn, -math.pi, math.pi, "rad"))
        steps = self.physics_rate / self.control_rate
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(
                f"physics_rate / control_rate must be a whole number >= 1, got "
                f"{self.physics_rate} / {self.control_rate} = {steps:g}"
            )
        fastest = self.link_length * self.physics_rate / self.wheel_radius  # [rad/s]
        if self.max_wheel_speed > fastest:  # the contacts are linearised over a substep
            raise ValueError(f"max_wheel_speed must be at most link_length * physics_rate / "
                             f"wheel_radius = {fastest:g} rad/s (a wheel rolls at most a link "
                             f"length per physics substep), got {self.max_wheel_speed!r}")
        if self.pose_rate > self.control_rate:
            raise ValueError(f"pose_rate must lie in (0, control_rate = {self.control_rate}] Hz, "
                             f"got {self.pose_rate}")
        if self.goal_distance[1] >= self.arena_radius:
            raise ValueError(f"arena_radius must exceed the largest goal_distance "
                             f"({self.goal_distance[1]} m), got {self.arena_radius}")
        if self.vertices is not None:
            vertices = check_polygon(self.vertices, "vertices")
            extent = float(np.abs(vertices).max())
            if extent > MAX_LENGTH:
                raise ValueError(f"vertices must lie within {MAX_LENGTH:g} m of the reference "
                                 f"point, got one {extent:g} m away")
            self._set("vertices", _points(vertices))
        if self.nominal is not None:
            nominal = np.array(self.nominal, dtype=float)
            if nominal.shape != (self.n_casters, 2):
                raise ValueError(f"nominal must have shape (n_casters, 2) = ({self.n_casters}, 2), "
                                 f"got {nominal.shape}")
            self._set("nominal", _points(nominal))
        if self.fixed_outline:
            nominal = self.nominal_for(self.outline(None))
            if self.placement == "paper":
                validate_casters(self.outline(None), self.paper_positions(nominal), self.geometry,
                                 name="paper-placed true caster")

    # ---- derived values -------------------------------------------------------------------

    @property
    def n_substeps(self) -> int:
        """Physics substeps per control step."""
        return int(round(self.physics_rate / self.control_rate))

    @property
    def physics_dt(self) -> float:
        """One physics substep [s]."""
        return 1.0 / self.physics_rate

    @property
    def control_dt(self) -> float:
        """One control step [s]."""
        return self.n_substeps / self.physics_rate

    @property
    def geometry(self) -> CasterGeometry:
        """Caster dimensions shared by all modules."""
        return CasterGeometry(self.wheel_radius, self.link_length, self.link_angle)

    @property
    def prior_std(self) -> float:
        """The estimators' prior std of each caster coordinate [m]: ``position_prior_std``, or
        the RMS per coordinate of the placement's offsets. A uniform offset in a disc of radius
        ``placement_error`` has ``placement_error / 2``; the paper's placement, the RMS of
        ``(1 - delta) a*`` and ``(1 - delta) b*`` over the nominal layout; an exact one, a
        tenth of a millimetre of mounting play."""
        if self.position_prior_std is not None:
            return self.position_prior_std
        if self.placement == "uniform":
            return max(0.5 * self.placement_error, EXACT_PRIOR_STD)
        if self.placement == "exact":
            return EXACT_PRIOR_STD
        if not self.fixed_outline:  # an unseeded random outline: the layout's scale instead
            shrink = float(np.abs(1.0 - np.array(self.paper_delta)).max())
            return 0.5 * max(self.shape_size) * shrink
        offsets = self.nominal_for(self.outline(None)) * (1.0 - np.asarray(self.paper_delta))
        return max(float(np.sqrt(np.mean(offsets**2))), EXACT_PRIOR_STD)

    @property
    def noise_model(self) -> NoiseModel:
        """What the estimators assume: the sensor settings above, the prior, default gating,
        and wheels driven by motors."""
        return NoiseModel(
            counts_per_rev=self.counts_per_rev,
            pose_position_std=self.pose_position_std,
            pose_heading_std=self.pose_heading_std,
            position_prior_std=self.prior_std,
            wheel_rate_std=self.slip_allowance,
            driven=DrivenWheels(),
        )

    @property
    def fixed_outline(self) -> bool:
        """Whether every episode has the same outline (all but an unseeded random shape)."""
        return self.vertices is not None or self.shape != "random" or self.shape_seed is not None

    @property
    def reward_weights(self) -> dict[str, float]:
        """Weight of each term of :data:`caster_env.rewards.REWARD_TERMS`."""
        return {
            "progress": self.progress_weight,
            "effort": -self.effort_weight,
            "slip": -self.slip_weight,
            "success": self.success_bonus,
            "out_of_arena": -self.out_of_arena_penalty,
        }

    @property
    def action_size(self) -> int:
        """Length of an action vector."""
        return 2 * self.n_casters if self.action_mode == "wheels" else 3

    def outline(self, rng: np.random.Generator | None) -> FloatArray:
        """The object's outline ``(M, 2)`` [m]; ``rng`` draws an unseeded random one."""
        if self.vertices is not None:
            return np.array(self.vertices, dtype=float)
        if self.shape != "random":
            return named_shape(self.shape, self.shape_size)
        if self.shape_seed is not None:
            rng = np.random.default_rng(self.shape_seed)
        elif rng is None:
            raise ValueError("an unseeded random outline needs a random generator")
        return random_polygon(rng, radius=0.5 * max(self.shape_size))

    def nominal_for(self, vertices: FloatArray) -> FloatArray:
        """Nominal positions ``(N, 2)`` [m] on an outline, checked against it."""
        if self.nominal is None:
            return default_nominal(vertices, self.n_casters, geometry=self.geometry)
        return validate_casters(vertices, self.nominal, self.geometry, name="nominal caster")

    def paper_positions(self, nominal: FloatArray) -> FloatArray:
        """True positions of the ``"paper"`` placement: ``(delta_a a*, delta_b b*)`` [m]."""
        return nominal * np.asarray(self.paper_delta)

    def _set(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _check_number(name: str, value: object, low: float, high: float, unit: str) -> None:
    lo_br = "(" if name in _OPEN_LOW else "["
    hi_br = ")" if name in _OPEN_HIGH or math.isinf(high) else "]"
    where = f"{lo_br}{low:g}, {high:g}{hi_br}" + (f" {unit}" if unit else "")
    if not _is_real(value):
        raise ValueError(f"{name} must be a number in {where}, got {value!r}")
    ok = math.isfinite(value) and (value > low if name in _OPEN_LOW else value >= low)
    ok = ok and (value < high if hi_br == ")" else value <= high)
    if not ok:
        raise ValueError(f"{name} must lie in {where}, got {value!r}")


def _check_int(name: str, value: object, low: int, high: int) -> None:
    integer = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not integer or not low <= value <= high:  # type: ignore[operator]
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def _pair(name: str, value: object, low: float, high: float, unit: str, open_low: bool) -> Point:
    items = list(value) if isinstance(value, (tuple, list, np.ndarray)) else None
    if items is None or len(items) != 2 or not all(_is_real(v) for v in items):
        raise ValueError(f"{name} must be a pair of numbers, got {value!r}")
    a, b = (float(v) for v in items)
    for v in (a, b):
        if not (math.isfinite(v) and (v > low if open_low else v >= low) and v <= high):
            where = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if math.isinf(high) else ']'}"
            raise ValueError(f"{name} values must lie in {where} {unit}, got {value!r}")
    return (a, b)


def _interval(name: str, value: object, low: float, high: float, unit: str) -> Point:
    lo, hi = _pair(name, value, low, high, unit, False)
    if lo > hi:
        raise ValueError(f"{name} must be (low, high) with low <= high, got {value!r}")
    return (lo, hi)


def _points(arr: FloatArray) -> tuple[Point, ...]:
    return tuple((float(x), float(y)) for x, y in arr)

