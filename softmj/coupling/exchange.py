"""What a soft body and the MuJoCo bodies exchange in one step, in the world frame.

Each contact force f_i on soft node i (at p_i after the step) and each grasp multiplier is
mapped to the world by the body's placement and attributed to the MuJoCo body of its geom;
that body receives the exact opposite as a wrench about its centre of mass,
[-sum f_i, -sum (p_i - xipos) x f_i], so action equals reaction to round-off. The sums over
the forces of each MuJoCo body are one compiled pass over the forces (numba), in their order.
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
) -> np.ndarray:
    """Per body b of `centres` (nbody, 3): [sum f_i, sum (p_i - centres[b]) x f_i] over the
    forces (m, 3) at points (m, 3) with owners[i] = b, shape (nbody, 6)."""
    sums = np.zeros((centres.shape[0], 6))
    for i in range(forces.shape[0]):
        b = owners[i]
        fx, fy, fz = forces[i, 0], forces[i, 1], forces[i, 2]
        rx, ry, rz = (
            points[i, 0] - centres[b, 0],
            points[i, 1] - centres[b, 1],
            points[i, 2] - centres[b, 2],
        )
        sums[b, 0] += fx
        sums[b, 1] += fy
        sums[b, 2] += fz
        sums[b, 3] += ry * fz - rz * fy
        sums[b, 4] += rz * fx - rx * fz
        sums[b, 5] += rx * fy - ry * fx
    return sums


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
        active = np.flatnonzero(forces.any(axis=1))
        nodes = candidates.nodes[active]
        slots = candidates.obstacle[active]
        table = geom_table(soft.geoms)
        contact_geoms, contact_bodies = table.ids[slots], table.bodies[slots]
        displaced = rest[nodes] + state.u.reshape(-1, dim)[nodes]
        contact_points = placement.to_world(displaced)
        contact_forces = placement.vectors_to_world(forces[active])
        total = placement.vectors_to_world(np.array([[nodal[c::dim].sum() for c in range(dim)]]))[0]
    else:
        nodes = contact_geoms = contact_bodies = _NO_IDS
        contact_points = contact_forces = _NO_VECTORS
        total = np.zeros(3)
    grasp_nodes, grasp_forces, grasp_geoms, grasp_bodies = [], [], [], []
    for grasp in soft.grasps.values():
        multipliers = state.multipliers.get(grasp.name)
        if multipliers is None:
            continue
        grasp_nodes.append(grasp.nodes)
        grasp_forces.append(multipliers.reshape(-1, dim))
        grasp_geoms.append(np.full(grasp.nodes.size, grasp.geom))
        grasp_bodies.append(np.full(grasp.nodes.size, grasp.body))
    if grasp_nodes:
        held = np.concatenate(grasp_nodes)
        grasp_points = placement.to_world(rest[held] + state.u.reshape(-1, dim)[held])
        grasp_forces = placement.vectors_to_world(np.concatenate(grasp_forces))
        grasp_geoms, grasp_bodies = np.concatenate(grasp_geoms), np.concatenate(grasp_bodies)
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
    wrench = _wrench_sums(points, on_soft, owners, xipos)
    for b in np.unique(owners).tolist():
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
