"""The implicit step of a corotational body: `implicit`'s theta-method with every element
turned by its own rotation (`softmj.core.corotation`).

Within a step each element keeps one rotation R, the polar factor of its deformation at the
theta point, so its forces are linear in the step's mean velocity w and the step has the
linear one's form with the element operators turned: with B' = B R^T (the strain of corner
motion seen in the element's frame),

    S = M + h theta (C_R + h theta K_R + sum_m tau_m d_m K_m,R),   K_R = sum_e V B'^T D B',

and the element forces V B'^T sigma with sigma the stress of the co-rotated strain
eps~ = B (R^T x - X) (springs) and of its mean rate over the step (dashpots; the modes'
memory q, a strain per element in its own frame, follows q' = -q / tau + that rate, exactly
over the step). The rate is the co-rotated strain at the end less that at the start, each in
its own rotation, over dt: rigid spin of a strained element is no rate, so a turned body keeps
its memory and no dashpot brakes a spinning one.

How R is found (`Implicit(rotations=...)`, scene key solver.rotations):

* "lagged": at the theta point predicted from the last step's w, then one linear solve of
  the step with that R (one element pass per step).
* "settled": sweeps of Newton-like corrections, each solving S dw = G(w) for the residual
  G of the step's equations with R at w's own theta point (S from the first sweep), until a
  sweep changes w by less than SWEEP_RTOL of |w| (or SETTLED_SIZES body sizes over the
  step). Angular momentum is then kept to round-off under the trapezoid. The sweeps' S has
  no geometric stiffness, so they converge slowly or not at all in large bending of slender
  bodies (a named SolverError after MAX_SWEEPS).
* "newton": Newton iterations on the same residual with its consistent tangent, geometric
  stiffness included (`softmj.core.integrators.corotational_newton`), to a residual
  tolerance: converges in large bending and for quasi-static bodies, where the sweeps do not.
* "energy-momentum" (theta 1/2, elastic bodies): Newton iterations on the step with each
  element's force the discrete gradient of its energy in place of the midpoint's
  (`softmj.core.integrators.corotational_conserving`): energy and momenta kept.

S changes every step, so it is never assembled for the step (`TurnedMatrix`: its products
element by element, M x + sum_e K_e x_e) and is solved by conjugate gradients preconditioned
with a kept Cholesky factor of an earlier step's S turned by the body's mean rotation since
(`TurningSystem`; a carried body keeps one factor): a new factor is made when there is none
for this dt and constraint set, or when the last solve needed more than REFACTOR_ITERATIONS
iterations, and each solve stops at a residual below RTOL of its right-hand side or of the
step's own, M v_n + h theta f (the loads, gravity and contact forces on the free rows), if
that is larger: a solve of the correction from a good start is held to the accuracy the
step's equations are solved to, not to a fraction of the start's small residual (a step's
first starts from the last step's first correction, `TurningSystem.last_correction`). Contact
forces see the kept factor's responses turned alike (`TurnedResponses`) and are solved again
with their free velocity shifted until the velocities they predict are the step's own
(`_match_contacts`, to MATCH_RTOL); a step not matched after REFACTOR_MATCHES solves makes the
kept factor of its own matrix, whose responses are the step's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from softmj.core import corotation_compiled, outputs
from softmj.core.body import Body, Term
from softmj.core.constraints import ActiveSet
from softmj.core.corotation import polar_rotations
from softmj.core.corotation_volumetric import (
    MU_ONLY,
    LambdaProduct,
    lambda_force,
    lambda_matrix_data,
)
from softmj.core.energy import StepEnergy, work_terms
from softmj.core.fem import lame_operators
from softmj.core.integrators.context import RESPONSE_SERIALS, ContactCallback, StepContext
from softmj.core.integrators.corotational_conserving import ENERGY_MOMENTUM, DiscreteGradientStep
from softmj.core.integrators.corotational_newton import newton_settle, step_tangent, theta_stress
from softmj.core.integrators.responses import Responses
from softmj.core.integrators.theta_rule import ModeCoefficients, prescribed_velocities
from softmj.core.linsolve import Factorization
from softmj.core.outputs import channel_stress, corotated_strain, lame_products, stress_form
from softmj.core.problem import Problem, State
from softmj.errors import SolverError

#: How a step takes the rotations (`Implicit(rotations=...)`, module docstring).
ROTATIONS = ("lagged", "settled", "newton", ENERGY_MOMENTUM)
#: Relative residual |S w - b| / max(|b|, the step's |M v_n + h theta f|) at which a
#: conjugate-gradient solve stops.
RTOL = 1e-10
#: A solve that needs more iterations than this makes a new preconditioning factor.
REFACTOR_ITERATIONS = 12
#: Iterations after which a solve gives up (then the factor of its own matrix solves it).
MAX_ITERATIONS = 200
#: A step's sweeps stop when one changes no entry of w by more than this fraction of |w|max,
#: or moves no node by more than SETTLED_SIZES body sizes over the step (a body at rest).
SWEEP_RTOL = 1e-10
SETTLED_SIZES = 1e-10
#: Sweeps (rotations from the last solve, solve again) after which a step fails.
MAX_SWEEPS = 50
#: Contact forces match the step's response when the velocities the contact solve predicted
#: are those the sweeps settle on at every DOF (an unloaded candidate contact too: one the
#: settled step pushes into its obstacle without a force), to this fraction of the largest
#: (or to the sweeps' floor of SETTLED_SIZES body sizes over the step, for a body at rest).
MATCH_RTOL = 1e-8
#: Contact solves per step after which the match fails.
MAX_MATCHES = 30
#: Contact solves after which a step that has not matched makes its kept factor of its own
#: matrix (whose responses are then the step's, so the next solve matches).
REFACTOR_MATCHES = 6


def turned_strain_matrices(body: Body, R: np.ndarray) -> np.ndarray:
    """B' = B R^T of each element (n_cells, n_strain, nd): the co-rotated strain of corner
    motion given in the world frame."""
    n_cells, n_strain, nd = body.B.shape
    d = body.dim
    B = body.B.reshape(n_cells, n_strain, nd // d, d)
    return np.einsum("ekai,eji->ekaj", B, R).reshape(n_cells, n_strain, nd)


def element_operator(body: Body, turned_B: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """V B'^T (lam I_lam + mu I_mu) B' of each element (n_cells, nd, nd), pairs (n_cells, 2)."""
    I_lam, I_mu = lame_operators(body.dim)
    trace = turned_B[:, : body.dim].sum(axis=1)  # I_lam = t t^T with t the normal rows' sum
    weights = np.diagonal(I_mu)
    lam, mu = body.volumes * pairs[:, 0], body.volumes * pairs[:, 1]
    volumetric = np.einsum("e,ei,ej->eij", lam, trace, trace)
    deviatoric = np.einsum("e,k,eki,ekj->eij", mu, weights, turned_B, turned_B, optimize=True)
    return volumetric + deviatoric


def element_forces(body: Body, turned_B: np.ndarray, stress: np.ndarray) -> np.ndarray:
    """The nodal forces (n_dofs,) of element stresses (n_cells, n_strain): sum_e V B'^T sigma."""
    per_element = np.einsum("e,eki,ek->ei", body.volumes, turned_B, stress)
    return body.corotation.scatter(per_element)


