"""Contact candidates between a body's nodes and rigid shapes: the one detection path.

Both the core's obstacles (softmj.core.obstacles) and the coupling's MuJoCo geoms
(softmj.coupling.detect) describe their shapes as a `ShapeTable` (kind, size, friction,
bounding radius, convex hull) and their current poses and velocities as a `ShapeMotion`;
`find_contacts` turns the body's nodes (world positions, velocities) into the ContactSet the
contact solver takes.

For each shape the nodes are taken to its frame and their signed distance and outward
normal measured exactly (softmj.core.shapes; the ellipsoid's is approximate). Nodes closer
than the reach are candidates; the contact solver decides which of them touch. Per candidate
the normal (from the obstacle into the body) and the obstacle's surface velocity at the node,
v + w x (x - origin), are expressed in the body's frame, and the friction is max(shape's,
body's). A 2D body sees the projection of the 3D normal on its plane (renormalized);
candidates whose normal keeps less than `MIN_IN_PLANE` in the plane are dropped.

The reach grows with the relative speed so a node cannot cross it in one step dt:
reach_g = margin + 2 dt (|v_g| + |w_g| r_g + max node speed), r_g the shape's bounding radius
(dt = 0 keeps the margin itself). Only the nodes within reach_g of a box holding the shape (in
its frame: the box itself, the box around a sphere, capsule, cylinder or hull, the half-space
under a plane; for an ellipsoid, whose distance is approximate far away, its bounding sphere)
are measured, which never drops a node closer than reach_g to the shape.

`search_pairs` is the search in vectorized numpy: the frame change and the pre-filter over
every (shape, node) pair at once, then one primitive call per kind over the pairs that passed,
shape by shape, node by node. It serves tables with convex hulls; the others, the common case
of a coupling step, go to its compiled twin (softmj.core.detection_compiled), because there
numpy's per-call overhead made detection several times slower per step.

A search that finds nothing also returns a `Clearance`: no node is nearer a shape than its
clearance (the distances measured, the distances to the box or bounding sphere of the pairs
not measured). `stays_clear` then tells, more cheaply than a search, that a later state still
has no candidate: the clearance minus how far any node moved and any point of each shape
moved (rigidly, within its bounding radius) still exceeds the reach. Only exact distances
count: no clearance while a node is near an ellipsoid (approximate distance) or a plane turned.
It is compiled too; `clear_since` is its numpy twin.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from softmj.core import detection_compiled as compiled
from softmj.core.contact import ContactSet
from softmj.core.shapes import (
    CONVEX,
    ELLIPSOID,
    KIND_CODES,
    PLANE,
    PRIMITIVES,
    Hull,
    convex_hull_distance,
)
from softmj.errors import ContactError

#: In 2D, drop candidates whose normal keeps less than this fraction in the body's plane.
MIN_IN_PLANE = 0.5


def bounding_radius(kind: str, size: np.ndarray, hull: Hull | None = None) -> float:
    """Radius [m] of a sphere about the shape's origin holding it (MuJoCo's geom_rbound for
    primitives; 0 for a plane, which is unbounded)."""
    r, h = float(size[0]), float(size[1])
    if kind == "convex":
        if hull is None:
            raise ContactError("shape kind 'convex' needs a hull")
        return float(np.linalg.norm(hull.triangles.reshape(-1, 3), axis=1).max())
    radii = {
        "plane": 0.0,
        "sphere": r,
        "capsule": r + h,
        "cylinder": float(np.hypot(r, h)),
        "box": float(np.linalg.norm(size)),
        "ellipsoid": float(np.max(size)),
    }
    if kind not in radii:
        raise ContactError(f"unknown shape kind {kind!r}; valid kinds: {list(KIND_CODES)}")
    return radii[kind]


def _bounds(kind: str, size: np.ndarray, hull: Hull | None) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (3,) of a box holding the shape, in its frame [m] (unbounded
    for an ellipsoid, which is pre-filtered by its bounding sphere instead)."""
    inf = np.inf
    if kind == "plane":
        return np.array([-inf, -inf, -inf]), np.array([inf, inf, 0.0])
    if kind == "convex":
        corners = hull.triangles.reshape(-1, 3)
        return corners.min(axis=0), corners.max(axis=0)
    r, h = size[0], size[1]
    half = {
        "sphere": [r, r, r],
        "capsule": [r, r, h + r],
        "box": size,
        "cylinder": [r, r, h],
        "ellipsoid": [inf, inf, inf],
    }[kind]
    half = np.array(half, dtype=float)
    return -half, half


