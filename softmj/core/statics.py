"""Static equilibrium of a body under its loads, gravity and supports at a time t.

The long-time (relaxed) balance K_inf u = f(t) + f_gravity + A lambda, A^T u = b(t), where
K_inf holds only the body's spring terms: at rest every dashpot carries no force and every
Maxwell mode has relaxed to zero (zeta = 0), and a three-element branch (a Voigt element in
series with a dashpot, `softmj.core.rheology`) flows without bound under a constant load, so
it has no equilibrium spring either. A region whose branches have no spring therefore has no
static equilibrium under load and is refused by name.

The constrained DOFs are set to their targets b(t) and eliminated; the free ones come from
a sparse Cholesky solve (`softmj.core.linsolve`), so supports must remove every rigid
motion. The multipliers are the support reactions, lambda = (f_int(u) - f) on the
constrained DOFs, the force each support exerts on the body [N], as the integrators report.

A linear body's balance is one solve. A corotational body's (`softmj.core.corotation`) is
nonlinear, f_int(u) = sum_e R_e K_e (R_e^T x_e - X_e) with R_e the element's rotation at u:
it is solved by fixed-point iteration on the warped stiffness K_R = sum_e V B'^T D B'
(B' = B R^T, the corotational step's matrix without its geometric term), solving
K_R(u_k) du = f - f_int(u_k) until an update moves no DOF by more than UPDATE_RTOL of |u|,
or, below STALL_RTOL of |u|, no longer shrinks: the iteration's linear convergence has then
reached the round-off of f_int, which grows with lam / mu (about 1e-12 of |u| at nu = 0.4999).
Without the geometric term the iteration converges linearly, the slower the more the
elements turn (a clamped 4:1 bar bent by a dead pressure to a tip deflection of 0.4 of its
length: 16 iterations; 0.8: about 50); very large rotations or a load near a limit point
(buckling, a snap) stall it, which is reported after MAX_ITERATIONS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softmj.core.body import Body
from softmj.core.constraints import ActiveSet
from softmj.core.integrators.corotational import (
    element_forces,
    turned_stiffness_data,
    turned_strain_matrices,
)
from softmj.core.linsolve import Factorization
from softmj.core.outputs import channel_stress, corotated_strain
from softmj.core.problem import Problem
from softmj.errors import SolverError

#: A corotational solve stops once an update moves no DOF by more than this fraction of |u|.
UPDATE_RTOL = 1e-12
#: ... or once an update below this fraction of |u| is no smaller than the one before it.
STALL_RTOL = 1e-9
#: Fixed-point iterations after which a corotational solve fails.
MAX_ITERATIONS = 100


@dataclass(frozen=True)
class StaticSolution:
    """A static equilibrium at time t [s]: displacement u [m] (n_dofs,), per support active
    at t the force it exerts on the body [N] (flattened like the support's DOFs), and the
    solves it took (1 for a linear body)."""

    t: float
    u: np.ndarray
    reactions: dict[str, np.ndarray]
    iterations: int = 1


def unsprung_regions(problem: Problem) -> list[int]:
    """Regions of the body without a spring term (no stiffness left once relaxed)."""
    body = problem.body
    sprung = {term.region for term in body.terms if term.source == "u"}
    return sorted(int(r) for r in np.unique(body.mesh.regions) if int(r) not in sprung)


def solve_static(problem: Problem, t: float = 0.0) -> StaticSolution:
    """The relaxed static equilibrium of `problem` under its loads at time t [s]."""
    body = problem.body
    missing = unsprung_regions(problem)
    if missing:
        raise SolverError(
            f"body {body.name!r}: regions {missing} have no spring branch, so no static "
            "equilibrium under load (Maxwell modes relax to zero, dashpots and three-element "
            "branches flow)"
        )
    active = problem.constraints.active(t)
    force = problem.applied_force(t) + problem.gravity_force()
    fixed = np.asarray(active.dofs, dtype=np.int64)
    free = np.setdiff1d(np.arange(body.n_dofs), fixed)
    u = np.zeros(body.n_dofs)
    u[fixed] = active.targets(t, body.dim)
    what = f"body {body.name!r} static solve (t={t:g} s, supports {list(active.names)})"
    if body.kinematics == "corotational":
        return _corotational(problem, t, active, force, u, free, what)
    K = body.matrix(body.spring_data)
    K_free = K[free]
    factor = Factorization(K_free[:, free], what)
    u[free] = factor.solve(force[free] - K_free[:, fixed] @ u[fixed])
    reactions = (K @ u - force)[fixed]
    return StaticSolution(t, u, active.split(reactions))


def _corotational(
    problem: Problem,
    t: float,
    active: ActiveSet,
    force: np.ndarray,
    u: np.ndarray,
    free: np.ndarray,
    what: str,
) -> StaticSolution:
    """Fixed-point iteration on the warped stiffness from u (supports set; module docstring)."""
    body = problem.body
    springs = body.element_constants.spring
    last = np.inf
    for iteration in range(1, MAX_ITERATIONS + 1):
        internal, turned, R = _internal_force(body, u, springs)
        K = body.matrix(turned_stiffness_data(body, turned, R, springs))
        update = Factorization(K[free][:, free], what).solve((force - internal)[free])
        u[free] += update
        size, scale = np.abs(update).max(initial=0.0), np.abs(u).max(initial=0.0)
        stalled = last <= size <= STALL_RTOL * scale
        last = size
        if size <= UPDATE_RTOL * scale or stalled:
            reactions = (_internal_force(body, u, springs)[0] - force)[active.dofs]
            return StaticSolution(t, u, active.split(reactions), iteration)
    raise SolverError(
        f"{what}: the corotational fixed-point iteration did not settle in {MAX_ITERATIONS} "
        f"iterations (last update {size:.3g} m, |u| {np.abs(u).max():.3g} m): it has no "
        "geometric stiffness, so very large rotations or a load near a limit point (buckling, "
        "a snap) stall it"
    )


def _internal_force(
    body: Body, u: np.ndarray, springs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The springs' corotational force f_int(u) (n_dofs,) [N], the elements' turned strain
    matrices B' = B R^T at u (`softmj.core.integrators.corotational`) and their rotations R
    (an "averaged" body's lambda channel nodally averaged, `outputs.channel_stress`)."""
    R = body.corotation.rotations(u)[0]
    turned = turned_strain_matrices(body, R)
    stress = channel_stress(body, springs, corotated_strain(body, R, u))
    return element_forces(body, turned, stress), turned, R
