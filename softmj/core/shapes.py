"""Signed distance to MuJoCo's primitive shapes in their local frame, vectorized over points.

Conventions are MuJoCo's: a plane is z = 0 with normal +z (its size only sets rendering); a
sphere has radius size[0]; a capsule radius size[0] and half-length size[1] along z; a box
half-sizes size[0..2]; a cylinder radius size[0] and half-height size[1] along z; an
ellipsoid semi-axes size[0..2]. A convex mesh is given by its vertices (`convex_hull_distance`).

Every function returns `(distance, normal)`: distance [m], negative inside, shape (n,), and the
outward unit normal of the closest surface point, shape (n, 3). All are exact except the
ellipsoid (see `ellipsoid_distance`). Points in a tie (the centre of a sphere or box, the axis
of a cylinder) get one valid choice.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from softmj.errors import CouplingError

#: Primitive kinds `signed_distance` knows; "convex" needs vertices.
KINDS = ("plane", "sphere", "capsule", "box", "cylinder", "ellipsoid", "convex")

#: Entries of `size` each kind uses (all must be > 0).
SIZE_ENTRIES = {"plane": 0, "sphere": 1, "capsule": 2, "box": 3, "cylinder": 2, "ellipsoid": 3}


def _points(points: object, name: str = "points") -> np.ndarray:
    array = np.asarray(points, dtype=float)
    if array.ndim != 2 or array.shape[1] != 3:
        raise CouplingError(f"{name} must have shape (n, 3), got {array.shape}")
    return array


def _sign(x: np.ndarray) -> np.ndarray:
    """+1 for x >= 0, -1 otherwise (a sign that never returns 0)."""
    return np.where(x >= 0.0, 1.0, -1.0)


def _unit(vectors: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows normalized, `fallback` (3,) where a row is zero; also returns the norms."""
    norms = np.linalg.norm(vectors, axis=1)
    ok = norms > 0.0
    safe = np.where(ok, norms, 1.0)[:, None]
    return np.where(ok[:, None], vectors / safe, fallback), norms


def check_size(kind: str, size: object) -> np.ndarray:
    """`size` as a (3,) float array after checking the entries `kind` uses are > 0.

    Raises:
        CouplingError: unknown kind (the message lists the valid ones) or a bad size.
    """
    if kind not in SIZE_ENTRIES:
        raise CouplingError(f"unknown shape kind {kind!r}; valid kinds: {list(KINDS)}")
    array = np.zeros(3)
    raw = np.atleast_1d(np.asarray(size, dtype=float))
    if raw.ndim != 1 or raw.size > 3:
        raise CouplingError(f"{kind} size must have at most 3 entries, got shape {raw.shape}")
    array[: raw.size] = raw
    used = array[: SIZE_ENTRIES[kind]]
    if raw.size < SIZE_ENTRIES[kind] or not np.all(np.isfinite(used)) or np.any(used <= 0):
        raise CouplingError(
            f"{kind} size needs {SIZE_ENTRIES[kind]} positive entries, got {raw.tolist()}"
        )
    return array


