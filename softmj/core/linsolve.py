"""Sparse symmetric positive-definite factorization, reused across steps.

CHOLMOD through the self-contained `cholespy` wheel: its back-substitution on a 3D body is
about twice as fast as SuperLU's (`scipy.sparse.linalg.splu`), and the solve is most of a
step. A factorization is checked once with a random right-hand side, so a singular system (a
quasi-static body without enough supports, say) is reported instead of returning garbage.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from cholespy import CholeskySolverD, MatrixType

from softmj.errors import SolverError

SINGULAR = (
    "the system matrix is singular or not positive definite (a quasi-static body needs "
    "supports that remove every rigid motion)"
)

#: Largest relative residual accepted when checking a fresh factorization.
FACTOR_CHECK_RTOL = 1e-6


class Factorization:
    """Cholesky factor of a sparse SPD matrix A; `solve(b)` returns A^{-1} b for (n,) or (n, k)."""

    def __init__(self, matrix: sp.spmatrix, what: str) -> None:
        coo = sp.coo_matrix(matrix)
        self.n = coo.shape[0]
        if self.n == 0:
            self._solver = None
            return
        if not np.all(np.isfinite(coo.data)):
            raise SolverError(f"{what}: the system matrix has NaN or inf entries")
        try:
            self._solver = CholeskySolverD(
                self.n,
                coo.row.astype(np.int32),
                coo.col.astype(np.int32),
                np.ascontiguousarray(coo.data, dtype=np.float64),
                MatrixType.COO,
            )
        except ValueError as error:  # CHOLMOD: "Matrix is not positive definite!"
            raise SolverError(f"{what}: {SINGULAR}") from error
        probe = np.random.default_rng(0).standard_normal(self.n)
        residual = matrix @ self.solve(probe) - probe
        if not np.all(np.isfinite(residual)) or np.linalg.norm(residual) > FACTOR_CHECK_RTOL * (
            np.linalg.norm(probe)
        ):
            raise SolverError(f"{what}: {SINGULAR}")

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(rhs, dtype=np.float64)
        x = np.empty_like(b)
        if self._solver is not None:
            self._solver.solve(b, x)
        return x
