"""Grasp constraints: soft nodes held in finger bodies' frames while the fingers move.

At a grasp each chosen node's world position X_i is frozen in its finger body's frame,
q_i = R_f^T (X_i - p_f). Afterwards the node is pinned (all components) to where that
material point of the finger will be: the target displacement at time t is

    u_i(t) = to_core(p_f(t) + R_f(t) q_i) - x_i^rest,

with the finger pose predicted from its pose and velocity at the start of the coupling step
t_n: p_f(t) = p_n + v_n (t - t_n), R_f(t) = exp([w_n] (t - t_n)) R_n.

All grasps of one soft body (one per pad geom, `Grasp`) are one moving constraint of its
core (`Grip`, a row block of A): the integrator asks for the targets twice a step, and a few
array operations give every held node's. Its multipliers are the grasp forces on the body;
their exact opposite goes to each node's finger body. A grasp or release remakes the grip
under a new name, so the held nodes start it without the Baumgarte history of the grip before
(the discrete law takes no error rate for that one step).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from softmj.core.constraints import Constraint, FunctionPath
from softmj.core.placement import Placement, rodrigues


@dataclass(frozen=True)
class Grasp:
    """Nodes of one soft body held by one pad.

    Attributes:
        geom: MuJoCo id of the pad geom that grasped; body: the id of its (finger) body.
        nodes: held nodes, shape (k,).
        anchors: their positions in the finger body frame [m], shape (k, 3).
    """

    geom: int
    body: int
    nodes: np.ndarray
    anchors: np.ndarray


class Grip:
    """The grasps of one soft body as one core constraint, with the fingers' motion.

    Attributes:
        name: the constraint's name in the soft body's core.
        nodes, geoms, bodies: the held nodes with each one's pad geom and finger body, shape
            (h,) each, in grasp order.
        fingers: the finger bodies, shape (f,), in the order `move` takes their motion.
    """

    def __init__(
        self, name: str, grasps: Sequence[Grasp], placement: Placement, rest: np.ndarray
    ) -> None:
        self.name = name
        self.nodes = np.concatenate([g.nodes for g in grasps]).astype(np.int64)
        self.geoms = np.concatenate([np.full(g.nodes.size, g.geom, np.int64) for g in grasps])
        self.bodies = np.concatenate([np.full(g.nodes.size, g.body, np.int64) for g in grasps])
        self.fingers, slots = np.unique(self.bodies, return_inverse=True)
        self._slots = slots.astype(np.int64)  # each node's finger, as a row of the motion
        self._anchors = np.ascontiguousarray(np.concatenate([g.anchors for g in grasps]))
        self._rest = np.ascontiguousarray(rest[self.nodes], dtype=float)
        self._frame, self._origin = placement.frame, placement.position
        f = self.fingers.size
        still = np.zeros((f, 3))
        self.move(0.0, still, np.tile(np.eye(3), (f, 1, 1)), still, still)
        for array in (self.nodes, self.geoms, self.bodies, self.fingers):
            array.setflags(write=False)

    def move(
        self,
        t: float,
        position: np.ndarray,
        rotation: np.ndarray,
        linear: np.ndarray,
        angular: np.ndarray,
    ) -> None:
        """Take the fingers' pose and velocity at time t [s]: positions (f, 3) [m], axes
        (f, 3, 3), linear velocities of the frame origins (f, 3) [m/s] and angular ones
        (f, 3) [rad/s], in `fingers` order; the targets follow from them."""
        self._motion = (t, position, rotation, linear, angular)

    def displacement(self, t: float) -> np.ndarray:
        """The held nodes' target displacements at time t [s], core frame, shape (h, dim)."""
        t0, position, rotation, linear, angular = self._motion
        return _anchored(
            t - t0,
            position,
            rotation,
            linear,
            angular,
            self._slots,
            self._anchors,
            self._frame,
            self._origin,
            self._rest,
        )

    def constraint(self, start: float) -> Constraint:
        """The core constraint pinning the nodes to their moving anchors, active from
        `start` [s]."""
        return Constraint(
            nodes=self.nodes, path=FunctionPath(self.displacement, time_scale=1.0), start=start
        )


def _anchored(
    h: float,
    position: np.ndarray,
    rotation: np.ndarray,
    linear: np.ndarray,
    angular: np.ndarray,
    slots: np.ndarray,
    anchors: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
    rest: np.ndarray,
) -> np.ndarray:
    """Core displacements (k, dim) that put rest points `rest` (k, dim) at the finger-frame
    anchors (k, 3) of their fingers slots (k,) h [s] after the fingers had these poses and
    velocities, (f, 3) and (f, 3, 3) (predicted: position + h linear, exp([angular] h)
    rotation): to_core(position_h + rotation_h q) - rest, with to_core(X) = (X - origin) @
    frame (Placement.to_body)."""
    moved = position + h * linear - origin
    turned = rotation
    rates = np.sqrt((angular * angular).sum(axis=1))
    if rates.any():
        turned = rotation.copy()
        for g in np.flatnonzero(rates):
            turned[g] = rodrigues(angular[g] / rates[g], rates[g] * h) @ rotation[g]
    # every anchor turned by every finger (f is a few), then each by its own
    world = (anchors @ turned.transpose(0, 2, 1))[slots, np.arange(slots.size)] + moved[slots]
    return world @ frame - rest


def anchor(
    placement: Placement, positions: np.ndarray, position: np.ndarray, rotation: np.ndarray
) -> np.ndarray:
    """Finger-frame coordinates [m], shape (k, 3), of core node positions (k, dim), for a
    finger at `position` (3,) with axes `rotation` (3, 3)."""
    return (placement.to_world(positions) - position) @ rotation
