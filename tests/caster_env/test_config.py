"""EnvConfig: frozen, validated field by field, typos caught, derived values consistent."""

import dataclasses
import math
import pickle

import numpy as np
import pytest

from caster_env.config import EnvConfig, env_estimators
from caster_env.rewards import REWARD_TERMS
from estimation.factory import estimator_names

FLOAT_FIELDS = [f.name for f in dataclasses.fields(EnvConfig) if f.type == "float"]


def test_defaults_and_derived_values():
    cfg = EnvConfig()
    assert cfg.n_substeps == 10 and cfg.control_dt == pytest.approx(0.02)
    assert cfg.physics_dt == pytest.approx(1 / 500)
    assert cfg.geometry.wheel_radius == 0.025 and cfg.geometry.link_length == 0.0566
    assert cfg.geometry.link_angle == pytest.approx(math.pi / 4)
    noise = cfg.noise_model
    assert noise.counts_per_rev == 4096 and noise.pose_position_std == 0.005
    assert noise.pose_heading_std == pytest.approx(math.radians(0.3))
    assert cfg.action_size == 8 and EnvConfig(action_mode="twist").action_size == 3
    np.testing.assert_allclose(cfg.nominal_for(cfg.outline(None)),
                               [(0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3)])


def test_reward_weights_cover_the_terms_with_penalties_negative():
    weights = EnvConfig().reward_weights
    assert set(weights) == set(REWARD_TERMS)
    assert weights["progress"] > 0 and weights["success"] > 0
    assert weights["effort"] < 0 and weights["slip"] < 0 and weights["out_of_arena"] < 0


def test_env_estimators_are_the_online_ones_plus_fixed():
    assert set(env_estimators()) == {*estimator_names(online=True), "none", "oracle"}
    assert not set(estimator_names(online=False)) & set(env_estimators())  # offline ones


@pytest.mark.parametrize("name", FLOAT_FIELDS)
def test_every_float_field_rejects_nan_inf_bool_and_text(name):
    for bad in (math.nan, -math.inf, True, "1.0"):
        with pytest.raises(ValueError, match=rf"^{name} must"):
            EnvConfig(**{name: bad})


