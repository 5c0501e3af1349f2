"""Signorini and Coulomb checked after a step, on the velocities the step ended with.

A contact solve (`softmj.core.contact`) holds the conditions on the velocities it predicts;
this checks them on the step's own mean velocity w, at the level the contact law defines
them (`softmj.core.contact_law`, `softmj.core.delassus.solve_step`): contact i between node
a and an obstacle has relative velocity r = w_a - v_i, normal part y_n = n . r, tangential
part y_t = r - y_n n, end-of-step gap rate y_n + rate with rate = max(g / dt,
-max_push_out), and force p = p_n n + p_t on the body. The conditions are

    y_n + rate >= 0,   p_n >= 0,   p_n (y_n + rate) = 0,
    |p_t| <= mu p_n,   y_t = 0 or p_t = -mu p_n y_t / |y_t|.

Each is measured relative to the contacts' velocity scale V, about the contact solve's: the
largest |rate| or component of r or r_free (r_free = w_free_a - v_i, the step's velocity
without contact forces: a body at rest on a floor has r and rate near 0, but its contacts
hold off g dt), and force scale F (largest |p|), as the largest over the contacts of: penetration
max(-(y_n + rate), 0) / V; tension max(-p_n, 0) / F; complementarity min(|p_n| / F,
|y_n + rate| / V) (zero iff one of the two is, the natural map's normal part); cone
max(|p_t| - mu p_n, 0) / F; slip |p_t / F - proj(p_t / F - y_t / V)|, proj onto the disk of
radius mu max(p_n, 0) / F (Coulomb's natural map in these scales: zero iff the contact
sticks inside its cone or slides against its force on the cone's edge; unlike the angle
between force and slip it stays of the size of the errors when the slip is slow).
Contacts on nodes held along their normal (constraints: their reaction carries the load,
the solve gives them no force) are left out.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from softmj.core.contact import ContactSet
from softmj.core.delassus import gap_rate
from softmj.errors import ContactError


class Violations(NamedTuple):
    """The largest relative violation of each condition over a step's contacts (module
    docstring), with the scales they are relative to and how many contacts were checked."""

    penetration: float
    tension: float
    complementarity: float
    cone: float
    slip: float
    velocity_scale: float  # V [m/s]
    force_scale: float  # F [N]
    checked: int

    @property
    def largest(self) -> float:
        """The largest of the five violations."""
        return max(self.penetration, self.tension, self.complementarity, self.cone, self.slip)


def violations(
    contacts: ContactSet,
    forces: np.ndarray,
    w: np.ndarray,
    w_free: np.ndarray,
    dt: float,
    max_push_out_speed: float | None = None,
    held: np.ndarray | None = None,
) -> Violations:
    """How far the contacts (their set of the step) and their forces on the body [N] (c, dim)
    are from Signorini and Coulomb on the step's mean velocity w [m/s] (n_dofs,) over dt [s]
    (module docstring); w_free (n_dofs,) is its mean velocity without contact forces (for
    the scale), `max_push_out_speed` the solver's and `held` the DOFs held by constraints
    over the step (None: none)."""
    c, dim = contacts.size, contacts.dim
    forces = np.asarray(forces, float)
    if forces.shape != (c, dim):
        raise ContactError(f"contact check: forces must have shape {(c, dim)}, got {forces.shape}")
    n_nodes = w.size // dim
    if w.size != n_nodes * dim or (c and contacts.nodes.max() >= n_nodes):
        raise ContactError(f"contact check: w of size {w.size} does not hold the contacts' nodes")
    if w_free.shape != w.shape:
        raise ContactError(f"contact check: w_free has shape {w_free.shape}, w {w.shape}")
    normal = contacts.normal
    checked = np.ones(c, bool)
    if held is not None and c:
        free = np.ones(w.size, bool)
        free[np.asarray(held, np.int64)] = False
        on_free = free.reshape(-1, dim)[contacts.nodes] * normal
        checked = np.einsum("ij,ij->i", on_free, on_free) > 1e-18
    if not checked.any():
        return Violations(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
    normal, p = normal[checked], forces[checked]
    nodes, gap = contacts.nodes[checked], contacts.gap[checked]
    mu = contacts.friction[checked]
    cap = math.inf if max_push_out_speed is None else max_push_out_speed
    rate = gap_rate(gap, dt, cap)  # the contact law's own
    obstacle_velocity = contacts.obstacle_velocity[checked]
    r = w.reshape(-1, dim)[nodes] - obstacle_velocity
    r_free = w_free.reshape(-1, dim)[nodes] - obstacle_velocity
    y_n = np.einsum("ij,ij->i", normal, r)
    y_t = r - y_n[:, None] * normal
    p_n = np.einsum("ij,ij->i", normal, p)
    p_t = p - p_n[:, None] * normal
    closing = y_n + rate
    V = max(float(np.abs(rate).max()), float(np.abs(r).max()), float(np.abs(r_free).max()))
    F = float(np.sqrt(np.einsum("ij,ij->i", p, p)).max())
    per_V = 1.0 / V if V > 0.0 else 0.0
    per_F = 1.0 / F if F > 0.0 else 0.0
    traction = np.sqrt(np.einsum("ij,ij->i", p_t, p_t))
    z = p_t * per_F - y_t * per_V
    size = np.sqrt(np.einsum("ij,ij->i", z, z))
    radius = mu * np.maximum(p_n, 0.0) * per_F
    shrink = np.minimum(radius / np.where(size > 0.0, size, 1.0), 1.0)
    off = p_t * per_F - z * shrink[:, None]
    slip = np.sqrt(np.einsum("ij,ij->i", off, off))
    return Violations(
        penetration=float(np.maximum(-closing, 0.0).max() * per_V),
        tension=float(np.maximum(-p_n, 0.0).max() * per_F),
        complementarity=float(np.minimum(np.abs(p_n) * per_F, np.abs(closing) * per_V).max()),
        cone=float(np.maximum(traction - mu * p_n, 0.0).max() * per_F),
        slip=float(slip.max()),
        velocity_scale=V,
        force_scale=F,
        checked=int(checked.sum()),
    )
