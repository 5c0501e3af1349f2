"""What a soft body and the MuJoCo bodies exchange in one step, in the world frame.

Each contact force f_i on soft node i (at p_i after the step) and each grasp multiplier is
mapped to the world by the body's placement and attributed to the MuJoCo body of its geom;
that body receives the exact opposite as a wrench about its centre of mass,
[-sum f_i, -sum (p_i - xipos) x f_i], so action equals reaction to round-off. Taking the
contacts and grasps to the world and summing the forces of each MuJoCo body are one compiled
pass (numba) over the forces in their order: as numpy calls, their per-call overhead was most
of the cost.
"""

from __future__ import annotations

import numba
import numpy as np

from softmj.core.contact import ContactSet
from softmj.coupling.detect import geom_table
from softmj.coupling.record import BodyStep, Exchange
from softmj.coupling.soft_body import SoftBody, held_arrays


@numba.njit(cache=True)
def _to_world(
    nodes: np.ndarray,
    forces: np.ndarray,
    rest: np.ndarray,
    u: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (rest + u mapped as Placement.to_world: origin + frame x) of these nodes and
    their forces (frame f), both (m, 3)."""
    dim = frame.shape[1]
    points, world = np.empty((nodes.size, 3)), np.empty((nodes.size, 3))
    for q in range(nodes.size):
        n = nodes[q]
        for r in range(3):
            p = 0.0
            f = 0.0
            for j in range(dim):
                p += frame[r, j] * (rest[n, j] + u[n * dim + j])
                f += frame[r, j] * forces[q, j]
            points[q, r] = origin[r] + p
            world[q, r] = f
    return points, world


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
def _exchange(contacts, grasps, body, nodal, centres):
    """One step's exchange, in the world: the contacts that carry a force (nodes, geom ids,
    body ids, points, forces), the grasp points and forces, the net nodal contact force
    frame (sum_n nodal_n) (3,), and per MuJoCo body b of `centres` (nbody, 3) the wrench
    [sum f_i, sum (p_i - centres[b]) x f_i] it gives the soft body (nbody, 6) and how many
    forces it gives (nbody,).

    contacts: (forces (c, dim), nodes (c,), geom slots (c,), slot geom ids, slot body ids);
    grasps: (held nodes (h,), multipliers (h, dim), pad geoms (h,), finger bodies (h,));
    body: (rest positions (n, dim), u (n dim,), placement frame (3, dim), origin (3,)).
    """
    forces, nodes, slots, ids, bodies = contacts
    held, multipliers, _, held_bodies = grasps
    rest, u, frame, origin = body
    c, dim = forces.shape
    keep = np.empty(c, np.int64)
    m = 0
    for i in range(c):
        for j in range(dim):
            if forces[i, j] != 0.0:
                keep[m] = i
                m += 1
                break
    keep = keep[:m]
    out_nodes, geoms, owners = nodes[keep], ids[slots[keep]], bodies[slots[keep]]
    points, world = _to_world(out_nodes, forces[keep], rest, u, frame, origin)
    grasp_points, grasp_forces = _to_world(held, multipliers, rest, u, frame, origin)
    sums = np.zeros(dim)
    for k in range(nodal.size):
        sums[k % dim] += nodal[k]
    total = np.zeros(3)
    for r in range(3):
        for j in range(dim):
            total[r] += frame[r, j] * sums[j]
    wrenches = np.zeros((centres.shape[0], 6))
    counts = np.zeros(centres.shape[0], np.int64)
    _add_wrenches(wrenches, counts, world, points, owners, centres)
    _add_wrenches(wrenches, counts, grasp_forces, grasp_points, held_bodies, centres)
    return (
        (out_nodes, geoms, owners, points, world),
        (grasp_points, grasp_forces),
        total,
        wrenches,
        counts,
    )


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
    placement, state = soft.placement, soft.state
    table = geom_table(soft.geoms)
    contacts = (forces, candidates.nodes, candidates.obstacle, table.ids, table.bodies)
    body = (soft.spec.body.mesh.points, state.u, placement.frame, placement.position)
    grasps = _held(soft, state.multipliers)
    (nodes, geoms, owners, points, on_soft), (grasp_points, grasp_forces), total, wrench, counts = (
        _exchange(contacts, grasps, body, nodal, xipos)
    )
    step = BodyStep(
        contact_points=points,
        contact_forces=on_soft,
        contact_geoms=geoms,
        contact_nodes=nodes,
        contact_bodies=owners,
        grasp_points=grasp_points,
        grasp_forces=grasp_forces,
        grasp_geoms=grasps[2],
        grasp_bodies=grasps[3],
        u=state.u.copy() if record_state else None,
        contact_total=total,
    )
    # [force, torque about xipos] on the soft body from each MuJoCo body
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


def _held(
    soft: SoftBody, multipliers: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The held nodes, their multipliers (h, dim), pad geoms and finger bodies, of the grasps
    whose constraint was active in the step (the arrays SoftBody keeps when all were)."""
    dim = soft.dim
    active = [grasp for grasp in soft.grasps.values() if grasp.name in multipliers]
    values = [multipliers[grasp.name] for grasp in active]
    forces = np.concatenate(values).reshape(-1, dim) if values else np.zeros((0, dim))
    if len(active) == len(soft.grasps):
        return soft.held, forces, soft.held_geoms, soft.held_bodies
    nodes, geoms, bodies = held_arrays(active)
    return nodes, forces, geoms, bodies