class TurnedMatrix:
    """A step's S = M + sum_e K_e (the element matrices of the Lamé pairs `pairs` (n_cells, 2)
    turned by the rotations R (n_cells, d, d), `element_operator`) applied element by element
    (`corotation_compiled.turned_product`) rather than assembled: the conjugate gradients
    need only its products. `tocsr` assembles it (in numpy) for a new kept factor.
    mass: the mass matrix (None: quasi-static). An "averaged" body's lambda channel is
    applied from its nodal averages instead (`corotation_volumetric.LambdaProduct`)."""

    def __init__(
        self, body: Body, R: np.ndarray, pairs: np.ndarray, mass: sp.csr_matrix | None
    ) -> None:
        self.body, self.R, self.pairs, self.mass = body, R, pairs, mass
        self.shape = (body.n_dofs, body.n_dofs)
        self._turned_gradients = corotation_compiled.turned_gradients(R, body.corotation.gradients)
        averaged = body.volumetric == "averaged"
        self._lam_mu = body.volumes[:, None] * (pairs * MU_ONLY if averaged else pairs)
        self._lambda = LambdaProduct(body, R, pairs[:, 0]) if averaged else None

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        y = corotation_compiled.turned_product(
            self._turned_gradients, self.body.corotation.dofs, self._lam_mu, x
        )
        if self._lambda is not None:
            y += self._lambda @ x
        if self.mass is not None:
            y += self.mass @ x
        return y

    dot = __matmul__

    def tocsr(self) -> sp.csr_matrix:
        """S as a CSR matrix on the body's pattern."""
        body = self.body
        turned = turned_strain_matrices(body, self.R)
        data = turned_stiffness_data(body, turned, self.R, self.pairs)
        return body.matrix(data if self.mass is None else data + body.mass_data)