@pytest.mark.parametrize(
    ("name", "bad", "allowed"),
    [
        ("mass", 0.0, r"\(0, inf\) kg"),
        ("mu", -0.1, r"\(0, inf\)"),
        ("link_angle", math.pi / 2, r"\(0, 1.5708\) rad"),
        ("placement_error", -0.01, r"\[0, inf\) m"),
        ("pose_dropout", 1.0, r"\[0, 1\)"),
        ("pose_outlier", 1.5, r"\[0, 1\]"),
        ("success_angle", 4.0, r"\(0, 3.14159\] rad"),
        ("control_rate", 0.0, r"\(0, inf\) Hz"),
        ("effort_weight", -1.0, r"\[0, inf\)"),
    ],
)
def test_out_of_range_values_name_the_field_and_range(name, bad, allowed):
    with pytest.raises(ValueError, match=rf"^{name} must lie in {allowed}, got"):
        EnvConfig(**{name: bad})


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"n_casters": 0}, r"n_casters must be an integer in \[1, 8\]"),
        ({"n_casters": 9}, r"n_casters must be an integer in \[1, 8\]"),
        ({"n_casters": 2.0}, r"n_casters must be an integer"),
        ({"counts_per_rev": 0}, r"counts_per_rev must be an integer"),
        ({"shape_seed": -1}, r"shape_seed must be an integer"),
        ({"shape": "circle"}, r"shape must be one of rectangle, l-shape, triangle, table, random"),
        ({"placement": "paperish"}, r"placement must be one of uniform, paper, exact"),
        ({"estimator": "batch"},  # offline: not among the env's
         "estimator must be one of " + ", ".join(env_estimators()) + ", got 'batch'"),
        ({"action_mode": "torque"}, r"action_mode must be one of wheels, twist"),
        ({"shape_size": (1.0,)}, r"shape_size must be a pair"),
        ({"shape_size": (1.0, 0.0)}, r"shape_size values must lie in \(0, 100\] m"),
        # a string is not a pair of its characters
        ({"shape_size": "12"}, r"^shape_size must be a pair of numbers, got '12'$"),
        ({"goal_distance": "01"}, r"^goal_distance must be a pair of numbers, got '01'$"),
        ({"shape_size": (1.0, "2")}, r"^shape_size must be a pair of numbers"),
        # beyond what the world and the estimators are built for: a ValueError naming the field
        ({"shape_size": (1e9, 1e9)}, r"^shape_size values must lie in \(0, 100\] m"),
        ({"max_wheel_speed": 1e12}, r"^max_wheel_speed must be at most .* = 1132 rad/s"),
        ({"position_prior_std": 1e12}, r"^position_prior_std must lie in \(0, 100\] m"),
        ({"vertices": [(0, 0), (1e9, 0), (0, 1e9)]}, r"^vertices must lie within 100 m"),
        ({"paper_delta": (0.3, 2.5)}, r"paper_delta values must lie in \(0, 2\]"),
        ({"goal_distance": (0.5, 0.2)}, r"goal_distance must be \(low, high\) with low <= high"),
        ({"goal_turn": (-4.0, 0.0)}, r"goal_turn values must lie in \[-3.14159, 3.14159\] rad"),
        ({"physics_rate": 500.0, "control_rate": 60.0}, r"physics_rate / control_rate must be"),
        ({"control_rate": 1000.0}, r"physics_rate / control_rate must be a whole number >= 1"),
        ({"pose_rate": 100.0}, r"pose_rate must lie in \(0, control_rate = 50.0\] Hz"),
        ({"arena_radius": 1.0}, r"arena_radius must exceed the largest goal_distance"),
        ({"nominal": [(0.5, 0.3)]}, r"nominal must have shape \(n_casters, 2\) = \(4, 2\)"),
        ({"vertices": [(0, 0), (1, 1), (1, 0), (0, 1)]}, r"vertices is not a simple polygon"),
    ],
)
def test_invalid_values_raise_naming_the_field(values, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(**values)


def test_nominal_checked_against_the_outline():
    inside = [(0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3)]
    outside = [*inside[:3], (0.7, -0.3)]
    with pytest.raises(ValueError, match=r"nominal caster 3 at \(0.7000, -0.3000\) m is outside"):
        EnvConfig(nominal=outside)
    with pytest.raises(ValueError, match="nominal casters 0 and 1 overlap"):
        EnvConfig(n_casters=2, nominal=[(0.0, 0.0), (0.05, 0.0)])
    # paper placement shrinks (a*, b*) by (0.3, 0.4): casters near the centre would collide
    near = [(0.2, 0.1), (-0.2, 0.1), (-0.2, -0.1), (0.2, -0.1)]
    EnvConfig(nominal=near)
    with pytest.raises(ValueError, match=r"paper-placed true casters 0 and 3 overlap: 0.0800 m"):
        EnvConfig(nominal=near, placement="paper")


def test_unknown_keys_raise_with_a_suggestion():
    with pytest.raises(ValueError, match=r"key 'n_caster' \(did you mean 'n_casters"):
        EnvConfig.from_mapping({"n_caster": 3})
    with pytest.raises(ValueError, match="unknown config key 'zzz'$"):
        EnvConfig.from_mapping({"zzz": 3})
    with pytest.raises(ValueError, match="config must be a mapping or an EnvConfig"):
        EnvConfig.from_mapping([("n_casters", 3)])
    assert EnvConfig.from_mapping(None) == EnvConfig()
    cfg = EnvConfig(n_casters=3)
    assert EnvConfig.from_mapping(cfg) is cfg


def test_frozen_hashable_picklable_with_sequences_normalised():
    cfg = EnvConfig.from_mapping({"nominal": [[0.5, 0.3], [-0.5, 0.3], [-0.5, -0.3], [0.5, -0.3]],
                                  "shape_size": [1.2, 0.8], "goal_turn": [-1, 1]})
    assert isinstance(cfg.nominal, tuple) and isinstance(cfg.nominal[0], tuple)
    assert cfg.goal_turn == (-1.0, 1.0)
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert hash(cfg) == hash(dataclasses.replace(cfg))
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.n_casters = 5  # type: ignore[misc]


def test_custom_outline_is_made_counter_clockwise():
    cw = [(-0.6, -0.4), (-0.6, 0.4), (0.6, 0.4), (0.6, -0.4)]
    cfg = EnvConfig(vertices=cw)
    v = cfg.outline(None)
    assert 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]) > 0


def test_random_outline_fixed_by_seed_or_drawn():
    seeded = EnvConfig(shape="random", shape_seed=5)
    assert seeded.fixed_outline
    np.testing.assert_array_equal(seeded.outline(None), seeded.outline(np.random.default_rng(1)))
    drawn = EnvConfig(shape="random")
    assert not drawn.fixed_outline
    a = drawn.outline(np.random.default_rng(1))
    b = drawn.outline(np.random.default_rng(2))
    assert a.shape[1] == 2 and not np.array_equal(a, b)
    with pytest.raises(ValueError, match="needs a random generator"):
        drawn.outline(None)
