"""The energy-momentum step of an elastic corotational body (`Implicit(theta=0.5,
rotations="energy-momentum")`, scene key solver.rotations): the trapezoid with each element's
force the discrete gradient of its energy (`softmj.core.discrete_gradient`) in place of the
force at the midpoint, so that kinetic + stored energy is kept to the solve's tolerance and
linear and angular momentum to round-off.

The step's unknown is its mean velocity w (`softmj.core.integrators.corotational`), u_1 =
u_0 + dt w, and its rows are M (w - v_0) = dt/2 (f_ext + f_contact - f_alg(u_0, u_1)), i.e.
M (v_1 - v_0) = dt (...): the kinetic energy changes by w . M (v_1 - v_0) = du . (f_ext +
f_contact - f_alg), and du . f_alg is exactly the change of stored energy. The midpoint rule
("newton") keeps angular momentum alike but its energy only to second order (corotational
energy is not quadratic in u).

It is solved by the Newton iterations of `corotational_newton.newton_settle` (their
convergence test, to CONSERVING_RTOL or the residual's rounding floor) with this residual and
its exact tangent M + (dt/2) dt df_alg/du_1 (`discrete_gradient.step_matrices`, the gap term's
derivative included), which is unsymmetric: each correction is solved by GMRES preconditioned
with the step's kept factor (`TurningSystem`, turned to the body's mean rotation). The
midpoint rule's symmetric tangent would miss the tangent's antisymmetric part, of the order of
the step's turn, and converge only linearly (measured: by 1e-3 an iteration at 0.02 rad a
step, 0.1 at 0.2 rad, not within 30 iterations at 0.4 rad); the exact one converges
quadratically, in 4-6 element passes a step at 0.5 rad, where the midpoint rule itself is
unstable. Each iteration costs the midpoint rule's element pass (its rotations and strains
serve the step's outputs) plus the discrete gradient and its tangent in one compiled pass
(`softmj.core.discrete_gradient_compiled`, twin of `softmj.core.discrete_gradient`).

Refused (SolverError naming the body): dashpots and Maxwell modes (this step conserves, it has
no dissipative rule for them; use "newton"), volumetric = "averaged" (its lambda channel is
not a sum of element energies of C), a body without inertia (no energy to keep), and
elements inverted or flat at a step's start (psi(C) does not see the inversion the rotations
push back, `softmj.core.corotation`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from softmj.core import discrete_gradient_compiled
from softmj.core.body import Body
from softmj.core.discrete_gradient import right_cauchy_green, stretch_energy
from softmj.core.energy import StepEnergy, stored_energies
from softmj.core.problem import Problem, State
from softmj.errors import SolverError

if TYPE_CHECKING:
    from softmj.core.integrators.corotational import _Sweeps

#: The name of the option (`Implicit(rotations=...)`).
ENERGY_MOMENTUM = "energy-momentum"
#: Newton's tolerance (`corotational_newton.NEWTON_RTOL`, 1e-11, for the other steps): the
#: step's momenta are kept to its residual, and at 1e-11 a strained spinning cube's angular
#: momentum drifts by 4e-11 in 300 steps, at 1e-13 by 5e-16, for 25 % more iterations (4.0
#: against 3.2 a step). In small bodies the residual's rounding floor (`roundoff_size`) is
#: the larger: Newton then stops there.
CONSERVING_RTOL = 1e-13
#: GMRES stops at this residual relative to its right-hand side: an inexact Newton step, which
#: cuts the residual by about this factor where Newton's own would do better (at 1e-10, the
#: conjugate gradients' RTOL, GMRES stagnates in rounding on large turns: 1.7e-10 measured).
GMRES_RTOL = 1e-8
#: A GMRES solution is used when its true residual is below this fraction of the right-hand
#: side, though its own (preconditioned) test did not pass: an inexact Newton step still.
GMRES_ACCEPT = 1e-6
#: GMRES iterations between restarts (each restart cycle allocates that many vectors).
GMRES_RESTART = 30


@dataclass(frozen=True)
class DiscreteGradientStep:
    """What a step's discrete gradient keeps from its start u0 (n_dofs,) [m]: each element's
    F0, C0 (n_cells, d, d) and the springs' energy density there psi0 (n_cells,) [Pa]."""

    body: Body
    u0: np.ndarray
    dt: float
    F0: np.ndarray
    C0: np.ndarray
    psi0: np.ndarray
    rtol: ClassVar[float] = CONSERVING_RTOL

    @classmethod
    def start(cls, problem: Problem, state: State, dt: float) -> DiscreteGradientStep:
        """The step from `state` by dt [s]; SolverError for what it does not support (module
        docstring)."""
        body = problem.body
        what = f"rotations={ENERGY_MOMENTUM!r} (body {body.name!r})"
        constants = body.element_constants
        if body.n_modes or np.any(constants.dashpot):
            kinds = sorted({t.label for t in body.terms if t.source != "u"})
            raise SolverError(
                f"{what} keeps the energy of elastic bodies; this one has dashpots or Maxwell "
                f"modes ({', '.join(kinds)}), which it has no rule for: use rotations='newton'"
            )
        if body.volumetric != "standard":
            raise SolverError(
                f"{what}: its energy is per element, and volumetric = {body.volumetric!r} "
                "couples the elements' lambda channel: use rotations='lagged' or 'settled'"
            )
        if not problem.inertia:
            raise SolverError(f"{what} needs inertia (a quasi-static body has no energy to keep)")
        F0 = body.corotation.deformation_gradients(state.u)
        inverted = int(np.count_nonzero(np.linalg.det(F0) <= 0.0))
        if inverted:
            raise SolverError(
                f"{what}: {inverted} elements are inverted or flat (det F <= 0) at t = "
                f"{state.t:g} s, where its energy of C = F^T F does not push them back: use "
                "rotations='newton'"
            )
        C0 = right_cauchy_green(F0)
        psi0, _ = stretch_energy(constants.spring, C0)
        return cls(body, state.u, dt, F0, C0, psi0)

    def forces(self, w: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
        """f_alg (n_dofs,) [N] of the springs (or of the Lamé pairs `pairs`, n_cells x 2) over
        the step to u1 = u0 + dt w (`discrete_gradient_compiled.step_system`)."""
        psi0 = self.psi0 if pairs is None else stretch_energy(pairs, self.C0)[0]
        return self._system(w, pairs, psi0, 0.0)[0]

    def tangent(self, sweeps: _Sweeps, w: np.ndarray) -> sp.csr_matrix:
        """-dG/dw = M + (dt/2) dt df_alg/du1 at w (n_dofs square, unsymmetric): the exact
        derivative of `residual` (`discrete_gradient.step_matrices`, compiled)."""
        data = self._system(w, None, self.psi0, sweeps.hth * self.dt)[1]
        return self.body.matrix(data + self.body.mass_data)

    def _system(
        self, w: np.ndarray, pairs: np.ndarray | None, psi0: np.ndarray, scale: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """The compiled forces and (scale != 0) scale times the tangent's CSR data."""
        body, corotation = self.body, self.body.corotation
        return discrete_gradient_compiled.step_system(
            corotation.rest,
            corotation.dofs,
            corotation.gradients,
            body.volumes,
            body.element_constants.spring if pairs is None else pairs,
            self.F0,
            self.C0,
            psi0,
            self.u0 + self.dt * w,
            scale != 0.0,
            scale,
            body.pattern.entry_slot,
            body.pattern.nnz,
        )

    def correction(self, sweeps: _Sweeps, w: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """The Newton correction of w on the free DOFs, tangent(w)_ff^{-1} rhs, by GMRES
        preconditioned with the step's kept factor turned to the body (`TurningSystem`; made
        of sym(tangent) when there is none, or again when GMRES falls behind)."""
        from softmj.core.integrators import corotational  # here: it imports this module

        system, n = sweeps.system, self.body.n_dofs
        free = system.free
        T = self.tangent(sweeps, w)
        T_free = T if free.size == n else T[free][:, free]
        if system.factor is None:  # the solve of nothing makes the kept factor
            system.solve((0.5 * (T + T.T)).tocsr(), np.zeros(free.size), rhs * 0.0, sweeps.turn)
        size = float(np.linalg.norm(rhs))
        for attempt in range(2):
            steps = [0]
            precondition = system._preconditioner(sweeps.turn)  # same package's class
            solution, _ = spla.gmres(
                T_free,
                rhs,
                rtol=GMRES_RTOL,
                atol=0.0,
                restart=GMRES_RESTART,  # it keeps restart + 1 vectors of the DOFs' size
                maxiter=-(-corotational.MAX_ITERATIONS // GMRES_RESTART),
                M=spla.LinearOperator(T_free.shape, matvec=precondition),
                callback=lambda _, steps=steps: steps.__setitem__(0, steps[0] + 1),
                callback_type="pr_norm",
            )
            system.iterations = steps[0]
            left = float(np.linalg.norm(T_free @ solution - rhs))
            if left <= GMRES_ACCEPT * size:
                if steps[0] > corotational.REFACTOR_ITERATIONS:
                    system.factor = None  # the next correction makes one of its own tangent
                return solution
            if attempt == 0:  # the kept factor is too far off: one of this tangent's
                system.factor = None
                system.solve((0.5 * (T + T.T)).tocsr(), np.zeros(free.size), rhs * 0.0, sweeps.turn)
        raise SolverError(
            f"{system.what}: GMRES on the energy-momentum tangent of the step to t = "
            f"{sweeps.t1:g} s left {left / size:.3g} of its right-hand side (at most "
            f"{GMRES_ACCEPT:g} is used)"
        )

    def residual(
        self, sweeps: _Sweeps, w: np.ndarray, contact_force: np.ndarray | None
    ) -> np.ndarray:
        """The step's residual M v_0 + dt/2 (f_ext + f_contact - f_alg) - M w of every row
        [N s] (`corotational_newton.newton_settle`)."""
        residual = sweeps.rhs - sweeps.hth * self.forces(w) - sweeps.M @ w
        if contact_force is not None:
            residual += sweeps.hth * contact_force
        return residual

    def spring_energies(self, old: State, new: State, energy: StepEnergy) -> None:
        """Each spring term's numerical energy [J]: the work of its f_alg on the step's
        motion less its stored energy's change (`stored_energies`): zero to round-off."""
        body = self.body
        before, after = stored_energies(body, old), stored_energies(body, new)
        for index, term in enumerate(body.terms):
            key = f"{index}:{term.label}"
            inside = body.mesh.regions == term.region
            pairs = np.where(inside[:, None], [[term.lam, term.mu]], 0.0)
            work = float((new.u - old.u) @ self.forces(new.w, pairs))
            energy.numerical[key] = work - (after[key] - before[key])