def turned_stiffness_data(
    body: Body, turned_B: np.ndarray, R: np.ndarray, pairs: np.ndarray
) -> np.ndarray:
    """The CSR data (nnz,) of sum_e K_e, the element operators of the Lamé pairs (n_cells, 2)
    on B' = B R^T (`turned_strain_matrices`); an "averaged" body's lambda channel from its
    nodal averages (`corotation_volumetric.lambda_matrix_data`) instead."""
    if body.volumetric != "averaged":
        return body.pattern.assemble(element_operator(body, turned_B, pairs))
    data = body.pattern.assemble(element_operator(body, turned_B, pairs * MU_ONLY))
    return data + lambda_matrix_data(body, R, pairs[:, 0])


@dataclass
class TurningSystem:
    """The free-DOF block of each step's S solved by preconditioned conjugate gradients on a
    kept factor (module docstring); made for one dt and one set of free DOFs.

    Attributes:
        free: the free DOFs, shape (n_free,); n_dofs: the body's; hth: h theta [s].
        mass: the body's mass matrix (made once, not every step).
        what: names the body and the constraint set in messages.
        factor: the kept preconditioning factor (of an earlier step's S_ff), None at first.
        turned_from: the body's mean rotation when the factor was made (None: not turned).
        rotations: the elements' rotations at the end of the last element pass (n_cells, d,
            d), where the next pass starts looking (`element_pass`); None at first.
        last_correction: the last step's first correction of w on the free DOFs, the
            conjugate gradients' start for the next step's (a body in steady motion changes
            w alike from step to step); None at first.
        factorizations: how many factors were made; iterations: of the last solve;
            sweeps: of the last step.
    """

    free: np.ndarray
    n_dofs: int
    hth: float
    what: str
    mass: sp.csr_matrix
    factor: Factorization | None = None
    turned_from: np.ndarray | None = None
    rotations: np.ndarray | None = None
    last_correction: np.ndarray | None = None
    _responses: Responses | None = field(default=None, repr=False)
    factorizations: int = 0
    iterations: int = 0
    sweeps: int = 0

    def __post_init__(self) -> None:
        # the mass matrix's zero entries (the pattern's off-diagonal components of each 3 x 3
        # block) dropped: a third of the products' work, the same sums
        self.mass = self.mass.copy()
        self.mass.eliminate_zeros()

    def solve(
        self,
        S: sp.csr_matrix | TurnedMatrix,
        rhs: np.ndarray,
        guess: np.ndarray,
        turn: np.ndarray | None,
        scale: float = 0.0,
    ) -> np.ndarray:
        """S_ff^{-1} rhs on the free DOFs of S (n_dofs square), from the guess (the last
        sweep's w on the free DOFs), to a residual of RTOL max(|rhs|, scale). `turn` is the
        body's mean rotation now (d, d) when the free DOFs are whole nodes (else None): the
        kept factor is turned from the mean rotation it was made at to it, so a carried
        body's factor stays a good one."""
        free, n = self.free, S.shape[0]
        if free.size == n:
            matvec = S.dot
        else:
            whole = np.zeros(n)

            def matvec(x: np.ndarray) -> np.ndarray:
                whole[free] = x
                return (S @ whole)[free]

        if self.factor is None:
            self._refactor(S, turn)
        precondition = self._preconditioner(turn)
        solution, iterations = conjugate_gradients(matvec, rhs, guess, precondition, scale)
        self.iterations = iterations
        if solution is None:  # the kept factor is too far off: the step's own factor solves it
            self._refactor(S, turn)
            solution, self.iterations = conjugate_gradients(
                matvec, rhs, guess, self._preconditioner(turn), scale
            )
            if solution is None:
                raise SolverError(f"{self.what}: conjugate gradients did not converge")
        elif iterations > REFACTOR_ITERATIONS:
            self.factor = None  # the next solve factors its own matrix
        return solution

    def turn_since(self, turn: np.ndarray | None) -> np.ndarray | None:
        """The rotation (d, d) from the mean rotation the kept factor was made at to `turn`,
        the body's now (None: not turned): what the factor and its responses are turned by."""
        if turn is None or self.turned_from is None:
            return None
        return turn @ self.turned_from.T

    def _preconditioner(self, turn: np.ndarray | None) -> Callable[[np.ndarray], np.ndarray]:
        factor, Q = self.factor, self.turn_since(turn)
        if Q is None:
            return factor.solve
        d = Q.shape[0]

        def turned_solve(r: np.ndarray) -> np.ndarray:
            return (factor.solve((r.reshape(-1, d) @ Q).ravel()).reshape(-1, d) @ Q.T).ravel()

        return turned_solve

    def responses(self) -> Responses:
        """The response rows of the kept factor (made with it, `_refactor`)."""
        return self._responses

    def _refactor(self, S: sp.csr_matrix | TurnedMatrix, turn: np.ndarray | None) -> None:
        free, S = self.free, S.tocsr()
        S_free = S if free.size == S.shape[0] else S[free][:, free]
        self.factor = Factorization(S_free, self.what)
        self._responses = Responses(self.factor, free, self.n_dofs, self.hth)
        self.turned_from = turn
        self.factorizations += 1


