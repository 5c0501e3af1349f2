"""What a soft body and the MuJoCo bodies exchange in one step, in the world frame.

Each contact force f_i on soft node i (at p_i after the step) and each grasp multiplier is
mapped to the world by the body's placement and attributed to the MuJoCo body of its geom;
that body receives the exact opposite as a wrench about its centre of mass,
[-sum f_i, -sum (p_i - xipos) x f_i], so action equals reaction to round-off. The wrenches
are one compiled pass (numba) over the forces, written in place: as numpy calls, their
per-call overhead was most of the cost. The world-frame arrays of the record (`BodyStep`)
are computed only when read.
"""

from __future__ import annotations

import numba
import numpy as np

from softmj.core.contact import ContactSet
from softmj.coupling.record import BodyStep, carrying, to_world
from softmj.coupling.soft_body import SoftBody
from softmj.errors import DivergenceError


@numba.njit(cache=True)
def _add_wrenches(
    wrenches: np.ndarray,
    counts: np.ndarray,
    forces: np.ndarray,
    points: np.ndarray,
    owners: np.ndarray,
    centres: np.ndarray,
) -> None:
    """wrenches[b] += [f_i, (p_i - centres[b]) x f_i] and counts[b] += 1 for each force
    f_i (m, 3) at p_i (m, 3) with owners[i] = b, in place."""
    for i in range(owners.size):
        b = owners[i]
        fx, fy, fz = forces[i, 0], forces[i, 1], forces[i, 2]
        rx = points[i, 0] - centres[b, 0]
        ry = points[i, 1] - centres[b, 1]
        rz = points[i, 2] - centres[b, 2]
        wrenches[b, 0] += fx
        wrenches[b, 1] += fy
        wrenches[b, 2] += fz
        wrenches[b, 3] += ry * fz - rz * fy
        wrenches[b, 4] += rz * fx - rx * fz
        wrenches[b, 5] += rx * fy - ry * fx
        counts[b] += 1


@numba.njit(cache=True)
def _received(
    received: np.ndarray,
    counts: np.ndarray,
    forces: np.ndarray,
    nodes: np.ndarray,
    slots: np.ndarray,
    slot_bodies: np.ndarray,
    held: np.ndarray,
    multipliers: np.ndarray,
    held_bodies: np.ndarray,
    rest: np.ndarray,
    u: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
    centres: np.ndarray,
) -> bool:
    """received[b] += [sum f_i, sum (p_i - centres[b]) x f_i] (nbody, 6) and counts[b] over
    the contact forces that carry a force and the grasp multipliers given by MuJoCo body b,
    in place; False (nothing added) if a contact force is not finite.

    forces (c, dim) are per contact on `nodes` (c,) with geom slots `slots` (c,), whose
    bodies are slot_bodies; held (h,), multipliers (h, dim), held_bodies (h,) the grasps;
    rest, u, frame, origin place the nodes in the world (see `to_world`).
    """
    for i in range(forces.shape[0]):
        for j in range(forces.shape[1]):
            if not np.isfinite(forces[i, j]):
                return False
    keep = carrying(forces)
    points, world = to_world(nodes[keep], forces[keep], rest, u, frame, origin)
    _add_wrenches(received, counts, world, points, slot_bodies[slots[keep]], centres)
    points, world = to_world(held, multipliers, rest, u, frame, origin)
    _add_wrenches(received, counts, world, points, held_bodies, centres)
    return True


def body_step(
    soft: SoftBody,
    candidates: ContactSet,
    forces: np.ndarray,
    nodal: np.ndarray,
    xipos: np.ndarray,
    record_state: bool = True,
) -> BodyStep:
    """The step's forces on a soft body with the wrench each MuJoCo body gave it (about its
    centre of mass); DivergenceError, with nothing sent to MuJoCo, if a force is not finite.

    Args:
        soft: the soft body, already advanced to the end of the step.
        candidates: the step's contact candidates (core frame).
        forces: per-candidate contact force on the body [N], shape (c, dim), core frame.
        nodal: the nodal contact force the integrator applied [N], shape (n_dofs,).
        xipos: MuJoCo bodies' centres of mass at the step start [m], shape (nbody, 3).
        record_state: keep the displacement u in the record.
    """
    placement, state = soft.placement, soft.state
    body = (soft.rest, state.u, placement.frame, placement.position)
    grasps = _held(soft, state.multipliers)
    nbody = xipos.shape[0]
    received, counts = np.zeros((nbody, 6)), np.zeros(nbody, np.int64)
    table = soft.detector.table  # what a contact's obstacle slot names
    if not _received(
        received,
        counts,
        forces,
        candidates.nodes,
        candidates.obstacle,
        table.bodies,
        grasps[0],
        grasps[1],
        grasps[3],
        *body,
        xipos,
    ):
        raise DivergenceError(
            f"soft body {soft.name!r}: non-finite contact force at step {state.step} "
            f"(t={state.t:.6g} s); nothing was sent to MuJoCo"
        )
    u = state.u if record_state else None
    return BodyStep(candidates, forces, table, body, grasps, nodal, received, counts, u)


def _held(
    soft: SoftBody, multipliers: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The held nodes, their multipliers (h, dim), pad geoms and finger bodies, of the grip
    if its constraint was active in the step (empty arrays otherwise)."""
    grip = soft.grip
    if grip is None or grip.name not in multipliers:
        return soft.held[:0], soft.no_multipliers, soft.held_geoms[:0], soft.held_bodies[:0]
    forces = multipliers[grip.name].reshape(soft.node_shape)
    return soft.held, forces, soft.held_geoms, soft.held_bodies
