"""Contact candidates between a soft body's boundary nodes and MuJoCo geoms.

For each geom that may touch the body, the boundary nodes are taken to the geom frame and
their signed distance and outward normal computed exactly (softmj.core.shapes). Nodes closer
than the margin are candidates; the contact solver decides which of them touch. Per candidate
the normal (pointing from the obstacle into the body) and the obstacle's surface velocity at the
node are expressed in the body's core frame. A 2D body sees the projection of the 3D normal on
its plane (renormalized); candidates whose normal is mostly out of the plane are dropped.

The margin grows with the relative speed so a node cannot cross it in one step:
margin_g = margin + 2 dt (|v_g| + |w_g| r_g + max node speed), with r_g the geom's bounding
radius; only the nodes within margin_g of a box holding the shape (in the geom frame: the
box itself, the box around a sphere, capsule, cylinder or mesh hull, the half-space under a
plane; for an ellipsoid, whose distance is approximate far away, its bounding sphere) are
tested, which never drops a node closer than margin_g to the shape.

The work is vectorized over (geom, node) pairs: one frame change and one box test for all
geoms, one signed-distance call per shape kind (geoms of a kind with different sizes are
evaluated together; ellipsoids and meshes one geom at a time), then the normals, surface
velocities and frictions of all hits at once. What does not change between steps (kinds,
sizes, bounds, frictions of a geom list) is computed once per list.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softmj.core.contact import ContactSet
from softmj.core.shapes import (
    box_distance,
    capsule_distance,
    convex_hull_distance,
    cylinder_distance,
    ellipsoid_distance,
    plane_distance,
    sphere_distance,
)
from softmj.coupling.mujoco_side import GeomInfo
from softmj.coupling.placement import Placement

#: In 2D, drop candidates whose normal keeps less than this fraction in the body's plane.
MIN_IN_PLANE = 0.5


@dataclass(frozen=True)
class GeomState:
    """Pose and velocity of a geom at the start of a coupling step (world frame).

    Attributes:
        position: geom origin [m], shape (3,). rotation: geom axes as columns, shape (3, 3).
        linear: velocity of the origin [m/s], shape (3,). angular: [rad/s], shape (3,).
        rbound: bounding-sphere radius [m] (0 for planes: infinite).
    """

    position: np.ndarray
    rotation: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    rbound: float


#: Shape kinds whose distance function takes per-point sizes (so one call serves many geoms).
_BATCHED = {
    "plane": lambda size, points: plane_distance(points),
    "sphere": lambda size, points: sphere_distance(size[:, 0], points),
    "capsule": lambda size, points: capsule_distance(size[:, 0], size[:, 1], points),
    "box": lambda size, points: box_distance(size, points),
    "cylinder": lambda size, points: cylinder_distance(size[:, 0], size[:, 1], points),
}


@dataclass(frozen=True)
class GeomTable:
    """The fixed data of a list of geoms, as arrays (built once per list, see `geom_table`).

    Attributes:
        geoms: the geoms. ids, bodies: MuJoCo geom and body ids, shape (g,).
        sizes: geom_size [m], shape (g, 3). friction: sliding friction, shape (g,).
        groups: (kind, slots) per kind present, slots the positions in `geoms` of that kind.
    """

    geoms: tuple[GeomInfo, ...]
    ids: np.ndarray
    bodies: np.ndarray
    sizes: np.ndarray
    friction: np.ndarray
    groups: tuple[tuple[str, np.ndarray], ...]
    group_of: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    ellipsoids: np.ndarray


def _bounds(geom: GeomInfo) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (3,) of a box holding the geom's shape, in its frame [m]."""
    r, h = geom.size[0], geom.size[1]
    inf = np.inf
    if geom.kind == "plane":
        return np.array([-inf, -inf, -inf]), np.array([inf, inf, 0.0])
    if geom.kind == "convex":
        corners = geom.hull.triangles.reshape(-1, 3)
        return corners.min(axis=0), corners.max(axis=0)
    half = {
        "sphere": [r, r, r],
        "capsule": [r, r, h + r],
        "box": geom.size,
        "cylinder": [r, r, h],
        "ellipsoid": [inf, inf, inf],
    }[geom.kind]
    half = np.array(half, dtype=float)
    return -half, half


def _table(geoms: tuple[GeomInfo, ...]) -> GeomTable:
    kinds = [geom.kind for geom in geoms]
    bounds = [_bounds(geom) for geom in geoms]
    present = list(dict.fromkeys(kinds))
    groups = tuple(
        (kind, np.array([i for i, k in enumerate(kinds) if k == kind], dtype=np.int64))
        for kind in present
    )
    return GeomTable(
        geoms,
        np.array([geom.id for geom in geoms], dtype=np.int64),
        np.array([geom.body for geom in geoms], dtype=np.int64),
        np.array([geom.size for geom in geoms], dtype=float).reshape(-1, 3),
        np.array([geom.friction for geom in geoms], dtype=float),
        groups,
        np.array([present.index(kind) for kind in kinds], dtype=np.int64),
        np.array([b[0] for b in bounds]).reshape(-1, 3),
        np.array([b[1] for b in bounds]).reshape(-1, 3),
        np.array([i for i, kind in enumerate(kinds) if kind == "ellipsoid"], dtype=np.int64),
    )


#: GeomTables by the ids of their GeomInfos; each entry keeps its geoms alive (so an id is
#: never reused while cached). Geom lists are made once per soft body: a few entries.
_TABLES: dict[tuple[int, ...], GeomTable] = {}
_TABLES_KEPT = 64