def plane_distance(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The infinite plane z = 0: distance z, normal +z."""
    normal = np.zeros_like(points)
    normal[:, 2] = 1.0
    return points[:, 2].copy(), normal


def sphere_distance(radius: float, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|p| - r, normal p / |p| (+z at the centre)."""
    normal, norms = _unit(points, np.array([0.0, 0.0, 1.0]))
    return norms - radius, normal


def capsule_distance(
    radius: float, half_length: float, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the segment z in [-half_length, half_length] minus the radius."""
    axis_point = np.zeros_like(points)
    axis_point[:, 2] = np.clip(points[:, 2], -half_length, half_length)
    normal, norms = _unit(points - axis_point, np.array([1.0, 0.0, 0.0]))
    return norms - radius, normal


def box_distance(half: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact box SDF: |max(q, 0)| outside, max(q) inside, q = |p| - half."""
    q = np.abs(points) - half
    outside = np.maximum(q, 0.0)
    norm_out = np.linalg.norm(outside, axis=1)
    is_out = norm_out > 0.0
    face = np.argmax(q, axis=1)
    rows = np.arange(len(points))
    distance = np.where(is_out, norm_out, q[rows, face])
    inside_normal = np.zeros_like(points)
    inside_normal[rows, face] = _sign(points[rows, face])
    with np.errstate(invalid="ignore", divide="ignore"):
        outside_normal = _sign(points) * outside / np.where(is_out, norm_out, 1.0)[:, None]
    return distance, np.where(is_out[:, None], outside_normal, inside_normal)


def cylinder_distance(
    radius: float, half_height: float, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact cylinder SDF on q = (rho - r, |z| - h), rho the distance to the z axis."""
    radial, rho = _unit(
        np.column_stack([points[:, :2], np.zeros(len(points))]), np.array([1.0, 0.0, 0.0])
    )
    q = np.column_stack([rho - radius, np.abs(points[:, 2]) - half_height])
    outside = np.maximum(q, 0.0)
    norm_out = np.linalg.norm(outside, axis=1)
    is_out = norm_out > 0.0
    axial = np.zeros_like(points)
    axial[:, 2] = _sign(points[:, 2])
    safe = np.where(is_out, norm_out, 1.0)[:, None]
    outside_normal = (outside[:, :1] * radial + outside[:, 1:] * axial) / safe
    inside_normal = np.where((q[:, 0] >= q[:, 1])[:, None], radial, axial)
    distance = np.where(is_out, norm_out, q.max(axis=1))
    return distance, np.where(is_out[:, None], outside_normal, inside_normal)


def ellipsoid_distance(semi_axes: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Approximate ellipsoid SDF: d = k0 (k0 - 1) / k1, k0 = |p / a|, k1 = |p / a^2|.

    The normal is the exact direction of the gradient of the ellipsoid function |p / a| at p,
    normalize(p / a^2), which is the exact surface normal for points on the surface.

    Accuracy: d is exact on the surface (d = 0 exactly there, so inside/outside is exact),
    exact everywhere for a sphere, and exact along the three axes outside the ellipsoid and
    inside it down to the depth of the local centre of curvature; elsewhere it is the Newton
    estimate (k0 - 1) / |grad k0| of the distance, whose error is second order in d: measured
    outside, the relative error is below 0.2 |d| / min(a) for semi-axes 2:1:1 and below
    0.65 |d| / min(a) for 4:2:1 (0.2 % and 0.65 % at |d| = 0.01 min(a)). Deep inside (|d|
    comparable to min(a)) it overestimates the depth; contacts only use it near the surface.
    The centre gets d = -min(a) and the normal of the shortest axis.
    """
    scaled = points / semi_axes
    k0 = np.linalg.norm(scaled, axis=1)
    gradient = points / semi_axes**2
    k1 = np.linalg.norm(gradient, axis=1)
    centre = k1 == 0.0
    shortest = np.zeros(3)
    shortest[np.argmin(semi_axes)] = 1.0
    normal, _ = _unit(gradient, shortest)
    with np.errstate(invalid="ignore", divide="ignore"):
        distance = np.where(centre, -semi_axes.min(), k0 * (k0 - 1.0) / np.where(centre, 1.0, k1))
    return distance, normal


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
        CouplingError: unknown kind (listing the valid ones), bad size or points.
    """
    points = _points(points)
    if kind == "convex":
        if vertices is None:
            raise CouplingError("shape kind 'convex' needs vertices")
        return convex_hull_distance(vertices, points)
    size = check_size(kind, size)
    if kind == "plane":
        return plane_distance(points)
    if kind == "sphere":
        return sphere_distance(size[0], points)
    if kind == "capsule":
        return capsule_distance(size[0], size[1], points)
    if kind == "box":
        return box_distance(size, points)
    if kind == "cylinder":
        return cylinder_distance(size[0], size[1], points)
    return ellipsoid_distance(size, points)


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
            raise CouplingError(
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
