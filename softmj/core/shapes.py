"""Signed distance to MuJoCo's primitive shapes in their local frame.

Conventions are MuJoCo's: a plane is z = 0 with normal +z (its size only sets rendering); a
sphere has radius size[0]; a capsule radius size[0] and half-length size[1] along z; a box
half-sizes size[0..2]; a cylinder radius size[0] and half-height size[1] along z; an
ellipsoid semi-axes size[0..2]. A convex mesh is given by its vertices (`convex_hull_distance`).

Every function returns `(distance, normal)`: distance [m], negative inside, shape (n,), and the
outward unit normal of the closest surface point, shape (n, 3). All are exact except the
ellipsoid (see `ellipsoid_distance`). Points in a tie (the centre of a sphere or box, the axis
of a cylinder) get one valid choice, each function's docstring says which; a NaN coordinate
gives a NaN distance.

The primitives are vectorized numpy over points with per-point sizes (`PRIMITIVES`, by the
kind codes of `KIND_CODES`), so that the contact search (softmj.core.detection) measures all
the (shape, node) pairs of one kind in one call; the public functions take scalar or
per-point sizes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from softmj.errors import ContactError

#: Primitive kinds `signed_distance` knows; "convex" needs vertices.
KINDS = ("plane", "sphere", "capsule", "box", "cylinder", "ellipsoid", "convex")

#: Integer code of each kind (tables of shapes, `PRIMITIVES`): its index in `KINDS`.
KIND_CODES = {kind: code for code, kind in enumerate(KINDS)}
PLANE, SPHERE, CAPSULE, BOX, CYLINDER, ELLIPSOID, CONVEX = range(len(KINDS))

#: Entries of `size` each kind uses (all must be > 0).
SIZE_ENTRIES = {"plane": 0, "sphere": 1, "capsule": 2, "box": 3, "cylinder": 2, "ellipsoid": 3}


def _points(points: object, name: str = "points") -> np.ndarray:
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ContactError(f"{name} must have shape (n, 3), got {array.shape}")
    return array


def check_size(kind: str, size: object) -> np.ndarray:
    """`size` as a (3,) float array after checking the entries `kind` uses are > 0.

    Raises:
        ContactError: unknown kind (the message lists the valid ones) or a bad size.
    """
    if kind not in SIZE_ENTRIES:
        raise ContactError(f"unknown shape kind {kind!r}; valid kinds: {list(KINDS)}")
    array = np.zeros(3)
    raw = np.atleast_1d(np.asarray(size, dtype=float))
    if raw.ndim != 1 or raw.size > 3:
        raise ContactError(f"{kind} size must have at most 3 entries, got shape {raw.shape}")
    array[: raw.size] = raw
    used = array[: SIZE_ENTRIES[kind]]
    if raw.size < SIZE_ENTRIES[kind] or not np.all(np.isfinite(used)) or np.any(used <= 0):
        raise ContactError(
            f"{kind} size needs {SIZE_ENTRIES[kind]} positive entries, got {raw.tolist()}"
        )
    return array


# The primitives, vectorized: points (n, 3) and per-point sizes (n, 3) -----------------------


def _sign(x: np.ndarray) -> np.ndarray:
    """+1 where x >= 0, -1 elsewhere (a sign that never returns 0)."""
    return np.where(x >= 0.0, 1.0, -1.0)


def _unit(vectors: tuple[np.ndarray, ...], norm: np.ndarray, fallback: tuple[float, ...]):
    """The columns `vectors` (each (n,)) divided by `norm` (n,) as a normal (n, 3); where
    norm is 0, the `fallback` direction (NaN norms give NaN normals)."""
    nonzero = norm != 0.0
    safe = np.where(nonzero, norm, 1.0)
    return np.stack(
        [np.where(nonzero, v / safe, f) for v, f in zip(vectors, fallback, strict=True)], axis=1
    )


def _plane(size: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance z, normal +z."""
    normal = np.zeros_like(p)
    normal[:, 2] = 1.0
    return p[:, 2].copy(), normal


