"""What a coupling step exchanged, kept light for logging and checks (all world frame, SI).

`StepRecord` per coupling step: per soft body a `BodyStep` (contact points and forces on the
soft body, grasp points and forces, the displacement u if asked, and one `Exchange` per MuJoCo
body it touched: force and torque the soft body received from that body, and the wrench applied
to it), plus the total wrench written to each MuJoCo body. `Timings` splits the wall time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Exchange:
    """Forces between one soft body and one MuJoCo body in a step.

    Attributes:
        body: MuJoCo body id.
        force_on_soft: net force the soft body received from it [N], shape (3,).
        torque_on_soft: net torque of those forces about the MuJoCo body's centre of mass
            (xipos at the start of the step) [N m], shape (3,).
        applied: the wrench softmj applied to the MuJoCo body [force, torque] [N, N m], (6,).
    """

    body: int
    force_on_soft: np.ndarray
    torque_on_soft: np.ndarray
    applied: np.ndarray

    def mismatch(self) -> float:
        """|received + applied| / |received|, force and torque stacked (0 if both vanish)."""
        received = np.concatenate([self.force_on_soft, self.torque_on_soft])
        scale = float(np.linalg.norm(received))
        residual = float(np.linalg.norm(received + self.applied))
        return residual / scale if scale > 0.0 else residual


@dataclass
class BodyStep:
    """One soft body in one coupling step (forces on the soft body, world frame).

    Attributes:
        contact_points: positions of contacting nodes at the step's end [m], shape (c, 3).
        contact_forces: contact force on each of those nodes [N], shape (c, 3).
        contact_geoms: MuJoCo geom id of each contact, shape (c,).
        contact_nodes: node index of each contact, shape (c,).
        contact_bodies: MuJoCo body id of each contact's geom, shape (c,).
        grasp_points, grasp_forces, grasp_geoms, grasp_bodies: the same for grasped nodes
            (the forces are the grasp multipliers).
        u: displacement after the step [m], shape (n_dofs,), or None if not recorded.
        contact_total: net contact force the integrator applied [N], shape (3,).
        exchanges: one per MuJoCo body touched.
    """

    contact_points: np.ndarray
    contact_forces: np.ndarray
    contact_geoms: np.ndarray
    contact_nodes: np.ndarray
    contact_bodies: np.ndarray
    grasp_points: np.ndarray
    grasp_forces: np.ndarray
    grasp_geoms: np.ndarray
    grasp_bodies: np.ndarray
    u: np.ndarray | None
    contact_total: np.ndarray
    exchanges: list[Exchange] = field(default_factory=list)

    def force_from(self, body: int) -> np.ndarray:
        """Net force [N] (3,) this soft body received from MuJoCo body `body` (0 if none)."""
        for exchange in self.exchanges:
            if exchange.body == body:
                return exchange.force_on_soft
        return np.zeros(3)


@dataclass
class StepRecord:
    """A coupling step starting at time t [s]."""

    t: float
    step: int
    bodies: dict[str, BodyStep] = field(default_factory=dict)
    applied: np.ndarray | None = None  # (nbody, 6) softmj's wrenches on MuJoCo bodies
    xfrc: np.ndarray | None = None  # (nbody, 6) d.xfrc_applied as MuJoCo stepped with it
    xipos: np.ndarray | None = None  # (nbody, 3) centres of mass the torques refer to


def action_reaction_mismatch(record: StepRecord) -> float:
    """Largest relative mismatch between what the soft bodies received and minus what MuJoCo
    was given, recomputed from the raw per-node forces of the step.

    Per MuJoCo body b: the force and torque (about xipos_b) of every contact and grasp force
    on a soft node whose geom belongs to b, against d.xfrc_applied[b] as MuJoCo stepped with
    it; and overall: the net contact force the integrator applied plus the grasp forces,
    against minus the sum of all xfrc_applied forces. Each term is
    |received + applied| / |received| (absolute [N] when nothing was received).
    """
    if record.xfrc is None or record.xipos is None:
        return 0.0
    nbody = record.xfrc.shape[0]
    received = np.zeros((nbody, 6))
    total = np.zeros(3)
    for step in record.bodies.values():
        points = np.concatenate([step.contact_points, step.grasp_points])
        forces = np.concatenate([step.contact_forces, step.grasp_forces])
        owners = np.concatenate([step.contact_bodies, step.grasp_bodies]).astype(np.int64)
        np.add.at(received[:, :3], owners, forces)
        np.add.at(received[:, 3:], owners, np.cross(points - record.xipos[owners], forces))
        total += step.contact_total + step.grasp_forces.sum(axis=0)
    worst = 0.0
    touched = np.flatnonzero(np.any(received != 0.0, axis=1) | np.any(record.xfrc != 0.0, axis=1))
    for b in touched:
        worst = max(worst, _relative(received[b], record.xfrc[b]))
    return max(worst, _relative(total, record.xfrc[:, :3].sum(axis=0)))


def _relative(received: np.ndarray, applied: np.ndarray) -> float:
    scale = float(np.linalg.norm(received))
    residual = float(np.linalg.norm(received + applied))
    return residual / scale if scale > 0.0 else residual


@dataclass
class Timings:
    """Accumulated wall time [s] per part of the coupling step."""

    mujoco: float = 0.0
    detect: float = 0.0
    solve: float = 0.0
    exchange: float = 0.0
    steps: int = 0

    def per_step_ms(self) -> dict[str, float]:
        n = max(self.steps, 1)
        parts = {
            "mujoco": self.mujoco,
            "detect": self.detect,
            "solve": self.solve,
            "exchange": self.exchange,
        }
        out = {k: 1e3 * v / n for k, v in parts.items()}
        out["total"] = sum(out.values())
        return out
