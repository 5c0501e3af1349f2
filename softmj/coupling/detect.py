"""Contact candidates between a soft body's boundary nodes and MuJoCo geoms.

For each geom that may touch the body, the boundary nodes are taken to the geom frame and
their signed distance and outward normal computed exactly (softmj.core.shapes). Nodes closer
than the margin are candidates; the contact solver decides which of them touch. Per candidate
the normal (pointing from the obstacle into the body) and the obstacle's surface velocity at the
node are expressed in the body's core frame. A 2D body sees the projection of the 3D normal on
its plane (renormalized); candidates whose normal is mostly out of the plane are dropped.

The margin grows with the relative speed so a node cannot cross it in one step:
margin_g = margin + 2 dt (|v_g| + |w_g| r_g + max node speed), with r_g the geom's bounding
radius; a geom whose bounding sphere is farther than that from the body's is skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softmj.core.shapes import signed_distance, surface_velocity, to_local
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


@dataclass(frozen=True)
class Candidates:
    """Contact candidates of one body, arrays of length c (core frame unless said).

    Attributes:
        nodes: node index per candidate, shape (c,).
        normal: unit normal from the obstacle into the body, shape (c, dim).
        gap: signed distance [m] (negative = penetration), shape (c,).
        obstacle_velocity: obstacle surface velocity at the node [m/s], shape (c, dim).
        friction: Coulomb coefficient, shape (c,).
        obstacle: position of the geom in the body's geom list, shape (c,).
    """

    nodes: np.ndarray
    normal: np.ndarray
    gap: np.ndarray
    obstacle_velocity: np.ndarray
    friction: np.ndarray
    obstacle: np.ndarray

    @property
    def size(self) -> int:
        return int(self.nodes.size)

    @classmethod
    def empty(cls, dim: int) -> Candidates:
        return cls(
            np.zeros(0, np.int64),
            np.zeros((0, dim)),
            np.zeros(0),
            np.zeros((0, dim)),
            np.zeros(0),
            np.zeros(0, np.int64),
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
) -> Candidates:
    """Candidates among `nodes` of a body at core `positions` (n, dim) moving at `velocities`.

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
    """
    dim = placement.dim
    if nodes.size == 0 or not geoms:
        return Candidates.empty(dim)
    world = placement.to_world(positions[nodes])
    speed = float(np.linalg.norm(velocities[nodes], axis=1).max())
    centre = world.mean(axis=0)
    radius = float(np.linalg.norm(world - centre, axis=1).max())
    parts = []
    for slot, (geom, state) in enumerate(zip(geoms, states, strict=True)):
        reach = margin + 2.0 * dt * (
            np.linalg.norm(state.linear) + np.linalg.norm(state.angular) * state.rbound + speed
        )
        if state.rbound > 0.0:
            if np.linalg.norm(state.position - centre) > radius + state.rbound + reach:
                continue
            # only nodes inside the geom's bounding sphere grown by the reach can be near
            close = np.flatnonzero(
                np.linalg.norm(world - state.position, axis=1) < state.rbound + reach
            )
            if close.size == 0:
                continue
        else:
            close = np.arange(len(world))
        local = to_local(world[close], state.position, state.rotation)
        distance, normal_local = signed_distance(geom.kind, geom.size, local, geom.hull)
        hit = np.flatnonzero(distance < reach)
        if hit.size == 0:
            continue
        near, distance, normal_local = close[hit], distance[hit], normal_local[hit]
        normal = placement.vectors_to_body(normal_local @ state.rotation.T)
        if dim == 2:
            length = np.linalg.norm(normal, axis=1)
            keep = length >= MIN_IN_PLANE
            near, distance = near[keep], distance[keep]
            normal = normal[keep] / length[keep, None]
            if near.size == 0:
                continue
        velocity = surface_velocity(world[near], state.linear, state.angular, state.position)
        mu = geom.friction if friction is None else max(geom.friction, friction)
        parts.append(
            (
                nodes[near],
                normal,
                distance,
                placement.vectors_to_body(velocity),
                np.full(near.size, mu),
                np.full(near.size, slot),
            )
        )
    if not parts:
        return Candidates.empty(dim)
    return Candidates(*(np.concatenate(column) for column in zip(*parts, strict=True)))
