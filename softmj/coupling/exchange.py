"""What a soft body and the MuJoCo bodies exchange in one step, in the world frame.

Each contact force f_i on soft node i (at p_i after the step) and each grasp multiplier is
mapped to the world by the body's placement and attributed to the MuJoCo body of its geom;
that body receives the exact opposite as a wrench about its centre of mass,
[-sum f_i, -sum (p_i - xipos) x f_i], so action equals reaction to round-off. The sums over
the forces of each MuJoCo body are one vectorized reduction (no loop over contacts).
"""

from __future__ import annotations

import numpy as np

from softmj.core.contact import ContactSet
from softmj.coupling.detect import geom_table
from softmj.coupling.record import BodyStep, Exchange
from softmj.coupling.soft_body import SoftBody


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b for (n, 3) arrays."""
    return np.column_stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ]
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
    placement, state, dim = soft.placement, soft.state, soft.dim
    positions = soft.positions()
    if forces.size:
        active = np.flatnonzero(forces.any(axis=1))
        nodes = candidates.nodes[active]
        slots = candidates.obstacle[active]
        table = geom_table(soft.geoms)
        contact_geoms, contact_bodies = table.ids[slots], table.bodies[slots]
        contact_points = placement.to_world(positions[nodes])
        contact_forces = placement.vectors_to_world(forces[active])
    else:
        nodes = contact_geoms = contact_bodies = np.zeros(0, np.int64)
        contact_points = contact_forces = np.zeros((0, 3))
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
        grasp_points = placement.to_world(positions[held])
        grasp_forces = placement.vectors_to_world(np.concatenate(grasp_forces))
        grasp_geoms, grasp_bodies = np.concatenate(grasp_geoms), np.concatenate(grasp_bodies)
    else:
        grasp_points = grasp_forces = np.zeros((0, 3))
        grasp_geoms = grasp_bodies = np.zeros(0, np.int64)
    total = nodal.reshape(-1, dim).sum(axis=0)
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
        contact_total=placement.vectors_to_world(total[None, :])[0],
    )
    owners = np.concatenate([contact_bodies, grasp_bodies])
    if owners.size == 0:
        return step
    points = np.concatenate([contact_points, grasp_points])
    on_soft = np.concatenate([contact_forces, grasp_forces])
    # [force, torque about xipos] on the soft body from each MuJoCo body: one bincount
    # over (owner, component), summing in the order of the forces.
    terms = np.hstack([on_soft, _cross(points - xipos[owners], on_soft)])
    n_bodies = xipos.shape[0]
    index = (owners[:, None] * 6 + np.arange(6)).ravel()
    wrench = np.bincount(index, terms.ravel(), minlength=6 * n_bodies).reshape(n_bodies, 6)
    for b in np.flatnonzero(np.bincount(owners, minlength=n_bodies)).tolist():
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