def mean_rotation(body: Body, u: np.ndarray) -> np.ndarray:
    """The body's mean rotation at displacement u (d, d): the polar rotation of
    sum_a m_a (x_a - x_c)(X_a - X_c)^T, the mass-weighted fit of the nodes' motion."""
    rest = body.mesh.points
    current = rest + u.reshape(rest.shape)
    m = body.node_masses[:, None]
    A = ((current - (m * current).sum(0) / m.sum()) * m).T @ (rest - (m * rest).sum(0) / m.sum())
    return polar_rotations(A)


def conjugate_gradients(
    matvec: Callable[[np.ndarray], np.ndarray],
    b: np.ndarray,
    x: np.ndarray,
    precondition: Callable[[np.ndarray], np.ndarray],
    scale: float = 0.0,
) -> tuple[np.ndarray | None, int]:
    """x with |A x - b| <= RTOL max(|b|, scale) by preconditioned conjugate gradients from x
    (A SPD, given by its product), and the iterations taken; None if MAX_ITERATIONS did not
    reach it."""
    x = np.array(x, dtype=float)
    r = b - matvec(x) if x.any() else b.copy()  # a zero start needs no product
    limit = RTOL * max(float(np.linalg.norm(b)), scale)
    if np.linalg.norm(r) <= limit:
        return x, 0
    z = precondition(r)
    p = z.copy()
    rz = r @ z
    for iteration in range(1, MAX_ITERATIONS + 1):
        Ap = matvec(p)
        step = rz / (p @ Ap)
        x += step * p
        r -= step * Ap
        if np.linalg.norm(r) <= limit:
            return x, iteration
        z = precondition(r)
        rz, rz_old = r @ z, rz
        p = z + (rz / rz_old) * p
    return None, MAX_ITERATIONS


