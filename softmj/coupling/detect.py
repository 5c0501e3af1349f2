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

The search is compiled (numba), because per-call numpy overhead dominated it (~60 numpy calls,
~0.15 ms per body and step for ~150 pairs): one kernel walks the (geom, node) pairs, geom by
geom in the order of `geoms`, nodes in the order of `nodes`, doing the frame change, the
pre-filter, the signed distance by the compiled primitives of softmj.core.shapes
(`point_distance`), the hit test and, per hit, the normal and surface velocity in the body frame
and the friction. Convex (mesh) geoms are rare: a first kernel lists their pre-filtered pairs,
`convex_hull_distance` (numpy) measures them, and the main kernel takes those distances in
order. What does not change between steps (kinds, sizes, bounds, frictions of a geom list) is
computed once per list. A coupling step whose geoms are neither convex nor moved by a mocap
body detects in one compiled call (`Detector.find_in_frames`): the geoms' poses and velocities
are read there from MuJoCo's arrays, by the kernel `MujocoSide.geom_motion` uses.

A body found clear of every geom (a cube held in the air) is not searched again while it
stays so for certain: the search that found nothing keeps each geom's clearance (no node is
nearer its shape) and where the nodes and geoms were; a later step first checks, in one
cheaper call (`_stays_clear`), that the clearance minus how far any node moved and any point
of the shape moved (rigidly, within its bounding radius) still exceeds the margin now, and
if so returns no candidates. Only exact distances count: no clearance while a node is near
an ellipsoid (approximate distance) or a plane turned.

