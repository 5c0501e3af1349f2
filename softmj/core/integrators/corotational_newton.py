"""Newton iterations on a corotational step's nonlinear residual with its consistent tangent
(`Implicit(rotations="newton")`, scene key solver.rotations).

The step's unknown is its mean velocity w (`softmj.core.integrators.corotational`), and its
free rows' residual is

    G(w) = M v_n + h theta (f_ext + f_contact - f(w)) - M w,

f(w) the element forces at the theta point u_n + h theta w (rotations, springs, the modes'
memory) with the dashpots and modes on the co-rotated strain's mean rate from the start to the
end u_n + h w. Its Jacobian is -T,

    T = M + h theta (h theta [K_geo(sigma) + K_mat(springs)]_theta + K_mat(rates)),

K_geo the geometric term of the theta point's whole stress sigma, K_mat(springs) the springs'
material tangent there, and K_mat(rates) the rate pairs' B'_theta^T D d(eps_end)/dx, the
strain derivative at the end (`softmj.core.corotation_tangent`). Each iteration solves
sym(T) dw = G(w) on the free DOFs by the step's conjugate gradients (`TurningSystem`: a kept
factor as preconditioner, refactored when it falls behind) and the step ends once
|G|_inf <= NEWTON_RTOL times the largest term it balances (M v_n, M w, h theta f_ext and the
largest element force times h theta; at least the residual's rounding floor, `roundoff_size`,
over NEWTON_RTOL): the residual is then that of the step's own equations, not of a solve.
For an elastic body T is symmetric (the springs' tangent is the Hessian of their energy)
and the iterations converge quadratically; a stress fixed in the elements'
frames (Maxwell memory) or a trapezoid dashpot (its rate taken at the end, its force at the
theta point) makes T unsymmetric, and sym(T) then converges linearly, fast while that part
is small. sym(T) must be positive definite (it is near a stable equilibrium); a step that
does not converge in MAX_ITERATIONS is a SolverError naming the body, the step and the
residual.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from softmj.core import corotation_tangent_compiled
from softmj.core.corotation_tangent import ElementTangent, tensor
from softmj.core.outputs import lame_products
from softmj.errors import SolverError

if TYPE_CHECKING:
    from softmj.core.integrators.corotational import _Sweeps
    from softmj.core.integrators.corotational_conserving import DiscreteGradientStep

#: A step has converged when no free row's residual exceeds this fraction of the largest
#: term it balances (module docstring).
NEWTON_RTOL = 1e-11
#: The residual is not known better than the forces of this many roundings of each element's
#: deformation gradient (`roundoff_size`).
ROUNDOFF_ULPS = 100.0
#: Newton iterations (element passes) after which a step fails.
MAX_ITERATIONS = 30


def theta_stress(sweeps: _Sweeps) -> np.ndarray:
    """The elements' stress at the theta point of the last pass (n_cells, n_strain) [Pa]:
    springs on the co-rotated strain, rate pairs on its mean rate, the modes' memory."""
    body = sweeps.body
    rate = (sweeps.strain_end - sweeps.strain_start) / sweeps.dt
    stress = lame_products(body.element_constants.spring, sweeps.strain, body.dim)
    return stress + lame_products(sweeps.rate_pairs, rate, body.dim) + sweeps.mode_stress


def step_tangent(
    sweeps: _Sweeps, w: np.ndarray, R: np.ndarray, stress: np.ndarray
) -> sp.csr_matrix:
    """T (module docstring) at w, whose last pass gave the theta point's rotations R
    (n_cells, d, d) and stress (n_cells, n_strain): (n_dofs, n_dofs), unsymmetric; its
    element part from the compiled kernel (`step_tangent_data`)."""
    body, corotation = sweeps.body, sweeps.body.corotation
    u_theta = sweeps.state.u + sweeps.hth * w
    end_is_theta = sweeps.theta == 1.0
    data = corotation_tangent_compiled.step_tangent_data(
        corotation.rest,
        corotation.dofs,
        corotation.gradients,
        body.volumes,
        u_theta,
        u_theta if end_is_theta else sweeps.state.u + sweeps.dt * w,
        end_is_theta,
        R,
        sweeps.R_end,
        stress,
        body.element_constants.spring,
        sweeps.rate_pairs,
        sweeps.hth,
        body.pattern.entry_slot,
        body.pattern.nnz,
    )
    if sweeps.M is not None:
        data += body.mass_data
    return body.matrix(data)