def element_pass(
    body: Body,
    u_start: np.ndarray,
    u_theta: np.ndarray,
    u_end: np.ndarray | None,
    h: float,
    rate_pairs: np.ndarray,
    mode_stress: np.ndarray,
    guess: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """One sweep's work on the elements (`softmj.core.corotation_compiled.turned_system`):
    the rotations at u_theta; the forces sum_e V B'^T sigma of the stress there: springs on
    the co-rotated strain, the Lamé pairs rate_pairs (n_cells, 2) on its mean rate over the
    step (the strains at u_end, None for u_theta, less those at u_start, over h [s], each in
    its own frame: rigid spin is no rate), plus mode_stress (n_cells, n_strain). `guess`
    (n_cells, d, d), rotations near those at u_start (the last pass's end rotations), lets
    each be found in a few cheap steps (None: from scratch); the results are the same to
    round-off. An "averaged" body's lambda channel is left out of the compiled pass and
    added from its nodal averages (`corotation_volumetric.lambda_force`). Returns the
    rotations at the theta point and the end, the forces and the
    co-rotated strains at the theta point, the end and the start (n_cells, n_strain)."""
    corotation = body.corotation
    if guess is None:
        guess = np.empty((0, body.dim, body.dim))
    spring = body.element_constants.spring
    averaged = body.volumetric == "averaged"  # its lambda channel from nodally averaged traces
    R, R_end, force, strain, end, start = corotation_compiled.turned_system(
        corotation.rest,
        corotation.dofs,
        corotation.gradients,
        body.volumes,
        u_start,
        u_theta,
        u_theta if u_end is None else u_end,
        u_end is None,
        h,
        spring * MU_ONLY if averaged else spring,
        rate_pairs * MU_ONLY if averaged else rate_pairs,
        mode_stress,
        guess,
    )
    if averaged:
        force = force + lambda_force(body, R, (strain, end, start), h, spring, rate_pairs)
    return R, R_end, force, strain, end, start


def element_pass_numpy(
    body: Body,
    u_start: np.ndarray,
    u_theta: np.ndarray,
    u_end: np.ndarray | None,
    h: float,
    rate_pairs: np.ndarray,
    mode_stress: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """`element_pass` in numpy (its twin; the rotations from the SVD, no guess), for a
    "standard" body (an "averaged" one adds `corotation_volumetric.lambda_force` to the
    compiled pass's mu channel)."""
    R, _ = body.corotation.rotations(u_theta)
    R_end = R if u_end is None else body.corotation.rotations(u_end)[0]
    turned_B = turned_strain_matrices(body, R)
    strain = corotated_strain(body, R, u_theta)
    end = strain if u_end is None else corotated_strain(body, R_end, u_end)
    start = outputs.element_strain(body, u_start)
    stress = lame_products(body.element_constants.spring, strain, body.dim)
    stress += lame_products(rate_pairs, (end - start) / h, body.dim) + mode_stress
    force = element_forces(body, turned_B, stress)
    return R, R_end, force, strain, end, start


def corotated_rate(body: Body, R: np.ndarray, w: np.ndarray) -> np.ndarray:
    """B' w = B R^T w of each element (n_cells, n_strain): the strain rate of w in frames
    turned by R, held fixed (the Jacobian's; it includes rigid spin). Compiled
    (`corotation_compiled.corotated_rates`; numpy twin `corotated_rate_numpy`)."""
    corotation = body.corotation
    return corotation_compiled.corotated_rates(R, corotation.gradients, corotation.dofs, w)


def corotated_rate_numpy(body: Body, R: np.ndarray, w: np.ndarray) -> np.ndarray:
    """`corotated_rate` in numpy."""
    turned = body.corotation.to_frames(R, body.corotation.gather(w))
    return np.matmul(body.B, turned[:, :, None])[:, :, 0]


class _Sweeps:
    """What one step's sweeps share: the step's fixed terms, its matrix (made by the first
    sweep) and the body's mean rotation then."""

    def __init__(
        self,
        theta: float,
        system: TurningSystem,
        problem: Problem,
        state: State,
        dt: float,
        modes: ModeCoefficients,
        rotations: str,
    ) -> None:
        body, dim = problem.body, problem.body.dim
        self.lagged, self.newton = rotations == "lagged", rotations in ("newton", ENERGY_MOMENTUM)
        self.gradient = (  # the energy-momentum step's forces (`corotational_conserving`)
            DiscreteGradientStep.start(problem, state, dt) if rotations == ENERGY_MOMENTUM else None
        )
        constants = body.element_constants
        self.body, self.system, self.state, self.inertia = body, system, state, problem.inertia
        self.hth = hth = dt * theta
        self.theta, self.dt = theta, dt
        self.t1 = state.t + dt
        f0, f1 = problem.applied_force(state.t), problem.applied_force(self.t1)
        self.applied = theta * f1 + (1 - theta) * f0  # the loads at the theta point [N]
        self.rhs = hth * (self.applied + problem.gravity_force())
        self.M = system.mass if problem.inertia else None
        self.held_before = 0.0  # kinetic and mode energy at t0 [J] (`held_start`)
        if self.M is not None:
            momentum = self.M @ state.v
            self.rhs += momentum
            self.held_before += 0.5 * float(state.v @ momentum)
        self.mode_stress = np.zeros((body.mesh.n_cells, body.n_strain))
        self.rate_pairs = constants.dashpot.copy()
        for m in range(body.n_modes):
            memory = channel_stress(body, constants.modes[m], state.zeta[m])
            self.held_before += 0.5 * stress_form(body, state.zeta[m], memory)
            self.mode_stress += modes.theta_zeta[m] * memory
            self.rate_pairs += modes.theta_w[m] * constants.modes[m]
        self.matrix_pairs = hth * (self.rate_pairs + hth * constants.spring)
        free = system.free
        self.whole_nodes = free.size % dim == 0 and bool(
            np.all(free.reshape(-1, dim) % dim == np.arange(dim))
        )
        self.S: TurnedMatrix | None = None
        self.turn: np.ndarray | None = None
        extent = float(np.ptp(body.mesh.points, axis=0).max())
        self.velocity_floor = SETTLED_SIZES * extent / dt  # [m/s], module constants

    def evaluate(
        self, w: np.ndarray, contact_force: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One element pass at w (`element_pass`): the rotations at its theta point and the
        residual G(w) = rhs - M w - h theta (f(w) - f_contact) of every row [N s]. Keeps the
        pass's strains (`strains`) and, on the step's first pass, the body's mean rotation
        (`turn`)."""
        body, hth = self.body, self.hth
        u_theta = self.state.u + hth * w
        u_end = None if self.theta == 1.0 else self.state.u + self.dt * w
        R, self.R_end, force, self.strain, self.strain_end, self.strain_start = element_pass(
            body,
            self.state.u,
            u_theta,
            u_end,
            self.dt,
            self.rate_pairs,
            self.mode_stress,
            self.system.rotations,
        )
        self.system.rotations = self.R_end
        self.passed = w.copy()  # where the strains were taken
        residual = self.rhs - hth * force
        if contact_force is not None:
            residual += hth * contact_force
        if self.M is not None:
            residual -= self.M @ w
        if self.turn is None and self.whole_nodes:
            self.turn = mean_rotation(body, u_theta)
        return R, residual

    def settle(
        self, w: np.ndarray, contact_force: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sweep w (the fixed DOFs at their targets) until the step's equations hold with
        this contact force [N] (n_dofs,) at the theta point (lagged: one sweep, its rotations
        kept for the step's later solves, which are then linear); returns the rotations w
        was solved with and the residual of the fixed rows there [N s] (the reactions')."""
        if self.newton:
            return newton_settle(self, w, contact_force, self.gradient)
        body, system, hth, free = self.body, self.system, self.hth, self.system.free
        loads = self.rhs if contact_force is None else self.rhs + hth * contact_force
        scale = float(np.linalg.norm(loads[free]))  # the step's right-hand side, for RTOL
        if self.lagged and self.S is not None:  # the step is linear in w: no element pass
            residual = self.start_residual - self.S @ (w - self.start)
            if contact_force is not None:
                residual += hth * contact_force
            correction = system.solve(self.S, residual[free], np.zeros(free.size), self.turn, scale)
            w[free] += correction
            return self.R, residual - self.S @ _on(free, correction, body.n_dofs)
        for sweep in range(1, MAX_SWEEPS + 1):  # noqa: B007 (kept as the step's count)
            R, residual = self.evaluate(w, contact_force)
            if self.S is None:  # the first sweep's matrix serves all the step's sweeps
                self.S = TurnedMatrix(body, R, self.matrix_pairs, self.M)
                self.R, self.start, self.start_residual = R, w.copy(), residual.copy()
                if contact_force is not None:
                    self.start_residual -= hth * contact_force
            first = sweep == 1 and system.last_correction is not None
            guess = system.last_correction if first else np.zeros(free.size)
            correction = system.solve(self.S, residual[free], guess, self.turn, scale)
            if sweep == 1:
                system.last_correction = correction
            w[free] += correction
            change = float(np.abs(correction).max(initial=0.0))
            scale = float(np.abs(w[free]).max(initial=0.0))
            if self.lagged or change <= SWEEP_RTOL * scale + self.velocity_floor:
                system.sweeps = sweep
                # the rows' residual after the last correction (S holds to the tolerance)
                return R, residual - self.S @ _on(free, correction, body.n_dofs)
        raise SolverError(
            f"{system.what}: the step to t = {self.t1:g} s did not settle in {MAX_SWEEPS} "
            f"sweeps (last change of w {change:.3g} m/s)"
        )

    def factor_matrix(self, w: np.ndarray, R: np.ndarray) -> sp.csr_matrix | TurnedMatrix:
        """The step's own matrix at w (the last pass's, rotations R) for a new kept factor:
        the first sweep's S, or, for Newton iterations (which make no S), the symmetric part
        of their tangent there."""
        if self.S is not None:
            return self.S
        if self.gradient is not None:
            T = self.gradient.tangent(self, w)
        else:
            T = step_tangent(self, w, R, theta_stress(self))
        return (0.5 * (T + T.T)).tocsr()

    def held_start(self) -> float:
        """Kinetic + stored energy [J] at t0: the springs' on the start's co-rotated strains
        (taken by the first sweep's element pass) and the memory's and momentum's products."""
        start = self.strain_start
        springs = channel_stress(self.body, self.body.element_constants.spring, start)
        return self.held_before + 0.5 * stress_form(self.body, start, springs)

    def strains(self, R: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The co-rotated strain at w's theta point and its mean rate over the step
        (n_cells, n_strain) each: the last pass's, moved on linearly (in its frames) by w's
        change since, exact for the lagged step."""
        change = w - self.passed
        strain = self.strain + self.hth * corotated_rate(self.body, R, change)
        end = (
            strain
            if self.theta == 1.0
            else self.strain_end + self.dt * corotated_rate(self.body, self.R_end, change)
        )
        return strain, (end - self.strain_start) / self.dt


def corotational_step(
    theta: float,
    system: TurningSystem,
    problem: Problem,
    state: State,
    dt: float,
    active: ActiveSet,
    with_energy: bool,
    contact: ContactCallback | None = None,
    rotations: str = "lagged",
) -> tuple[State, StepEnergy]:
    """One theta-step of a corotational body (module docstring); as `Implicit.step`.

    With `contact`, the contact solve sees the responses of the kept factor turned to the
    body's mean rotation (`TurnedResponses`), an approximation of the step's own: after the
    sweeps settle w under its forces, the velocities it predicted are compared with the
    settled ones at every DOF (the callback's contacts are not known here, and a contact
    that carries no force must not penetrate either), and the solve is repeated with its
    free velocity shifted by the difference until they agree to MATCH_RTOL (a fixed point:
    the forces are then those of the step's own response)."""
    body = problem.body
    modes = ModeCoefficients.of(body.mode_taus, dt, theta)
    sweeps = _Sweeps(theta, system, problem, state, dt, modes, rotations)
    target, errors = prescribed_velocities(problem, state, active, dt)
    w = state.w.copy()  # the guess: the last step's mean velocity
    w[active.dofs] = target
    R, residual = sweeps.settle(w, None)
    contact_force = None
    if contact is not None:
        contact_force, R, residual = _match_contacts(
            contact, sweeps, theta, state, dt, w, R, residual
        )
    reactions = -residual[active.dofs] / sweeps.hth
    u1 = state.u + dt * w
    v1 = (w - (1 - theta) * state.v) / theta if problem.inertia else w
    strain, rate = sweeps.strains(R, w)
    zeta1 = modes.decay[:, None, None] * state.zeta + modes.gain[:, None, None] * rate[None]
    new = State(sweeps.t1, state.step + 1, u1, v1, w, zeta1, active.split(reactions), errors)
    du = u1 - state.u
    work = work_terms(problem, du, sweeps.applied, active.dofs, reactions, contact_force)
    energy = StepEnergy(work, held_start=sweeps.held_start())
    if not with_energy:
        return new, energy
    if problem.inertia:
        dv = v1 - state.v
        energy.numerical["inertia"] = float((theta - 0.5) * dv @ (sweeps.M @ dv))
    turned_rate = corotated_rate(body, R, w)
    _element_energies(body, dt, modes, state, new, strain, rate, turned_rate, energy)
    if sweeps.gradient is not None:  # the springs' work is that of the discrete gradient
        sweeps.gradient.spring_energies(state, new, energy)
    return new, energy


def _match_contacts(
    contact: ContactCallback,
    sweeps: _Sweeps,
    theta: float,
    state: State,
    dt: float,
    w: np.ndarray,
    R: np.ndarray,
    residual: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The contact forces of the step (`corotational_step`), with w settled under them in
    place, the rotations and the fixed rows' residual; SolverError if the velocities do not
    match in MAX_MATCHES solves (the kept factor is made again of the step's matrix after
    REFACTOR_MATCHES)."""
    system, d = sweeps.system, sweeps.body.dim
    responses = TurnedResponses(system.responses(), system.turn_since(sweeps.turn), d)
    serial = next(RESPONSE_SERIALS)  # the turned block is this step's only
    w_free = w.copy()
    shift = np.zeros_like(w)
    for solves in range(1, MAX_MATCHES + 1):
        seen = w_free + shift
        context = StepContext(
            state.t, dt, theta, state, seen, responses.columns, responses.delassus, serial
        )
        force = np.ascontiguousarray(contact(context), dtype=float)
        if force.shape != w.shape:
            raise SolverError(
                f"the contact callback returned forces of shape {force.shape}, "
                f"{system.what} needs {w.shape}"
            )
        predicted = seen + responses.apply(force)
        w[:] = predicted
        R, residual = sweeps.settle(w, force)
        mismatch = w - predicted
        scale = float(np.abs(w).max(initial=0.0))
        if np.abs(mismatch).max(initial=0.0) <= MATCH_RTOL * scale + sweeps.velocity_floor:
            return force, R, residual
        shift += mismatch
        if solves == REFACTOR_MATCHES:  # the kept responses are too far off: the step's own
            system._refactor(sweeps.factor_matrix(w, R), sweeps.turn)  # this module's class
            responses = TurnedResponses(system.responses(), system.turn_since(sweeps.turn), d)
            serial = next(RESPONSE_SERIALS)
            shift[:] = 0.0
    raise SolverError(
        f"{system.what}: the contact forces at t = {state.t + dt:g} s did not match the "
        f"step's response in {MAX_MATCHES} solves (velocity mismatch "
        f"{float(np.abs(mismatch).max()):.3g} m/s)"
    )


@dataclass(frozen=True)
class TurnedResponses:
    """The response rows of a kept factor (`softmj.core.integrators.responses.Responses`)
    turned by Q (d, d; None: not turned) on every node: R' = Q R Q^T blockwise, what the
    kept factor's responses are for the body turned by Q since it was made. DOFs asked for
    come as whole nodes (`node_dofs`)."""

    responses: Responses
    Q: np.ndarray | None
    dim: int

    def node_dofs(self, dofs: np.ndarray) -> np.ndarray:
        """Every DOF of the nodes of these DOFs, sorted."""
        nodes = np.unique(np.asarray(dofs, np.int64) // self.dim)
        return (nodes[:, None] * self.dim + np.arange(self.dim)).ravel()

    def columns(self, dofs: np.ndarray) -> np.ndarray:
        """R'[:, dofs], (n, k)."""
        return self._turned(self.responses.columns(dofs))

    def delassus(self, dofs: np.ndarray) -> np.ndarray:
        """R'[dofs, dofs], (k, k)."""
        return self._turned(self.responses.delassus(dofs))

    def apply(self, force: np.ndarray) -> np.ndarray:
        """R' force (n,) for a nodal force (n,) [N]: the force turned back by Q^T, its
        response from the kept rows, turned by Q."""
        dofs = self.node_dofs(np.flatnonzero(force))
        if not dofs.size:
            return np.zeros(force.size)
        if self.Q is None:
            return force[dofs] @ self.responses.rows(dofs)
        d = self.dim
        unturned = (force[dofs].reshape(-1, d) @ self.Q).ravel()
        return ((unturned @ self.responses.rows(dofs)).reshape(-1, d) @ self.Q.T).ravel()

    def _turned(self, block: np.ndarray) -> np.ndarray:
        if self.Q is None:
            return block
        rows, columns, d = block.shape[0], block.shape[1], self.dim
        blocks = block.reshape(rows // d, d, columns // d, d)
        turned = np.einsum("ip,apbq,jq->aibj", self.Q, blocks, self.Q, optimize=True)
        return turned.reshape(rows, columns)


def _on(dofs: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """A vector of n zeros with `values` on `dofs`."""
    out = np.zeros(n)
    out[dofs] = values
    return out


def _element_energies(
    body: Body,
    dt: float,
    modes: ModeCoefficients,
    old: State,
    new: State,
    theta_strain: np.ndarray,
    rate: np.ndarray,
    turned_rate: np.ndarray,
    energy: StepEnergy,
) -> None:
    """Each stress term's dissipation and numerical energy over the step [J].

    A term's stress does work on the step through B' du = dt B' w (turned_rate B' w, in the
    step's frames); its strain, theta_strain at the theta point, moves by the co-rotated rate
    (`_Sweeps.strains`), which leaves out rigid spin. Dashpots dissipate the work of their
    stress. Modes dissipate the closed form of `Implicit._energy` on their memory's law, and
    springs and modes keep as numerical energy what their stress's work leaves after the
    change of their stored energy (each
    state in its own frames) and that dissipation: for linear kinematics the closed forms
    (theta - 1/2) du^T K du and (2 theta - 1) dt w^T K_m (zeta_1 - zeta_mean).
    """
    strain_before = outputs.element_strain(body, old.u)
    strain_after = outputs.element_strain(body, new.u)
    for index, term in enumerate(body.terms):
        key = f"{index}:{term.label}"

        def form(a: np.ndarray, b: np.ndarray, term: Term = term) -> float:
            return outputs.term_form(body, term, a, b)

        if term.source == "u":
            stored_change = 0.5 * (
                form(strain_after, strain_after) - form(strain_before, strain_before)
            )
            energy.numerical[key] = dt * form(turned_rate, theta_strain) - stored_change
        elif term.source == "w":
            energy.dissipated[key] = dt * form(turned_rate, rate)
        else:
            m = int(term.source)
            tau = body.mode_taus[m]
            a = tau * rate
            b = old.zeta[m] - a
            dissipated = (
                dt * form(a, a)
                + 2 * modes.gain[m] * form(a, b)
                + 0.5 * tau * -np.expm1(-2 * dt / tau) * form(b, b)
            ) / tau
            memory = modes.theta_zeta[m] * old.zeta[m] + modes.theta_w[m] * rate
            stored_change = 0.5 * (form(new.zeta[m], new.zeta[m]) - form(old.zeta[m], old.zeta[m]))
            energy.dissipated[key] = dissipated
            energy.numerical[key] = dt * form(turned_rate, memory) - stored_change - dissipated
