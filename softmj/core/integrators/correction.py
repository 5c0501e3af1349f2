"""Constraints added to a kept factorization as a correction, instead of a new factorization.

The implicit step solves S w = r with the constrained DOFs eliminated, and factors S once per
(dt, constraint set). A grasp, a release or a clamp that starts changes the set; factoring
again costs about n^2 flops in 3D (seconds for a 20 x 20 x 20-node body). When the new set A
contains the set B of a kept factorization, the DOFs D = A \\ B are instead held by forces
on the kept one (a Schur complement, or capacitance, correction). With the response
R = h theta S_B^{-1} (the change of w per unit force [N]; the contact solve uses its rows
too),

    w = w_B + R[:, D] f_D,     G f_D = t_D - w_B[D],     G = R[D, D]  (SPD),

where t_D is the DOFs' target velocity (the discrete Baumgarte law) and f_D their multipliers.
Contacts solved on top see the corrected response R' = R - R[:, D] G^{-1} R[D, :], in which
the held DOFs have zero compliance, as when they are eliminated. The answer is the same as
eliminating D, to round-off; it costs |D| response rows (one back-substitution each, shared
with the contacts: a grasp of nodes already in contact costs none), a dense factor of G, and
per step one combination of |D| rows. `affordable` says when that beats a new factorization.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

#: A correction may solve at most ROW_BUDGET_SCALE n^p new response rows for n free DOFs,
#: p = 2/3 in 3D and 1/2 in 2D: about what a sparse factorization costs in back-substitutions
#: (its flops over a solve's grow as n^(2/3) for nested-dissection orderings in 3D, and as
#: n^(1/2) in 2D).
ROW_BUDGET_SCALE = 0.5
#: Largest |D| corrected: G is dense, factored in |D|^3 / 3 flops.
MAX_CORRECTED_DOFS = 3000


def row_budget(n_free: int, dim: int) -> int:
    """New response rows a correction may solve instead of factoring n_free DOFs anew."""
    exponent = 2.0 / 3.0 if dim == 3 else 0.5
    return int(ROW_BUDGET_SCALE * n_free**exponent)


def affordable(n_held: int, n_missing: int, n_free: int, dim: int) -> bool:
    """True if holding n_held more DOFs, n_missing of them without response rows yet, by a
    correction costs less than a new factorization of n_free DOFs."""
    return n_held <= MAX_CORRECTED_DOFS and n_missing <= row_budget(n_free, dim)


@dataclass
class Correction:
    """DOFs held on a kept factorization through its response rows (module docstring).

    Attributes:
        dofs: the held DOFs D, free in the factorization, shape (m,).
        gram: Cholesky factor of G = R[D, D] (scipy.linalg.cho_factor's pair).
        held_rows: R[D, :], the response rows of D, shape (m, n_dofs) (read-only).
    """

    dofs: np.ndarray
    gram: tuple[np.ndarray, bool]
    held_rows: np.ndarray
    _block_dofs: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    _block: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @classmethod
    def make(cls, dofs: np.ndarray, rows: Callable[[np.ndarray], np.ndarray]) -> Correction:
        """The correction holding `dofs`, with `rows(dofs)` -> R[dofs, :] (m, n_dofs)."""
        held_rows = np.ascontiguousarray(rows(dofs))
        held_rows.setflags(write=False)
        gram = scipy.linalg.cho_factor(held_rows[:, dofs], lower=True, check_finite=False)
        return cls(np.asarray(dofs, np.int64), gram, held_rows)

    def solve(self, values: np.ndarray) -> np.ndarray:
        """G^{-1} values, for values of shape (m,) or (m, k)."""
        return scipy.linalg.cho_solve(self.gram, values, check_finite=False)

    def add_held(self, w: np.ndarray, held_force: np.ndarray) -> None:
        """w += R[:, D] held_force [N] (m,), in place: one product with the kept rows (R is
        symmetric), cheaper than the back-substitution it replaces."""
        w += held_force @ self.held_rows

    def holding_forces(self, w: np.ndarray, target: np.ndarray) -> np.ndarray:
        """f_D [N], shape (m,), that bring w[D] to `target` [m/s] (m,)."""
        return self.solve(target - w[self.dofs])

    def released_forces(self, force: np.ndarray) -> np.ndarray:
        """The change of f_D [N] (m,) that keeps w[D] unchanged under a nodal force (n_dofs,):
        -G^{-1} R[D, :] force."""
        loaded = np.flatnonzero(force)
        return -self.solve(self.held_rows[:, loaded] @ force[loaded])

    def response(self, base: np.ndarray, dofs: np.ndarray) -> np.ndarray:
        """R'[:, dofs] (n_dofs, k) from the base response R[:, dofs] (`base`). Its rows and
        columns of held DOFs are exactly zero, as they are when the DOFs are eliminated
        (computed, they would be round-off, which a contact solver cannot tell from a
        compliance when every contact is on held DOFs)."""
        response = base - self.held_rows.T @ self.solve(self.held_rows[:, dofs])
        response[self.dofs] = 0.0
        response[:, np.isin(dofs, self.dofs)] = 0.0
        return response

    def delassus(self, base: np.ndarray, dofs: np.ndarray) -> np.ndarray:
        """R'[dofs, dofs] (k, k) from the base block R[dofs, dofs] (`base`), read-only, with
        the rows and columns of held DOFs exactly zero (see `response`); kept for the next
        call with the same DOFs (a persistent contact set)."""
        dofs = np.asarray(dofs, np.int64)
        if np.array_equal(self._block_dofs, dofs):
            return self._block
        coupling = self.held_rows[:, dofs]
        block = base - coupling.T @ self.solve(coupling)
        held = np.isin(dofs, self.dofs)
        block[held] = 0.0
        block[:, held] = 0.0
        block.setflags(write=False)
        self._block_dofs, self._block = dofs.copy(), block
        return block