@dataclass(frozen=True)
class ShapeTable:
    """The fixed data of a list of shapes, as arrays (made once per list: `of`).

    Attributes:
        kinds: kind codes (softmj.core.shapes.KIND_CODES), shape (g,).
        sizes: MuJoCo sizes [m], shape (g, 3). friction: Coulomb coefficients, shape (g,).
        rbound: bounding-sphere radii [m], shape (g,) (0 for planes).
        hulls: the convex hull of each convex shape, None for the others, length g.
        lower, upper: corners of a box holding each shape in its frame [m], shape (g, 3).
        convex: positions of the convex shapes, shape (c,).
        distinct: the kind codes present, in increasing order.
    """

    kinds: np.ndarray
    sizes: np.ndarray
    friction: np.ndarray
    rbound: np.ndarray
    hulls: tuple[Hull | None, ...]
    lower: np.ndarray
    upper: np.ndarray
    convex: np.ndarray
    distinct: tuple[int, ...]

    @classmethod
    def of(
        cls,
        kinds: Sequence[str],
        sizes: Sequence[np.ndarray],
        friction: Sequence[float],
        rbound: Sequence[float],
        hulls: Sequence[Hull | None],
    ) -> ShapeTable:
        """The table of shapes given kind by kind name, size (3,), friction, bounding radius
        and hull (convex shapes only).

        Raises:
            ContactError: an unknown kind (the message lists the valid ones), a convex
                shape without its hull.
        """
        for kind, hull in zip(kinds, hulls, strict=True):
            if kind not in KIND_CODES:
                raise ContactError(f"unknown shape kind {kind!r}; valid kinds: {list(KIND_CODES)}")
            if kind == "convex" and hull is None:
                raise ContactError("shape kind 'convex' needs a hull")
        sizes = np.array(sizes, dtype=float).reshape(-1, 3)
        bounds = [_bounds(k, s, h) for k, s, h in zip(kinds, sizes, hulls, strict=True)]
        return cls(
            np.array([KIND_CODES[kind] for kind in kinds], dtype=np.int64),
            sizes,
            np.array(friction, dtype=float),
            np.array(rbound, dtype=float),
            tuple(hulls),
            np.array([b[0] for b in bounds]).reshape(-1, 3),
            np.array([b[1] for b in bounds]).reshape(-1, 3),
            np.array([i for i, kind in enumerate(kinds) if kind == "convex"], dtype=np.int64),
            tuple(sorted({KIND_CODES[kind] for kind in kinds})),
        )


@dataclass(frozen=True)
class ShapeMotion:
    """Poses and velocities of a table's shapes now (world frame).

    Attributes:
        position: origins [m], shape (g, 3). rotation: axes as columns, (g, 3, 3).
        linear: velocities of the origins [m/s], shape (g, 3). angular: [rad/s], (g, 3).
    """

    position: np.ndarray
    rotation: np.ndarray
    linear: np.ndarray
    angular: np.ndarray


@dataclass(frozen=True)
class Clearance:
    """What a search that found nothing measured (see the module docstring).

    Attributes:
        clearance: per shape, no node is nearer it [m], shape (g,) (-inf: none known).
        nodes: the nodes searched, shape (k,); points: their world positions [m], (k, 3).
        motion: the shapes' poses and velocities then.
    """

    clearance: np.ndarray
    nodes: np.ndarray
    points: np.ndarray
    motion: ShapeMotion


_NEXT, _AFTER = np.array([1, 2, 0]), np.array([2, 0, 1])  # cyclic permutations of axes


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products a x b of (n, 3) arrays (cheaper than np.cross on few rows)."""
    return a.take(_NEXT, axis=1) * b.take(_AFTER, axis=1) - a.take(_AFTER, axis=1) * b.take(
        _NEXT, axis=1
    )


def norms(vectors: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean norms of an (n, d) array."""
    return np.sqrt(np.einsum("ij,ij->i", vectors, vectors))


def reaches(
    table: ShapeTable, motion: ShapeMotion, moving: np.ndarray, margin: float, dt: float
) -> np.ndarray:
    """Each shape's reach [m], shape (g,): the margin grown with its speed and the largest
    speed of the nodes' velocities `moving` (k, dim) [m/s] (module docstring; a NaN velocity
    gives NaN reaches: no candidates, never clear)."""
    speed = math.sqrt(np.einsum("ij,ij->i", moving, moving).max(initial=0.0))
    grow = norms(motion.linear) + norms(motion.angular) * table.rbound + speed
    return margin + 2.0 * dt * grow


