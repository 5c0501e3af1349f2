"""The small dense Delassus problem of one contact step, in contact frames, and its solvers.

Within an implicit step the contacts' relative velocities are affine in their forces,
y = y0 + Wl p, with p and y of shape (c, d) in each contact's frame (n, t1, t2) and Wl the
(k x k, k = c d) Delassus operator in those frames (`local_delassus`); the end-of-step gap
rate of contact i is y_n,i + rate_i. Solved are Signorini and Coulomb (softmj.core.contact):

* `newton`: active-set (semismooth) Newton steps on the Alart-Curnier equations. The forces
  and velocities give each contact a status (separated, sticking, or sliding along a
  direction), each status makes its equations linear, and one dense LU solve on the contacts
  not separated gives the next forces; from a warm start with the right statuses one step
  is exact (in 2D, or when nothing slides in 3D).
* `solve`: that Newton first (for a warm start), else and as a fallback projected
  Gauss-Seidel (PGS) sweeps with a periodic Newton polish.

Both stop on the natural-map residual in velocity units, below rtol times the problem's
velocity scale. numpy and scipy only.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
from scipy.linalg.lapack import dgesv

#: Newton steps per attempt (the active-set start and each polish).
NEWTON_STEPS = 8
#: A compliance below this fraction of the largest is on held DOFs (floored or dropped).
HELD_COMPLIANCE = 1e-12


def local_delassus(W: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """W (k, k) in contact frames (c, d, d): Wl[i a, j b] = frames[i, a] . W[i, j] . frames[j, b].

    Two block-diagonal products T W and T (T W)^T, each a batched (d x d) @ (d x k) matmul.
    """
    c, d = frames.shape[:2]
    k = c * d
    left = np.matmul(frames, W.reshape(c, d, k)).reshape(k, k)
    return np.ascontiguousarray(np.matmul(frames, left.T.reshape(c, d, k)).reshape(k, k).T)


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


def _norms(x: np.ndarray) -> np.ndarray:
    """Row norms of tangential vectors, shape (n, 1) or (n, 2) -> (n,)."""
    return np.abs(x[:, 0]) if x.shape[1] == 1 else np.hypot(x[:, 0], x[:, 1])


class Delassus:
    """The Delassus problem in contact frames: y = y0 + Wl p, rows (n, t...) per contact.

    p are the contact forces on the body [N] and y the relative velocities [m/s], both (c, d)
    in the frames of `softmj.core.contact.contact_frames`; the end-of-step normal gap rate is
    y_n + rate. Each contact's normal compliance wnn [m/(N s)] and largest tangential
    compliance alpha scale the residual and the Alart-Curnier equations.
    """

    def __init__(
        self, Wl: np.ndarray, y0: np.ndarray, rate: np.ndarray, mu: np.ndarray, redundant: bool
    ) -> None:
        self.Wl, self.y0, self.rate, self.mu = Wl, y0, rate, mu
        self.redundant = redundant  # some node has several contacts (W is then singular)
        c, d = y0.shape
        diagonal = Wl.diagonal()
        self.wnn = diagonal[::d]  # (c,)
        # A tangential direction held by a constraint has no compliance: floor it.
        self.floor = HELD_COMPLIANCE * np.abs(diagonal).max()
        if d == 2:
            largest = diagonal[1::2]
        else:  # largest eigenvalue of the symmetric part of each 2 x 2 tangential block
            a, e = diagonal[1::3], diagonal[2::3]
            k = 3 * c
            first = np.arange(c) * (3 * k + 3) + k + 2  # flat index of Wl[3i+1, 3i+2]
            b = 0.5 * (Wl.ravel()[first] + Wl.ravel()[first + k - 1])  # and of Wl[3i+2, 3i+1]
            largest = 0.5 * (a + e) + np.hypot(0.5 * (a - e), b)
        self.alpha = np.maximum(largest, self.floor)  # (c,)
        self.shape = (c, d)

    @cached_property
    def blocks(self) -> np.ndarray:
        """Diagonal (d x d) blocks of Wl, shape (c, d, d) (for PGS)."""
        return _blocks(self.Wl, *self.shape)

    @cached_property
    def eigen(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigenvalues (c, d-1), floored, and eigenvectors (c, d-1, d-1) of the tangential
        blocks (for PGS)."""
        tangential = self.blocks[:, 1:, 1:]
        lam, vec = np.linalg.eigh(0.5 * (tangential + tangential.transpose(0, 2, 1)))
        return np.maximum(lam, self.floor), vec

    def sweep_data(self) -> dict:
        """Per-contact constants as Python floats, for the scalar inner loop of `_pgs_sweep`."""
        c, d = self.shape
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
        norm = _norms(z)
        # z projected on the disk of that radius (on the far side when p_n < 0)
        shrink = np.minimum(radius / np.where(norm > 0.0, norm, 1.0), 1.0)
        return np.hypot(normal, self.alpha * _norms(pt - z * shrink[:, None]))

    def project(self, p: np.ndarray) -> bool:
        """Put forces p (c, d) into their friction cones, in place; False if already inside."""
        radius = self.mu * p[:, 0]
        norm = _norms(p[:, 1:])
        over = norm > radius
        if radius.min() >= 0.0 and not over.any():
            return False
        np.maximum(p[:, 0], 0.0, out=p[:, 0])
        radius = np.maximum(radius, 0.0)
        over = np.flatnonzero(norm > radius)
        p[over, 1:] *= (radius[over] / norm[over])[:, None]
        return True

    def newton_step(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One semismooth Newton step on the Alart-Curnier equations at p: the active-set step.

        Statuses from the augmented forces zn = p_n - (y_n + rate)/wnn, zt = p_t - y_t/alpha:
        separated if zn <= 0 (p = 0), else sticking if |zt| <= mu zn (y_n + rate = 0, y_t = 0)
        or sliding along zt/|zt| (y_n + rate = 0, p_t = mu zn zt/|zt|, linearized). Separated
        contacts drop out; one dense solve on the others gives the new forces.
        """
        c, d = self.shape
        gap_rate = y[:, 0] + self.rate
        zn = p[:, 0] - gap_rate / self.wnn
        on = zn > 0.0
        if not on.any():
            return np.zeros((c, d))
        zt = p[:, 1:] - y[:, 1:] / self.alpha[:, None]
        radius = self.mu * zn
        J = self.Wl.copy()  # the sticking rows, and every normal row
        F = y.copy()
        F[:, 0] = gap_rate
        slide = np.flatnonzero(on & ((radius <= 0.0) | (_norms(zt) > radius)))
        if slide.size:
            self._sliding_rows(J, F, p, zt, radius, slide)
        if on.all():
            A, rhs = J, F.ravel()
        else:  # separated contacts go to p = 0 exactly
            keep = np.repeat(on, d)
            rows = J[keep]
            A, rhs = rows[:, keep], F.ravel()[keep]
            if p[~on].any():
                rhs = rhs - rows[:, ~keep] @ p.ravel()[~keep]
        if self.redundant:  # a node in two contacts: A may be singular, take the least-norm step
            step = np.linalg.lstsq(A, rhs, rcond=1e-12)[0]
        else:
            _, _, step, info = dgesv(A, rhs, overwrite_a=True, overwrite_b=True)
            if info:
                raise np.linalg.LinAlgError("singular Newton matrix")
        new = np.zeros((c, d))
        new[on] = p[on] - step.reshape(-1, d)
        return new

    def _sliding_rows(
        self,
        J: np.ndarray,
        F: np.ndarray,
        p: np.ndarray,
        zt: np.ndarray,
        radius: np.ndarray,
        slide: np.ndarray,
    ) -> None:
        """Rows of the sliding contacts `slide` in J (k, k) and F (c, d), in place: the
        linearization of p_t - radius direction, direction = zt/|zt|, with zn and zt affine
        in p through Wl."""
        c, d = self.shape
        mu, r = self.mu[slide], radius[slide]
        if d == 2:  # direction = +-1: no bending term
            s = np.sign(zt[slide, 0])
            row = slide * 2 + 1
            J[row] = (s * mu / self.wnn[slide])[:, None] * self.Wl[slide * 2]
            J[row, slide * 2] -= mu * s
            J[row, row] += 1.0
            F[slide, 1] = p[slide, 1] - r * s
            return
        n = _norms(zt[slide])
        safe = np.where(n > 0.0, n, 1.0)
        direction = zt[slide] / safe[:, None] * (n > 0.0)[:, None]
        Wl3 = self.Wl.reshape(c, d, c * d)
        Jt = (direction * (mu / self.wnn[slide])[:, None])[:, :, None] * Wl3[slide, 0][:, None, :]
        bend = np.where(n > 0.0, r / safe, 0.0)[:, None, None] * (
            np.eye(2) - direction[:, :, None] * direction[:, None, :]
        )
        Jt += np.matmul(bend / self.alpha[slide, None, None], Wl3[slide, 1:])
        rows, tangents = np.arange(slide.size)[:, None], np.arange(2)
        Jt[rows, tangents, (slide * d)[:, None]] -= mu[:, None] * direction
        columns = (slide * d + 1)[:, None, None] + tangents
        Jt[rows[:, :, None], tangents[:, None], columns] += np.eye(2) - bend
        J.reshape(c, d, c * d)[slide, 1:] = Jt
        F[slide, 1:] = p[slide, 1:] - r[:, None] * direction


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


def newton(
    local: Delassus, p: np.ndarray, y: np.ndarray, residual: float, tol: float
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
        if not math.isfinite(float(p.sum())):
            break
        y = local.velocity(p)
        projected = p.copy()
        projected_y = local.velocity(projected) if local.project(projected) else y
        projected_residual = float(local.residual(projected, projected_y).max())
        if projected_residual < best[2]:
            best = (projected, projected_y, projected_residual)
        if best[2] <= tol:
            break
    return (*best, steps)


def solve(
    local: Delassus,
    p: np.ndarray,
    rtol: float,
    max_iterations: int,
    newton_every: int,
    newton_first: bool,
) -> tuple[np.ndarray, int, int, float]:
    """Active-set Newton (if `newton_first`), then PGS with a periodic Newton polish until
    the residual is below tolerance; returns forces p (c, d), sweeps, Newton steps and the
    relative residual.

    With `newton_first` the first Newton step is taken without testing the start (a warm
    start is rarely converged already, and the step from a converged start returns it).
    """
    y = local.velocity(p)
    scale = float(max(np.abs(local.y0).max(), np.abs(local.rate).max(), np.abs(y).max()))
    tol = rtol * scale
    sweeps = newton_steps = 0
    if newton_first:
        p, y, residual, newton_steps = newton(local, p, y, math.inf, tol)
    if not newton_first or residual == math.inf:
        residual = float(local.residual(p, y).max())
    data = None
    while residual > tol and sweeps < max_iterations:
        data = data or local.sweep_data()
        _pgs_sweep(p, y, data)
        sweeps += 1
        residual = float(local.residual(p, y).max())
        if residual > tol and sweeps % newton_every == 0:
            trial, trial_y, trial_residual, steps = newton(local, p, y, residual, tol)
            newton_steps += steps
            if trial_residual < residual:
                p[:], y, residual = trial, trial_y, trial_residual
    return p, sweeps, newton_steps, residual / scale if scale > 0 else 0.0
