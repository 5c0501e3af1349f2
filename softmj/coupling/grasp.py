"""Grasp constraints: soft nodes held in a finger body's frame while it moves.

At the grasp each chosen node's world position X_i is frozen in the finger body's frame,
q_i = R_f^T (X_i - p_f). Afterwards the node is pinned (all components) to where that
material point of the finger will be: the target displacement at time t is

    u_i(t) = to_core(p_f(t) + R_f(t) q_i) - x_i^rest,

with the finger pose predicted from its pose and velocity at the start of the coupling step
t_n: p_f(t) = p_n + v_n (t - t_n), R_f(t) = exp([w_n] (t - t_n)) R_n. The core imposes it as a
moving constraint (a row block of A); its multipliers are the grasp forces on the body, and
their exact opposite goes to the finger body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from softmj.core.constraints import Constraint, FunctionPath
from softmj.coupling.placement import Placement, rodrigues


@dataclass
class FingerMotion:
    """A finger body's pose and velocity at the start of the current coupling step (world).

    Attributes:
        t: time [s]; position (3,) [m]; rotation (3, 3); linear (3,) [m/s] velocity of the body
        frame origin; angular (3,) [rad/s].
    """

    t: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    linear: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def move(
        self,
        t: float,
        position: np.ndarray,
        rotation: np.ndarray,
        linear: np.ndarray,
        angular: np.ndarray,
    ) -> None:
        """Take this pose and velocity at time t (the grasp's constraint path reads them)."""
        self.t, self.position, self.rotation = t, position, rotation
        self.linear, self.angular = linear, angular


@dataclass
class Grasp:
    """Nodes of one soft body held by one finger body.

    Attributes:
        name: constraint name in the soft body's constraint set.
        geom: MuJoCo id of the pad geom that triggered the grasp; body: its body id.
        nodes: held nodes, shape (k,).
        anchors: their positions in the finger body frame [m], shape (k, 3).
        motion: the finger's current motion (updated every coupling step).
    """

    name: str
    geom: int
    body: int
    nodes: np.ndarray
    anchors: np.ndarray
    motion: FingerMotion

    def constraint(self, placement: Placement, rest: np.ndarray, start: float) -> Constraint:
        """The core constraint pinning the nodes to the moving anchors, active from `start`."""
        rest_nodes = np.ascontiguousarray(rest[self.nodes], dtype=float)
        anchors = np.ascontiguousarray(self.anchors, dtype=float)

        def displacement(t: float) -> np.ndarray:
            m = self.motion
            return _anchored(
                t - m.t,
                m.position,
                m.rotation,
                m.linear,
                m.angular,
                anchors,
                placement.frame,
                placement.position,
                rest_nodes,
            )

        return Constraint(
            nodes=self.nodes, path=FunctionPath(displacement, time_scale=1.0), start=start
        )


@numba.njit(cache=True)
def _anchored(
    h: float,
    position: np.ndarray,
    rotation: np.ndarray,
    linear: np.ndarray,
    angular: np.ndarray,
    anchors: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
    rest: np.ndarray,
) -> np.ndarray:
    """Core displacements (k, dim) that put rest points `rest` (k, dim) at the finger-frame
    anchors (k, 3) of a finger h [s] after it had this pose and velocity (predicted:
    position + h linear, exp([angular] h) rotation): to_core(position_h + rotation_h q) -
    rest, with to_core(X) = (X - origin) @ frame (Placement.to_body)."""
    position = position + h * linear
    rotation = np.ascontiguousarray(rotation)  # one array type for both branches
    rate = math.sqrt(angular[0] ** 2 + angular[1] ** 2 + angular[2] ** 2)
    if rate > 0.0:
        rotation = rodrigues(angular / rate, rate * h) @ rotation
    k, dim = rest.shape
    out = np.empty((k, dim))
    world = np.empty(3)
    for i in range(k):
        for r in range(3):
            world[r] = position[r] - origin[r]
            for q in range(3):
                world[r] += rotation[r, q] * anchors[i, q]
        for j in range(dim):
            x = 0.0
            for r in range(3):
                x += world[r] * frame[r, j]
            out[i, j] = x - rest[i, j]
    return out


def anchor(placement: Placement, positions: np.ndarray, motion: FingerMotion) -> np.ndarray:
    """Finger-frame coordinates [m], shape (k, 3), of core node positions, shape (k, dim)."""
    world = placement.to_world(positions)
    return (world - motion.position) @ motion.rotation