def geom_table(geoms: list[GeomInfo] | tuple[GeomInfo, ...]) -> GeomTable:
    """The `GeomTable` of these geoms, cached by the identity of the (frozen) GeomInfos."""
    key = tuple(map(id, geoms))
    table = _TABLES.get(key)
    if table is None:
        if len(_TABLES) >= _TABLES_KEPT:
            _TABLES.clear()
        table = _TABLES[key] = _table(tuple(geoms))
    return table


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b for (n, 3) arrays."""
    return np.column_stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ]
    )


def find_candidates(
    placement: Placement,
    positions: np.ndarray,
    velocities: np.ndarray,
    nodes: np.ndarray,
    geoms: list[GeomInfo],
    states: list[GeomState],
    margin: float,
    dt: float,
    friction: float | None = None,
) -> ContactSet:
    """Contact candidates among `nodes` at core `positions` (n, dim) moving at `velocities`.

    Args:
        placement: the body's pose in the world.
        positions: current node positions in the core frame [m], shape (n_nodes, dim).
        velocities: node velocities [m/s], shape (n_nodes, dim).
        nodes: the nodes that may touch (boundary nodes not held by a grasp), shape (k,).
        geoms, states: the geoms the body may touch and their current pose and velocity.
        margin: base detection margin [m].
        dt: coupling step [s].
        friction: the body's own friction coefficient; the pair uses max(geom, body) like
            MuJoCo, the geom's alone if None.

    They come geom by geom (in the order of `geoms`), nodes in the order of `nodes`.
    """
    dim = placement.dim
    if nodes.size == 0 or not geoms:
        return ContactSet.empty(dim)
    table = geom_table(geoms)
    world = placement.to_world(positions[nodes])  # (k, 3)
    moving = velocities[nodes]
    speed = float(np.sqrt(np.einsum("ij,ij->i", moving, moving).max()))
    position = np.array([s.position for s in states], dtype=float)  # (g, 3)
    rotation = np.array([s.rotation for s in states], dtype=float)  # (g, 3, 3)
    linear = np.array([s.linear for s in states], dtype=float)
    angular = np.array([s.angular for s in states], dtype=float)
    rbound = np.array([s.rbound for s in states], dtype=float)
    reach = margin + 2.0 * dt * (
        np.sqrt(np.einsum("gj,gj->g", linear, linear))
        + np.sqrt(np.einsum("gj,gj->g", angular, angular)) * rbound
        + speed
    )
    # Only the nodes within the reach of a box holding the shape (in its frame) can be
    # candidates; ellipsoids use their bounding sphere grown by the reach instead.
    offsets = world[None, :, :] - position[:, None, :]  # (g, k, 3)
    local_all = np.matmul(offsets, rotation)  # (g, k, 3)
    grown = reach[:, None, None]
    near = (
        (local_all >= table.lower[:, None, :] - grown)
        & (local_all <= table.upper[:, None, :] + grown)
    ).all(axis=2)
    if table.ellipsoids.size:
        e = table.ellipsoids
        radius = rbound[e] + reach[e]
        near[e] = np.einsum("gkj,gkj->gk", offsets[e], offsets[e]) < (radius * radius)[:, None]
    pair_geom, pair_node = np.nonzero(near)
    if pair_geom.size == 0:
        return ContactSet.empty(dim)
    local = local_all[pair_geom, pair_node]
    distance = np.empty(pair_geom.size)
    normal_local = np.empty((pair_geom.size, 3))
    pair_group = table.group_of[pair_geom] if len(table.groups) > 1 else None
    for group, (kind, slots) in enumerate(table.groups):
        if kind in _BATCHED:
            mine = None if pair_group is None else np.flatnonzero(pair_group == group)
            points = local if mine is None else local[mine]
            size = table.sizes[pair_geom if mine is None else pair_geom[mine]]
            found = _BATCHED[kind](size, points)
            if mine is None:
                distance[:], normal_local[:] = found
            else:
                distance[mine], normal_local[mine] = found
            continue
        for slot in slots.tolist():  # ellipsoids and meshes: one geom at a time
            mine = np.flatnonzero(pair_geom == slot)
            geom = table.geoms[slot]
            if kind == "convex":
                found = convex_hull_distance(geom.hull, local[mine], exact_below=reach[slot])
            else:
                found = ellipsoid_distance(geom.size, local[mine])
            distance[mine], normal_local[mine] = found
    hit = np.flatnonzero(distance < reach[pair_geom])
    if hit.size == 0:
        return ContactSet.empty(dim)
    slot, near_node, gap = pair_geom[hit], pair_node[hit], distance[hit]
    normal = placement.vectors_to_body(np.einsum("mjk,mk->mj", rotation[slot], normal_local[hit]))
    if dim == 2:
        length = np.sqrt(np.einsum("ij,ij->i", normal, normal))
        keep = np.flatnonzero(length >= MIN_IN_PLANE)
        if keep.size == 0:
            return ContactSet.empty(dim)
        if keep.size < hit.size:
            slot, near_node, gap, normal, length = (
                x[keep] for x in (slot, near_node, gap, normal, length)
            )
        normal = normal / length[:, None]
    velocity = linear[slot] + _cross(angular[slot], offsets[slot, near_node])
    mu = table.friction if friction is None else np.maximum(table.friction, friction)
    return ContactSet(
        nodes=nodes[near_node],
        normal=normal,
        gap=gap,
        obstacle_velocity=placement.vectors_to_body(velocity),
        friction=mu[slot],
        obstacle=slot,
    )