numba's cache keys a kernel on its own file only: after editing the primitives in shapes.py
or `frame_motion` in mujoco_side.py, delete the cached kernels of this module (its
__pycache__/*.nbi, *.nbc), or they keep the old code (tests/test_detect_kernels.py would
then fail).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from softmj.core.contact import ContactSet
from softmj.core.placement import Placement
from softmj.core.shapes import (
    CONVEX,
    ELLIPSOID,
    KIND_CODES,
    PLANE,
    convex_hull_distance,
    point_distance,
)
from softmj.coupling.mujoco_side import GeomInfo, MujocoSide, frame_motion
from softmj.errors import CouplingError

#: In 2D, drop candidates whose normal keeps less than this fraction in the body's plane.
MIN_IN_PLANE = 0.5


@dataclass(frozen=True)
class GeomStates:
    """Poses and velocities of a list of geoms at the start of a coupling step (world frame).

    Attributes:
        position: geom origins [m], shape (g, 3). rotation: geom axes as columns, (g, 3, 3).
        linear: velocities of the origins [m/s], shape (g, 3). angular: [rad/s], (g, 3).
    """

    position: np.ndarray
    rotation: np.ndarray
    linear: np.ndarray
    angular: np.ndarray


@dataclass(frozen=True)
class GeomTable:
    """The fixed data of a list of geoms, as arrays (`geom_table`; a detector makes its own once).

    Attributes:
        geoms: the geoms. ids, bodies: MuJoCo geom and body ids, shape (g,).
        kinds: shape kind codes (softmj.core.shapes.KIND_CODES), shape (g,).
        sizes: geom_size [m], shape (g, 3). friction: sliding friction, shape (g,).
        lower, upper: corners of a box holding each shape in its frame [m], shape (g, 3).
        rbound: bounding-sphere radii [m], shape (g,) (0 for planes).
        convex: positions in `geoms` of the convex (mesh) geoms, shape (c,).
    """

    geoms: tuple[GeomInfo, ...]
    ids: np.ndarray
    bodies: np.ndarray
    kinds: np.ndarray
    sizes: np.ndarray
    friction: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    rbound: np.ndarray
    convex: np.ndarray


def _bounds(geom: GeomInfo) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (3,) of a box holding the geom's shape, in its frame [m]
    (unbounded for an ellipsoid, which is pre-filtered by its bounding sphere instead)."""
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
    bounds = [_bounds(geom) for geom in geoms]
    return GeomTable(
        geoms,
        np.array([geom.id for geom in geoms], dtype=np.int64),
        np.array([geom.body for geom in geoms], dtype=np.int64),
        np.array([KIND_CODES[geom.kind] for geom in geoms], dtype=np.int64),
        np.array([geom.size for geom in geoms], dtype=float).reshape(-1, 3),
        np.array([geom.friction for geom in geoms], dtype=float),
        np.array([b[0] for b in bounds]).reshape(-1, 3),
        np.array([b[1] for b in bounds]).reshape(-1, 3),
        np.array([geom.rbound for geom in geoms], dtype=float),
        np.array([i for i, geom in enumerate(geoms) if geom.kind == "convex"], dtype=np.int64),
    )


def geom_table(geoms: Sequence[GeomInfo]) -> GeomTable:
    """The `GeomTable` of these geoms (a detector keeps its own; a few geoms: cheap to make)."""
    return _table(tuple(geoms))


# Compiled kernels ----------------------------------------------------------------------------


@numba.njit(cache=True)
def _reach(
    linear: np.ndarray,
    angular: np.ndarray,
    g: int,
    rbound: float,
    margin: float,
    dt: float,
    speed: float,
) -> float:
    """Geom g's margin [m] grown with its speed (linear, angular (g, 3); bounding radius
    rbound) and the nodes' largest speed (module docstring)."""
    lin = math.sqrt(linear[g, 0] ** 2 + linear[g, 1] ** 2 + linear[g, 2] ** 2)
    ang = math.sqrt(angular[g, 0] ** 2 + angular[g, 1] ** 2 + angular[g, 2] ** 2)
    return margin + 2.0 * dt * (lin + ang * rbound + speed)


@numba.njit(cache=True)
def _pairs(body, shapes, motion):
    """Every (geom, node) pair: the node's offset from the geom origin (world axes) and its
    local coordinates (geom axes), each (g, k, 3); whether it is near, (g, k): within reach of
    the box holding the shape (of the bounding sphere for an ellipsoid); the reach (g,); and
    the nodes' world positions (k, 3).

    body: (positions (n, dim), velocities (n, dim), nodes (k,), placement origin (3,) and frame
    (3, dim)); shapes: (kinds, sizes, lower, upper, friction) of `GeomTable`; motion: (position
    (g, 3), rotation (g, 3, 3), linear (g, 3), angular (g, 3), rbound (g,), margin, dt).
    """
    positions, velocities, nodes, origin, frame = body
    kinds, _, lower, upper, _ = shapes
    position, rotation, linear, angular, rbound, margin, dt = motion
    g_count, k, dim = kinds.size, nodes.size, frame.shape[1]
    world = np.empty((k, 3))
    fastest = 0.0
    for a in range(k):
        node = nodes[a]
        if not -positions.shape[0] <= node < positions.shape[0]:
            raise IndexError("a contact node index is out of range")
        for i in range(3):
            along = 0.0
            for j in range(dim):
                along += positions[node, j] * frame[i, j]
            world[a, i] = origin[i] + along
        square = 0.0
        for j in range(dim):
            square += velocities[node, j] * velocities[node, j]
        if square > fastest or square != square:  # a NaN speed stays NaN (no candidates)
            fastest = square
    speed = math.sqrt(fastest)
    reach = np.empty(g_count)
    offset = np.empty((g_count, k, 3))
    local = np.empty((g_count, k, 3))
    near = np.empty((g_count, k), np.bool_)
    for g in range(g_count):
        r = reach[g] = _reach(linear, angular, g, rbound[g], margin, dt, speed)
        radius = rbound[g] + r
        for a in range(k):
            for i in range(3):
                offset[g, a, i] = world[a, i] - position[g, i]
            ox, oy, oz = offset[g, a, 0], offset[g, a, 1], offset[g, a, 2]
            inside = True
            for i in range(3):
                x = ox * rotation[g, 0, i] + oy * rotation[g, 1, i] + oz * rotation[g, 2, i]
                local[g, a, i] = x
                inside = inside and x >= lower[g, i] - r and x <= upper[g, i] + r
            if kinds[g] == ELLIPSOID:
                inside = ox * ox + oy * oy + oz * oz < radius * radius
            near[g, a] = inside
    return offset, local, near, reach, world


@numba.njit(cache=True)
def _convex_pairs(body, shapes, motion):
    """The near (geom, node) pairs of the convex geoms, in the order `_candidates` meets them:
    geom slots (p,) and local points (p, 3); and the reach of each geom (g,)."""
    _, local, near, reach, _ = _pairs(body, shapes, motion)
    kinds = shapes[0]
    g_count, k = near.shape
    slots = np.empty(g_count * k, np.int64)
    points = np.empty((g_count * k, 3))
    p = 0
    for g in range(g_count):
        for a in range(k):
            if kinds[g] == CONVEX and near[g, a]:
                slots[p] = g
                points[p] = local[g, a]
                p += 1
    return slots[:p], points[:p], reach


@numba.njit(cache=True, inline="always")
def _outside_squared(kind: int, g: int, a: int, offset, local, shapes) -> float:
    """For a pair (geom g, node a) that is not near: the squared distance [m^2] of the node
    to the box holding the shape (`_pairs`), or for an ellipsoid to the geom's origin (its
    bounding sphere's centre)."""
    if kind == ELLIPSOID:
        return offset[g, a, 0] ** 2 + offset[g, a, 1] ** 2 + offset[g, a, 2] ** 2
    lower, upper = shapes[2], shapes[3]
    total = 0.0
    for i in range(3):
        x = local[g, a, i]
        total += max(lower[g, i] - x, 0.0, x - upper[g, i]) ** 2
    return total


@numba.njit(cache=True)
def _closer(clearance: float, distance: float) -> float:
    """The clearance with one more distance: the smaller, -inf for good once one is NaN."""
    if distance != distance:
        return -np.inf
    return min(clearance, distance)


@numba.njit(cache=True)
def _candidates(
    body, shapes, motion, body_friction, min_in_plane, convex_gap, convex_normal, clearance
):
    """The contact candidates, as the ContactSet fields (nodes, normal, gap, obstacle_velocity,
    friction, obstacle); convex pairs take their distances and local normals, in order, from
    `convex_gap` (p,) and `convex_normal` (p, 3) (see `_convex_pairs`).

    When there are none, also `clearance`: (per geom (g,), nodes' world positions (k, 3) or
    (0, 3)) written: no node is closer to the geom's shape than its clearance [m] (the gaps
    of the pairs measured, the distances to the box or bounding sphere of the others; -inf
    if one was NaN), and the positions they were measured at (`_stays_clear`). Once a
    candidate is found the clearances are not needed: they are no longer kept up."""
    offset, local, near, reach, world = _pairs(body, shapes, motion)
    clearance, points = clearance
    nodes, frame = body[2], body[4]
    kinds, sizes, _, _, geom_friction = shapes
    rbound = motion[4]
    rotation, linear, angular = motion[1], motion[2], motion[3]
    g_count, k, dim = kinds.size, nodes.size, frame.shape[1]
    most = g_count * k
    out_nodes = np.empty(most, np.int64)
    out_normal = np.empty((most, dim))
    out_gap = np.empty(most)
    out_velocity = np.empty((most, dim))
    out_friction = np.empty(most)
    out_obstacle = np.empty(most, np.int64)
    m = p = 0
    for g in range(g_count):
        kind, reach_g = kinds[g], reach[g]
        mu = max(geom_friction[g], body_friction)
        closest = outside = np.inf  # the least gap measured, squared distance not
        for a in range(k):
            if not near[g, a]:
                if not m:
                    outside = _closer(outside, _outside_squared(kind, g, a, offset, local, shapes))
                continue
            if kind == CONVEX:
                gap = convex_gap[p]
                nx, ny, nz = convex_normal[p, 0], convex_normal[p, 1], convex_normal[p, 2]
                p += 1
            else:
                x, y, z = local[g, a, 0], local[g, a, 1], local[g, a, 2]
                gap, nx, ny, nz = point_distance(
                    kind, sizes[g, 0], sizes[g, 1], sizes[g, 2], x, y, z
                )
            if not m:  # an ellipsoid's gap is approximate: no clearance while one is near
                closest = _closer(closest, gap if kind != ELLIPSOID else -np.inf)
            if not gap < reach_g:
                continue
            ox, oy, oz = offset[g, a, 0], offset[g, a, 1], offset[g, a, 2]
            wx = rotation[g, 0, 0] * nx + rotation[g, 0, 1] * ny + rotation[g, 0, 2] * nz
            wy = rotation[g, 1, 0] * nx + rotation[g, 1, 1] * ny + rotation[g, 1, 2] * nz
            wz = rotation[g, 2, 0] * nx + rotation[g, 2, 1] * ny + rotation[g, 2, 2] * nz
            vx = linear[g, 0] + (angular[g, 1] * oz - angular[g, 2] * oy)
            vy = linear[g, 1] + (angular[g, 2] * ox - angular[g, 0] * oz)
            vz = linear[g, 2] + (angular[g, 0] * oy - angular[g, 1] * ox)
            for j in range(dim):  # to the body frame: v @ frame
                out_normal[m, j] = wx * frame[0, j] + wy * frame[1, j] + wz * frame[2, j]
                out_velocity[m, j] = vx * frame[0, j] + vy * frame[1, j] + vz * frame[2, j]
            if dim == 2:
                length = math.sqrt(out_normal[m, 0] ** 2 + out_normal[m, 1] ** 2)
                if not length >= min_in_plane:
                    continue
                out_normal[m, 0] /= length
                out_normal[m, 1] /= length
            out_nodes[m] = nodes[a]
            out_gap[m] = gap
            out_friction[m] = mu
            out_obstacle[m] = g
            m += 1
        apart = math.sqrt(outside) - (rbound[g] if kind == ELLIPSOID else 0.0)
        clearance[g] = _closer(closest, apart)
    if not m and points.shape[0] == k:
        points[:] = world
    return (
        out_nodes[:m],
        out_normal[:m],
        out_gap[:m],
        out_velocity[:m],
        out_friction[:m],
        out_obstacle[:m],
    )


@numba.njit(cache=True)
def _candidates_in_frames(
    rest,
    u,
    velocities,
    nodes,
    origin,
    frame,
    shapes,
    frames,
    ids,
    bodies,
    rbound,
    margin,
    dt,
    body_friction,
    min_in_plane,
    reference,
):
    """`_candidates` of geoms without convex ones, in one call from what a coupling step
    holds: node positions rest (n, dim) + u (n dim,), and each geom's pose and velocity read
    from MuJoCo's arrays by `frame_motion` (frames: geom_xpos, geom_xmat, cvel, subtree_com,
    roots; ids and bodies (g,) the geoms' ids and bodies). Writes `reference` (clearance
    (g,), nodes' world positions (k, 3), geom origins (g, 3) and axes (g, 3, 3)): what
    `_stays_clear` compares a later state with."""
    xpos, xmat, cvel, com, roots = frames
    position, rotation, angular, linear = frame_motion(xpos, xmat, cvel, com, roots, ids, bodies)
    positions = rest + u.reshape(rest.shape)
    body = (positions, velocities, nodes, origin, frame)
    motion = (position, rotation, linear, angular, rbound, margin, dt)
    clearance, points, origins, axes = reference
    found = _candidates(
        body,
        shapes,
        motion,
        body_friction,
        min_in_plane,
        np.empty(0),
        np.empty((0, 3)),
        (clearance, points),
    )
    if not found[0].size:
        origins[:] = position
        axes[:] = rotation
    return found


@numba.njit(cache=True)
def _stays_clear(
    rest,
    u,
    velocities,
    nodes,
    origin,
    frame,
    kinds,
    frames,
    ids,
    bodies,
    rbound,
    margin,
    dt,
    reference,
    cleared,
) -> bool:
    """True if no node can be a candidate now (`_candidates_in_frames` would find none),
    given the clearances measured at `reference` (see there; arguments as there) for the
    nodes `cleared` (k,): false if `nodes` are not those.

    A node moved by at most d = max |X - X_ref| since, a bounded shape by at most
    e = |p - p_ref| + |R - R_ref|_F rbound (every point of it, rigidly; a plane, only if its
    axes did not turn, by |p - p_ref|): its distance to a node fell by at most d + e. So
    clearance - d - e >= reach (its margin now, `_pairs`) leaves it no candidate.
    """
    xpos, xmat, cvel, com, roots = frames
    position, rotation, angular, linear = frame_motion(xpos, xmat, cvel, com, roots, ids, bodies)
    clearance, points, origins, axes = reference
    k, dim = nodes.size, frame.shape[1]
    if cleared.size != k:
        return False
    moved, fastest = 0.0, 0.0
    for a in range(k):
        node = nodes[a]
        if node != cleared[a]:
            return False
        if not -rest.shape[0] <= node < rest.shape[0]:
            raise IndexError("a contact node index is out of range")
        square = speed = 0.0
        for i in range(3):
            along = 0.0
            for j in range(dim):
                along += (rest[node, j] + u[node * dim + j]) * frame[i, j]
            step = origin[i] + along - points[a, i]
            square += step * step
        for j in range(dim):
            speed += velocities[node, j] * velocities[node, j]
        moved, fastest = max(moved, square), max(fastest, speed)
    moved, fastest = math.sqrt(moved), math.sqrt(fastest)
    for g in range(kinds.size):
        shift = 0.0
        turned = 0.0
        for i in range(3):
            shift += (position[g, i] - origins[g, i]) ** 2
            for j in range(3):
                turned += (rotation[g, i, j] - axes[g, i, j]) ** 2
        if kinds[g] == PLANE and turned != 0.0:
            return False
        reach = _reach(linear, angular, g, rbound[g], margin, dt, fastest)
        fallen = moved + math.sqrt(shift) + math.sqrt(turned) * rbound[g]
        if not clearance[g] - fallen >= reach:  # NaN: not clear
            return False
    return True


_NO_CONVEX_GAP = np.zeros(0)
_NO_CONVEX_NORMAL = np.zeros((0, 3))
_NO_POINTS = np.zeros((0, 3))  # positions not kept (`_candidates`)


def find_candidates(
    placement: Placement,
    positions: np.ndarray,
    velocities: np.ndarray,
    nodes: np.ndarray,
    geoms: list[GeomInfo],
    states: GeomStates,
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
    if np.shape(positions)[1:] != (dim,) or np.shape(velocities) != np.shape(positions):
        raise CouplingError(f"positions and velocities must have shape (n, {dim})")
    if states.position.shape != (len(geoms), 3):
        raise CouplingError(f"{len(geoms)} geoms but geom states of shape {states.position.shape}")
    return Detector(geoms, margin, friction).find(
        placement,
        np.ascontiguousarray(positions, dtype=float),
        np.ascontiguousarray(velocities, dtype=float),
        np.ascontiguousarray(nodes, dtype=np.int64),
        states,
        float(dt),
    )


class Detector:
    """`find_candidates` for one soft body's geoms, margin and friction, with what does not
    change between steps built once: what a coupling step calls, on arrays already checked."""

    def __init__(self, geoms: Sequence[GeomInfo], margin: float, friction: float | None) -> None:
        self.table = table = geom_table(geoms)
        self.shapes = (table.kinds, table.sizes, table.lower, table.upper, table.friction)
        self.margin = float(margin)
        self.friction = -np.inf if friction is None else float(friction)
        self._clear = False  # the last search found nothing: for the nodes _cleared ...
        self._cleared = np.empty(0, dtype=np.int64)
        self._reference: tuple[np.ndarray, ...] = ()  # ... at this reference
        self._none = ContactSet.empty(3)  # the empty set found then

    def find(
        self,
        placement: Placement,
        positions: np.ndarray,
        velocities: np.ndarray,
        nodes: np.ndarray,
        states: GeomStates,
        dt: float,
    ) -> ContactSet:
        """The candidates (see `find_candidates`) from float64 C-contiguous positions and
        velocities (n, dim), int64 nodes (k,) and the states of this detector's geoms."""
        table, shapes = self.table, self.shapes
        if nodes.size == 0 or not table.geoms:
            return ContactSet.empty(placement.dim)
        body = (positions, velocities, nodes, placement.position, placement.frame)
        motion = (
            states.position,
            states.rotation,
            states.linear,
            states.angular,
            table.rbound,
            self.margin,
            dt,
        )
        convex_gap, convex_normal = _NO_CONVEX_GAP, _NO_CONVEX_NORMAL
        if table.convex.size:
            slots, local, reach = _convex_pairs(body, shapes, motion)
            convex_gap, convex_normal = np.empty(slots.size), np.empty((slots.size, 3))
            for slot in table.convex.tolist():
                mine = np.flatnonzero(slots == slot)
                convex_gap[mine], convex_normal[mine] = convex_hull_distance(
                    table.geoms[slot].hull, local[mine], exact_below=reach[slot]
                )
        return _contact_set(
            _candidates(
                body,
                shapes,
                motion,
                self.friction,
                MIN_IN_PLANE,
                convex_gap,
                convex_normal,
                (np.empty(len(table.geoms)), _NO_POINTS),
            )
        )

    def reads_frames(self, side: MujocoSide) -> bool:
        """True if `find_in_frames` serves these geoms: none is convex (their distances are
        measured in numpy) and none moves with a mocap body (whose velocity MuJoCo does not
        hold)."""
        return not self.table.convex.size and not side.moved_by_mocap(self.table.bodies)

    def find_in_frames(
        self,
        placement: Placement,
        rest: np.ndarray,
        u: np.ndarray,
        velocities: np.ndarray,
        nodes: np.ndarray,
        frames: tuple[np.ndarray, ...],
        dt: float,
    ) -> ContactSet:
        """`find` in one compiled call, the geoms' poses and velocities read from MuJoCo's
        `MujocoSide.geom_frames`, node positions rest (n, dim) + u (n dim,), float64; only
        where `reads_frames`.

        After a search that found nothing, the next steps first check, in one cheaper call,
        whether the same nodes and the geoms moved too little since for any node to come
        within reach (`_stays_clear`); while so they return no candidates without searching.
        """
        table = self.table
        if nodes.size == 0 or not table.geoms:
            return ContactSet.empty(placement.dim)
        origin, frame = placement.position, placement.frame
        if self._clear and _stays_clear(
            rest,
            u,
            velocities,
            nodes,
            origin,
            frame,
            table.kinds,
            frames,
            table.ids,
            table.bodies,
            table.rbound,
            self.margin,
            dt,
            self._reference,
            self._cleared,
        ):
            return self._none
        if not self._reference or self._reference[1].shape[0] != nodes.size:
            g = len(table.geoms)  # the buffers each search rewrites
            self._reference = (
                np.empty(g),
                np.empty((nodes.size, 3)),
                np.empty((g, 3)),
                np.empty((g, 3, 3)),
            )
            self._cleared = np.empty(nodes.size, dtype=np.int64)
        found = _contact_set(
            _candidates_in_frames(
                rest,
                u,
                velocities,
                nodes,
                origin,
                frame,
                self.shapes,
                frames,
                table.ids,
                table.bodies,
                table.rbound,
                self.margin,
                dt,
                self.friction,
                MIN_IN_PLANE,
                self._reference,
            )
        )
        self._clear = not found.nodes.size
        if self._clear:  # returned again while these nodes stay clear
            self._cleared[:] = nodes
            self._none = found
        return found


def _contact_set(fields: tuple[np.ndarray, ...]) -> ContactSet:
    """The ContactSet of `_candidates`' fields."""
    nodes, normal, gap, velocity, mu, obstacle = fields
    return ContactSet.trusted(
        nodes=nodes,
        normal=normal,
        gap=gap,
        obstacle_velocity=velocity,
        friction=mu,
        obstacle=obstacle,
    )
