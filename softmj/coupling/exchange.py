"""What a soft body and the MuJoCo bodies exchange in one step, in the world frame.

Each contact force f_i on soft node i (at p_i after the step) and each grasp multiplier is
mapped to the world by the body's placement and attributed to the MuJoCo body of its geom;
that body receives the exact opposite as a wrench about its centre of mass,
[-sum f_i, -sum (p_i - xipos) x f_i], so action equals reaction to round-off: one compiled
pass (softmj.coupling.exchange_compiled; `received_wrenches_numpy` is its numpy twin). The
world-frame arrays of the record (`BodyStep`) are computed only when read.
"""

from __future__ import annotations

import numpy as np

from softmj.core.contact import ContactSet
from softmj.coupling.exchange_compiled import received_wrenches
from softmj.coupling.record import BodyStep, carrying, to_world, wrenches
from softmj.coupling.soft_body import SoftBody
from softmj.errors import DivergenceError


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
    if not np.isfinite(forces).all():
        raise DivergenceError(
            f"soft body {soft.name!r}: non-finite contact force at step {state.step} "
            f"(t={state.t:.6g} s); nothing was sent to MuJoCo"
        )
    body = (soft.rest, state.u, placement.frame, placement.position)
    grasps = _held(soft, state.multipliers)
    held, multipliers, _, held_bodies = grasps
    table = soft.detector.table  # what a contact's obstacle slot names
    received, counts = received_wrenches(
        forces,
        candidates.nodes,
        table.bodies[candidates.obstacle],
        held,
        multipliers,
        held_bodies,
        *body,
        xipos,
    )
    u = state.u if record_state else None
    return BodyStep(candidates, forces, table, body, grasps, nodal, received, counts, u)


def received_wrenches_numpy(
    forces: np.ndarray,
    nodes: np.ndarray,
    owners: np.ndarray,
    held: np.ndarray,
    multipliers: np.ndarray,
    held_owners: np.ndarray,
    rest: np.ndarray,
    u: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
    centres: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """softmj.coupling.exchange_compiled.received_wrenches (what a step gives each MuJoCo
    body, and how many forces) in numpy: the record's `carrying`, `to_world`, `wrenches`."""
    keep = carrying(forces)  # the contacts that carry a force, then the grasps
    all_owners = np.concatenate([owners[keep], held_owners])
    points, world = to_world(
        np.concatenate([nodes[keep], held]),
        np.concatenate([forces[keep], multipliers]),
        rest,
        u,
        frame,
        origin,
    )
    received = wrenches(world, points, all_owners, centres)
    return received, np.bincount(all_owners, minlength=centres.shape[0])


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
