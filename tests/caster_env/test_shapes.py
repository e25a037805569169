"""Outlines and caster layouts: geometry facts a user relies on when placing casters."""

import math

import numpy as np
import pytest

from caster_env.shapes import (
    SHAPES,
    boundary_distance,
    check_polygon,
    default_nominal,
    named_shape,
    point_in_polygon,
    polygon_area,
    polygon_centroid,
    random_polygon,
    support_margin,
    validate_casters,
)
from estimation.kinematics import CasterGeometry

GEOMETRY = CasterGeometry()


def _grid_area(vertices: np.ndarray, n: int = 400) -> tuple[float, float]:
    """Area from point_in_polygon on an n x n grid, and the bound on its error.

    Only grid cells cut by the outline can be misclassified: at most (perimeter / h + 4) cells
    of area h^2 each, for a cell size h.
    """
    lo, hi = vertices.min(0), vertices.max(0)
    h = float(max(hi - lo)) / n
    xs = np.arange(lo[0] + h / 2, hi[0], h)
    ys = np.arange(lo[1] + h / 2, hi[1], h)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    perimeter = float(np.hypot(*(np.roll(vertices, -1, 0) - vertices).T).sum())
    return point_in_polygon(pts, vertices).sum() * h * h, (perimeter / h + 4) * h * h


@pytest.mark.parametrize("name", SHAPES)
def test_named_shapes_are_ccw_centred_and_fill_their_box(name):
    v = named_shape(name, (1.0, 0.6))
    assert polygon_area(v) > 0
    np.testing.assert_allclose(polygon_centroid(v), 0.0, atol=1e-12)
    np.testing.assert_allclose(v.max(0) - v.min(0), (1.0, 0.6), rtol=1e-12)
    check_polygon(v)
    area, err = _grid_area(v)
    assert abs(area - polygon_area(v)) <= err


def test_named_shape_areas_and_concavity():
    box = 1.2 * 0.8
    expected = {"rectangle": box, "l-shape": 0.75 * box, "triangle": 0.5 * box,
                "table": box - 2 * (1.2 / 3) * (0.8 / 4)}
    for name, area in expected.items():
        v = named_shape(name)
        assert polygon_area(v) == pytest.approx(area, rel=1e-12)
        edges = np.roll(v, -1, 0) - v
        turns = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
        assert (turns < 0).any() == (name in ("l-shape", "table")), name  # a reflex vertex


def test_named_shape_rejects_unknown_names_and_bad_sizes():
    with pytest.raises(ValueError, match="rectangle, l-shape, triangle, table"):
        named_shape("hexagon")
    with pytest.raises(ValueError, match="width"):
        named_shape("rectangle", (1.0, -0.5))
    with pytest.raises(ValueError, match="length"):
        named_shape("rectangle", (math.nan, 0.5))


def test_random_polygon_is_seeded_simple_and_centred():
    a = random_polygon(np.random.default_rng(7))
    b = random_polygon(np.random.default_rng(7))
    c = random_polygon(np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    for seed in range(20):
        v = random_polygon(np.random.default_rng(seed), n_vertices=5 + seed % 7, radius=0.5)
        np.testing.assert_array_equal(check_polygon(v), v)  # simple, already CCW
        np.testing.assert_allclose(polygon_centroid(v), 0.0, atol=1e-12)
        area, err = _grid_area(v)
        assert abs(area - polygon_area(v)) <= err


def test_random_polygon_rejects_bad_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="n_vertices"):
        random_polygon(rng, n_vertices=2)
    with pytest.raises(ValueError, match="radius"):
        random_polygon(rng, radius=0.0)
    with pytest.raises(ValueError, match="irregularity"):
        random_polygon(rng, irregularity=1.0)


def test_point_in_polygon_on_a_concave_outline():
    v = named_shape("l-shape", (2.0, 2.0))  # box [-1, 1]^2 less its upper-right quarter, shifted
    shift = polygon_centroid(np.array([(-1, -1), (1, -1), (1, 0), (0, 0), (0, 1), (-1, 1.0)]))
    pts = np.array([(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5), (1.5, 0.0)]) - shift
    np.testing.assert_array_equal(point_in_polygon(pts, v), [True, True, True, False, False])
    np.testing.assert_allclose(boundary_distance(pts[:1], v), 0.5)