def _sphere(size: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|p| - r, normal p / |p| (+z at the centre)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    norm = np.sqrt(x * x + y * y + z * z)
    return norm - size[:, 0], _unit((x, y, z), norm, (0.0, 0.0, 1.0))


def _capsule(size: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the segment z in [-half_length, half_length] minus the radius (+x on it)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    half = size[:, 1]
    w = z - np.minimum(np.maximum(z, -half), half)
    norm = np.sqrt(x * x + y * y + w * w)
    return norm - size[:, 0], _unit((x, y, w), norm, (1.0, 0.0, 0.0))


def _box(size: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact box SDF: |max(q, 0)| outside, max(q) inside, q = |p| - half.

    Inside, the normal is that of the first face reaching max(q), sign +1 for a coordinate >= 0.
    """
    q = np.abs(p) - size
    o = np.maximum(q, 0.0)
    ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
    norm = np.sqrt(ox * ox + oy * oy + oz * oz)
    sign = _sign(p)
    outside = norm != 0.0
    face = np.where(
        (q[:, 0] >= q[:, 1]) & (q[:, 0] >= q[:, 2]), 0, np.where(q[:, 1] >= q[:, 2], 1, 2)
    )
    rows = np.arange(len(p))
    inner = np.zeros_like(p)
    inner[rows, face] = sign[rows, face]
    safe = np.where(outside, norm, 1.0)[:, None]
    normal = np.where(outside[:, None], sign * o / safe, inner)
    return np.where(outside, norm, q[rows, face]), normal


def _cylinder(size: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact cylinder SDF on q = (rho - r, |z| - h), rho the distance to the z axis.

    The radial direction on the axis is +x; inside, the side wins a tie with a cap.
    """
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    rho = np.sqrt(x * x + y * y)
    off_axis = rho > 0.0
    safe_rho = np.where(off_axis, rho, 1.0)
    rx, ry = np.where(off_axis, x / safe_rho, 1.0), np.where(off_axis, y / safe_rho, 0.0)
    q0, q1 = rho - size[:, 0], np.abs(z) - size[:, 1]
    o0, o1 = np.maximum(q0, 0.0), np.maximum(q1, 0.0)
    norm = np.sqrt(o0 * o0 + o1 * o1)
    outside = norm != 0.0
    safe = np.where(outside, norm, 1.0)
    side = q0 >= q1
    sz = _sign(z)
    normal = np.stack(
        [
            np.where(outside, o0 * rx / safe, np.where(side, rx, 0.0)),
            np.where(outside, o0 * ry / safe, np.where(side, ry, 0.0)),
            np.where(outside, o1 * sz / safe, np.where(side, 0.0, sz)),
        ],
        axis=1,
    )
    return np.where(outside, norm, np.where(side, q0, q1)), normal


def _ellipsoid(size: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Approximate ellipsoid SDF k0 (k0 - 1) / k1 (see `ellipsoid_distance`)."""
    s = p / size
    g = p / (size * size)
    sx, sy, sz, gx, gy, gz = s[:, 0], s[:, 1], s[:, 2], g[:, 0], g[:, 1], g[:, 2]
    k0 = np.sqrt(sx * sx + sy * sy + sz * sz)
    k1 = np.sqrt(gx * gx + gy * gy + gz * gz)
    a, b, c = size[:, 0], size[:, 1], size[:, 2]
    shortest = np.where((a <= b) & (a <= c), 0, np.where(b <= c, 1, 2))
    rows = np.arange(len(p))
    centre = np.zeros_like(p)
    centre[rows, shortest] = 1.0
    away = k1 != 0.0
    safe = np.where(away, k1, 1.0)
    normal = np.where(away[:, None], g / safe[:, None], centre)
    return np.where(away, k0 * (k0 - 1.0) / safe, -size[rows, shortest]), normal


#: The primitive of each kind code (not CONVEX), on points (n, 3) and sizes (n, 3).
PRIMITIVES = {
    PLANE: _plane,
    SPHERE: _sphere,
    CAPSULE: _capsule,
    BOX: _box,
    CYLINDER: _cylinder,
    ELLIPSOID: _ellipsoid,
}


def _evaluate(kind: int, size: object, points: object) -> tuple[np.ndarray, np.ndarray]:
    """The primitive `kind` at points (n, 3) with `size` (3,) for all points or (n, 3) per
    point."""
    points = _points(points)
    sizes = np.empty((len(points), 3))
    sizes[:] = np.asarray(size, dtype=float)
    return PRIMITIVES[kind](sizes, points)


def _entries(*entries: float | np.ndarray) -> np.ndarray:
    """Size entries, each a scalar or per-point (n,), as a size (3,) or (n, 3) (zero-padded)."""
    columns = np.broadcast_arrays(*(np.asarray(e, dtype=float) for e in entries))
    size = np.zeros((*columns[0].shape, 3))
    for j, column in enumerate(columns):
        size[..., j] = column
    return size


def plane_distance(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The infinite plane z = 0: distance z, normal +z."""
    return _evaluate(PLANE, np.zeros(3), points)


def sphere_distance(
    radius: float | np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """|p| - r, normal p / |p| (+z at the centre); `radius` scalar or per point (n,)."""
    return _evaluate(SPHERE, _entries(radius), points)


def capsule_distance(
    radius: float | np.ndarray, half_length: float | np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the segment z in [-half_length, half_length] minus the radius (normal +x on
    the segment); sizes scalar or per point (n,)."""
    return _evaluate(CAPSULE, _entries(radius, half_length), points)


def box_distance(half: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact box SDF: |max(q, 0)| outside, max(q) inside, q = |p| - half; `half` (3,) or per
    point (n, 3). Inside, the first face reaching max(q), its sign +1 for a coordinate >= 0."""
    return _evaluate(BOX, half, points)


def cylinder_distance(
    radius: float | np.ndarray, half_height: float | np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact cylinder SDF on q = (rho - r, |z| - h), rho the distance to the z axis; sizes
    scalar or per point (n,). On the axis the radial direction is +x; inside, a tie between
    side and cap takes the side."""
    return _evaluate(CYLINDER, _entries(radius, half_height), points)


def ellipsoid_distance(semi_axes: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Approximate ellipsoid SDF: d = k0 (k0 - 1) / k1, k0 = |p / a|, k1 = |p / a^2|; `semi_axes`
    (3,) or per point (n, 3).

    The normal is the exact direction of the gradient of the ellipsoid function |p / a| at p,
    normalize(p / a^2), which is the exact surface normal for points on the surface.

    Accuracy: d is exact on the surface (d = 0 exactly there, so inside/outside is exact),
    exact everywhere for a sphere, and exact along the three axes outside the ellipsoid and
    inside it down to the depth of the local centre of curvature; elsewhere it is the Newton
    estimate (k0 - 1) / |grad k0| of the distance, whose error is second order in d: measured
    outside, the relative error is below 0.2 |d| / min(a) for semi-axes 2:1:1 and below
    0.65 |d| / min(a) for 4:2:1 (0.2 % and 0.65 % at |d| = 0.01 min(a)). Deep inside (|d|
    comparable to min(a)) it overestimates the depth; contacts only use it near the surface.
    The centre gets d = -min(a) and the normal of the (first) shortest axis.
    """
    return _evaluate(ELLIPSOID, semi_axes, points)


def signed_distance(
    kind: str, size: np.ndarray, points: np.ndarray, vertices: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance of local-frame points to a primitive, MuJoCo conventions.

    Args:
        kind: one of `KINDS`.
        size: MuJoCo geom size [m], shape (3,) (unused entries ignored).
        points: query points in the shape's frame [m], shape (n, 3).
        vertices: convex mesh vertices in the shape's frame [m], shape (k, 3), or a `Hull`;
            only for kind "convex".

    Returns:
        distance [m], shape (n,), negative inside; outward unit normal, shape (n, 3).

    Raises:
        ContactError: unknown kind (listing the valid ones), bad size or points.
    """
    points = _points(points)
    if kind == "convex":
        if vertices is None:
            raise ContactError("shape kind 'convex' needs vertices")
        return convex_hull_distance(vertices, points)
    size = check_size(kind, size)
    return _evaluate(KIND_CODES[kind], size, points)


# Convex meshes -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hull:
    """The convex hull of mesh vertices: facet planes and triangles, built once by qhull.

    Attributes:
        planes: outward unit normals and offsets, shape (m, 4): n . x + offset <= 0 inside.
        triangles: corner coordinates of the hull's triangles [m], shape (m, 3, 3).
    """

    planes: np.ndarray
    triangles: np.ndarray = field(repr=False)

    @classmethod
    def of(cls, vertices: object) -> Hull:
        vertices = _points(vertices, "convex vertices")
        try:
            hull = ConvexHull(vertices)
        except (QhullError, ValueError) as error:
            raise ContactError(
                f"convex vertices do not span a volume ({len(vertices)} given): {error}"
            ) from None
        return cls(np.array(hull.equations), vertices[hull.simplices])


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest points of triangles to points (Ericson's Voronoi regions), shape (n, m, 3).

    p: (n, 1, 3); tri: (1, m, 3, 3).
    """
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        total = va + vb + vc
        v, w = vb / total, vc / total
    choices = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    values = [
        a,
        b,
        a + t_ab[..., None] * ab,
        c,
        a + t_ac[..., None] * ac,
        b + t_bc[..., None] * (c - b),
    ]
    interior = a + v[..., None] * ab + w[..., None] * ac
    result = interior
    for choice, value in zip(reversed(choices), reversed(values), strict=True):
        result = np.where(choice[..., None], value, result)
    return result


def convex_hull_distance(
    vertices: np.ndarray | Hull,
    points: np.ndarray,
    exact_below: float = np.inf,
    chunk: int = 256,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance to the convex hull of vertices.

    Inside (and on the surface) the distance is max_j (n_j . p + offset_j), exact for a
    convex polytope, with that facet's normal. Outside, max-plane is only a lower bound, so
    the distance is computed exactly by projection onto the hull's triangles (closest point
    over all triangles), the normal pointing from that closest point to p. Cost is
    O(n_points x n_triangles), in chunks of `chunk` points.

    Args:
        vertices: mesh vertices in the shape's frame [m], shape (k, 3), or a prebuilt `Hull`.
        points: query points in the same frame [m], shape (n, 3).
        exact_below: points whose max-plane lower bound is already >= this [m] keep that
            bound (and the facet normal) instead of the exact projection: a contact search
            passes its margin, since such points cannot be candidates.
    """
    hull = vertices if isinstance(vertices, Hull) else Hull.of(vertices)
    points = _points(points)
    plane_values = points @ hull.planes[:, :3].T + hull.planes[:, 3]
    face = np.argmax(plane_values, axis=1)
    distance = plane_values[np.arange(len(points)), face]
    normal = hull.planes[face, :3].copy()
    outside = np.flatnonzero((distance > 0.0) & (distance < exact_below))
    for start in range(0, outside.size, chunk):
        index = outside[start : start + chunk]
        p = points[index]
        closest = _closest_on_triangles(p[:, None, :], hull.triangles[None])
        gaps = np.linalg.norm(p[:, None, :] - closest, axis=-1)
        nearest = np.argmin(gaps, axis=1)
        rows = np.arange(index.size)
        distance[index] = gaps[rows, nearest]
        normal[index] = (p - closest[rows, nearest]) / distance[index, None]
    return distance, normal


# Frames ----------------------------------------------------------------------------------------


def to_local(points_world: np.ndarray, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """World points [m] (n, 3) into a frame at `position` (3,) with axes `rotation` (3, 3).

    `rotation` holds the frame's axes as columns in world coordinates (MuJoCo's xmat).
    """
    return (np.asarray(points_world, float) - position) @ rotation


def to_world(points_local: np.ndarray, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Local points [m] (n, 3) back to world coordinates."""
    return np.asarray(points_local, float) @ rotation.T + position


def vectors_to_world(vectors_local: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Local directions (normals, forces) (n, 3) to world coordinates."""
    return np.asarray(vectors_local, float) @ rotation.T


def surface_velocity(
    points_world: np.ndarray,
    linear_velocity: np.ndarray,
    angular_velocity: np.ndarray,
    origin: np.ndarray,
) -> np.ndarray:
    """Velocity [m/s] of rigid-body material at points: v + w x (p - origin), shape (n, 3).

    Args:
        points_world: points [m], shape (n, 3).
        linear_velocity: velocity of the point `origin` [m/s], shape (3,).
        angular_velocity: angular velocity [rad/s], shape (3,), world frame.
        origin: the reference point of the linear velocity [m], shape (3,).
    """
    arms = np.asarray(points_world, float) - np.asarray(origin, float)
    return np.asarray(linear_velocity, float) + np.cross(np.asarray(angular_velocity, float), arms)
