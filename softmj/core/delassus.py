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
  the dense solve has one unknown fewer per sliding contact
  (`softmj.core.contact_kernels.newton_system`). A solve of a persistent contact set starts
  from the statuses the last one ended with, and
  the factor of the last Newton matrix is kept (`softmj.core.dense`): a matrix for the same
  contacts and statuses, which moves with the contact frames (and in 3D the sliding
  directions), is solved on it by iterative refinement while that costs less than
  factoring it again; a singular matrix ends the Newton attempt. When a node has several
  contacts the Newton matrix may be singular and its step is a least-norm solve
  (`softmj.core.dense.least_squares`).
* `solve`: that Newton first (for a warm start), else and as a fallback projected
  Gauss-Seidel (PGS) sweeps with a periodic Newton polish.

Both stop on the natural-map residual in velocity units, below rtol times the problem's
velocity scale.

The solvers' logic is numpy and scipy; the per-contact loops they run (the frames and the
operator in them, statuses, the Newton system and update, projection, residual, the PGS
sweep) are compiled (`softmj.core.contact_kernels`, which says why), twins of plain
functions (`softmj.core.contact_law`'s numpy ones).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from softmj.core import contact_kernels as kernels
from softmj.core import contact_law as law
from softmj.core.contact_kernels import contact_frames, local_delassus
from softmj.core.dense import FactorMemo, factor_memo, least_squares, solve_on_memo

#: Newton steps per attempt (the active-set start and each polish).
NEWTON_STEPS = 8
#: A compliance below this fraction of the largest is on held DOFs (floored or dropped).
HELD_COMPLIANCE = 1e-12


def contact_dofs(nodes: np.ndarray, d: int) -> np.ndarray:
    """The d rows of each of these indices, index-major: [n0 d, n0 d + 1, ..., n1 d, ...]
    (the DOFs of contacts on nodes n, or the rows of contacts n in a local problem)."""
    return (np.asarray(nodes, np.int64)[:, None] * d + np.arange(d)).ravel()


@dataclass
class LocalMemo:
    """A contact set's normals, frames and Delassus operator in them, kept between solves
    (`_local_operator`); None until the first."""

    normals: np.ndarray | None = None
    frames: np.ndarray | None = None
    operator: np.ndarray | None = None


def _local_operator(
    W: np.ndarray, normal: np.ndarray, block_kept: bool, local: LocalMemo
) -> tuple[np.ndarray, np.ndarray]:
    """The contacts' frames (c, d, d) of their normals (c, d) and W (k, k) in them
    (`contact_frames`, `local_delassus`), kept in `local`: when W is the block they were made
    from (block_kept) and the normals are the same to the bit (a set at rest on a plane),
    the kept ones."""
    if block_kept and local.normals is not None and np.array_equal(local.normals, normal):
        return local.frames, local.operator
    frames = contact_frames(normal)
    local.normals, local.frames, local.operator = normal.copy(), frames, local_delassus(W, frames)
    return frames, local.operator


def _live(Wl: np.ndarray, d: int) -> np.ndarray:
    """The contacts not on held DOFs: those whose normal compliance exceeds HELD_COMPLIANCE
    times the largest (and 0)."""
    normal = np.diagonal(Wl)[::d]
    return np.flatnonzero(normal > HELD_COMPLIANCE * max(normal.max(), 0.0))


def _compliances(Wl: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Normal compliances wnn (c,), largest tangential compliances alpha (c,) (the largest
    eigenvalue of the symmetric part of each tangential block in 3D), floored at floor =
    HELD_COMPLIANCE max |diag Wl|, and that floor."""
    c = Wl.shape[0] // d
    blocks = Wl.reshape(c, d, c, d)[np.arange(c), :, np.arange(c)]  # (c, d, d)
    floor = HELD_COMPLIANCE * np.abs(np.diagonal(Wl)).max()
    wnn = blocks[:, 0, 0]
    if d == 2:
        tangential = blocks[:, 1, 1]
    else:
        a, b, e = blocks[:, 1, 1], 0.5 * (blocks[:, 1, 2] + blocks[:, 2, 1]), blocks[:, 2, 2]
        tangential = 0.5 * (a + e) + np.hypot(0.5 * (a - e), b)
    return wnn, np.maximum(tangential, floor), floor


class Delassus:
    """The Delassus problem in contact frames: y = y0 + Wl p, rows (n, t...) per contact.

    p are the contact forces on the body [N] and y the relative velocities [m/s], both (c, d)
    in the frames of `contact_frames`; the end-of-step normal gap rate is
    y_n + rate. Each contact's normal compliance wnn [m/(N s)] and largest tangential
    compliance alpha scale the residual and the Alart-Curnier equations. `memo` keeps the
    last Newton factor (`softmj.core.dense.solve_on_memo`; a fresh one if None).
    """

    def __init__(
        self,
        Wl: np.ndarray,
        y0: np.ndarray,
        rate: np.ndarray,
        mu: np.ndarray,
        redundant: bool,
        memo: FactorMemo | None = None,
    ) -> None:
        self.Wl, self.y0 = (np.ascontiguousarray(x, dtype=np.float64) for x in (Wl, y0))
        # copies: writable, so the kernels see one array type (numba types read-only apart)
        self.rate, self.mu = (np.array(x, dtype=np.float64) for x in (rate, mu))
        self.redundant = bool(redundant)  # some node has several contacts (W is then singular)
        self.shape = self.y0.shape  # (c, d)
        # A tangential direction held by a constraint has no compliance: its alpha is floored.
        self.wnn, self.alpha, self.floor = _compliances(self.Wl, self.shape[1])
        self.memo = factor_memo() if memo is None else memo

    def velocity(self, p: np.ndarray) -> np.ndarray:
        """Relative velocities y0 + Wl p [m/s] of forces p, shape (c, d)."""
        return law.velocity(self.Wl, self.y0, np.asarray(p, dtype=np.float64))

    def residual(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Natural-map residual of each contact in velocity units [m/s], shape (c,)."""
        return kernels.residual(p, y, self.rate, self.mu, self.wnn, self.alpha)

    def statuses(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Each contact's status (c,) at forces p and velocities y (`law.statuses`)."""
        return kernels.statuses(p, y, self.rate, self.mu, self.wnn, self.alpha)

    def project(self, p: np.ndarray) -> bool:
        """Put forces p (c, d) into their friction cones, in place; False if already inside."""
        return kernels.project(p, self.mu)

    def newton_step(self, p: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One semismooth Newton step on the Alart-Curnier equations at p (`_newton_step`);
        raises np.linalg.LinAlgError if its matrix is singular."""
        stepped = _newton_step(self, np.asarray(p, dtype=np.float64), np.asarray(y, np.float64))
        if stepped is None:
            raise np.linalg.LinAlgError("singular Newton matrix")
        return stepped[0]


def _newton_step(
    problem: Delassus, p: np.ndarray, y: np.ndarray, given: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
    """One semismooth Newton step on the Alart-Curnier equations at p: the active-set step.

    Statuses from the augmented forces (`law.statuses`), or the `given` ones (c,) when they
    are all known (the statuses a persistent contact set ended the last step with: a warm
    start whose augmented test flips a contact at the edge of its cone would cost a second
    step). One dense solve of the Newton system of the contacts not separated
    (`law.newton_system`; in 2D with the sliding contacts' tangential forces eliminated)
    gives the new forces (`solve_on_memo`, on the factor kept in the problem's memo when it
    was made for the same statuses; the least-norm step when a node has several contacts).
    Returns them, their velocities, their projection on the friction cones, its velocities
    and its largest residual (`law.newton_update`), or None if the solve met a singular
    matrix.
    """
    c = p.shape[0]
    known = given is not None and given.size == c and (given >= law.SEPARATED).all()
    status = given if known else problem.statuses(p, y)
    Wl, y0, rate, mu, wnn, alpha = (
        problem.Wl,
        problem.y0,
        problem.rate,
        problem.mu,
        problem.wnn,
        problem.alpha,
    )
    A, step, columns, key, slope, symmetric = kernels.newton_system(
        Wl, y, rate, mu, wnn, alpha, p, status, problem.redundant
    )
    if step.size and problem.redundant:  # a node in two contacts: take the least-norm step
        solved = least_squares(A, step)
    elif step.size:  # with no sliding row A is a principal block of the SPD Wl: Cholesky
        solved = solve_on_memo(A, step, symmetric, key, problem.memo)
    else:  # all separated
        solved = True
    if not solved:
        return None
    return kernels.newton_update(Wl, y0, rate, mu, wnn, alpha, p, step, columns, slope)


def _newton(
    problem: Delassus,
    p: np.ndarray,
    y: np.ndarray,
    residual: float,
    tol: float,
    given: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """`newton`, the first step on the `given` statuses when they are all known."""
    best_p, best_y, best = p, y, residual
    steps = 0
    for _ in range(NEWTON_STEPS):
        stepped = _newton_step(problem, p, y, given if steps == 0 else None)
        if stepped is None:
            break
        steps += 1
        p, y, projected, projected_y, projected_residual = stepped
        if not math.isfinite(projected_residual):
            break
        if projected_residual < best:
            best_p, best_y, best = projected, projected_y, projected_residual
        if best <= tol:
            break
    return best_p, best_y, best, steps


def newton(
    problem: Delassus, p: np.ndarray, y: np.ndarray, residual: float, tol: float
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Up to NEWTON_STEPS active-set steps from p; the best iterate put in its friction cones.

    The Newton iterates themselves are not projected (that would change the statuses they
    imply and slow the method down); each is judged by the residual of its projection. The
    residual need not fall at every step (statuses change), so the best projected iterate is
    returned: forces p, velocities y, its residual [m/s] and the steps taken.
    """
    p, y = (np.asarray(x, dtype=np.float64) for x in (p, y))
    return _newton(problem, p, y, float(residual), float(tol))


def sweep_constants(Wl: np.ndarray, d: int, floor: float) -> np.ndarray:
    """Per-contact constants of the PGS sweep (`kernels.pgs_sweep`), (c, 14) in the order of
    the kernels' columns CP0...: the coupling Wl[t, n] of the tangential rows to the normal
    force, the inverse of the tangential block's symmetric part (eigenvalues floored), the
    block itself (upper triangle) and, for the disk minimizer, the floored eigenvalues and
    eigenvectors (as columns) of that symmetric part."""
    s = np.arange(0, Wl.shape[0], d)
    out = np.zeros((s.size, 14))
    out[:, kernels.CP0] = Wl[s + 1, s]
    if d == 2:
        out[:, kernels.I00] = 1.0 / np.maximum(Wl[s + 1, s + 1], floor)
        return out
    a00, a01, a11 = Wl[s + 1, s + 1], Wl[s + 1, s + 2], Wl[s + 2, s + 2]
    block = np.empty((s.size, 2, 2))
    block[:, 0, 0], block[:, 1, 1] = a00, a11
    block[:, 0, 1] = block[:, 1, 0] = 0.5 * (a01 + Wl[s + 2, s + 1])
    eigenvalues, vectors = np.linalg.eigh(block)
    eigenvalues = np.maximum(eigenvalues, floor)
    inverse = np.einsum("ial,il,ibl->iab", vectors, 1.0 / eigenvalues, vectors)
    columns = (Wl[s + 1, s], Wl[s + 2, s], inverse[:, 0, 0], inverse[:, 0, 1], inverse[:, 1, 1])
    columns += (a00, a01, a11, eigenvalues[:, 0], eigenvalues[:, 1])
    return np.column_stack(columns + tuple(vectors.reshape(-1, 4).T))


def _solve(
    problem: Delassus,
    p: np.ndarray,
    rtol: float,
    max_iterations: int,
    newton_every: int,
    newton_first: bool,
    given: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, int, int, float]:
    """`solve`, the first Newton step on the `given` statuses when all are known; returns
    the forces p and their velocities y too."""
    y = problem.velocity(p)
    scale = max(np.abs(problem.rate).max(), np.abs(problem.y0).max(), np.abs(y).max())
    tol = rtol * scale
    sweeps = newton_steps = 0
    residual = math.inf
    if newton_first:
        p, y, residual, newton_steps = _newton(problem, p, y, math.inf, tol, given)
    if residual == math.inf:
        residual = float(problem.residual(p, y).max())
    if residual > tol and max_iterations > 0:
        constants = sweep_constants(problem.Wl, problem.shape[1], problem.floor)
        WlT = np.ascontiguousarray(problem.Wl.T)
        p = np.array(p, dtype=np.float64, order="C")  # the sweeps write p and y in place
        y = np.array(y, dtype=np.float64, order="C")
    while residual > tol and sweeps < max_iterations:
        kernels.pgs_sweep(WlT, problem.rate, problem.mu, problem.wnn, constants, p, y)
        sweeps += 1
        residual = float(problem.residual(p, y).max())
        if residual > tol and sweeps % newton_every == 0:
            trial, trial_y, trial_residual, steps = _newton(problem, p, y, residual, tol)
            newton_steps += steps
            if trial_residual < residual:
                p[:], y[:], residual = trial, trial_y, trial_residual
    return p, y, sweeps, newton_steps, residual / scale if scale > 0.0 else 0.0


def solve(
    problem: Delassus,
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
        problem,
        np.array(p, dtype=np.float64),
        float(rtol),
        int(max_iterations),
        int(newton_every),
        bool(newton_first),
    )
    return p, sweeps, newton_steps, residual


@dataclass(frozen=True)
class ContactStep:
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


@dataclass(frozen=True)
class SolveOptions:
    """How `solve_step` solves (see `solve`): a penetration is removed at most at
    max_push_out [m/s]; rtol, max_iterations (PGS sweeps) and newton_every as `solve`'s."""

    max_push_out: float
    rtol: float
    max_iterations: int
    newton_every: int


@dataclass
class SolverState:
    """What `solve_step` keeps for the next solve of the same contacts.

    Attributes:
        factor: the last Newton factor.
        local: the frames and operator in them (reused when the block and normals stay).
        statuses: (c,) each contact's status in the last solve of the same contacts (law.UNKNOWN
            if not known), overwritten with their statuses at the solution.
    """

    factor: FactorMemo = field(default_factory=factor_memo)
    local: LocalMemo = field(default_factory=LocalMemo)
    statuses: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def gap_rate(gap: np.ndarray, dt: float, max_push_out: float) -> np.ndarray:
    """The rate [m/s] each contact's normal velocity must reach to close its gap [m] over the
    step dt [s]; a penetration (gap < 0) is removed at most max_push_out [m/s] fast."""
    return np.maximum(gap / dt, -max_push_out)


def solve_step(
    step: ContactStep, options: SolveOptions, state: SolverState
) -> tuple[np.ndarray, np.ndarray, int, int, float]:
    """One step's contacts from body-frame data.

    In the frames of the normals (`contact_frames`; with W in them kept in the state's local
    memo for the next solve: reused if W is the same block, step.block_kept, with the same
    normals), the contacts not on held DOFs (`_live`) are solved by `solve`, its first
    Newton step on the statuses the state holds. Returns the forces on the body (c, d) in
    the body frame (zero on held DOFs) [N], the nodal force (n,) [N], the PGS sweeps, the
    Newton steps and the residual relative to the velocity scale.
    """
    c, d = step.normal.shape
    statuses = state.statuses
    relative = step.w_free[step.dofs].reshape(c, d) - step.obstacle_velocity
    rate = gap_rate(step.gap, step.dt, options.max_push_out)
    frames, Wl = _local_operator(step.W, step.normal, step.block_kept, state.local)
    y0 = np.matmul(frames, relative[:, :, None]).reshape(c, d)
    live = _live(Wl, d)
    forces = np.zeros((c, d))
    given = statuses[live]
    statuses[:] = law.SEPARATED  # contacts on held DOFs carry no force
    if live.size == 0:
        return forces, np.zeros(step.w_free.size), 0, 0, 0.0
    mu, nodes, warm = step.friction, step.nodes, step.warm
    if live.size < c:
        rows = contact_dofs(live, d)
        Wl, frames, y0 = Wl[np.ix_(rows, rows)], frames[live], y0[live]
        rate, mu, nodes, warm = rate[live], mu[live], nodes[live], warm[live]
    redundant = bool((np.diff(np.sort(nodes)) == 0).any())
    problem = Delassus(Wl, y0, rate, mu, redundant, state.factor)
    start = np.matmul(frames, warm[:, :, None]).reshape(-1, d)
    p, y, sweeps, newton_steps, residual = _solve(
        problem,
        start,
        options.rtol,
        options.max_iterations,
        options.newton_every,
        step.newton_first,
        given,
    )
    statuses[live] = problem.statuses(p, y)
    forces[live] = np.matmul(p[:, None, :], frames)[:, 0, :]
    force = np.bincount(step.dofs, forces.ravel(), minlength=step.w_free.size)
    return forces, force, sweeps, newton_steps, residual
