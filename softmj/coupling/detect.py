"""Contact candidates between a soft body's boundary nodes and MuJoCo geoms.

The search is the core's (softmj.core.detection: the margin grown with the relative speed,
the pre-filter, the 2D projection, the clearance of a body found clear); this module gives it
MuJoCo's geoms: their fixed data once as a `GeomTable` (the core's ShapeTable with the geoms'
MuJoCo ids and bodies), their poses and velocities either as `GeomStates` (from
`MujocoSide.geom_motion`) or read in the step itself from MuJoCo's arrays
(`Detector.find_in_frames`, by `frame_motion`).

A body found clear of every geom (a cube held in the air) is not searched again by
`Detector.find_in_frames` while it stays so for certain (`stays_clear` of
softmj.core.detection, from the clearance the empty search kept).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from softmj.core.contact import ContactSet
from softmj.core.detection import (
    MIN_IN_PLANE,
    Clearance,
    ShapeMotion,
    ShapeTable,
    find_contacts,
)
from softmj.core.detection import stays_clear as _stays_clear  # tests watch skips through it
from softmj.core.placement import Placement
from softmj.coupling.mujoco_side import GeomInfo, MujocoSide, frame_motion
from softmj.errors import CouplingError

__all__ = ["MIN_IN_PLANE", "Detector", "GeomStates", "GeomTable", "find_candidates", "geom_table"]

#: Poses and velocities of a list of geoms at the start of a coupling step (world frame).
GeomStates = ShapeMotion


@dataclass(frozen=True)
class GeomTable:
    """The fixed data of a list of geoms (`geom_table`; a detector makes its own once).

    Attributes:
        geoms: the geoms. ids, bodies: MuJoCo geom and body ids, shape (g,).
        shapes: their shapes as the core's detection takes them.
    """

    geoms: tuple[GeomInfo, ...]
    ids: np.ndarray
    bodies: np.ndarray
    shapes: ShapeTable


def geom_table(geoms: Sequence[GeomInfo]) -> GeomTable:
    """The `GeomTable` of these geoms (a detector keeps its own; a few geoms: cheap to make)."""
    geoms = tuple(geoms)
    return GeomTable(
        geoms,
        np.array([geom.id for geom in geoms], dtype=np.int64),
        np.array([geom.body for geom in geoms], dtype=np.int64),
        ShapeTable.of(
            [geom.kind for geom in geoms],
            [geom.size for geom in geoms],
            [geom.friction for geom in geoms],
            [geom.rbound for geom in geoms],
            [geom.hull for geom in geoms],
        ),
    )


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
        self.table = geom_table(geoms)
        self.margin = float(margin)
        self.friction = None if friction is None else float(friction)
        self._clearance: Clearance | None = None  # of find_in_frames' last search, if empty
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
        """The candidates (see `find_candidates`) from float64 positions and velocities
        (n, dim), int64 nodes (k,) and the states of this detector's geoms."""
        if nodes.size == 0 or not self.table.geoms:
            return ContactSet.empty(placement.dim)
        points = placement.position + positions.take(nodes, axis=0) @ placement.frame.T
        moving = velocities.take(nodes, axis=0)
        return self._search(placement, points, moving, nodes, states, dt)[0]

    def _search(
        self,
        placement: Placement,
        points: np.ndarray,
        moving: np.ndarray,
        nodes: np.ndarray,
        states: GeomStates,
        dt: float,
    ) -> tuple[ContactSet, Clearance | None]:
        """`find_contacts` of the nodes at world `points` (k, 3) moving at `moving` (k, dim)."""
        return find_contacts(
            self.table.shapes,
            states,
            nodes,
            points,
            moving,
            placement.frame,
            self.margin,
            dt,
            self.friction,
        )

    def reads_frames(self, side: MujocoSide) -> bool:
        """True if `find_in_frames` serves these geoms: none moves with a mocap body (whose
        velocity MuJoCo does not hold) and none is convex (mesh geoms keep `find`)."""
        table = self.table
        return not table.shapes.convex.size and not side.moved_by_mocap(table.bodies)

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
        """`find` with the geoms' poses and velocities read from MuJoCo's
        `MujocoSide.geom_frames` and node positions rest (n, dim) + u (n dim,), float64; only
        where `reads_frames`.

        After a search that found nothing, the next steps first check whether the same nodes
        and the geoms moved too little since for any node to come within reach
        (`_stays_clear`); while so they return no candidates without searching.
        """
        table = self.table
        if nodes.size == 0 or not table.geoms:
            return ContactSet.empty(placement.dim)
        position, rotation, angular, linear = frame_motion(*frames, table.ids, table.bodies)
        states = GeomStates(position, rotation, linear, angular)
        positions = rest.take(nodes, axis=0) + u.reshape(rest.shape).take(nodes, axis=0)
        points = placement.position + positions @ placement.frame.T
        moving, clearance = velocities.take(nodes, axis=0), self._clearance
        if clearance is not None and _stays_clear(
            clearance, table.shapes, states, nodes, points, moving, self.margin, dt
        ):
            return self._none
        found, self._clearance = self._search(placement, points, moving, nodes, states, dt)
        if self._clearance is not None:  # returned again while these nodes stay clear
            self._none = found
        return found
