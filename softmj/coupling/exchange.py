"""What a soft body and the MuJoCo bodies exchange in one step, in the world frame.

Each contact force f_i on soft node i (at p_i after the step) and each grasp multiplier is
mapped to the world by the body's placement and attributed to the MuJoCo body of its geom;
that body receives the exact opposite as a wrench about its centre of mass,
[-sum f_i, -sum (p_i - xipos) x f_i], so action equals reaction to round-off.
"""

from __future__ import annotations

import numpy as np

from softmj.coupling.detect import Candidates
from softmj.coupling.record import BodyStep, Exchange
from softmj.coupling.soft_body import SoftBody


def body_step(
    soft: SoftBody,
    candidates: Candidates,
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
    world_nodes = soft.world_positions()
    geom_ids = np.array([info.id for info in soft.geoms], dtype=np.int64)
    geom_bodies = np.array([info.body for info in soft.geoms], dtype=np.int64)
    active = np.flatnonzero(np.any(forces != 0.0, axis=1)) if forces.size else np.zeros(0, int)
    contact_points = world_nodes[candidates.nodes[active]]
    contact_forces = placement.vectors_to_world(forces[active])
    contact_geoms = geom_ids[candidates.obstacle[active]]
    contact_bodies = geom_bodies[candidates.obstacle[active]]
    grasp_points, grasp_forces, grasp_geoms, grasp_bodies = [], [], [], []
    for grasp in soft.grasps.values():
        multipliers = state.multipliers.get(grasp.name)
        if multipliers is None:
            continue
        grasp_points.append(world_nodes[grasp.nodes])
        grasp_forces.append(placement.vectors_to_world(multipliers.reshape(-1, soft.dim)))
        grasp_geoms.append(np.full(grasp.nodes.size, grasp.geom))
        grasp_bodies.append(np.full(grasp.nodes.size, grasp.body))
    step = BodyStep(
        contact_points=contact_points,
        contact_forces=contact_forces,
        contact_geoms=contact_geoms,
        contact_nodes=candidates.nodes[active],
        contact_bodies=contact_bodies,
        grasp_points=_stack(grasp_points, (0, 3)),
        grasp_forces=_stack(grasp_forces, (0, 3)),
        grasp_geoms=_stack(grasp_geoms, (0,), np.int64),
        grasp_bodies=_stack(grasp_bodies, (0,), np.int64),
        u=state.u.copy() if record_state else None,
        contact_total=placement.vectors_to_world(nodal.reshape(-1, soft.dim)).sum(axis=0),
    )
    points = np.concatenate([contact_points, step.grasp_points])
    on_soft = np.concatenate([contact_forces, step.grasp_forces])
    owners = np.concatenate([contact_bodies, step.grasp_bodies])
    for b in np.unique(owners).tolist():
        mine = owners == b
        f = on_soft[mine]
        arms = points[mine] - xipos[b]
        force, torque = f.sum(axis=0), np.cross(arms, f).sum(axis=0)
        step.exchanges.append(
            Exchange(
                body=int(b),
                force_on_soft=force,
                torque_on_soft=torque,
                applied=np.concatenate([-force, -torque]),
            )
        )
    return step


def _stack(parts: list[np.ndarray], empty: tuple[int, ...], dtype: type = float) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(empty, dtype)
