"""Object outlines and caster layouts: polygons in the object frame, pure numpy (no pymunk).

A polygon is an ``(M, 2)`` array of vertices [m] in counter-clockwise order, in the object frame
(the frame whose pose the env reports). Named shapes and random ones have their centroid at the
origin; a user's own outline keeps the user's frame.

Example::

    vertices = named_shape("table")
    nominal = default_nominal(vertices, 4)
    validate_casters(vertices, nominal, CasterGeometry())
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
from numpy.typing import ArrayLike

from estimation import defaults
from estimation.kinematics import CasterGeometry, FloatArray

SHAPES: tuple[str, ...] = ("rectangle", "l-shape", "triangle", "table")
"""Names accepted by :func:`named_shape`."""

DEFAULT_MARGIN = 0.1  # inset of the nominal casters from the outline [m]


def named_shape(name: str, size: tuple[float, float] | None = None) -> FloatArray:
    """Vertices of a named outline fitting a ``size`` bounding box, centroid at the origin.

    * ``rectangle``: the plain box.
    * ``l-shape``: the box without its upper-right quarter (concave).
    * ``triangle``: a right triangle with its right angle at the lower left.
    * ``table``: the box with a rectangular cut-out in the middle of each long side, a third of the
      length wide and a quarter of the width deep (concave, like a table seen from above with
      room for two chairs).

    Args:
        name: one of :data:`SHAPES`.
        size: ``(length, width)`` of the bounding box [m]; default
            :data:`estimation.defaults.OBJECT_SIZE`.

    Returns:
        ``(M, 2)`` vertices [m], counter-clockwise.
    """
    length, width = defaults.OBJECT_SIZE if size is None else size
    for label, value in (("length", length), ("width", width)):
        if not (isinstance(value, (int, float, np.number)) and math.isfinite(value) and value > 0):
            raise ValueError(f"shape size {label} must be a positive number [m], got {value!r}")
    u, v = 0.5 * length, 0.5 * width
    if name == "rectangle":
        pts = [(-u, -v), (u, -v), (u, v), (-u, v)]
    elif name == "l-shape":
        pts = [(-u, -v), (u, -v), (u, 0.0), (0.0, 0.0), (0.0, v), (-u, v)]
    elif name == "triangle":
        pts = [(-u, -v), (u, -v), (-u, v)]
    elif name == "table":
        cu, cv = length / 6.0, v - 0.25 * width  # half cut-out length, y of the cut-out floor
        pts = [(-u, -v), (-cu, -v), (-cu, -cv), (cu, -cv), (cu, -v), (u, -v),
               (u, v), (cu, v), (cu, cv), (-cu, cv), (-cu, v), (-u, v)]
    else:
        raise ValueError(f"shape must be one of {', '.join(SHAPES)} or 'random', got {name!r}")
    vertices = np.array(pts, dtype=float)
    return vertices - polygon_centroid(vertices)


def random_polygon(
    rng: np.random.Generator, n_vertices: int = 9, radius: float = 0.6, irregularity: float = 0.45
) -> FloatArray:
    """A seeded irregular simple polygon (generally concave), centroid at the origin.

    The vertices are star-shaped around a centre: angles evenly spaced with a random jitter of up
    to a third of the spacing, distances ``radius * U(1 - irregularity, 1)``. A star-shaped
    polygon visited in angle order is always simple.

    Args:
        rng: random generator (the env passes its ``np_random``).
        n_vertices: number of vertices, at least 3.
        radius: largest distance of a vertex from the centre [m].
        irregularity: relative spread of the vertex distances, in [0, 1).

    Returns:
        ``(n_vertices, 2)`` vertices [m], counter-clockwise.
    """
    if not _is_int(n_vertices) or n_vertices < 3:
        raise ValueError(f"n_vertices must be an integer >= 3, got {n_vertices!r}")
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be positive [m], got {radius!r}")
    if not 0.0 <= irregularity < 1.0:
        raise ValueError(f"irregularity must lie in [0, 1), got {irregularity!r}")
    spacing = 2.0 * math.pi / n_vertices
    angles = np.arange(n_vertices) * spacing + rng.uniform(-spacing / 3, spacing / 3, n_vertices)
    dist = radius * rng.uniform(1.0 - irregularity, 1.0, n_vertices)
    vertices = np.column_stack([dist * np.cos(angles), dist * np.sin(angles)])
    return vertices - polygon_centroid(vertices)


def check_polygon(vertices: ArrayLike, name: str = "vertices") -> FloatArray:
    """Validate an outline and return it as a counter-clockwise ``(M, 2)`` float array.

    Raises:
        ValueError: wrong shape, non-finite values, zero area or self-intersecting edges.
    """
    arr = np.array(vertices, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
        raise ValueError(f"{name} must have shape (M, 2) with M >= 3, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name} has a non-finite value in vertex {bad}")
    m = arr.shape[0]
    for i in range(m):
        for j in range(i + 2, m):
            if i == 0 and j == m - 1:
                continue  # neighbours through the closing edge
            if _segments_cross(arr[i], arr[(i + 1) % m], arr[j], arr[(j + 1) % m]):
                raise ValueError(f"{name} is not a simple polygon: edges {i} and {j} intersect")
    if abs(polygon_area(arr)) < 1e-9:
        raise ValueError(f"{name} encloses no area")
    return arr if polygon_area(arr) > 0 else arr[::-1].copy()


def polygon_area(vertices: ArrayLike) -> float:
    """Signed area [m^2] by the shoelace formula: positive for counter-clockwise vertices."""
    v = np.asarray(vertices, dtype=float)
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_centroid(vertices: ArrayLike) -> FloatArray:
    """Area centroid ``(2,)`` [m] of a simple polygon (either orientation)."""
    v = np.asarray(vertices, dtype=float)
    x, y = v[:, 0], v[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def point_in_polygon(points: ArrayLike, vertices: ArrayLike) -> np.ndarray:
    """Even-odd ray-casting test, vectorised over points.

    Args:
        points: ``(K, 2)`` query points [m].
        vertices: ``(M, 2)`` polygon [m].

    Returns:
        ``(K,)`` bool, ``True`` inside (points exactly on an edge may go either way).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    v = np.asarray(vertices, dtype=float)
    x1, y1 = v[:, 0], v[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    px, py = p[:, :1], p[:, 1:]
    straddles = (y1 > py) != (y2 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
    crossings = np.count_nonzero(straddles & (px < x_cross), axis=1)
    return crossings % 2 == 1


def boundary_distance(points: ArrayLike, vertices: ArrayLike) -> FloatArray:
    """Distance ``(K,)`` [m] from each point to the nearest edge of the polygon (inside or out)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)[:, None, :]
    a = np.asarray(vertices, dtype=float)
    edge = np.roll(a, -1, axis=0) - a
    t = np.clip(((p - a) * edge).sum(-1) / (edge * edge).sum(-1), 0.0, 1.0)
    nearest = a + t[..., None] * edge
    return np.sqrt(((p - nearest) ** 2).sum(-1)).min(axis=1)


def default_nominal(
    vertices: ArrayLike,
    n_casters: int,
    margin: float = DEFAULT_MARGIN,
    geometry: CasterGeometry | None = None,
) -> FloatArray:
    """A sensible nominal caster layout: spread out, inside, ``margin`` away from every edge.

    Candidates are the points of a grid at least ``margin`` from the outline (the margin is
    halved while fewer than ``n_casters`` are left). One caster sits nearest the centroid. More
    casters are placed as far out as possible, for a wide support and a strong lever arm: each
    next caster is the candidate farthest from the centroid among those at least the spacing
    ``sqrt(inset area / N)`` from every caster already placed (ties: the one farthest from
    them); the spacing shrinks when it leaves no room, down to ``2 l`` (swept circles apart).
    For the default 1.2 m x 0.8 m rectangle and 4 casters this gives its corners inset by 0.1 m,
    ``(+-0.5, +-0.3)``. With 3 or more casters the centroid must also sit at least ``margin``
    inside their support polygon (else the object tips when a true position is a little off):
    while it does not, casters are moved one at a time to the candidate that deepens it most,
    restarting from the outermost candidate in each of 8 directions if need be (the deepest
    layout found is kept when none reaches ``margin``).
    The result is sorted by angle around the centroid (counter-clockwise from the +x axis) and
    rounded to 1 um.

    Args:
        vertices: ``(M, 2)`` polygon [m].
        n_casters: number of casters, at least 1.
        margin: wanted clearance from the outline [m].
        geometry: caster dimensions (default :class:`CasterGeometry`), for the ``2 l`` limit.

    Returns:
        ``(N, 2)`` nominal positions [m], accepted by :func:`validate_casters`.

    Raises:
        ValueError: when the object is too small to hold ``n_casters`` casters.
    """
    if not _is_int(n_casters) or n_casters < 1:
        raise ValueError(f"n_casters must be an integer >= 1, got {n_casters!r}")
    v = check_polygon(vertices)
    centre = polygon_centroid(v)
    lo, hi = v.min(axis=0), v.max(axis=0)
    step = float(min(hi - lo)) / 40.0
    axes = [lo[k] + step * np.arange(int(math.floor((hi[k] - lo[k]) / step)) + 1) for k in (0, 1)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    grid = grid[point_in_polygon(grid, v)]
    clearance = boundary_distance(grid, v)
    while True:
        candidates = grid[clearance >= margin - 1e-9]
        if len(candidates) >= n_casters or margin < step:
            break
        margin *= 0.5
    if len(candidates) < n_casters:
        raise ValueError(f"the object is too small to hold {n_casters} casters")
    if n_casters == 1:
        chosen = [int(np.argmin(((candidates - centre) ** 2).sum(1)))]
    else:
        spacing = math.sqrt(len(candidates) * step * step / n_casters)  # [m], area share
        closest = 2.0 * (geometry or CasterGeometry()).link_length + step  # [m], > 2 l rounded
        spacing = max(spacing, closest)
        chosen = _spread(candidates, centre, n_casters, spacing, closest)
        if chosen is None:
            raise ValueError(f"the object is too small to hold {n_casters} casters")
        if n_casters >= 3:
            chosen = _supported(candidates, centre, chosen, spacing, closest, margin)
    points = candidates[chosen]
    rel = points - centre
    angle = np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2 * np.pi)
    angle[np.hypot(rel[:, 0], rel[:, 1]) < 1e-9] = -1.0  # a caster at the centroid comes first
    return np.round(points[np.argsort(angle, kind="stable")], 6) + 0.0


def _spread(
    candidates: FloatArray, centre: FloatArray, count: int, spacing: float, closest: float,
    first: int | None = None,
) -> list[int] | None:
    """Indices of ``count`` candidates, outermost first (or ``first`` first), pairwise at least
    ``spacing`` apart (shrunk down to ``closest`` [m] if need be; ``None`` if even that leaves
    no room)."""
    radius = np.round(np.hypot(*(candidates - centre).T), 6)  # [m], rounded so ties are ties
    while True:
        chosen: list[int] = []
        nearest = np.full(len(candidates), np.inf)  # [m] to the closest chosen candidate
        if first is not None:
            chosen.append(first)
            nearest = np.hypot(*(candidates - candidates[first]).T)
        for _ in range(count - len(chosen)):
            allowed = np.flatnonzero(nearest >= spacing)
            if allowed.size == 0:
                break
            best = allowed[np.lexsort((-nearest[allowed], -radius[allowed]))[0]]
            chosen.append(int(best))
            nearest = np.minimum(nearest, np.hypot(*(candidates - candidates[best]).T))
        if len(chosen) == count:
            return chosen
        if spacing <= closest:
            return None
        spacing = max(0.8 * spacing, closest)


def support_margin(positions: ArrayLike, point: ArrayLike) -> float:
    """Signed distance [m] from ``point`` to the edge of the convex hull of ``positions``:
    positive inside (how far the centre of mass may move before the object tips), negative
    outside, 0 for fewer than 3 casters or casters on one line.

    Evaluated on the hull's support function over 720 directions (relative error < 1e-5).
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 2) - np.asarray(point, dtype=float)
    if len(p) < 3:
        return 0.0
    return float(_support_function(p, _DIRECTIONS_FINE).min())


def _support_function(rel: FloatArray, directions: FloatArray) -> FloatArray:
    """``h(u) = max_p u . p`` for each direction ``u``: ``(D,)``."""
    return (rel @ directions.T).max(axis=0)


def _unit_circle(count: int) -> FloatArray:
    angle = np.arange(count) * (2.0 * math.pi / count)
    return np.column_stack([np.cos(angle), np.sin(angle)])


_DIRECTIONS_FINE = _unit_circle(720)
_DIRECTIONS = _unit_circle(96)  # for the layout search: h under-resolved by < 0.06 % of radius


def _supported(
    candidates: FloatArray, centre: FloatArray, chosen: list[int], spacing: float,
    closest: float, target: float,
) -> list[int]:
    """The spread layout if the centroid is ``target`` deep inside its hull, else the first
    (or deepest) layout :func:`_support` reaches from restarts in 8 directions."""
    rel = candidates - centre

    def starts() -> Iterator[list[int] | None]:
        yield chosen
        for direction in _unit_circle(8):
            first = int(np.argmax(rel @ direction))
            yield _spread(candidates, centre, len(chosen), spacing, closest, first)

    best, best_depth = chosen, -math.inf
    for start in starts():
        if start is None:
            continue
        layout, depth = _support(candidates, centre, start, closest, target)
        if depth >= target:
            return layout
        if depth > best_depth:
            best, best_depth = layout, depth
    return best


def _support(
    candidates: FloatArray, centre: FloatArray, chosen: list[int], closest: float, target: float
) -> tuple[list[int], float]:
    """Move casters, one at a time, to deepen the centroid inside their hull up to ``target``;
    returns the layout and its depth [m]."""
    rel = candidates - centre
    proj = rel @ _DIRECTIONS.T  # (K, D) support of each single candidate
    radius = np.hypot(rel[:, 0], rel[:, 1])
    chosen = list(chosen)
    depth = float(proj[chosen].max(axis=0).min())
    for _ in range(3):
        improved = False
        for i in range(len(chosen)):
            if depth >= target:
                return chosen, depth
            others = chosen[:i] + chosen[i + 1:]
            gap = np.hypot(*(candidates[:, None, :] - candidates[others][None]).transpose(2, 0, 1))
            allowed = np.flatnonzero(gap.min(axis=1) >= closest)
            if allowed.size == 0:
                continue
            h_others = proj[others].max(axis=0)
            depths = np.maximum(proj[allowed], h_others).min(axis=1)
            best = allowed[np.lexsort((-radius[allowed], -np.round(depths, 6)))[0]]
            new_depth = float(np.maximum(proj[best], h_others).min())
            if new_depth > depth + 1e-9:
                chosen[i], depth, improved = int(best), new_depth, True
        if not improved:
            break
    return chosen, depth


def validate_casters(
    vertices: ArrayLike,
    positions: ArrayLike,
    geometry: CasterGeometry,
    min_separation: float | None = None,
    name: str = "caster",
) -> FloatArray:
    """Check a caster layout against the object; return it as an ``(N, 2)`` float array.

    Each steering axis must lie strictly inside the outline (the swept circle of radius ``l``
    may overhang an edge, as a real caster near the edge of a table does). Two casters overlap
    when their steering axes are closer than ``max(min_separation, 2 l)``: their swept circles
    intersect and the links could hit each other.

    Args:
        vertices: ``(M, 2)`` polygon [m].
        positions: ``(N, 2)`` steering-axis positions [m].
        geometry: caster dimensions (``l`` sets the swept circle).
        min_separation: smallest allowed distance between steering axes [m]; ``None``: ``2 l``.
        name: what to call the positions in the error ("true caster", "nominal caster").

    Raises:
        ValueError: naming the first offending caster index.
    """
    p = np.array(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
        raise ValueError(f"{name} positions must have shape (N, 2) with N >= 1, got {p.shape}")
    bad = np.flatnonzero(~np.isfinite(p).all(axis=1))
    if bad.size:
        raise ValueError(f"{name} {bad[0]} has a non-finite position {p[bad[0]].tolist()}")
    inside = point_in_polygon(p, vertices) & (boundary_distance(p, vertices) > 0)
    if not inside.all():
        i = int(np.flatnonzero(~inside)[0])
        raise ValueError(f"{name} {i} at ({p[i, 0]:.4f}, {p[i, 1]:.4f}) m is outside the object")
    limit = 2.0 * geometry.link_length  # [m] swept circles touching
    reason = "2 l, swept circles touching"
    if min_separation is not None and min_separation > limit:
        limit, reason = float(min_separation), "min_separation"
    gap = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    gap[np.diag_indices(len(p))] = np.inf
    if gap.min() < limit:
        i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
        raise ValueError(
            f"{name}s {min(i, j)} and {max(i, j)} overlap: {gap[i, j]:.4f} m apart, "
            f"need at least {limit:.4f} m ({reason})"
        )
    return p


def _segments_cross(p1: FloatArray, p2: FloatArray, q1: FloatArray, q2: FloatArray) -> bool:
    """Whether two closed segments touch or cross (collinear overlaps count)."""

    def orient(a: FloatArray, b: FloatArray, c: FloatArray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on_segment(a: FloatArray, b: FloatArray, c: FloatArray) -> bool:
        return bool(np.all(np.minimum(a, b) - 1e-12 <= c) and np.all(c <= np.maximum(a, b) + 1e-12))

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 and d2 and d3 and d4:
        return True
    return any(
        abs(d) < 1e-15 and on_segment(a, b, c)
        for d, a, b, c in ((d1, q1, q2, p1), (d2, q1, q2, p2), (d3, p1, p2, q1), (d4, p1, p2, q2))
    )


def _is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)
