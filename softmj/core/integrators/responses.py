"""Response rows of one factorization of the implicit step: what a contact force does to w.

The implicit step solves S w = r on the free DOFs (the constrained ones eliminated), so a
nodal force f [N] acting at the theta point changes the step's mean velocity by

    dw = R f,   R = h theta S_ff^{-1} on the free DOFs, zero rows and columns on the fixed,

R symmetric. A contact solve needs the rows of R at its contact DOFs (and their Delassus block
R[dofs, dofs]); a correction holding more DOFs needs theirs. `Responses` solves a row once per
DOF (one back-substitution each, several at once) and keeps it, with the last Delassus block
and its DOFs, which a persistent contact set asks for again every step.

The cache is valid for the one factorization (matrix, free DOFs, h theta) it was made with and
for nothing else: a new dt or constraint set is a new factorization and a new `Responses`.
"""

from __future__ import annotations

import numpy as np

from softmj.core.linsolve import Factorization

#: Largest k n (contact DOFs times body DOFs: 1 MB of rows) for which a force's response is
#: combined from the cached rows; above it one back-substitution reads less memory.
ROWS_COMBINED_UP_TO = 2**17


class Responses:
    """The rows of R (module docstring) of one factorization, solved when first asked for
    and kept with the last Delassus block; valid for that factorization only.

    Args:
        factor: the factorization of S_ff.
        free: the free DOFs (those `factor` solves for), shape (n_free,).
        n_dofs: the body's DOF count n.
        hth: h theta [s], the scale of R.
    """

    def __init__(self, factor: Factorization, free: np.ndarray, n_dofs: int, hth: float) -> None:
        self.factor, self.free, self.n_dofs, self.hth = factor, free, n_dofs, hth
        self._rows = np.zeros((0, n_dofs))  # solved rows, one after the other, then spare
        self._used = 0
        self._slot = np.full(n_dofs, -1, np.int64)  # DOF -> its row in _rows, -1 if unsolved
        self._free_position = np.full(n_dofs, -1, np.int64)  # DOF -> its position in free
        self._free_position[free] = np.arange(free.size)
        self._block_dofs = np.zeros(0, np.int64)
        self._block = np.zeros((0, 0))

    def missing(self, dofs: np.ndarray) -> int:
        """How many of these DOFs have no row solved yet."""
        return int(np.count_nonzero(self._slot[dofs] < 0))

    def rows(self, dofs: np.ndarray) -> np.ndarray:
        """R[dofs, :], shape (len(dofs), n): the change of w per unit force on each DOF."""
        slots = self._slots(dofs)  # first: it may grow the rows
        return self._rows[slots]

    def columns(self, dofs: np.ndarray) -> np.ndarray:
        """R[:, dofs], shape (n, len(dofs)) (`rows` transposed: R is symmetric)."""
        return self.rows(dofs).T

    def delassus(self, dofs: np.ndarray) -> np.ndarray:
        """R[dofs, dofs], shape (k, k), read-only: kept for the next call, which a persistent
        contact set makes with the same DOFs."""
        dofs = np.asarray(dofs, np.int64)
        if np.array_equal(self._block_dofs, dofs):
            return self._block
        slots = self._slots(dofs)  # first: it may grow the rows
        # the rows' entries at the DOFs, gathered row by row, then transposed: W[a, b] is
        # the response of DOF a to a force on DOF b
        block = np.ascontiguousarray(self._rows.take(slots[:, None] * self.n_dofs + dofs).T)
        block.setflags(write=False)
        self._block_dofs, self._block = dofs.copy(), block
        return block

    def add_to(self, w: np.ndarray, force: np.ndarray) -> None:
        """w += R force [m/s] for a nodal force (n,) [N], in place.

        From the rows of the k DOFs that carry a force while k n <= ROWS_COMBINED_UP_TO
        (solving those not cached yet); otherwise by one back-substitution, which then reads
        less memory than the rows.
        """
        loaded = np.flatnonzero(force)
        if loaded.size * w.size > ROWS_COMBINED_UP_TO:
            if self.free.size:
                w[self.free] += self.factor.solve(self.hth * force[self.free])
            return
        w += force[loaded] @ self.rows(loaded)

    def _slots(self, dofs: np.ndarray) -> np.ndarray:
        """Where the rows of these DOFs are in _rows, solving the ones not cached yet."""
        slots = self._slot[dofs]
        if slots.size and slots.min() < 0:
            self._solve(np.unique(np.asarray(dofs)[slots < 0]))
            slots = self._slot[dofs]
        return slots

    def _solve(self, dofs: np.ndarray) -> None:
        """Solve and keep the rows of these DOFs (none cached yet, no repeats)."""
        position = self._free_position[dofs]
        on_free = position >= 0
        rhs = np.zeros((self.free.size, dofs.size))
        rhs[position[on_free], np.flatnonzero(on_free)] = self.hth
        solved = self.factor.solve(rhs) if self.free.size else rhs
        used, count = self._used, dofs.size
        if used + count > self._rows.shape[0]:
            grown = np.zeros((max(2 * self._rows.shape[0], used + count), self.n_dofs))
            grown[:used] = self._rows[:used]
            self._rows = grown
        self._rows[used : used + count, self.free] = solved.T
        self._slot[dofs] = np.arange(used, used + count)
        self._used = used + count