def test_check_polygon_errors_and_orientation():
    square = np.array([(0, 0), (1, 0), (1, 1), (0, 1.0)])
    np.testing.assert_array_equal(check_polygon(square[::-1]), square[::-1][::-1])
    with pytest.raises(ValueError, match="edges 0 and 2 intersect"):
        check_polygon([(0, 0), (1, 1), (1, 0), (0, 1)])  # bow tie
    with pytest.raises(ValueError, match="non-finite value in vertex 1"):
        check_polygon([(0, 0), (np.nan, 0), (0, 1)])
    with pytest.raises(ValueError, match="no area"):
        check_polygon([(0, 0), (1, 0), (2, 0)])
    with pytest.raises(ValueError, match=r"shape \(M, 2\)"):
        check_polygon([(0, 0), (1, 0)])


def test_default_nominal_rectangle_is_the_inset_corners():
    nominal = default_nominal(named_shape("rectangle"), 4)
    np.testing.assert_allclose(nominal, [(0.5, 0.3), (-0.5, 0.3), (-0.5, -0.3), (0.5, -0.3)])


@pytest.mark.parametrize("name", [*SHAPES, "random"])
def test_default_nominal_is_inside_inset_and_separated(name):
    v = random_polygon(np.random.default_rng(3)) if name == "random" else named_shape(name)
    for n in range(1, 9):
        nominal = default_nominal(v, n)
        assert nominal.shape == (n, 2)
        validate_casters(v, nominal, GEOMETRY)  # inside, swept circles apart
        # the margin is 0.1 m unless halved for lack of room; rounding to 1 um costs 1e-6 m
        assert boundary_distance(nominal, v).min() >= 0.05 - 1e-6


def test_support_margin_is_the_signed_distance_to_the_hull():
    square = [(1, 1), (-1, 1), (-1, -1), (1, -1), (0.2, 0.3)]  # an inner point changes nothing
    assert support_margin(square, (0, 0)) == pytest.approx(1.0, rel=1e-5)
    assert support_margin(square, (0.5, -0.25)) == pytest.approx(0.5, rel=1e-5)
    assert support_margin(square, (3.0, 0.0)) == pytest.approx(-2.0, rel=1e-5)
    assert support_margin([(0, 0), (1, 0)], (0.5, 0)) == 0.0


@pytest.mark.parametrize("name", [*SHAPES, "random"])
def test_default_nominal_holds_the_centroid_well_inside(name):
    rngs = [np.random.default_rng(seed) for seed in range(10)]
    outlines = [random_polygon(r) for r in rngs] if name == "random" else [named_shape(name)]
    for v in outlines:
        for n in range(3, 9):
            depth = support_margin(default_nominal(v, n), polygon_centroid(v))
            # named outlines reach the 0.1 m target; a random one at least exceeds the default
            # 0.06 m placement error, so a displaced layout still carries the object
            assert depth >= (0.1 - 1e-3 if name != "random" else 0.06), (name, n, depth)


def test_default_nominal_single_caster_sits_at_the_centroid():
    np.testing.assert_allclose(default_nominal(named_shape("table"), 1), [(0.0, 0.0)], atol=1e-6)


def test_default_nominal_too_many_for_a_small_object():
    with pytest.raises(ValueError, match="too small to hold 8 casters"):
        default_nominal(named_shape("rectangle", (0.1, 0.1)), 8)
    with pytest.raises(ValueError, match="n_casters"):
        default_nominal(named_shape("rectangle"), 0)


def test_validate_casters_names_the_offending_caster():
    v = named_shape("table")
    good = default_nominal(v, 4)
    np.testing.assert_array_equal(validate_casters(v, good, GEOMETRY), good)
    outside = good.copy()
    outside[2] = (0.0, -0.35)  # inside the table's cut-out
    with pytest.raises(ValueError, match="caster 2 at .* outside the object"):
        validate_casters(v, outside, GEOMETRY)
    close = good.copy()
    close[3] = close[1] + (0.1, 0.0)  # 0.1 m < 2 l = 0.1132 m
    with pytest.raises(ValueError, match="casters 1 and 3 overlap"):
        validate_casters(v, close, GEOMETRY)
    with pytest.raises(ValueError, match=r"casters 0 and 3 overlap: 0.6000 m .*min_separation"):
        validate_casters(v, good, GEOMETRY, min_separation=1.5)  # (0.5, +-0.3): 0.6 m apart
    with pytest.raises(ValueError, match="true caster 0 has a non-finite"):
        validate_casters(v, [(math.inf, 0.0)], GEOMETRY, name="true caster")
