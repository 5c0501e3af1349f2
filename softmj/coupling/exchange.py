"""What a soft body and the MuJoCo bodies exchange in one step, in the world frame.

Each contact force f_i on soft node i (at p_i after the step) and each grasp multiplier is
mapped to the world by the body's placement and attributed to the MuJoCo body of its geom;
that body receives the exact opposite as a wrench about its centre of mass,
[-sum f_i, -sum (p_i - xipos) x f_i], so action equals reaction to round-off. Taking the
contacts to the world and summing the forces of each MuJoCo body are compiled passes (numba)
over the forces in their order: as numpy calls, their per-call overhead was most of the cost.
"""

from __future__ import annotations

import numba
import numpy as np

from softmj.core.contact import ContactSet
from softmj.coupling.detect import geom_table
from softmj.coupling.record import BodyStep, Exchange
from softmj.coupling.soft_body import SoftBody

#: Shared read-only empties for steps without contacts or grasps.
_NO_IDS = np.zeros(0, np.int64)
_NO_VECTORS = np.zeros((0, 3))
_NO_IDS.setflags(write=False)
_NO_VECTORS.setflags(write=False)


@numba.njit(cache=True)
def _wrench_sums(
    points: np.ndarray, forces: np.ndarray, owners: np.ndarray, centres: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per body b of `centres` (nbody, 3): [sum f_i, sum (p_i - centres[b]) x f_i] over the
    forces (m, 3) at points (m, 3) with owners[i] = b, shape (nbody, 6), and how many forces
    each body has, shape (nbody,)."""
    sums = np.zeros((centres.shape[0], 6))
    counts = np.zeros(centres.shape[0], np.int64)
    for i in range(forces.shape[0]):
        b = owners[i]
        fx, fy, fz = forces[i, 0], forces[i, 1], forces[i, 2]
        rx = points[i, 0] - centres[b, 0]
        ry = points[i, 1] - centres[b, 1]
        rz = points[i, 2] - centres[b, 2]
        sums[b, 0] += fx
        sums[b, 1] += fy
        sums[b, 2] += fz
        sums[b, 3] += ry * fz - rz * fy
        sums[b, 4] += rz * fx - rx * fz
        sums[b, 5] += rx * fy - ry * fx
        counts[b] += 1
    return sums, counts


@numba.njit(cache=True)
def _contacts_in_world(
    forces: np.ndarray,
    nodes: np.ndarray,
    slots: np.ndarray,
    ids: np.ndarray,
    bodies: np.ndarray,
    rest: np.ndarray,
    u: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
    nodal: np.ndarray,
):
    """The contacts that carry a force, in the world: their nodes, geom ids, body ids, points
    (rest + u mapped as Placement.to_world: origin + frame x), forces (frame f), and the net
    nodal contact force frame (sum_n nodal_n) (3,)."""
    c, dim = forces.shape
    keep = np.empty(c, np.int64)
    m = 0
    for i in range(c):
        for j in range(dim):
            if forces[i, j] != 0.0:
                keep[m] = i
                m += 1
                break
    out_nodes, geoms, owners = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
    points, world = np.empty((m, 3)), np.empty((m, 3))
    for q in range(m):
        i = keep[q]
        n = nodes[i]
        out_nodes[q], geoms[q], owners[q] = n, ids[slots[i]], bodies[slots[i]]
        for r in range(3):
            p = 0.0
            f = 0.0
            for j in range(dim):
                p += frame[r, j] * (rest[n, j] + u[n * dim + j])
                f += frame[r, j] * forces[i, j]
            points[q, r] = origin[r] + p
            world[q, r] = f
    sums = np.zeros(dim)
    for k in range(nodal.size):
        sums[k % dim] += nodal[k]
    total = np.zeros(3)
    for r in range(3):
        for j in range(dim):
            total[r] += frame[r, j] * sums[j]
    return out_nodes, geoms, owners, points, world, total


def body_step(
    soft: SoftBody,
    candidates: ContactSet,
    forces: np.ndarray,
    nodal: np.ndarray,
    xipos: np.ndarray,
    record_state: bool = True,
) -> BodyStep:
    """The step's forces on a soft body in the world frame, per MuJoCo body, with the
    opposite wrenches about each body's centre of mass.

    Args:
        soft: the soft body, already advanced to the end of the step.
        candidates: the step's contact candidates (core frame).
        forces: per-candidate contact force on the body [N], shape (c, dim), core frame.
        nodal: the nodal contact force the integrator applied [N], shape (n_dofs,).
        xipos: MuJoCo bodies' centres of mass at the step start [m], shape (nbody, 3).
        record_state: keep a copy of the displacement u.
    """
    placement, state, dim = soft.placement, soft.state, soft.dim
    rest = soft.spec.body.mesh.points
    if forces.size:
        table = geom_table(soft.geoms)
        nodes, contact_geoms, contact_bodies, contact_points, contact_forces, total = (
            _contacts_in_world(
                forces,
                candidates.nodes,
                candidates.obstacle,
                table.ids,
                table.bodies,
                rest,
                state.u,
                placement.frame,
                placement.position,
                nodal,
            )
        )
    else:
        nodes = contact_geoms = contact_bodies = _NO_IDS
        contact_points = contact_forces = _NO_VECTORS
        total = np.zeros(3)
    # per grasp: held nodes, multipliers (k, dim), pad geom and finger body ids
    held_nodes: list[np.ndarray] = []
    held_forces: list[np.ndarray] = []
    held_geoms: list[np.ndarray] = []
    held_bodies: list[np.ndarray] = []
    for grasp in soft.grasps.values():
        values = state.multipliers.get(grasp.name)
        if values is None:
            continue
        held_nodes.append(grasp.nodes)
        held_forces.append(values.reshape(-1, dim))
        held_geoms.append(np.full(grasp.nodes.size, grasp.geom))
        held_bodies.append(np.full(grasp.nodes.size, grasp.body))
    if held_nodes:
        held = np.concatenate(held_nodes)
        grasp_points = placement.to_world(rest[held] + state.u.reshape(-1, dim)[held])
        grasp_forces = placement.vectors_to_world(np.concatenate(held_forces))
        grasp_geoms, grasp_bodies = np.concatenate(held_geoms), np.concatenate(held_bodies)
    else:
        grasp_points = grasp_forces = _NO_VECTORS
        grasp_geoms = grasp_bodies = _NO_IDS
    step = BodyStep(
        contact_points=contact_points,
        contact_forces=contact_forces,
        contact_geoms=contact_geoms,
        contact_nodes=nodes,
        contact_bodies=contact_bodies,
        grasp_points=grasp_points,
        grasp_forces=grasp_forces,
        grasp_geoms=grasp_geoms,
        grasp_bodies=grasp_bodies,
        u=state.u.copy() if record_state else None,
        contact_total=total,
    )
    if grasp_bodies.size:
        owners = np.concatenate([contact_bodies, grasp_bodies])
        points = np.concatenate([contact_points, grasp_points])
        on_soft = np.concatenate([contact_forces, grasp_forces])
    else:
        owners, points, on_soft = contact_bodies, contact_points, contact_forces
    if owners.size == 0:
        return step
    # [force, torque about xipos] on the soft body from each MuJoCo body
    wrench, counts = _wrench_sums(points, on_soft, owners, xipos)
    for b in np.flatnonzero(counts).tolist():
        received = wrench[b]
        step.exchanges.append(
            Exchange(
                body=b,
                force_on_soft=received[:3],
                torque_on_soft=received[3:],
                applied=-received,
            )
        )
    return step
