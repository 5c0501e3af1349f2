"""The small dense Delassus problem of one contact step, in contact frames, and its solvers.

Within an implicit step the contacts' relative velocities are affine in their forces,
y = y0 + Wl p, with p and y of shape (c, d) in each contact's frame (n, t1, t2) and Wl the
(k x k, k = c d) Delassus operator in those frames (`local_delassus`; kept between the solves
of a contact set whose block and normals stay, `_local_operator`); the end-of-step gap rate
of contact i is y_n,i + rate_i. Solved are Signorini and Coulomb (softmj.core.contact; their
residual, statuses and Newton rows are `softmj.core.contact_law`):

* `newton`: active-set (semismooth) Newton steps on the Alart-Curnier equations. The forces
  and velocities give each contact a status (separated, sticking, or sliding along a
  direction), each status makes its equations linear, and one dense solve on the contacts
  not separated gives the next forces (Cholesky when none slides: the matrix is then a
  principal block of the symmetric positive definite Wl; LU otherwise); from a warm start
  with the right statuses one step is exact (in 2D, or when nothing slides in 3D). In 2D
  a sliding contact's tangential force is eliminated (it is mu s p_n after the step), so
  the dense solve has one unknown fewer per sliding contact (`_planar_sliding_step`). A
  solve of a persistent contact set starts from the statuses the last one ended with, and
  the factor of the last Newton matrix is kept (`softmj.core.dense`): a matrix for the same
  contacts and statuses, which moves with the contact frames (and in 3D the sliding
  directions), is solved on it by iterative refinement while that costs less than
  factoring it again; a singular matrix ends the Newton attempt.
* `solve`: that Newton first (for a warm start), else and as a fallback projected
  Gauss-Seidel (PGS) sweeps with a periodic Newton polish.

Both stop on the natural-map residual in velocity units, below rtol times the problem's
velocity scale.

The problems are small (k up to a few hundred) and solved every step, so numpy code spends
its time in per-call overhead (tens of calls per Newton step) and Python code in the PGS
loop over contacts. The work is therefore done by numba kernels, loops over contacts
compiled once and cached (`@numba.njit(cache=True)`; the first call with nothing cached
compiles for a while): one Python-to-numba call per step (`solve_step`), which takes the
step's contacts, the solver's options and what it keeps between steps as three named tuples
(`ContactStep`, `SolveOptions`, `SolverState`). When a node has several contacts the Newton
matrix may be singular and its step is a least-norm solve (`softmj.core.dense.least_squares`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from softmj.core import contact_law as law
from softmj.core.dense import FactorMemo, factor_memo, least_squares, solve_on_memo

#: Newton steps per attempt (the active-set start and each polish).
NEWTON_STEPS = 8
#: A compliance below this fraction of the largest is on held DOFs (floored or dropped).
HELD_COMPLIANCE = 1e-12

_NO_STATUSES = np.zeros(0, np.int64)
#: Columns of the per-contact PGS constants (`_sweep_constants`).
_CP0, _CP1, _I00, _I01, _I11, _A00, _A01, _A11, _L0, _L1, _V00, _V01, _V10, _V11 = range(14)


@numba.njit(cache=True)
def contact_frames(normal: np.ndarray) -> np.ndarray:
    """Orthonormal frames with rows (n, t) in 2D or (n, t1, t2) in 3D of unit normals (c, dim),
    shape (c, dim, dim).

    In 3D, t1 = n x e / |n x e| with e the axis along n's smallest component (the first on a
    tie), t2 = n x t1.
    """
    c, dim = normal.shape
    return _frames_into(normal, np.empty((c, dim, dim)))


@numba.njit(cache=True)
def _frames_into(normal: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """`contact_frames` written into frames (c, dim, dim); returns it."""
    c, dim = normal.shape
    for i in range(c):
        x, y = normal[i, 0], normal[i, 1]
        frames[i, 0] = normal[i]
        if dim == 2:
            frames[i, 1, 0], frames[i, 1, 1] = -y, x
            continue
        z = normal[i, 2]
        ax, ay, az = abs(x), abs(y), abs(z)
        if ax <= ay and ax <= az:  # n x e_0
            t0, t1, t2 = 0.0, z, -y
        elif ay <= az:  # n x e_1
            t0, t1, t2 = -z, 0.0, x
        else:  # n x e_2
            t0, t1, t2 = y, -x, 0.0
        length = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        t0, t1, t2 = t0 / length, t1 / length, t2 / length
        frames[i, 1, 0], frames[i, 1, 1], frames[i, 1, 2] = t0, t1, t2
        frames[i, 2, 0] = y * t2 - z * t1
        frames[i, 2, 1] = z * t0 - x * t2
        frames[i, 2, 2] = x * t1 - y * t0
    return frames


@numba.njit(cache=True)
def contact_dofs(nodes: np.ndarray, d: int) -> np.ndarray:
    """The d rows of each of these indices, index-major: [n0 d, n0 d + 1, ..., n1 d, ...]
    (the DOFs of contacts on nodes n, or the rows of contacts n in a local problem)."""
    dofs = np.empty(nodes.size * d, np.int64)
    for i in range(nodes.size):
        for a in range(d):
            dofs[i * d + a] = nodes[i] * d + a
    return dofs


@numba.njit(cache=True)
def _in_frames(frames: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Components (c, d) of body-frame vectors (c, d) in each contact's frame (c, d, d)."""
    c, d = vectors.shape
    out = np.empty((c, d))
    for i in range(c):
        for a in range(d):
            total = 0.0
            for b in range(d):
                total += frames[i, a, b] * vectors[i, b]
            out[i, a] = total
    return out