def step_tangent_data_numpy(
    sweeps: _Sweeps, w: np.ndarray, R: np.ndarray, stress: np.ndarray
) -> np.ndarray:
    """The element part of `step_tangent`, T - M, as CSR data (nnz,) in numpy
    (`ElementTangent`): the compiled kernel's twin."""
    body, hth = sweeps.body, sweeps.hth
    corotation, volumes = body.corotation, body.volumes
    u_theta = sweeps.state.u + hth * w
    at_theta = ElementTangent(R, corotation.deformation_gradients(u_theta), corotation.gradients)
    springs = body.element_constants.spring
    matrices = hth * (at_theta.geometric(volumes, stress) + at_theta.material(volumes, springs))
    if sweeps.theta == 1.0:
        end_rates = at_theta.strain_rates
    else:
        F_end = corotation.deformation_gradients(sweeps.state.u + sweeps.dt * w)
        end_rates = ElementTangent(sweeps.R_end, F_end, corotation.gradients).strain_rates
    matrices += at_theta.material(volumes, sweeps.rate_pairs, end_rates)
    return hth * body.pattern.assemble(matrices)


def balanced_size(
    sweeps: _Sweeps, w: np.ndarray, stress: np.ndarray, floor: float, rtol: float = NEWTON_RTOL
) -> float:
    """The largest term the free rows of G balance [N s]: of M v_n + h theta f_ext, M w, and
    h theta times the largest corner force of any element, V |sigma g_a|; at least `floor`
    (`roundoff_size`) over the tolerance rtol."""
    body, free = sweeps.body, sweeps.system.free
    corner_forces = np.einsum(
        "eij,eaj->eai", tensor(stress, body.dim), body.corotation.gradients, optimize=True
    )
    element = float((body.volumes[:, None, None] * np.abs(corner_forces)).max(initial=0.0))
    size = max(float(np.abs(sweeps.rhs[free]).max(initial=0.0)), sweeps.hth * element)
    if sweeps.M is not None:
        size = max(size, float(np.abs((sweeps.M @ w)[free]).max(initial=0.0)))
    return max(size, floor / rtol)


def roundoff_size(sweeps: _Sweeps, w: np.ndarray) -> float:
    """h theta times the largest corner force [N s] of a strain error of ROUNDOFF_ULPS
    roundings of F = sum_a x_a g_a^T (each up to eps sum_a |x_a| |g_a|, absolute positions):
    the floor below which the residual is not known. The strain-to-stress modulus is
    lam + 2 mu of the springs plus that of the rate pairs over dt."""
    body, corotation = sweeps.body, sweeps.body.corotation
    x = corotation.rest + corotation.gather(sweeps.state.u + sweeps.hth * w)
    g = np.linalg.norm(corotation.gradients, axis=2)  # (n_cells, d + 1)
    reach = np.einsum("ea,ea->e", np.linalg.norm(x.reshape(g.shape + (-1,)), axis=2), g)
    pairs = body.element_constants.spring + sweeps.rate_pairs / sweeps.dt
    modulus = np.abs(pairs[:, 0] + 2.0 * pairs[:, 1])
    floor = body.volumes * modulus * g.max(axis=1) * ROUNDOFF_ULPS * np.finfo(float).eps * reach
    return sweeps.hth * float(floor.max(initial=0.0))


def newton_settle(
    sweeps: _Sweeps,
    w: np.ndarray,
    contact_force: np.ndarray | None,
    gradient: DiscreteGradientStep | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Newton iterations on w in place (fixed DOFs at their targets) until the step's
    equations hold with this contact force [N] (n_dofs,) to NEWTON_RTOL; returns the theta
    point's rotations and the residual of every row at the converged w [N s] (the fixed
    rows': the reactions'). With `gradient` the equations are the energy-momentum step's
    (`corotational_conserving`: its residual, tangent, solve and tolerance)."""
    system = sweeps.system
    free = system.free
    floor = roundoff_size(sweeps, w)  # its change over the iterations is of no account
    rtol = NEWTON_RTOL if gradient is None else gradient.rtol
    for iteration in range(1, MAX_ITERATIONS + 1):
        R, residual = sweeps.evaluate(w, contact_force)
        if gradient is not None:
            residual = gradient.residual(sweeps, w, contact_force)
        stress = theta_stress(sweeps)
        size = float(np.abs(residual[free]).max(initial=0.0))
        limit = rtol * balanced_size(sweeps, w, stress, floor, rtol)
        converged = size <= limit
        if converged and system.factor is not None:
            system.sweeps = iteration
            return R, residual
        # converged with no factor yet (a first step at rest): the solve of a zero residual
        # makes the one the contact responses come from
        rhs = np.zeros(free.size) if converged else residual[free]
        if gradient is not None:
            correction = gradient.correction(sweeps, w, rhs)
        else:
            T = step_tangent(sweeps, w, R, stress)
            symmetric = (0.5 * (T + T.T)).tocsr()
            correction = system.solve(symmetric, rhs, np.zeros(free.size), sweeps.turn)
        if converged:
            system.sweeps = iteration
            return R, residual
        w[free] += correction
    raise SolverError(
        f"{system.what}: Newton iterations of step {sweeps.state.step + 1} (to t = "
        f"{sweeps.t1:g} s) did not converge in {MAX_ITERATIONS} iterations (residual "
        f"{size:.3g} N s before the last, tolerance {limit:.3g} N s)"
    )
