"""Implicit frictional contact inside an implicit step: a small Delassus problem solved by PGS.

Within a step the mean velocity is affine in the contact forces, w = w_free + R f, with
R = `StepContext.response` (the step's own factorization, so the contacts are implicit). A
contact i between soft node a and a rigid obstacle has a unit normal n_i pointing from the
obstacle into the body, a gap g_i (negative when penetrating) and the obstacle's surface
velocity v_i at the node. With the relative velocity r_i = w_a - v_i and the force on the body
f_i = f_n,i n_i + f_t,i, the end-of-step conditions are

    g_i + dt n_i . r_i >= 0,   f_n,i >= 0,   f_n,i (g_i + dt n_i . r_i) = 0     (Signorini)
    |f_t,i| <= mu_i f_n,i,   r_t,i = 0 (stick) or f_t,i = -mu_i f_n,i r_t,i/|r_t,i| (slide)

(u_{n+1} = u_n + dt w, so g_i + dt n_i . r_i is the linearized gap at the end of the step).
A gap already negative is removed within the step, optionally at a capped speed. The
Delassus operator W = R[contact DOFs] (k x k, k = c dim) is built once per step, expressed in
each contact's frame (n, t1, t2) and the problem solved by projected Gauss-Seidel: per
contact an exact normal update, then an exact friction update (segment clip in 2D, the
disk-constrained quadratic in 3D), sweeping until the natural-map residual in velocity units
falls below rtol times the problem's velocity scale. `ContactSolver` warm-starts each step
from the forces of the nodes that stay in contact.

Rigid obstacles for core-only simulations are in `softmj.core.obstacles`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from softmj.core.integrators.implicit import StepContext
from softmj.core.validate import finite_array, positive
from softmj.errors import CouplingError

logger = logging.getLogger(__name__)

#: Default relative tolerance of the PGS velocity residual.
DEFAULT_RTOL = 1e-10
#: Default cap on PGS sweeps.
DEFAULT_MAX_ITERATIONS = 2000
#: PGS sweeps between Newton polish attempts, and Newton steps per attempt.
DEFAULT_NEWTON_EVERY = 25
NEWTON_STEPS = 8
#: A contact whose normal compliance is below this fraction of the largest is on held DOFs.
HELD_COMPLIANCE = 1e-12


@dataclass(frozen=True, kw_only=True)
class ContactSet:
    """Candidate contacts of one body for one step (body frame: the core's coordinates).

    Attributes:
        nodes: soft node of each contact, shape (c,).
        normal: unit normal from the obstacle into the body, shape (c, dim).
        gap: signed distance of the node to the obstacle at the step start [m], shape (c,)
            (negative = penetrating).
        obstacle_velocity: velocity of the obstacle surface at the node [m/s], shape (c, dim).
        friction: Coulomb coefficient mu >= 0, shape (c,).
        obstacle: integer id of the obstacle (geom) of each contact, shape (c,).
    """

    nodes: np.ndarray
    normal: np.ndarray
    gap: np.ndarray
    obstacle_velocity: np.ndarray
    friction: np.ndarray
    obstacle: np.ndarray

    def __post_init__(self) -> None:
        nodes = np.array(self.nodes, dtype=np.int64).reshape(-1)
        c = nodes.size
        normal = finite_array(self.normal, "contact normal", CouplingError)
        if normal.ndim != 2 or normal.shape[0] != c or normal.shape[1] not in (2, 3):
            raise CouplingError(f"contact normal must have shape ({c}, dim), got {normal.shape}")
        if c and np.abs(np.linalg.norm(normal, axis=1) - 1.0).max() > 1e-9:
            raise CouplingError("contact normals must be unit vectors")
        dim = normal.shape[1]
        fields = {"nodes": nodes, "normal": normal}
        for name, shape in (
            ("gap", (c,)),
            ("obstacle_velocity", (c, dim)),
            ("friction", (c,)),
        ):
            value = finite_array(getattr(self, name), f"contact {name}", CouplingError)
            if value.shape != shape:
                raise CouplingError(f"contact {name} must have shape {shape}, got {value.shape}")
            fields[name] = value
        if np.any(fields["friction"] < 0):
            raise CouplingError("contact friction must be >= 0")
        fields["obstacle"] = np.array(self.obstacle, dtype=np.int64).reshape(-1)
        if fields["obstacle"].shape != (c,):
            raise CouplingError(f"contact obstacle must have shape ({c},)")
        for name, value in fields.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def empty(cls, dim: int) -> ContactSet:
        zeros = np.zeros(0)
        return cls(
            nodes=np.zeros(0, np.int64),
            normal=np.zeros((0, dim)),
            gap=zeros,
            obstacle_velocity=np.zeros((0, dim)),
            friction=zeros,
            obstacle=np.zeros(0, np.int64),
        )

    @property
    def size(self) -> int:
        return int(self.nodes.size)

    @property
    def dim(self) -> int:
        return int(self.normal.shape[1])


@dataclass(frozen=True)
class ContactResult:
    """Solved contact forces of one step.

    Attributes:
        contacts: the contacts solved.
        force: total contact force on the body [N], shape (n_dofs,) (the step callback's value).
        forces: force of each contact on the body [N], shape (c, dim); the obstacle of contact i
            receives exactly -forces[i] at the node.
        iterations: PGS sweeps done.
        newton_iterations: Newton polish steps done.
        residual: final natural-map residual relative to the velocity scale.
        converged: residual <= rtol.
    """

    contacts: ContactSet
    force: np.ndarray
    forces: np.ndarray
    iterations: int
    newton_iterations: int
    residual: float
    converged: bool

    @property
    def normal_force(self) -> np.ndarray:
        """f_n of each contact [N], shape (c,)."""
        return np.einsum("ij,ij->i", self.forces, self.contacts.normal)

    def obstacle_wrench(
        self, obstacle: int, points: np.ndarray, about: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Force [N] (dim,) and torque [N m] ((3,) in 3D, scalar in 2D) the body exerts on one
        obstacle, about the point `about` (dim,); `points` are the contact points (c, dim)."""
        mine = self.contacts.obstacle == obstacle
        reaction = -self.forces[mine]
        arms = np.asarray(points, float)[mine] - np.asarray(about, float)
        if arms.shape[1] == 2:
            torque = arms[:, 0] @ reaction[:, 1] - arms[:, 1] @ reaction[:, 0]
            return reaction.sum(axis=0), torque
        return reaction.sum(axis=0), np.cross(arms, reaction).sum(axis=0)


def candidates(gaps: np.ndarray, margin: float) -> np.ndarray:
    """Indices of gaps [m] below `margin` [m]: the nodes worth a contact this step."""
    return np.flatnonzero(np.asarray(gaps) < margin)


def contact_frames(normal: np.ndarray) -> np.ndarray:
    """Orthonormal frames with rows (n, t) in 2D or (n, t1, t2) in 3D, shape (c, dim, dim)."""
    c, dim = normal.shape
    if dim == 2:
        tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
        return np.stack([normal, tangent], axis=1)
    helper = np.zeros((c, 3))
    helper[np.arange(c), np.argmin(np.abs(normal), axis=1)] = 1.0
    t1 = np.cross(normal, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return np.stack([normal, t1, np.cross(normal, t1)], axis=1)


def _disk_minimizer(
    lam: tuple[float, float], c: tuple[float, float], radius: float
) -> tuple[float, float]:
    """argmin 1/2 x^T diag(lam) x + c^T x over |x| <= radius, known to lie on the boundary.

    (diag(lam) + g I) x = -c with g >= 0 and |x| = radius; Newton on 1/|x(g)| - 1/radius,
    which is concave and increasing in g, converges monotonically from g = 0.
    """
    g = 0.0
    for _ in range(60):
        x0, x1 = -c[0] / (lam[0] + g), -c[1] / (lam[1] + g)
        norm = math.hypot(x0, x1)
        if abs(norm - radius) <= 1e-15 * radius:
            break
        slope = (c[0] ** 2 / (lam[0] + g) ** 3 + c[1] ** 2 / (lam[1] + g) ** 3) / norm**3
        g += (1.0 / radius - 1.0 / norm) / slope
    scale = radius / norm
    return x0 * scale, x1 * scale


def _blocks(W: np.ndarray, c: int, dim: int) -> np.ndarray:
    """Diagonal (dim x dim) blocks of W, shape (c, dim, dim)."""
    return W.reshape(c, dim, c, dim)[np.arange(c), :, np.arange(c), :]


@dataclass(frozen=True)
class _Local:
    """The Delassus problem in contact frames: y = y0 + Wl p, rows (n, t...) per contact.

    p are the contact forces on the body [N] and y the relative velocities [m/s], both (c, d)
    in the frames of `contact_frames`; the end-of-step normal gap rate is y_n + rate.
    """

    Wl: np.ndarray  # (k, k)
    y0: np.ndarray  # (c, d) free relative velocity [m/s]
    rate: np.ndarray  # (c,) gap / dt (capped) [m/s]
    mu: np.ndarray  # (c,)
    redundant: bool  # some node has several contacts (W is then singular)
    wnn: np.ndarray = field(init=False)  # (c,) normal compliance [m/(N s)]
    lam: np.ndarray = field(init=False)  # (c, d-1) eigenvalues of the tangential blocks
    vec: np.ndarray = field(init=False)  # (c, d-1, d-1) their eigenvectors (columns)
    alpha: np.ndarray = field(init=False)  # (c,) largest tangential compliance

    def __post_init__(self) -> None:
        c, d = self.y0.shape
        blocks = _blocks(self.Wl, c, d)
        tangential = blocks[:, 1:, 1:]
        lam, vec = np.linalg.eigh(0.5 * (tangential + tangential.transpose(0, 2, 1)))
        # A tangential direction held by a constraint has no compliance: floor it.
        lam = np.maximum(lam, HELD_COMPLIANCE * np.abs(np.diagonal(self.Wl)).max())
        object.__setattr__(self, "wnn", blocks[:, 0, 0].copy())
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "vec", vec)
        object.__setattr__(self, "alpha", lam.max(axis=1))

    def sweep_data(self) -> dict:
        """Per-contact constants as Python floats, for the scalar inner loop of `_pgs_sweep`."""
        c, d = self.y0.shape
        blocks = _blocks(self.Wl, c, d)
        inverse = np.einsum("iab,ib,icb->iac", self.vec, 1.0 / self.lam, self.vec)
        data = {
            "rate": self.rate.tolist(),
            "wnn": self.wnn.tolist(),
            "mu": self.mu.tolist(),
            "coupling": blocks[:, 1:, 0].tolist(),
            "columns": [np.ascontiguousarray(self.Wl[:, i * d : (i + 1) * d]) for i in range(c)],
        }
        if d == 2:
            data["inverse"] = inverse[:, 0, 0].tolist()
        else:
            data["inverse"] = inverse.reshape(c, 4)[:, [0, 1, 3]].tolist()
            data["blocks"] = blocks[:, 1:, 1:].reshape(c, 4)[:, [0, 1, 3]].tolist()
            data["lam"] = self.lam.tolist()
            data["vec"] = self.vec.reshape(c, 4).tolist()
        return data

    def velocity(self, p: np.ndarray) -> np.ndarray:
        return self.y0 + (self.Wl @ p.ravel()).reshape(p.shape)

    def residual(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Natural-map residual of each contact in velocity units [m/s], shape (c,)."""
        normal = np.minimum(self.wnn * p[:, 0], y[:, 0] + self.rate)
        pt, yt = p[:, 1:], y[:, 1:]
        z = pt - yt / self.alpha[:, None]
        radius = self.mu * p[:, 0]
        norm = np.linalg.norm(z, axis=1)
        shrink = np.where(norm > radius, radius / np.where(norm > 0, norm, 1.0), 1.0)
        tangential = self.alpha * np.linalg.norm(pt - z * shrink[:, None], axis=1)
        return np.hypot(normal, tangential)

    def newton_step(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One semismooth Newton step on the Alart-Curnier equations at p (statuses from p)."""
        c, d = p.shape
        Wl = self.Wl.reshape(c, d, c * d)
        F = np.zeros((c, d))
        J = np.zeros((c, d, c * d))
        eye = np.eye(c * d).reshape(c, d, c * d)
        zn = p[:, 0] - (y[:, 0] + self.rate) / self.wnn
        for i in range(c):
            if zn[i] <= 0.0:  # open: p_i = 0
                F[i], J[i] = p[i], eye[i]
                continue
            F[i, 0], J[i, 0] = y[i, 0] + self.rate[i], Wl[i, 0]
            zt = p[i, 1:] - y[i, 1:] / self.alpha[i]
            radius = self.mu[i] * zn[i]
            norm = float(np.linalg.norm(zt))
            if radius > 0.0 and norm <= radius:  # stick: y_t = 0
                F[i, 1:], J[i, 1:] = y[i, 1:], Wl[i, 1:]
                continue
            # slide: p_t = radius zt/|zt|
            direction = zt / norm if norm > 0.0 else np.zeros(d - 1)
            d_radius = self.mu[i] * (eye[i, 0] - Wl[i, 0] / self.wnn[i])
            d_zt = eye[i, 1:] - Wl[i, 1:] / self.alpha[i]
            bend = (np.eye(d - 1) - np.outer(direction, direction)) * (
                radius / norm if norm > 0.0 else 0.0
            )
            F[i, 1:] = p[i, 1:] - radius * direction
            J[i, 1:] = eye[i, 1:] - np.outer(direction, d_radius) - bend @ d_zt
        J = J.reshape(c * d, -1)
        if self.redundant:  # a node in two contacts: J is singular, take the least-norm step
            step = np.linalg.lstsq(J, F.ravel(), rcond=1e-12)[0]
        else:
            step = np.linalg.solve(J, F.ravel())
        return p - step.reshape(c, d)


def _pgs_sweep(p: np.ndarray, y: np.ndarray, data: dict) -> None:
    """One Gauss-Seidel sweep over the contacts, updating p and y (c, d) in place."""
    c, d = p.shape
    flat_y, flat_p = y.ravel(), p.ravel()
    rate, wnn, mu, coupling = data["rate"], data["wnn"], data["mu"], data["coupling"]
    inverse, columns = data["inverse"], data["columns"]
    lam, vec, blocks = data.get("lam"), data.get("vec"), data.get("blocks")
    step = np.empty(d)
    for i in range(c):
        s = i * d
        yl = flat_y[s : s + d].tolist()
        pl = flat_p[s : s + d].tolist()
        pn_new = max(0.0, pl[0] - (yl[0] + rate[i]) / wnn[i])
        dpn = pn_new - pl[0]
        radius = mu[i] * pn_new
        step[0] = dpn
        cp = coupling[i]
        if d == 2:
            trial = pl[1] - inverse[i] * (yl[1] + cp[0] * dpn)
            step[1] = min(max(trial, -radius), radius) - pl[1]
        else:
            yt0, yt1 = yl[1] + cp[0] * dpn, yl[2] + cp[1] * dpn
            i00, i01, i11 = inverse[i]
            x0 = pl[1] - (i00 * yt0 + i01 * yt1)
            x1 = pl[2] - (i01 * yt0 + i11 * yt1)
            if x0 * x0 + x1 * x1 > radius * radius:
                if radius <= 0.0:
                    x0 = x1 = 0.0
                else:
                    # Gradient at x = 0 of the local quadratic, in the eigenbasis of its matrix.
                    a00, a01, a11 = blocks[i]
                    q0 = yt0 - (a00 * pl[1] + a01 * pl[2])
                    q1 = yt1 - (a01 * pl[1] + a11 * pl[2])
                    v00, v01, v10, v11 = vec[i]
                    e0, e1 = _disk_minimizer(
                        lam[i], (v00 * q0 + v10 * q1, v01 * q0 + v11 * q1), radius
                    )
                    x0, x1 = v00 * e0 + v01 * e1, v10 * e0 + v11 * e1
            step[1], step[2] = x0 - pl[1], x1 - pl[2]
        flat_y += columns[i] @ step
        flat_p[s : s + d] += step


def _solve_local(
    local: _Local, p: np.ndarray, rtol: float, max_iterations: int, newton_every: int
) -> tuple[np.ndarray, int, int, float]:
    """PGS with a periodic Newton polish; returns forces p (c, d), sweeps, Newton steps and
    the relative residual."""
    data = local.sweep_data()
    y = local.velocity(p)
    scale = max(np.abs(local.y0).max(), np.abs(local.rate).max(), np.abs(y).max())
    tol = rtol * scale
    residual = local.residual(p, y).max()
    sweeps = newton = 0
    while residual > tol and sweeps < max_iterations:
        _pgs_sweep(p, y, data)
        sweeps += 1
        residual = local.residual(p, y).max()
        if residual > tol and sweeps % newton_every == 0:
            # Semismooth Newton from the PGS iterate: the residual need not fall at every step
            # (statuses change), so the best iterate is kept and PGS resumes from it.
            current = p.copy()
            for _ in range(NEWTON_STEPS):
                try:
                    current = local.newton_step(current, local.velocity(current))
                except np.linalg.LinAlgError:
                    break
                newton += 1
                if not np.all(np.isfinite(current)):
                    break
                trial_y = local.velocity(current)
                trial_residual = local.residual(current, trial_y).max()
                if trial_residual < residual:
                    p[:], y, residual = current, trial_y, trial_residual
                if residual <= tol:
                    break
    if newton:  # Newton iterates are not projected: put the forces back in their cones
        p[:, 0] = np.maximum(p[:, 0], 0.0)
        norm = np.linalg.norm(p[:, 1:], axis=1)
        radius = local.mu * p[:, 0]
        over = norm > radius
        p[over, 1:] *= (radius[over] / norm[over])[:, None]
        residual = local.residual(p, local.velocity(p)).max()
    return p, sweeps, newton, residual / scale if scale > 0 else 0.0


def solve_contacts(
    context: StepContext,
    contacts: ContactSet,
    dim: int,
    *,
    warm_start: np.ndarray | None = None,
    rtol: float = DEFAULT_RTOL,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    max_push_out_speed: float | None = None,
    newton_every: int = DEFAULT_NEWTON_EVERY,
) -> ContactResult:
    """Contact forces satisfying Signorini and Coulomb at the end of the step.

    Args:
        context: the implicit step's context (free velocity and response).
        contacts: candidate contacts, all of dimension `dim`.
        dim: spatial dimension of the body, 2 or 3.
        warm_start: initial guess of each contact's force on the body [N], shape (c, dim).
        rtol: PGS stops when the residual [m/s] is below rtol times the velocity scale.
        max_iterations: cap on PGS sweeps (a warning is logged when it is hit).
        newton_every: after every this many sweeps without convergence, try up to
            NEWTON_STEPS semismooth Newton steps from the PGS iterate (kept only while they
            lower the residual).
        max_push_out_speed: if set [m/s], an existing penetration is removed at most this fast
            (-g/dt is capped), so deep penetrations resolve over several steps instead of
            ejecting the node in one; None removes any penetration within the step.

    Contacts on held DOFs (zero normal compliance: fixed or prescribed nodes) get no force; the
    constraint reaction carries their load.
    """
    n_dofs = context.w_free.size
    c = contacts.size
    if c and contacts.dim != dim:
        raise CouplingError(f"contacts have dimension {contacts.dim}, the body {dim}")
    dofs = (contacts.nodes[:, None] * dim + np.arange(dim)).ravel()
    W = context.response(dofs)[dofs] if c else np.zeros((0, 0))
    diagonal = np.einsum("ia,iab,ib->i", contacts.normal, _blocks(W, c, dim), contacts.normal)
    live = np.flatnonzero(diagonal > HELD_COMPLIANCE * max(diagonal.max(initial=0.0), 0.0))
    forces = np.zeros((c, dim))
    sweeps = newton = 0
    residual = 0.0
    if live.size:
        frames = contact_frames(contacts.normal[live])
        live_dofs = (live[:, None] * dim + np.arange(dim)).ravel()
        W4 = W[np.ix_(live_dofs, live_dofs)].reshape(live.size, dim, live.size, dim)
        Wl = np.einsum("iab,ibjc,jdc->iajd", frames, W4, frames).reshape(live_dofs.size, -1)
        relative = context.w_free[dofs].reshape(c, dim) - contacts.obstacle_velocity
        y0 = np.einsum("iab,ib->ia", frames, relative[live])
        rate = contacts.gap[live] / context.dt
        if max_push_out_speed is not None:
            rate = np.maximum(
                rate, -positive(max_push_out_speed, "max_push_out_speed", CouplingError)
            )
        start = np.zeros((live.size, dim))
        if warm_start is not None:
            start = np.einsum("iab,ib->ia", frames, np.asarray(warm_start, float)[live])
        redundant = np.unique(contacts.nodes[live]).size < live.size
        local = _Local(Wl, y0, rate, contacts.friction[live], redundant)
        p, sweeps, newton, residual = _solve_local(local, start, rtol, max_iterations, newton_every)
        forces[live] = np.einsum("iab,ia->ib", frames, p)
    force = np.zeros(n_dofs)
    np.add.at(force, dofs, forces.ravel())
    converged = residual <= rtol
    if not converged:
        logger.warning(
            "contact PGS stopped after %d sweeps, relative residual %.3g (rtol %.3g, %d contacts)",
            sweeps,
            residual,
            rtol,
            c,
        )
    return ContactResult(contacts, force, forces, sweeps, newton, float(residual), converged)


class ContactSolver:
    """`solve_contacts` with a warm start: the last forces of nodes still touching the same
    obstacle seed the next step (a node that leaves contact is forgotten, so it gets zero)."""

    def __init__(
        self,
        rtol: float = DEFAULT_RTOL,
        max_iterations: int = DEFAULT_MAX_ITERATIONS,
        max_push_out_speed: float | None = None,
    ) -> None:
        self.rtol = positive(rtol, "rtol", CouplingError)
        self.max_iterations = int(max_iterations)
        self.max_push_out_speed = max_push_out_speed
        self.cache: dict[tuple[int, int], np.ndarray] = {}

    def solve(self, context: StepContext, contacts: ContactSet, dim: int) -> ContactResult:
        keys = list(zip(contacts.nodes.tolist(), contacts.obstacle.tolist(), strict=True))
        zero = np.zeros(dim)
        warm = np.array([self.cache.get(key, zero) for key in keys]).reshape(-1, dim)
        result = solve_contacts(
            context,
            contacts,
            dim,
            warm_start=warm,
            rtol=self.rtol,
            max_iterations=self.max_iterations,
            max_push_out_speed=self.max_push_out_speed,
        )
        self.cache = {
            key: force for key, force in zip(keys, result.forces, strict=True) if force.any()
        }
        return result

    def reset(self) -> None:
        self.cache.clear()