@numba.njit(cache=True)
def _from_frames(frames: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Body-frame vectors (c, d) of components (c, d) given in each contact's frame."""
    c, d = local.shape
    out = np.empty((c, d))
    for i in range(c):
        for b in range(d):
            total = 0.0
            for a in range(d):
                total += local[i, a] * frames[i, a, b]
            out[i, b] = total
    return out


@numba.njit(cache=True)
def local_delassus(W: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """W (k, k) in contact frames (c, d, d): Wl[i a, j b] = frames[i, a] . W[i, j] . frames[j, b].

    Row by row: the row combination L = frames[i, a] . W[i rows] into one k-long buffer (a
    contiguous loop), then each block of that row turned by frames[j] (no k x k
    intermediate).
    """
    c = frames.shape[0]
    k = c * frames.shape[1]
    return _local_delassus_into(W, frames, np.empty((k, k)), np.arange(c))


@numba.njit(cache=True)
def _local_delassus_into(
    W: np.ndarray, frames: np.ndarray, Wl: np.ndarray, contacts: np.ndarray
) -> np.ndarray:
    """`local_delassus`'s rows of these contacts written into Wl (k, k); returns it."""
    c, d = frames.shape[0], frames.shape[1]
    k = c * d
    left = np.empty(k)
    for i in contacts:
        s_i = i * d
        for a in range(d):
            out = Wl[s_i + a]
            if d == 2:
                f0, f1 = frames[i, a, 0], frames[i, a, 1]
                r0, r1 = W[s_i], W[s_i + 1]
                for column in range(k):
                    left[column] = f0 * r0[column] + f1 * r1[column]
                for j in range(c):
                    s = j * d
                    x, y = left[s], left[s + 1]
                    out[s] = x * frames[j, 0, 0] + y * frames[j, 0, 1]
                    out[s + 1] = x * frames[j, 1, 0] + y * frames[j, 1, 1]
            else:
                f0, f1, f2 = frames[i, a, 0], frames[i, a, 1], frames[i, a, 2]
                r0, r1, r2 = W[s_i], W[s_i + 1], W[s_i + 2]
                for column in range(k):
                    left[column] = f0 * r0[column] + f1 * r1[column] + f2 * r2[column]
                for j in range(c):
                    s = j * d
                    x, y, z = left[s], left[s + 1], left[s + 2]
                    for b in range(3):
                        out[s + b] = x * frames[j, b, 0] + y * frames[j, b, 1] + z * frames[j, b, 2]
    return Wl


@numba.njit(cache=True)
def _local_delassus_columns(
    W: np.ndarray, frames: np.ndarray, Wl: np.ndarray, changed: np.ndarray, kept: np.ndarray
) -> None:
    """Wl's entries in the rows of the `kept` contacts and the columns of the `changed` ones,
    as `_local_delassus_into` makes them (the same sums: the same values to the bit)."""
    d = frames.shape[1]
    for i in kept:
        s_i = i * d
        for a in range(d):
            out = Wl[s_i + a]
            for j in changed:
                s = j * d
                if d == 2:
                    f0, f1 = frames[i, a, 0], frames[i, a, 1]
                    x = f0 * W[s_i, s] + f1 * W[s_i + 1, s]
                    y = f0 * W[s_i, s + 1] + f1 * W[s_i + 1, s + 1]
                    out[s] = x * frames[j, 0, 0] + y * frames[j, 0, 1]
                    out[s + 1] = x * frames[j, 1, 0] + y * frames[j, 1, 1]
                else:
                    f0, f1, f2 = frames[i, a, 0], frames[i, a, 1], frames[i, a, 2]
                    x = f0 * W[s_i, s] + f1 * W[s_i + 1, s] + f2 * W[s_i + 2, s]
                    y = f0 * W[s_i, s + 1] + f1 * W[s_i + 1, s + 1] + f2 * W[s_i + 2, s + 1]
                    z = f0 * W[s_i, s + 2] + f1 * W[s_i + 1, s + 2] + f2 * W[s_i + 2, s + 2]
                    for b in range(3):
                        out[s + b] = x * frames[j, b, 0] + y * frames[j, b, 1] + z * frames[j, b, 2]


class LocalMemo(NamedTuple):
    """A contact set's frames and Delassus operator in them, kept between solves
    (`local_memo`, `_local_operator`; written in place, flat).

    Attributes:
        contacts: (1,) the number of contacts they are of (0: none).
        normals: (k,) their normals.
        frames: (k d) their frames.
        operator: (k k) the operator in those frames.
    """

    contacts: np.ndarray
    normals: np.ndarray
    frames: np.ndarray
    operator: np.ndarray


def local_memo(k: int) -> LocalMemo:
    """Room for the frames and local operator of up to k unknowns, holding none."""
    return LocalMemo(np.zeros(1, np.int64), np.zeros(k), np.zeros(3 * k), np.zeros(k * k))


@numba.njit(cache=True)
def _local_operator(
    W: np.ndarray, normal: np.ndarray, block_kept: bool, local: LocalMemo
) -> tuple[np.ndarray, np.ndarray]:
    """The contacts' frames (c, d, d) of their normals (c, d) and W (k, k) in them
    (`contact_frames`, `local_delassus`), made in the room of `local` and kept there. When W
    is the block they were made from (block_kept), only the contacts whose normals changed
    (to the bit) are made anew, their rows and columns (a set at rest on a plane: none; a
    finger pressing on it: its few), unless they are most."""
    normals, operator = local.normals, local.operator
    c, d = normal.shape
    k = c * d
    if k * k > operator.size:  # no room: made afresh, not kept
        local.contacts[0] = 0
        frames = contact_frames(normal)
        return frames, local_delassus(W, frames)
    frames = local.frames[: k * d].reshape((c, d, d))
    Wl = operator[: k * k].reshape((k, k))
    changed, kept = np.empty(c, np.int64), np.empty(c, np.int64)
    n_changed = n_kept = 0
    for i in range(c):
        same = True
        for a in range(d):
            same = same and normals[i * d + a] == normal[i, a]
            normals[i * d + a] = normal[i, a]
        if same:
            kept[n_kept] = i
            n_kept += 1
        else:
            changed[n_changed] = i
            n_changed += 1
    if not (block_kept and local.contacts[0] == c) or 2 * n_changed > c:
        _frames_into(normal, frames)
        _local_delassus_into(W, frames, Wl, np.arange(c))
    elif n_changed:
        changed = changed[:n_changed]
        for moved in changed:
            _frames_into(normal[moved : moved + 1], frames[moved : moved + 1])
        _local_delassus_into(W, frames, Wl, changed)
        _local_delassus_columns(W, frames, Wl, changed, kept[:n_kept])
    local.contacts[0] = c
    return frames, Wl


@numba.njit(cache=True)
def _live(Wl: np.ndarray, d: int) -> np.ndarray:
    """The contacts not on held DOFs: those whose normal compliance exceeds HELD_COMPLIANCE
    times the largest (and 0)."""
    c = Wl.shape[0] // d
    largest = 0.0
    for i in range(c):
        largest = max(largest, Wl[i * d, i * d])
    live = np.empty(c, np.int64)
    count = 0
    for i in range(c):
        if Wl[i * d, i * d] > HELD_COMPLIANCE * largest:
            live[count] = i
            count += 1
    return live[:count]


class Delassus:
    """The Delassus problem in contact frames: y = y0 + Wl p, rows (n, t...) per contact.

    p are the contact forces on the body [N] and y the relative velocities [m/s], both (c, d)
    in the frames of `contact_frames`; the end-of-step normal gap rate is
    y_n + rate. Each contact's normal compliance wnn [m/(N s)] and largest tangential
    compliance alpha scale the residual and the Alart-Curnier equations.
    """

    def __init__(
        self, Wl: np.ndarray, y0: np.ndarray, rate: np.ndarray, mu: np.ndarray, redundant: bool
    ) -> None:
        self.Wl, self.y0, self.rate, self.mu = (
            np.ascontiguousarray(x, dtype=np.float64) for x in (Wl, y0, rate, mu)
        )
        self.redundant = bool(redundant)  # some node has several contacts (W is then singular)
        self.shape = self.y0.shape  # (c, d)
        # A tangential direction held by a constraint has no compliance: its alpha is floored.
        self.wnn, self.alpha, self.floor = _compliances(self.Wl, self.shape[1])
        self.memo = factor_memo(self.Wl.shape[0])  # the last Newton factor (`solve_on_memo`)

    def velocity(self, p: np.ndarray) -> np.ndarray:
        """Relative velocities y0 + Wl p [m/s] of forces p, shape (c, d)."""
        return law.velocity(self.Wl, self.y0, np.ascontiguousarray(p, dtype=np.float64))

    def residual(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Natural-map residual of each contact in velocity units [m/s], shape (c,)."""
        residuals = np.empty(self.shape[0])
        law.residual(p, y, self.rate, self.mu, self.wnn, self.alpha, residuals)
        return residuals

    def project(self, p: np.ndarray) -> bool:
        """Put forces p (c, d) into their friction cones, in place; False if already inside."""
        return law.project(p, self.mu)

    def newton_step(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One semismooth Newton step on the Alart-Curnier equations at p (`_newton_step`);
        raises np.linalg.LinAlgError if its matrix is singular."""
        new, solved = _newton_step(
            self.Wl,
            self.rate,
            self.mu,
            self.wnn,
            self.alpha,
            self.redundant,
            np.ascontiguousarray(p, dtype=np.float64),
            np.ascontiguousarray(y, dtype=np.float64),
            self.memo,
            _NO_STATUSES,
        )
        if not solved:
            raise np.linalg.LinAlgError("singular Newton matrix")
        return new


def newton(
    local: Delassus, p: np.ndarray, y: np.ndarray, residual: float, tol: float
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Up to NEWTON_STEPS active-set steps from p; the best iterate put in its friction cones.

    The Newton iterates themselves are not projected (that would change the statuses they
    imply and slow the method down); each is judged by the residual of its projection. The
    residual need not fall at every step (statuses change), so the best projected iterate is
    returned: forces p, velocities y, its residual [m/s] and the steps taken.
    """
    return _newton(
        local.Wl,
        local.y0,
        local.rate,
        local.mu,
        local.wnn,
        local.alpha,
        local.redundant,
        np.ascontiguousarray(p, dtype=np.float64),
        np.ascontiguousarray(y, dtype=np.float64),
        float(residual),
        float(tol),
        local.memo,
        _NO_STATUSES,
    )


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
    p, _, sweeps, newton_steps, residual = _solve(
        local.Wl,
        local.y0,
        local.rate,
        local.mu,
        local.wnn,
        local.alpha,
        local.floor,
        local.redundant,
        np.ascontiguousarray(p, dtype=np.float64),
        float(rtol),
        int(max_iterations),
        int(newton_every),
        bool(newton_first),
        local.memo,
        _NO_STATUSES,
    )
    return p, sweeps, newton_steps, residual


@numba.njit(cache=True)
def _compliances(Wl: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Normal compliances wnn (c,), largest tangential compliances alpha (c,) (the largest
    eigenvalue of the symmetric part of each tangential block in 3D), floored at floor =
    HELD_COMPLIANCE max |diag Wl|, and that floor."""
    c = Wl.shape[0] // d
    largest = 0.0
    for i in range(Wl.shape[0]):
        largest = max(largest, abs(Wl[i, i]))
    floor = HELD_COMPLIANCE * largest
    wnn, alpha = np.empty(c), np.empty(c)
    for i in range(c):
        s = i * d
        wnn[i] = Wl[s, s]
        if d == 2:
            tangential = Wl[s + 1, s + 1]
        else:
            a, e = Wl[s + 1, s + 1], Wl[s + 2, s + 2]
            b = 0.5 * (Wl[s + 1, s + 2] + Wl[s + 2, s + 1])
            tangential = 0.5 * (a + e) + math.hypot(0.5 * (a - e), b)
        alpha[i] = max(tangential, floor)
    return wnn, alpha, floor


@numba.njit(cache=True)
def _newton_step(
    Wl: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    redundant: bool,
    p: np.ndarray,
    y: np.ndarray,
    memo: FactorMemo,
    given: np.ndarray,
) -> tuple[np.ndarray, bool]:
    """One semismooth Newton step on the Alart-Curnier equations at p: the active-set step.

    Statuses from the augmented forces (`law.status`), or the `given` ones (c,) when they are
    all known (the statuses a persistent contact set ended the last step with: a warm start
    whose augmented test flips a contact at the edge of its cone would cost a second step).
    Separated contacts drop out (p = 0); sticking ones keep y_n + rate = 0 and y_t = 0,
    sliding ones y_n + rate = 0 and p_t = mu zn zt/|zt| (linearized). One dense solve on
    the contacts not separated gives the new forces (`solve_on_memo`, on the factor kept in
    `memo` when it was made for the same statuses). Returns them and False (with zero
    forces) if the solve met a singular matrix.
    """
    c, d = p.shape
    k = c * d
    new = np.zeros((c, d))
    on = np.empty(c, np.int64)  # the contacts not separated
    slide = np.zeros(c, np.bool_)
    zt = np.zeros((c, 2))
    radius = np.empty(c)
    n_on = 0
    off_forces = False  # a separated contact with a nonzero force
    sliding = False  # a contact not separated slides
    known = given.size == c and (given >= law.SEPARATED).all()
    for i in range(c):
        status = given[i] if known else law.status(p, y, rate, mu, wnn, alpha, i)
        if status == law.SEPARATED:
            for a in range(d):
                off_forces = off_forces or p[i, a] != 0.0
            continue
        on[n_on] = i
        n_on += 1
        radius[i] = mu[i] * (p[i, 0] - (y[i, 0] + rate[i]) / wnn[i])
        for a in range(d - 1):
            zt[i, a] = p[i, a + 1] - y[i, a + 1] / alpha[i]
        slide[i] = status == law.SLIDING
        sliding = sliding or slide[i]
    if n_on == 0:
        return new, True
    m = n_on * d
    columns = contact_dofs(on[:n_on], d)  # the unknowns kept
    kept = np.zeros(k, np.bool_)
    kept[columns] = True
    dropped = np.flatnonzero(~kept)  # the separated contacts' unknowns, in order
    if d == 2 and sliding and not redundant:
        return _planar_sliding_step(Wl, rate, mu, p, y, memo, on[:n_on], slide, zt, dropped)
    # C order: rows written and read whole. With every contact on and none sliding, A is
    # Wl itself (read only from here on).
    whole = m == k and not sliding
    A = Wl if whole else np.empty((m, m))
    rhs = np.empty(m)
    row = np.empty(k)
    flat_p, flat_y = p.ravel(), y.ravel()
    for q in range(n_on):
        i = on[q]
        for a in range(d):
            r = q * d + a
            g = i * d + a
            if a > 0 and slide[i]:
                value = law.jacobian_row(
                    Wl, mu[i], wnn[i], alpha[i], p, i, a, zt[i, 0], zt[i, 1], radius[i], row
                )
                source = row
            else:  # a normal row (y_n + rate = 0) or a sticking one (y_t = 0)
                source = Wl[g]
                value = flat_y[g] + rate[i] if a == 0 else flat_y[g]
            if not whole:
                for jj in range(m):
                    A[r, jj] = source[columns[jj]]
            if off_forces:  # separated contacts go to p = 0 exactly
                known = 0.0
                for j in dropped:
                    known += source[j] * flat_p[j]
                value -= known
            rhs[r] = value
    if redundant:  # a node in two contacts: A may be singular, take the least-norm step
        solved = least_squares(A, rhs)
    else:  # with no sliding row A is a principal block of the SPD Wl: Cholesky
        key = np.empty(m, np.int64)  # the contacts kept and which of them slide
        for q in range(n_on):
            for a in range(d):
                key[q * d + a] = 2 * on[q] + slide[on[q]]
        solved = solve_on_memo(A, rhs, not sliding, key, memo)
    if not solved:
        return new, False
    for q in range(n_on):  # rhs is now the step
        for a in range(d):
            new[on[q], a] = p[on[q], a] - rhs[q * d + a]
    return new, True


@numba.njit(cache=True)
def _planar_sliding_step(
    Wl: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    p: np.ndarray,
    y: np.ndarray,
    memo: FactorMemo,
    on: np.ndarray,
    slide: np.ndarray,
    zt: np.ndarray,
    dropped: np.ndarray,
) -> tuple[np.ndarray, bool]:
    """`_newton_step` in 2D with contacts sliding (on (n,) the contacts not separated), on a
    smaller system: each sliding contact's tangential force is eliminated.

    Its Newton row, the linearized p_t - mu s zn = 0 (s = sign zt, zn = p_n - (y_n +
    rate)/wnn), reads dt = mu s dn + (p_t - mu s p_n) once its normal row holds (dn, dt its
    steps). So its column folds into its normal one (Wl[:, n] + mu s Wl[:, t]) and the rest
    goes to the right-hand side: block elimination of the same linear system, one unknown
    fewer per sliding contact (the dense work goes with the square of their count), and the
    new forces lie on the cone's edge, p_t = mu s p_n. The kept factor's key marks these
    systems (negative codes) apart from the full ones.
    """
    c = p.shape[0]
    columns = np.empty(2 * on.size, np.int64)  # each unknown's row in Wl
    fold = np.zeros(2 * on.size)  # mu s on a sliding contact's normal unknown, else 0
    key = np.empty(2 * on.size, np.int64)
    slope, shift = np.zeros(c), np.zeros(c)  # mu s and p_t - mu s p_n of the sliding ones
    m = 0
    for i in on:
        columns[m] = 2 * i
        if slide[i]:
            sign = 1.0 if zt[i, 0] > 0.0 else (-1.0 if zt[i, 0] < 0.0 else 0.0)
            slope[i] = fold[m] = mu[i] * sign
            shift[i] = p[i, 1] - slope[i] * p[i, 0]
            key[m] = -(4 * i + 3)
            m += 1
        else:
            columns[m + 1] = 2 * i + 1
            key[m], key[m + 1] = -(4 * i + 1), -(4 * i + 2)
            m += 2
    flat_p, flat_y = p.ravel(), y.ravel()
    A = np.empty((m, m))
    rhs = np.empty(m)
    for r in range(m):
        g = columns[r]
        source = Wl[g]
        value = flat_y[g] + rate[g // 2] if g % 2 == 0 else flat_y[g]
        for j in dropped:  # separated contacts go to p = 0 exactly
            value -= source[j] * flat_p[j]
        for q in on:
            if slide[q]:
                value -= source[2 * q + 1] * shift[q]
        for jj in range(m):
            column = columns[jj]
            A[r, jj] = source[column] + (fold[jj] * source[column + 1] if fold[jj] else 0.0)
        rhs[r] = value
    new = np.zeros((c, 2))
    if not solve_on_memo(A, rhs, False, key[:m], memo):
        return new, False
    for r in range(m):  # rhs is now the step
        g = columns[r]
        new[g // 2, g % 2] = flat_p[g] - rhs[r]
    for i in on:
        if slide[i]:
            new[i, 1] = slope[i] * new[i, 0]
    return new, True


@numba.njit(cache=True)
def _newton(
    Wl: np.ndarray,
    y0: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    redundant: bool,
    p: np.ndarray,
    y: np.ndarray,
    residual: float,
    tol: float,
    memo: FactorMemo,
    given: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """`newton` on the problem's arrays; the first step takes the `given` statuses when
    they are all known (`_newton_step`)."""
    best_p, best_y, best = p, y, residual
    residuals = np.empty(p.shape[0])
    steps = 0
    unknown = np.empty(0, np.int64)
    for _ in range(NEWTON_STEPS):
        statuses = given if steps == 0 else unknown
        p, solved = _newton_step(Wl, rate, mu, wnn, alpha, redundant, p, y, memo, statuses)
        if not solved:
            break
        steps += 1
        if not math.isfinite(p.sum()):
            break
        y = law.velocity(Wl, y0, p)
        projected = p.copy()
        projected_y = law.velocity(Wl, y0, projected) if law.project(projected, mu) else y
        projected_residual = law.residual(projected, projected_y, rate, mu, wnn, alpha, residuals)
        if projected_residual < best:
            best_p, best_y, best = projected, projected_y, projected_residual
        if best <= tol:
            break
    return best_p, best_y, best, steps


@numba.njit(cache=True)
def _eigen2(a: float, b: float, c: float) -> tuple[float, float, float, float]:
    """Eigenvalues l1, l2 of the symmetric [[a, b], [b, c]] and the unit eigenvector (c1, s1)
    of l1 (that of l2 is (-s1, c1)); LAPACK's dlaev2, accurate for both eigenvalues."""
    sm, df = a + c, a - c
    adf, tb = abs(df), b + b
    ab = abs(tb)
    acmx, acmn = (a, c) if abs(a) > abs(c) else (c, a)
    if adf > ab:
        rt = adf * math.sqrt(1.0 + (ab / adf) ** 2)
    elif adf < ab:
        rt = ab * math.sqrt(1.0 + (adf / ab) ** 2)
    else:
        rt = ab * math.sqrt(2.0)
    if sm < 0.0:
        rt1, sgn1 = 0.5 * (sm - rt), -1
        rt2 = (acmx / rt1) * acmn - (b / rt1) * b
    elif sm > 0.0:
        rt1, sgn1 = 0.5 * (sm + rt), 1
        rt2 = (acmx / rt1) * acmn - (b / rt1) * b
    else:
        rt1, rt2, sgn1 = 0.5 * rt, -0.5 * rt, 1
    cs, sgn2 = (df + rt, 1) if df >= 0.0 else (df - rt, -1)
    if abs(cs) > ab:
        ct = -tb / cs
        sn1 = 1.0 / math.sqrt(1.0 + ct * ct)
        cs1 = ct * sn1
    elif ab == 0.0:
        cs1, sn1 = 1.0, 0.0
    else:
        tn = -cs / tb
        cs1 = 1.0 / math.sqrt(1.0 + tn * tn)
        sn1 = tn * cs1
    if sgn1 == sgn2:
        cs1, sn1 = -sn1, cs1
    return rt1, rt2, cs1, sn1


@numba.njit(cache=True)
def _sweep_constants(Wl: np.ndarray, d: int, floor: float) -> np.ndarray:
    """Per-contact constants of the PGS sweep, (c, 14) by the _CP0... columns: the coupling
    Wl[t, n] of the tangential rows to the normal force, the inverse of the tangential block's
    symmetric part (eigenvalues floored), the block itself (upper triangle) and, for the disk
    minimizer, the floored eigenvalues and eigenvectors (as columns) of that symmetric part."""
    c = Wl.shape[0] // d
    out = np.zeros((c, 14))
    for i in range(c):
        s = i * d
        out[i, _CP0] = Wl[s + 1, s]
        if d == 2:
            out[i, _I00] = 1.0 / max(Wl[s + 1, s + 1], floor)
            continue
        out[i, _CP1] = Wl[s + 2, s]
        a00, a01, a11 = Wl[s + 1, s + 1], Wl[s + 1, s + 2], Wl[s + 2, s + 2]
        l0, l1, v00, v10 = _eigen2(0.5 * (a00 + a00), 0.5 * (a01 + Wl[s + 2, s + 1]), a11)
        l0, l1, v01, v11 = max(l0, floor), max(l1, floor), -v10, v00
        out[i, _I00] = v00 * (1.0 / l0) * v00 + v01 * (1.0 / l1) * v01
        out[i, _I01] = v00 * (1.0 / l0) * v10 + v01 * (1.0 / l1) * v11
        out[i, _I11] = v10 * (1.0 / l0) * v10 + v11 * (1.0 / l1) * v11
        out[i, _A00], out[i, _A01], out[i, _A11] = a00, a01, a11
        out[i, _L0], out[i, _L1] = l0, l1
        out[i, _V00], out[i, _V01], out[i, _V10], out[i, _V11] = v00, v01, v10, v11
    return out


@numba.njit(cache=True)
def _disk_minimizer(
    l0: float, l1: float, c0: float, c1: float, radius: float
) -> tuple[float, float]:
    """argmin 1/2 x^T diag(l0, l1) x + c^T x over |x| <= radius, known to lie on the boundary.

    (diag(l) + g I) x = -c with g >= 0 and |x| = radius; Newton on 1/|x(g)| - 1/radius,
    which is concave and increasing in g, converges monotonically from g = 0.
    """
    g = 0.0
    x0 = x1 = norm = 0.0
    for _ in range(60):
        x0, x1 = -c0 / (l0 + g), -c1 / (l1 + g)
        norm = math.hypot(x0, x1)
        if abs(norm - radius) <= 1e-15 * radius:
            break
        slope = (c0**2 / (l0 + g) ** 3 + c1**2 / (l1 + g) ** 3) / norm**3
        g += (1.0 / radius - 1.0 / norm) / slope
    scale = radius / norm
    return x0 * scale, x1 * scale


@numba.njit(cache=True)
def _pgs_sweep(
    WlT: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    constants: np.ndarray,
    p: np.ndarray,
    y: np.ndarray,
) -> None:
    """One Gauss-Seidel sweep over the contacts, updating p and y (c, d) in place: each
    contact's normal force, then its tangential force minimizing the local quadratic in its
    friction disk. WlT is Wl transposed (C order), for contiguous columns of Wl; y must be
    C-contiguous."""
    c, d = p.shape
    k = c * d
    flat_y = y.ravel()  # a view: y is C-contiguous
    step = np.empty(d)
    for i in range(c):
        s = i * d
        con = constants[i]
        pn_new = max(0.0, p[i, 0] - (y[i, 0] + rate[i]) / wnn[i])
        dpn = pn_new - p[i, 0]
        radius = mu[i] * pn_new
        step[0] = dpn
        if d == 2:
            trial = p[i, 1] - con[_I00] * (y[i, 1] + con[_CP0] * dpn)
            step[1] = min(max(trial, -radius), radius) - p[i, 1]
        else:
            yt0, yt1 = y[i, 1] + con[_CP0] * dpn, y[i, 2] + con[_CP1] * dpn
            x0 = p[i, 1] - (con[_I00] * yt0 + con[_I01] * yt1)
            x1 = p[i, 2] - (con[_I01] * yt0 + con[_I11] * yt1)
            if x0 * x0 + x1 * x1 > radius * radius:
                if radius <= 0.0:
                    x0 = x1 = 0.0
                else:
                    # Gradient at x = 0 of the local quadratic, in the eigenbasis of its matrix.
                    q0 = yt0 - (con[_A00] * p[i, 1] + con[_A01] * p[i, 2])
                    q1 = yt1 - (con[_A01] * p[i, 1] + con[_A11] * p[i, 2])
                    v00, v01, v10, v11 = con[_V00], con[_V01], con[_V10], con[_V11]
                    e0, e1 = _disk_minimizer(
                        con[_L0], con[_L1], v00 * q0 + v10 * q1, v01 * q0 + v11 * q1, radius
                    )
                    x0, x1 = v00 * e0 + v01 * e1, v10 * e0 + v11 * e1
            step[1], step[2] = x0 - p[i, 1], x1 - p[i, 2]
        # y += Wl[:, s : s + d] step, from the rows of Wl^T
        if d == 2:
            for j in range(k):
                flat_y[j] += WlT[s, j] * step[0] + WlT[s + 1, j] * step[1]
        else:
            for j in range(k):
                flat_y[j] += WlT[s, j] * step[0] + WlT[s + 1, j] * step[1] + WlT[s + 2, j] * step[2]
        for a in range(d):
            p[i, a] += step[a]


@numba.njit(cache=True)
def _solve(
    Wl: np.ndarray,
    y0: np.ndarray,
    rate: np.ndarray,
    mu: np.ndarray,
    wnn: np.ndarray,
    alpha: np.ndarray,
    floor: float,
    redundant: bool,
    p: np.ndarray,
    rtol: float,
    max_iterations: int,
    newton_every: int,
    newton_first: bool,
    memo: FactorMemo,
    given: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int, int, float]:
    """`solve` on the problem's arrays (the first Newton step on the `given` statuses when
    all are known); returns the forces p and their velocities y too."""
    c, d = p.shape
    y = law.velocity(Wl, y0, p)
    scale = 0.0
    for i in range(c):
        scale = max(scale, abs(rate[i]))
        for a in range(d):
            scale = max(scale, abs(y0[i, a]), abs(y[i, a]))
    tol = rtol * scale
    residuals = np.empty(c)
    unknown = np.empty(0, np.int64)
    sweeps = newton_steps = 0
    residual = math.inf
    if newton_first:
        p, y, residual, newton_steps = _newton(
            Wl, y0, rate, mu, wnn, alpha, redundant, p, y, math.inf, tol, memo, given
        )
    if not newton_first or residual == math.inf:
        residual = law.residual(p, y, rate, mu, wnn, alpha, residuals)
    constants, WlT = np.empty((0, 14)), np.empty((0, 0))
    while residual > tol and sweeps < max_iterations:
        if sweeps == 0:
            constants, WlT = _sweep_constants(Wl, d, floor), np.ascontiguousarray(Wl.T)
        _pgs_sweep(WlT, rate, mu, wnn, constants, p, y)
        sweeps += 1
        residual = law.residual(p, y, rate, mu, wnn, alpha, residuals)
        if residual > tol and sweeps % newton_every == 0:
            trial, trial_y, trial_residual, steps = _newton(
                Wl, y0, rate, mu, wnn, alpha, redundant, p, y, residual, tol, memo, unknown
            )
            newton_steps += steps
            if trial_residual < residual:
                p[:], y, residual = trial, trial_y, trial_residual
    return p, y, sweeps, newton_steps, residual / scale if scale > 0.0 else 0.0


@numba.njit(cache=True)
def _has_repeats(values: np.ndarray) -> bool:
    """True if some value occurs twice."""
    ordered = np.sort(values)
    for i in range(1, ordered.size):
        if ordered[i] == ordered[i - 1]:
            return True
    return False


class ContactStep(NamedTuple):
    """One step's contacts in the body frame, as `solve_step` takes them.

    Attributes:
        W: (k, k) the Delassus operator in the body frame on `dofs`.
        block_kept: whether W is the block the solver state's local memo was made from.
        normal: (c, d) unit normals from the obstacles into the body.
        w_free: (n,) the step's free mean velocity [m/s].
        dofs: (k,) the contacts' DOFs (`contact_dofs`).
        obstacle_velocity: (c, d) the obstacles' surface velocities [m/s].
        gap: (c,) the gaps [m], removed within dt.
        dt: the step [s].
        friction: (c,) Coulomb's mu.
        nodes: (c,) the contacts' nodes (several contacts on a node make Wl singular).
        warm: (c, d) the warm start, forces on the body in the body frame [N].
        newton_first: whether the solve starts with Newton (a warm start) or PGS.
    """

    W: np.ndarray
    block_kept: bool
    normal: np.ndarray
    w_free: np.ndarray
    dofs: np.ndarray
    obstacle_velocity: np.ndarray
    gap: np.ndarray
    dt: float
    friction: np.ndarray
    nodes: np.ndarray
    warm: np.ndarray
    newton_first: bool


class SolveOptions(NamedTuple):
    """How `solve_step` solves (see `solve`): a penetration is removed at most at
    max_push_out [m/s]; rtol, max_iterations (PGS sweeps) and newton_every as `solve`'s."""

    max_push_out: float
    rtol: float
    max_iterations: int
    newton_every: int


class SolverState(NamedTuple):
    """What `solve_step` keeps for the next solve of the same contacts, written in place.

    Attributes:
        factor: the last Newton factor, of room at least c d unknowns.
        local: the frames and operator in them (reused when the block and normals stay).
        statuses: (c,) each contact's status in the last solve of the same contacts (law.UNKNOWN
            if not known), overwritten with their statuses at the solution.
    """

    factor: FactorMemo
    local: LocalMemo
    statuses: np.ndarray


@numba.njit(cache=True)
def solve_step(
    step: ContactStep, options: SolveOptions, state: SolverState
) -> tuple[np.ndarray, np.ndarray, int, int, float]:
    """One step's contacts from body-frame data, in one compiled call.

    In the frames of the normals (`contact_frames`; with W in them kept in the state's local
    memo for the next solve: reused if W is the same block, step.block_kept, with the same
    normals), the contacts not on held DOFs (`_live`) are solved by `solve`, its first
    Newton step on the statuses the state holds. Returns the forces on the body (c, d) in
    the body frame (zero on held DOFs) [N], the nodal force (n,) [N], the PGS sweeps, the
    Newton steps and the residual relative to the velocity scale (a plain tuple: returning
    a named one costs the call a few microseconds).
    """
    W, normal, w_free, dofs, dt = step.W, step.normal, step.w_free, step.dofs, step.dt
    mu, nodes, warm, statuses = step.friction, step.nodes, step.warm, state.statuses
    c, d = normal.shape
    relative = np.empty((c, d))
    rate = np.empty(c)
    for i in range(c):
        for a in range(d):
            relative[i, a] = w_free[dofs[i * d + a]] - step.obstacle_velocity[i, a]
        rate[i] = max(step.gap[i] / dt, -options.max_push_out)
    frames, Wl = _local_operator(W, normal, step.block_kept, state.local)
    y0 = _in_frames(frames, relative)
    live = _live(Wl, d)
    forces = np.zeros((c, d))
    force = np.zeros(w_free.size)
    given = statuses[live]
    statuses[:] = law.SEPARATED  # contacts on held DOFs carry no force
    if live.size == 0:
        return forces, force, 0, 0, 0.0
    if live.size < c:
        rows = contact_dofs(live, d)
        kept = np.empty((rows.size, rows.size))
        for i in range(rows.size):
            for j in range(rows.size):
                kept[i, j] = Wl[rows[i], rows[j]]
        Wl, frames, y0 = kept, frames[live], y0[live]
        rate, mu, nodes, warm = rate[live], mu[live], nodes[live], warm[live]
    wnn, alpha, floor = _compliances(Wl, d)
    start = _in_frames(frames, warm)
    p, y, sweeps, newton_steps, residual = _solve(
        Wl,
        y0,
        rate,
        mu,
        wnn,
        alpha,
        floor,
        _has_repeats(nodes),
        start,
        options.rtol,
        options.max_iterations,
        options.newton_every,
        step.newton_first,
        state.factor,
        given,
    )
    for q in range(live.size):
        statuses[live[q]] = law.status(p, y, rate, mu, wnn, alpha, q)
    forces[live] = _from_frames(frames, p)
    for i in range(c):
        for a in range(d):
            force[dofs[i * d + a]] += forces[i, a]
    return forces, force, sweeps, newton_steps, residual