def _clearance(
    table: ShapeTable,
    local: np.ndarray,
    near: np.ndarray,
    gaps: np.ndarray,
    centre: np.ndarray,
) -> np.ndarray:
    """Per shape (g,), the least distance of a node to it: the `gaps` of the `near` pairs
    (k, g) (-inf near an ellipsoid), the distance to the holding box of the others (from
    their `local` coordinates (k, g, 3)), for an ellipsoid to its bounding sphere (from the
    nodes' distances to its `centre` (k, e)); -inf if one is NaN."""
    outside = np.maximum(np.maximum(table.lower - local, 0.0), local - table.upper)
    distance = np.sqrt((outside * outside).sum(axis=2)).T  # (g, k)
    ellipsoid = table.kinds == ELLIPSOID
    distance[ellipsoid] = centre.T - table.rbound[ellipsoid, None]
    measured = near.T
    distance[measured] = gaps
    distance[ellipsoid[:, None] & measured] = -np.inf
    return np.where(np.isnan(distance), -np.inf, distance).min(axis=1, initial=np.inf)


def _distances(
    table: ShapeTable, shape: np.ndarray, at: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances (p,) and local normals (p, 3) of the local points `at` (p, 3) to the
    shapes `shape` (p,): one primitive call per kind (a convex hull's distances at or above
    its `reach` are lower bounds, see `convex_hull_distance`)."""
    gap, normal = np.empty(shape.size), np.empty((shape.size, 3))
    kinds = table.kinds[shape]
    for kind in table.distinct:
        pairs = np.flatnonzero(kinds == kind)
        if kind != CONVEX:
            gap[pairs], normal[pairs] = PRIMITIVES[kind](table.sizes[shape[pairs]], at[pairs])
            continue
        for slot in np.unique(shape[pairs]).tolist():
            mine = pairs[shape[pairs] == slot]
            gap[mine], normal[mine] = convex_hull_distance(
                table.hulls[slot], at[mine], exact_below=reach[slot]
            )
    return gap, normal


def search_pairs(
    table: ShapeTable,
    motion: ShapeMotion,
    points: np.ndarray,
    moving: np.ndarray,
    margin: float,
    dt: float,
    frame: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (shape, node) pairs within reach, vectorized: their shape slots (m,), node
    positions in `points` (m,), gaps (m,), normals and surface velocities in the body frame
    (m, dim), shape by shape, node by node; and the clearance of each shape (g,).

    points, moving: the nodes' world positions [m] (k, 3) and velocities [m/s] (k, dim);
    margin, dt: see `reaches`; frame: the body's axes in the world (3, dim).
    """
    g, k = table.kinds.size, points.shape[0]
    reach = reaches(table, motion, moving, margin, dt)
    rotation, position = motion.rotation, motion.position
    # Local coordinates (k, g, 3): X R_g - p_g R_g, all shapes in one product.
    origins = np.matmul(position[:, None, :], rotation)[:, 0, :]
    local = (points @ rotation.transpose(1, 0, 2).reshape(3, 3 * g)).reshape(k, g, 3) - origins
    grown = reach[:, None]
    near = ((local >= table.lower - grown) & (local <= table.upper + grown)).all(axis=2)
    centre = np.empty((k, 0))  # the nodes' distances to the ellipsoids' centres
    ellipsoid = np.flatnonzero(table.kinds == ELLIPSOID)
    if ellipsoid.size:
        offset = points[:, None, :] - position[ellipsoid]
        centre = np.sqrt((offset * offset).sum(axis=2))
        near[:, ellipsoid] = centre < table.rbound[ellipsoid] + reach[ellipsoid]
    shape, node = np.nonzero(near.T)  # shape by shape, node by node
    gap, normal = _distances(table, shape, local[node, shape], reach)
    clearance = _clearance(table, local, near, gap, centre)
    hit = np.flatnonzero(gap < reach[shape])
    slots, node, gap = shape[hit], node[hit], gap[hit]
    world_normal = np.matmul(rotation[slots], normal[hit, :, None])[:, :, 0]
    arms = points[node] - position[slots]
    velocity = motion.linear[slots] + cross(motion.angular[slots], arms)
    body_normal, body_velocity = world_normal @ frame, velocity @ frame
    if frame.shape[1] == 2:
        length = np.sqrt((body_normal * body_normal).sum(axis=1))
        keep = length >= MIN_IN_PLANE
        slots, node, gap, body_velocity = slots[keep], node[keep], gap[keep], body_velocity[keep]
        body_normal = body_normal[keep] / length[keep, None]
    return slots, node, gap, body_normal, body_velocity, clearance


def find_contacts(
    table: ShapeTable,
    motion: ShapeMotion,
    nodes: np.ndarray,
    points: np.ndarray,
    moving: np.ndarray,
    frame: np.ndarray,
    margin: float,
    dt: float,
    friction: float | None = None,
) -> tuple[ContactSet, Clearance | None]:
    """The contact candidates of `nodes` (k,) at world `points` (k, 3), and the `Clearance`
    if there are none.

    Args:
        table, motion: the shapes and their current poses and velocities.
        nodes: the body's node indices the candidates name, int64, shape (k,).
        points: the nodes' world positions [m], shape (k, 3).
        moving: the nodes' velocities [m/s], shape (k, dim) (only their largest speed counts).
        frame: the body's axes in the world, shape (3, dim): body components are world
            vectors @ frame.
        margin: base detection margin [m]; dt: the step [s] that grows it (module docstring).
        friction: the body's own friction coefficient; a pair uses max(shape's, body's) like
            MuJoCo, the shape's alone if None.

    They come shape by shape (in the table's order), nodes in the order of `nodes`. Without
    convex shapes the search is compiled (softmj.core.detection_compiled), else `search_pairs`.
    """
    if table.convex.size:
        found = search_pairs(table, motion, points, moving, margin, dt, frame)
    else:
        found = compiled.search_pairs(
            *_contiguous(points, moving, *_motion(motion)),
            table.kinds,
            table.sizes,
            table.lower,
            table.upper,
            table.rbound,
            margin,
            dt,
            np.array(frame, dtype=float),
            MIN_IN_PLANE,
        )
    slots, node, gap, normal, velocity, clearance = found
    mu = table.friction if friction is None else np.maximum(table.friction, friction)
    contacts = ContactSet.trusted(
        nodes=nodes.take(node),
        normal=normal,
        gap=gap,
        obstacle_velocity=velocity,
        friction=mu.take(slots),
        obstacle=slots,
    )
    if contacts.size:
        return contacts, None
    return contacts, Clearance(clearance, nodes.copy(), points.copy(), motion)


def _motion(motion: ShapeMotion) -> tuple[np.ndarray, ...]:
    return motion.position, motion.rotation, motion.linear, motion.angular


def _contiguous(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The arrays as C-contiguous float64 (what the compiled kernels are compiled for)."""
    return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)


def stays_clear(
    clearance: Clearance,
    table: ShapeTable,
    motion: ShapeMotion,
    nodes: np.ndarray,
    points: np.ndarray,
    moving: np.ndarray,
    margin: float,
    dt: float,
) -> bool:
    """True if `find_contacts` (arguments as there) can find no candidate now, given the
    `clearance` of an earlier search of the same nodes (false if `nodes` are not those):
    `clear_since`, compiled (softmj.core.detection_compiled)."""
    then = clearance.motion
    return compiled.clear_since(
        clearance.clearance,
        clearance.nodes,
        *_contiguous(clearance.points, then.position, then.rotation),
        nodes,
        *_contiguous(points, moving, *_motion(motion)),
        table.kinds,
        table.rbound,
        margin,
        dt,
    )


def clear_since(
    clearance: Clearance,
    table: ShapeTable,
    motion: ShapeMotion,
    nodes: np.ndarray,
    points: np.ndarray,
    moving: np.ndarray,
    margin: float,
    dt: float,
) -> bool:
    """`stays_clear` vectorized.

    A node moved by at most d = max |X - X_ref| since, a bounded shape by at most
    e = |p - p_ref| + |R - R_ref|_F rbound (every point of it, rigidly; a plane, only if its
    axes did not turn, by |p - p_ref|): its distance to a node fell by at most d + e. So
    clearance - d - e >= reach (its reach now) leaves it no candidate.
    """
    if nodes.shape != clearance.nodes.shape or not (nodes == clearance.nodes).all():
        return False
    then = clearance.motion
    turned = norms((motion.rotation - then.rotation).reshape(-1, 9))
    if turned[table.kinds == PLANE].any():
        return False
    step = points - clearance.points
    moved = math.sqrt(np.einsum("ij,ij->i", step, step).max(initial=0.0))
    fallen = moved + norms(motion.position - then.position) + turned * table.rbound
    reach = reaches(table, motion, moving, margin, dt)
    return bool((clearance.clearance - fallen >= reach).all())  # NaN: not clear
