"""The default integrator: an implicit theta-method with exact exponential internal variables.

Over a step of length h the displacement moves linearly, u(s) = u_n + s w, so every branch sees
a constant strain rate and its state has a closed form: for a Maxwell mode zeta' = -zeta/tau + v,

    zeta_{n+1} = E zeta_n + tau (1 - E) w,         E = exp(-h / tau),
    zeta_avg   = phi1 zeta_n + tau (1 - phi1) w,   phi1 = (1 - E) / (h / tau)  (mean over step).

This is exact for strain-driven ramp-and-hold histories whose kinks fall on step boundaries
(relaxation tests reproduce closed forms to round-off at any dt), second order for
stress-driven ones, and stays stable for tau far below h (the mode becomes a dashpot) or far
above (a spring). Momentum
and the springs use the theta-rule

    M (v_{n+1} - v_n) = h F_theta,   w = theta v_{n+1} + (1 - theta) v_n,
    F_theta = -K (u_n + theta h w) - C w - sum_m K_m zeta_theta,m + f_theta + A lambda,

with zeta_theta = (2 theta - 1) zeta_{n+1} + (2 - 2 theta) zeta_avg. theta = 1 (default) is
backward Euler: L-stable, first order in inertia, numerically dissipative; theta = 1/2 is the
trapezoidal rule: second order, conserves elastic energy, but only A-stable: a start that is
out of balance (a step load on a quasi-static Maxwell body, a sudden release) rings with a
growth factor near -1 + h/(3 tau) per step instead of decaying, so keep it for smooth loading.
For a fixed dt and constraint set the matrix S = M + h theta (C + h theta K + sum tau_m d_m K_m)
is constant: it is factorized once, and the last few factorizations are kept. A new set that
contains the set of a kept factorization (a grasp, a clamp that starts) is held on that one by
a correction (`softmj.core.integrators.correction`) while that costs less than factoring it,
and a set met again (a grasp released) steps on its kept factorization at once.

A corotational body (`softmj.core.body`) is stepped by the same theta-rule with its elements
turned (`softmj.core.integrators.corotational`): its matrix changes every step, so it has its
own solver and no factorizations kept by constraint set or corrections.

Constrained DOFs are eliminated, not added as multiplier rows: the lecture's Baumgarte law
e'' + 2 alpha e' + alpha^2 e = 0, discretized by backward differences of e = u_p - b, fixes
u_p at the end of the step (exactly b(t_{n+1}) once e = 0), and the multipliers are recovered
from the eliminated rows. Quasi-static bodies (inertia off) drop M and balance forces at the
theta point; the same code serves both.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from softmj.core.constraints import ActiveSet
from softmj.core.energy import StepEnergy, work_terms
from softmj.core.integrators.context import RESPONSE_SERIALS, ContactCallback, StepContext
from softmj.core.integrators.corotational import ROTATIONS, TurningSystem, corotational_step
from softmj.core.integrators.corotational_conserving import ENERGY_MOMENTUM
from softmj.core.integrators.correction import Correction, affordable
from softmj.core.integrators.responses import Responses
from softmj.core.integrators.theta_rule import NO_TARGETS, ModeCoefficients, prescribed_velocities
from softmj.core.linsolve import Factorization
from softmj.core.problem import Problem, State
from softmj.errors import SolverError

#: Factorizations an integrator keeps (by dt and constraint set), with their response rows:
#: a body returning to a constraint set it had (a grasp released) steps on at once.
FACTORIZATIONS_KEPT = 3


@dataclass(frozen=True)
class _Factored:
    """Everything fixed for one (dt, constraint set): the matrix, its partition and factor,
    with the response rows solved on that factor."""

    key: tuple
    S: sp.csr_matrix
    K: sp.csr_matrix | None  # spring stiffness, None when the body has no spring
    M: sp.csr_matrix | None  # mass, None when quasi-static
    K_modes: tuple[sp.csr_matrix, ...]
    free: np.ndarray
    fixed: np.ndarray
    S_free_fixed: sp.csr_matrix
    S_fixed_rows: sp.csr_matrix
    factor: Factorization
    modes: ModeCoefficients
    responses: Responses


_NO_POSITIONS = np.zeros(0, np.int64)


def _positions(active: ActiveSet, keys: set[str]) -> np.ndarray:
    """Positions in active.dofs of the DOFs of the constraints with these keys, in order."""
    blocks = [
        np.arange(s.start, s.stop)
        for k, s in zip(active.key, active.slices, strict=True)
        if k in keys
    ]
    return np.concatenate(blocks) if blocks else _NO_POSITIONS


class _Plan(NamedTuple):
    """How a step solves its constraint set (`key`): on a factorization of the set itself
    (`correction` None), or on one of a subset of it with the rest held by a correction.
    base and held: positions in the active set's DOFs of the DOFs the factorization
    eliminates and of those the correction holds; serial: the plan's number, unique in the
    process (`_new_plan`)."""

    key: tuple
    factored: _Factored
    correction: Correction | None
    base: np.ndarray
    held: np.ndarray
    serial: int


def _new_plan(
    key: tuple,
    factored: _Factored,
    correction: Correction | None,
    base: np.ndarray,
    held: np.ndarray,
) -> _Plan:
    """A plan with the next number."""
    return _Plan(key, factored, correction, base, held, next(RESPONSE_SERIALS))


class Implicit:
    """theta-method with exponential internal variables; see the module docstring.

    Args:
        theta: 1 backward Euler (default), 1/2 the trapezoidal rule.
        corrections: hold a new constraint set on a kept factorization of a subset of it
            (`softmj.core.integrators.correction`) when that is cheaper than factoring it;
            False factors every new set.
        rotations: how a corotational body's step takes its elements' rotations
            (`softmj.core.integrators.corotational`): "lagged" (at the theta point predicted
            from the last step's velocity: one linear solve), "settled" (swept until they
            are those of the step's own theta point), "newton" (Newton iterations with the
            geometric stiffness, for large bending and quasi-static bodies) or
            "energy-momentum" (theta 1/2 only, elastic bodies: Newton iterations on the
            discrete gradient's forces, which keep energy and momenta,
            `softmj.core.integrators.corotational_conserving`).
    """

    def __init__(
        self, theta: float = 1.0, corrections: bool = True, rotations: str = "lagged"
    ) -> None:
        if not 0.5 <= float(theta) <= 1.0:
            raise SolverError(f"theta must be in [0.5, 1], got {theta!r}")
        if rotations not in ROTATIONS:
            raise SolverError(f"rotations must be one of {ROTATIONS}, got {rotations!r}")
        if rotations == ENERGY_MOMENTUM and float(theta) != 0.5:
            raise SolverError(
                f"rotations={rotations!r} is the trapezoid's (theta 0.5), got {theta!r}"
            )
        self.rotations = rotations
        self.theta = float(theta)
        self.corrections = bool(corrections)
        self.name = "implicit" if self.theta == 1.0 else f"implicit(theta={self.theta:g})"
        self._plan: _Plan | None = None  # the last step's
        self._kept: dict[tuple, _Factored] = {}  # the last FACTORIZATIONS_KEPT, oldest first
        self._corrected: dict[tuple, _Plan] = {}  # plans with a correction, by set key
        self._turning: tuple[tuple, TurningSystem] | None = None  # a corotational body's
        self.factorizations = 0

    def _turning_system(self, problem: Problem, dt: float, active: ActiveSet) -> TurningSystem:
        """The corotational step's solver for this dt and constraint set (kept while they
        stay; its factorizations count in `factorizations`)."""
        key = (dt, active.key, problem.inertia, problem.serial)
        if self._turning is None or self._turning[0] != key:
            body = problem.body
            free = np.setdiff1d(np.arange(body.n_dofs), active.dofs)
            what = f"body {body.name!r} (dt={dt}, constraints {list(active.names)})"
            system = TurningSystem(free, body.n_dofs, dt * self.theta, what, body.mass_matrix())
            self._turning = (key, system)
        return self._turning[1]

    def kept_solver(self) -> tuple | None:
        """A copy of what a corotational body's steps carry from one step to the next (its
        `TurningSystem`: the kept preconditioning factor, the rotation it was made at, its
        solved response rows), for a snapshot: `restore_kept_solver` puts it back so that the
        steps after it take the same path bit for bit. Factors are never changed once made,
        so the copy shares them (`Factorization.__deepcopy__`). None for a linear body, whose
        factors are kept by constraint set and so come back with the constraints."""
        if self._turning is None:
            return None
        key, system = self._turning
        return key, copy.deepcopy(system)

    def restore_kept_solver(self, kept: tuple | None) -> None:
        """Put back a `kept_solver` copy (it stays usable for another restore)."""
        self._turning = None if kept is None else (kept[0], copy.deepcopy(kept[1]))

    def _prepare(self, problem: Problem, dt: float, active: ActiveSet) -> _Plan:
        key = (dt, active.key, problem.inertia, problem.serial)
        if self._plan is not None and self._plan.key == key:
            return self._plan
        kept = self._kept.get(key)  # e.g. the set before a grasp, after its release
        if kept is not None:
            plan = _new_plan(key, kept, None, np.arange(active.dofs.size), _NO_POSITIONS)
        else:
            plan = self._corrected.get(key)
            if plan is None and self.corrections:
                plan = self._correction(problem, dt, active, key)
            if plan is None:
                kept = self._factorize(problem, dt, active, key)
                plan = _new_plan(key, kept, None, np.arange(active.dofs.size), _NO_POSITIONS)
        used = plan.factored
        self._kept.pop(used.key, None)
        self._kept[used.key] = used  # the most recently used last
        while len(self._kept) > FACTORIZATIONS_KEPT:
            del self._kept[next(iter(self._kept))]
        self._corrected = {k: p for k, p in self._corrected.items() if p.factored.key in self._kept}
        self._plan = plan
        return plan

    def _correction(
        self, problem: Problem, dt: float, active: ActiveSet, key: tuple
    ) -> _Plan | None:
        """The set held on a kept factorization of a subset of it, by a correction, if one
        is affordable (the fewest held DOFs first); else None."""
        names = set(active.key)
        best: tuple[int, _Factored, np.ndarray] | None = None
        for factored in self._kept.values():
            base_names = set(factored.key[1])
            if factored.key[0] != dt or factored.key[2:] != key[2:] or not base_names <= names:
                continue
            held = _positions(active, names - base_names)
            n_missing = factored.responses.missing(active.dofs[held])
            fits = affordable(held.size, n_missing, factored.free.size, problem.body.dim)
            if fits and (best is None or held.size < best[0]):
                best = (held.size, factored, held)
        if best is None:
            return None
        _, factored, held = best
        correction = Correction.make(active.dofs[held], factored.responses.rows)
        base = _positions(active, set(factored.key[1]))
        plan = _new_plan(key, factored, correction, base, held)
        self._corrected[key] = plan
        return plan

    def _factorize(self, problem: Problem, dt: float, active: ActiveSet, key: tuple) -> _Factored:
        """S for this dt and constraint set, partitioned and factored (with no response
        row solved yet)."""
        body, theta = problem.body, self.theta
        modes = ModeCoefficients.of(body.mode_taus, dt, theta)
        data = body.dashpot_data + dt * theta * body.spring_data
        if body.n_modes:
            data = data + modes.theta_w @ body.mode_data
        data = dt * theta * data
        if problem.inertia:
            data = data + body.mass_data
        S = body.matrix(data)
        K = body.matrix(body.spring_data) if np.any(body.spring_data) else None
        M = body.matrix(body.mass_data) if problem.inertia else None
        K_modes = tuple(body.matrix(d) for d in body.mode_data)
        fixed = np.asarray(active.dofs, dtype=np.int64)
        free = np.setdiff1d(np.arange(body.n_dofs), fixed)
        S_free = S[free]
        factor = Factorization(
            S_free[:, free], f"body {body.name!r} (dt={dt}, constraints {list(active.names)})"
        )
        self.factorizations += 1
        return _Factored(
            key,
            S,
            K,
            M,
            K_modes,
            free,
            fixed,
            S_free[:, fixed].tocsr(),
            S[fixed].tocsr(),
            factor,
            modes,
            Responses(factor, free, body.n_dofs, dt * theta),
        )

    def step(
        self,
        problem: Problem,
        state: State,
        dt: float,
        with_energy: bool = False,
        contact: ContactCallback | None = None,
    ) -> tuple[State, StepEnergy]:
        """Advance `state` by dt [s]; returns the new state and its energy terms: always the
        work of each source (`softmj.core.energy.work_terms`), the dissipated and numerical
        terms only if asked (`with_energy`).

        `contact`, if given, is called once the free velocity is known and returns contact
        forces on the body (see `StepContext`); they enter the step implicitly.
        """
        body, theta = problem.body, self.theta
        t0, t1 = state.t, state.t + dt
        active = problem.constraints.active(t0, tol=1e-9 * dt)
        if body.kinematics == "corotational":
            system = self._turning_system(problem, dt, active)
            made = system.factorizations
            stepped = corotational_step(
                theta, system, problem, state, dt, active, with_energy, contact, self.rotations
            )
            self.factorizations += system.factorizations - made
            return stepped
        plan = self._prepare(problem, dt, active)
        fac, correction = plan.factored, plan.correction
        hth = dt * theta
        f0, f1 = problem.applied_force(t0), problem.applied_force(t1)
        applied = theta * f1 + (1 - theta) * f0
        f_theta = applied + problem.gravity_force()
        held = 0.0  # kinetic + stored at t0, from the products the step makes [J]
        if fac.K is not None:
            spring = fac.K @ state.u
            force = f_theta - spring
            held += 0.5 * float(state.u @ spring)
        else:
            force = f_theta.copy()
        mode_forces = [K_m @ z for K_m, z in zip(fac.K_modes, state.zeta, strict=True)]
        for coefficient, g, z in zip(fac.modes.theta_zeta, mode_forces, state.zeta, strict=True):
            force -= coefficient * g
            held += 0.5 * float(z @ g)
        rhs = hth * force
        if fac.M is not None:
            momentum = fac.M @ state.v
            rhs += momentum
            held += 0.5 * float(state.v @ momentum)

        # Prescribed DOFs: the discrete Baumgarte law fixes u_p at t1.
        w = np.empty(body.n_dofs)
        target, errors = prescribed_velocities(problem, state, active, dt)
        if fac.fixed.size:
            w_fixed = target[plan.base]
            w[fac.fixed] = w_fixed
            w[fac.free] = fac.factor.solve(rhs[fac.free] - fac.S_free_fixed @ w_fixed)
        else:
            w[:] = fac.factor.solve(rhs)
        held_force = NO_TARGETS
        if correction is not None:
            held_force = correction.holding_forces(w, target[plan.held])
            correction.add_held(w, held_force)
        contact_force = None
        if contact is not None:
            context = self._context(state, dt, w.copy(), plan)
            contact_force = np.ascontiguousarray(contact(context), dtype=float)
            if contact_force.shape != w.shape:
                raise SolverError(
                    f"the contact callback returned forces of shape {contact_force.shape}, "
                    f"body {body.name!r} needs {w.shape}"
                )
            fac.responses.add_to(w, contact_force)
            if correction is not None:
                change = correction.released_forces(contact_force)
                held_force = held_force + change
                correction.add_held(w, change)
        reactions = np.empty(active.dofs.size)
        if fac.fixed.size:
            eliminated = (fac.S_fixed_rows @ w - rhs[fac.fixed]) / hth
            if contact_force is not None:
                eliminated -= contact_force[fac.fixed]
            reactions[plan.base] = eliminated
        reactions[plan.held] = held_force

        u1 = state.u + dt * w
        v1 = (w - (1 - theta) * state.v) / theta if problem.inertia else w
        zeta1 = fac.modes.decay[:, None] * state.zeta + fac.modes.gain[:, None] * w[None, :]
        new = State(t1, state.step + 1, u1, v1, w, zeta1, active.split(reactions), errors)
        work = work_terms(problem, u1 - state.u, applied, active.dofs, reactions, contact_force)
        energy = StepEnergy(work, held_start=held)
        if with_energy:
            self._energy(problem, fac, state, new, energy)
        return new, energy

    def _context(self, state: State, dt: float, w_free: np.ndarray, plan: _Plan) -> StepContext:
        """The contact solver's view of this step: the response of the plan's factorization,
        corrected for the DOFs its correction holds."""
        responses, correction = plan.factored.responses, plan.correction
        if correction is None:
            response, delassus = responses.columns, responses.delassus
        else:

            def response(dofs: np.ndarray) -> np.ndarray:
                return correction.response(responses.columns(dofs), dofs)

            def delassus(dofs: np.ndarray) -> np.ndarray:
                return correction.delassus(responses.delassus(dofs), dofs)

        return StepContext(state.t, dt, self.theta, state, w_free, response, delassus, plan.serial)

    def _energy(
        self,
        problem: Problem,
        fac: _Factored,
        old: State,
        new: State,
        energy: StepEnergy,
    ) -> None:
        """The exact dissipated and numerical terms of this step, into `energy` (which has
        its work): each computed on its own so that their sum can be checked."""
        body, theta, dt = problem.body, self.theta, new.t - old.t
        du, w = new.u - old.u, new.w
        if fac.M is not None:
            dv = new.v - old.v
            energy.numerical["inertia"] = float((theta - 0.5) * dv @ (fac.M @ dv))
        for index, (term, K) in enumerate(zip(body.terms, body.term_matrices, strict=True)):
            key = f"{index}:{term.label}"
            if term.source == "u":
                energy.numerical[key] = float((theta - 0.5) * du @ (K @ du))
            elif term.source == "w":
                energy.dissipated[key] = float(dt * w @ (K @ w))
            else:
                m = int(term.source)
                tau = body.mode_taus[m]
                a = tau * w
                b = old.zeta[m] - a
                Ka, Kb = K @ a, K @ b
                energy.dissipated[key] = float(
                    (
                        dt * a @ Ka
                        + 2 * fac.modes.gain[m] * a @ Kb
                        + 0.5 * tau * -np.expm1(-2 * dt / tau) * b @ Kb
                    )
                    / tau
                )
                zeta_mean = fac.modes.mean_zeta[m] * old.zeta[m] + fac.modes.mean_w[m] * w
                energy.numerical[key] = float(
                    (2 * theta - 1) * dt * w @ (K @ (new.zeta[m] - zeta_mean))
                )
