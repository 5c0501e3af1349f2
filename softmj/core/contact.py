"""Implicit frictional contact inside an implicit step: a small dense Delassus problem.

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
Delassus operator W = R[contact DOFs] (k x k, k = c dim) is built once per step from the
cached response columns and expressed in each contact's frame (n, t1, t2).

Two solvers share the natural-map residual in velocity units, and stop when it falls below
rtol times the problem's velocity scale:

* active-set (semismooth) Newton on the Alart-Curnier equations, used first when the step has a
  warm start. The warm forces and the free velocity give each contact a status (separated,
  sticking, or sliding along a direction), each status makes its equations linear (p = 0;
  y = 0; y_n = 0 with p_t = mu p_n along the slip direction) and one dense solve on the
  contacts not separated gives the next forces. A persistent contact set converges in one
  or two such solves (two when the statuses change); iterates are projected onto the
  friction cones.
* projected Gauss-Seidel (PGS), the cold path and the fallback when the statuses do not
  settle: per contact an exact normal update, then an exact friction update (segment clip in
  2D, the disk-constrained quadratic in 3D), with a periodic Newton polish.

`ContactSolver` warm-starts each step from the forces of the nodes that stay in contact.
Rigid obstacles for core-only simulations are in `softmj.core.obstacles`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from softmj.core.integrators.implicit import StepContext
from softmj.core.validate import positive
from softmj.errors import CouplingError

logger = logging.getLogger(__name__)

#: Default relative tolerance of the velocity residual.
DEFAULT_RTOL = 1e-10
#: Default cap on PGS sweeps.
DEFAULT_MAX_ITERATIONS = 2000
#: PGS sweeps between Newton polish attempts, and Newton steps per attempt (also the
#: active-set Newton steps tried before falling back to PGS).
DEFAULT_NEWTON_EVERY = 25
NEWTON_STEPS = 8
#: A contact whose normal compliance is below this fraction of the largest is on held DOFs.
HELD_COMPLIANCE = 1e-12


def _checked(value: object, name: str, shape: tuple[int, ...], dtype: type = float) -> np.ndarray:
    """A read-only copy of `value` with this shape, finite (CouplingError naming the field)."""
    array = np.array(value, dtype=dtype)
    if array.shape != shape:
        raise CouplingError(f"contact {name} must have shape {shape}, got {array.shape}")
    if dtype is float and not math.isfinite(float(array.sum())) and not np.isfinite(array).all():
        bad = np.argwhere(~np.isfinite(array))[:5].tolist()
        raise CouplingError(f"contact {name} must be finite, got NaN or inf at index {bad}")
    array.setflags(write=False)
    return array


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
        nodes.setflags(write=False)
        c = nodes.size
        normal = np.asarray(self.normal)
        if normal.ndim != 2 or normal.shape[0] != c or normal.shape[1] not in (2, 3):
            raise CouplingError(f"contact normal must have shape ({c}, dim), got {normal.shape}")
        dim = normal.shape[1]
        normal = _checked(normal, "normal", (c, dim))
        if c and np.abs(np.einsum("ij,ij->i", normal, normal) - 1.0).max() > 2e-9:
            raise CouplingError("contact normals must be unit vectors")
        set_ = object.__setattr__
        set_(self, "nodes", nodes)
        set_(self, "normal", normal)
        set_(self, "gap", _checked(self.gap, "gap", (c,)))
        set_(
            self,
            "obstacle_velocity",
            _checked(self.obstacle_velocity, "obstacle_velocity", (c, dim)),
        )
        set_(self, "friction", _checked(self.friction, "friction", (c,)))
        if c and self.friction.min() < 0:
            raise CouplingError("contact friction must be >= 0")
        obstacle = np.array(self.obstacle, dtype=np.int64).reshape(-1)
        if obstacle.shape != (c,):
            raise CouplingError(f"contact obstacle must have shape ({c},)")
        obstacle.setflags(write=False)
        set_(self, "obstacle", obstacle)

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
        iterations: PGS sweeps done (0 when the active-set Newton settled on its own).
        newton_iterations: Newton steps done (active-set and polish).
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
    frames = np.empty((c, dim, dim))
    frames[:, 0] = normal
    if dim == 2:
        frames[:, 1, 0], frames[:, 1, 1] = -normal[:, 1], normal[:, 0]
        return frames
    helper = np.zeros((c, 3))
    helper[np.arange(c), np.argmin(np.abs(normal), axis=1)] = 1.0
    t1 = np.cross(normal, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    frames[:, 1] = t1
    frames[:, 2] = np.cross(normal, t1)
    return frames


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


class _Local:
    """The Delassus problem in contact frames: y = y0 + Wl p, rows (n, t...) per contact.

    p are the contact forces on the body [N] and y the relative velocities [m/s], both (c, d)
    in the frames of `contact_frames`; the end-of-step normal gap rate is y_n + rate. Each
    contact's normal compliance wnn [m/(N s)] and largest tangential compliance alpha scale
    the residual and the Alart-Curnier equations.
    """

    def __init__(
        self, Wl: np.ndarray, y0: np.ndarray, rate: np.ndarray, mu: np.ndarray, redundant: bool
    ) -> None:
        self.Wl, self.y0, self.rate, self.mu = Wl, y0, rate, mu
        self.redundant = redundant  # some node has several contacts (W is then singular)
        c, d = y0.shape
        self.blocks = _blocks(Wl, c, d)
        self.wnn = self.blocks[:, 0, 0].copy()  # (c,)
        # A tangential direction held by a constraint has no compliance: floor it.
        self.floor = HELD_COMPLIANCE * np.abs(np.diagonal(Wl)).max()
        if d == 2:
            largest = self.blocks[:, 1, 1]
        else:  # largest eigenvalue of the symmetric part of each 2 x 2 tangential block
            a, e = self.blocks[:, 1, 1], self.blocks[:, 2, 2]
            b = 0.5 * (self.blocks[:, 1, 2] + self.blocks[:, 2, 1])
            largest = 0.5 * (a + e) + np.hypot(0.5 * (a - e), b)
        self.alpha = np.maximum(largest, self.floor)  # (c,)

    @cached_property
    def eigen(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigenvalues (c, d-1), floored, and eigenvectors (c, d-1, d-1) of the tangential
        blocks (for PGS)."""
        tangential = self.blocks[:, 1:, 1:]
        lam, vec = np.linalg.eigh(0.5 * (tangential + tangential.transpose(0, 2, 1)))
        return np.maximum(lam, self.floor), vec

    def sweep_data(self) -> dict:
        """Per-contact constants as Python floats, for the scalar inner loop of `_pgs_sweep`."""
        c, d = self.y0.shape
        blocks = self.blocks
        lam, vec = self.eigen
        inverse = np.einsum("iab,ib,icb->iac", vec, 1.0 / lam, vec)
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
            data["lam"] = lam.tolist()
            data["vec"] = vec.reshape(c, 4).tolist()
        return data

    def velocity(self, p: np.ndarray) -> np.ndarray:
        return self.y0 + (self.Wl @ p.ravel()).reshape(p.shape)

    def residual(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Natural-map residual of each contact in velocity units [m/s], shape (c,)."""
        normal = np.minimum(self.wnn * p[:, 0], y[:, 0] + self.rate)
        pt = p[:, 1:]
        z = pt - y[:, 1:] / self.alpha[:, None]
        radius = self.mu * p[:, 0]
        norm = np.sqrt(np.einsum("ij,ij->i", z, z))
        shrink = np.where(norm > radius, radius / np.where(norm > 0, norm, 1.0), 1.0)
        gap = pt - z * shrink[:, None]
        return np.hypot(normal, self.alpha * np.sqrt(np.einsum("ij,ij->i", gap, gap)))

    def project(self, p: np.ndarray) -> None:
        """Put forces p (c, d) into their friction cones, in place."""
        np.maximum(p[:, 0], 0.0, out=p[:, 0])
        norm = np.sqrt(np.einsum("ij,ij->i", p[:, 1:], p[:, 1:]))
        radius = self.mu * p[:, 0]
        over = np.flatnonzero(norm > radius)
        if over.size:
            p[over, 1:] *= (radius[over] / norm[over])[:, None]

    def newton_step(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One semismooth Newton step on the Alart-Curnier equations at p: the active-set step.

        Statuses from the augmented forces zn = p_n - (y_n + rate)/wnn, zt = p_t - y_t/alpha:
        separated if zn <= 0 (p = 0), else sticking if |zt| <= mu zn (y_n + rate = 0, y_t = 0)
        or sliding along zt/|zt| (y_n + rate = 0, p_t = mu zn zt/|zt|, linearized). Separated
        contacts drop out; one dense solve on the others gives the new forces.
        """
        c, d = p.shape
        k = c * d
        Wl3 = self.Wl.reshape(c, d, k)
        gap_rate = y[:, 0] + self.rate
        zn = p[:, 0] - gap_rate / self.wnn
        active = np.flatnonzero(zn > 0.0)
        new = np.zeros_like(p)
        if active.size == 0:
            return new
        zt = p[active, 1:] - y[active, 1:] / self.alpha[active, None]
        radius = self.mu[active] * zn[active]
        norm = np.sqrt(np.einsum("ij,ij->i", zt, zt))
        F = np.empty((active.size, d))
        F[:, 0] = gap_rate[active]
        F[:, 1:] = y[active, 1:]
        J = Wl3[active]  # the sticking rows (and every normal row)
        slide = np.flatnonzero((radius <= 0.0) | (norm > radius))
        if slide.size:
            i, r, n = active[slide], radius[slide], norm[slide]
            safe = np.where(n > 0.0, n, 1.0)
            direction = zt[slide] / safe[:, None] * (n > 0.0)[:, None]
            mu = self.mu[i]
            bend = (np.where(n > 0.0, r / safe, 0.0))[:, None, None] * (
                np.eye(d - 1) - direction[:, :, None] * direction[:, None, :]
            )
            # d/dp of p_t - mu zn direction: zn and zt are affine in p through Wl
            Jt = (direction * (mu / self.wnn[i])[:, None])[:, :, None] * Wl3[i, 0][:, None, :]
            Jt += np.matmul(bend / self.alpha[i, None, None], Wl3[i, 1:])
            rows, tangents = np.arange(slide.size)[:, None], np.arange(d - 1)
            Jt[rows, tangents, (i * d)[:, None]] -= mu[:, None] * direction
            columns = (i * d + 1)[:, None, None] + tangents
            Jt[rows[:, :, None], tangents[:, None], columns] += np.eye(d - 1) - bend
            J[slide, 1:] = Jt
            F[slide, 1:] = p[i, 1:] - r[:, None] * direction
        J = J.reshape(active.size * d, k)
        rhs = F.ravel()
        dofs = (active[:, None] * d + np.arange(d)).ravel()
        if active.size < c:  # separated contacts go to p = 0 exactly
            separated = np.ones(k, bool)
            separated[dofs] = False
            rhs = rhs - J[:, separated] @ p.ravel()[separated]
        A = J[:, dofs]
        if self.redundant:  # a node in two contacts: A may be singular, take the least-norm step
            step = np.linalg.lstsq(A, rhs, rcond=1e-12)[0]
        else:
            step = np.linalg.solve(A, rhs)
        new[active] = p[active] - step.reshape(-1, d)
        return new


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


def _newton(
    local: _Local, p: np.ndarray, y: np.ndarray, residual: float, tol: float
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Up to NEWTON_STEPS active-set steps from p; the best iterate put in its friction cones.

    The Newton iterates themselves are not projected (that would change the statuses they
    imply and slow the method down); each is judged by the residual of its projection. The
    residual need not fall at every step (statuses change), so the best projected iterate is
    returned: forces p, velocities y, its residual [m/s] and the steps taken.
    """
    best = (p, y, residual)
    steps = 0
    for _ in range(NEWTON_STEPS):
        try:
            p = local.newton_step(p, y)
        except np.linalg.LinAlgError:
            break
        steps += 1
        if not np.isfinite(p).all():
            break
        y = local.velocity(p)
        projected = p.copy()
        local.project(projected)
        projected_y = local.velocity(projected)
        projected_residual = float(local.residual(projected, projected_y).max())
        if projected_residual < best[2]:
            best = (projected, projected_y, projected_residual)
        if best[2] <= tol:
            break
    return (*best, steps)


def _solve_local(
    local: _Local,
    p: np.ndarray,
    rtol: float,
    max_iterations: int,
    newton_every: int,
    newton_first: bool,
) -> tuple[np.ndarray, int, int, float]:
    """Active-set Newton (if `newton_first`), then PGS with a periodic Newton polish until
    the residual is below tolerance; returns forces p (c, d), sweeps, Newton steps and the
    relative residual."""
    y = local.velocity(p)
    scale = max(np.abs(local.y0).max(), np.abs(local.rate).max(), np.abs(y).max())
    tol = rtol * scale
    residual = float(local.residual(p, y).max())
    sweeps = newton = 0
    if newton_first and residual > tol:
        p, y, residual, newton = _newton(local, p, y, residual, tol)
    data = None
    while residual > tol and sweeps < max_iterations:
        data = data or local.sweep_data()
        _pgs_sweep(p, y, data)
        sweeps += 1
        residual = float(local.residual(p, y).max())
        if residual > tol and sweeps % newton_every == 0:
            trial, trial_y, trial_residual, steps = _newton(local, p, y, residual, tol)
            newton += steps
            if trial_residual < residual:
                p[:], y, residual = trial, trial_y, trial_residual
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
        warm_start: initial guess of each contact's force on the body [N], shape (c, dim)
            (zero for a new contact). With one, the solve starts with up to NEWTON_STEPS
            active-set Newton steps from the statuses it implies and falls back to PGS only
            if they do not settle; without one it runs PGS from zero.
        rtol: the solve stops when the residual [m/s] is below rtol times the velocity scale.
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
    forces = np.zeros((c, dim))
    sweeps = newton = 0
    residual = 0.0
    if c:
        k = c * dim
        frames = contact_frames(contacts.normal)
        W = context.response(dofs)[dofs]
        # Wl[i a, j b] = frames[i, a, :] . W[i :, j :] . frames[j, b, :]
        left = np.matmul(frames, W.reshape(c, dim, k)).reshape(k, c, dim)
        Wl = np.einsum("xjq,jbq->xjb", left, frames).reshape(k, k)
        compliance = np.diagonal(Wl)[::dim]
        live = np.flatnonzero(compliance > HELD_COMPLIANCE * max(compliance.max(), 0.0))
        if live.size < c:
            local_dofs = (live[:, None] * dim + np.arange(dim)).ravel()
            Wl = Wl[np.ix_(local_dofs, local_dofs)]
    if c and live.size:
        frames = frames[live]
        relative = context.w_free[dofs].reshape(c, dim)[live] - contacts.obstacle_velocity[live]
        y0 = np.einsum("iab,ib->ia", frames, relative)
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
        p, sweeps, newton, residual = _solve_local(
            local, start, rtol, max_iterations, newton_every, warm_start is not None
        )
        forces[live] = np.einsum("iab,ia->ib", frames, p)
    force = np.bincount(dofs, forces.ravel(), minlength=n_dofs)
    converged = residual <= rtol
    if not converged:
        logger.warning(
            "contact solve stopped after %d sweeps and %d Newton steps, relative residual "
            "%.3g (rtol %.3g, %d contacts)",
            sweeps,
            newton,
            residual,
            rtol,
            c,
        )
    return ContactResult(contacts, force, forces, sweeps, newton, float(residual), converged)


class ContactSolver:
    """`solve_contacts` with a warm start: the last forces of nodes still touching the same
    obstacle seed the next step (a node that leaves contact is forgotten, so it gets zero),
    so a persistent contact set is solved by one or two active-set Newton steps."""

    def __init__(
        self,
        rtol: float = DEFAULT_RTOL,
        max_iterations: int = DEFAULT_MAX_ITERATIONS,
        max_push_out_speed: float | None = None,
    ) -> None:
        self.rtol = positive(rtol, "rtol", CouplingError)
        self.max_iterations = int(max_iterations)
        self.max_push_out_speed = max_push_out_speed
        self.reset()

    @staticmethod
    def _keys(contacts: ContactSet) -> np.ndarray:
        """One int64 per (node, obstacle) pair (obstacle ids taken modulo 2**32)."""
        return (contacts.nodes << 32) | (contacts.obstacle & 0xFFFFFFFF)

    @property
    def cache(self) -> dict[tuple[int, int], np.ndarray]:
        """The warm start: force on the body [N] by (node, obstacle) of the last contacts."""
        pairs = zip(self._nodes.tolist(), self._obstacles.tolist(), strict=True)
        return dict(zip(pairs, self._forces, strict=True))

    def solve(self, context: StepContext, contacts: ContactSet, dim: int) -> ContactResult:
        keys = self._keys(contacts)
        warm = np.zeros((contacts.size, dim))
        if self._sorted.size and keys.size and self._forces.shape[1] == dim:
            at = np.minimum(np.searchsorted(self._sorted, keys), self._sorted.size - 1)
            hit = self._sorted[at] == keys
            warm[hit] = self._forces[at[hit]]
        result = solve_contacts(
            context,
            contacts,
            dim,
            warm_start=warm,
            rtol=self.rtol,
            max_iterations=self.max_iterations,
            max_push_out_speed=self.max_push_out_speed,
        )
        kept = np.flatnonzero(result.forces.any(axis=1))
        kept = kept[np.argsort(keys[kept])]
        self._sorted, self._forces = keys[kept], result.forces[kept]
        self._nodes, self._obstacles = contacts.nodes[kept], contacts.obstacle[kept]
        return result

    def reset(self) -> None:
        """Forget the warm start."""
        self._sorted = self._nodes = self._obstacles = np.zeros(0, np.int64)
        self._forces = np.zeros((0, 0))
