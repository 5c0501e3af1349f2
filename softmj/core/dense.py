"""Dense linear algebra of the contact solve: a kept factor and solves refined on it.

The contact solve's Newton steps solve dense systems A x = b of the contacts not separated
(`softmj.core.delassus`). Consecutive steps of a persistent contact set solve matrices for
the same contacts and statuses that move only with the contact frames, so the last factor
is kept (`FactorMemo`) and such a matrix is solved on it by iterative refinement while that
costs less than factoring it again (`solve_on_memo`). The factor is LAPACK's Cholesky
(dpotrf) for a symmetric matrix when it is positive definite, else its LU with partial
pivoting (dgetrf), called through scipy.linalg.lapack and .blas (their plain wrappers: a few
microseconds a call, where scipy.linalg's checked ones cost tens). A singular matrix is
reported (the Newton attempt then ends; a factor that is not finite gives a step that is not
finite, which ends it too); `least_squares` is the least-norm solve of a Newton step when a
node has several contacts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import blas, lapack

#: A matrix of fewer unknowns is factored anew: there a factor costs less than the numpy
#: calls of a refined solve (measured, 81 unknowns: a new factor and its solve 30 us, a
#: solve refined on the kept factor 100 us).
LAGGED_MIN_UNKNOWNS = 128
#: A Newton matrix for the same contacts and statuses as the factor kept from the last one
#: (the next Newton step of a solve, or the next coupling step of a persistent contact set,
#: whose matrix moves with the contact frames and, in 3D, the sliding directions) is solved
#: on that factor by iterative refinement, with up to max(LAGGED_CORRECTIONS, m //
#: LAGGED_UNKNOWNS_PER_CORRECTION) corrections for m unknowns: a correction (a product with
#: A and LAPACK's triangular solves, with their numpy calls) costs about a twentieth of a new
#: LU factor from 150 to 450 unknowns (measured: 150, 18 us and 130 us; 300, 45 us and
#: 700 us) ...
LAGGED_CORRECTIONS, LAGGED_UNKNOWNS_PER_CORRECTION = 3, 20
#: ... until the backward error |b - A x| / (|A| |x| + |b|) (max norms) is below this (a
#: direct solve reaches about 1e-16); the matrix is factored anew when the errors' rate
#: (each correction's error over the last) predicts that the corrections left will not get
#: there, or is not below LAGGED_RATE.
LAGGED_BACKWARD_ERROR, LAGGED_RATE = 1e-13, 0.5

#: Singular values below this fraction of the largest are dropped by the least-squares step.
LEAST_SQUARES_RCOND = 1e-12
#: Kinds of factor a memo holds (`FactorMemo.kind`).
NO_FACTOR, CHOLESKY, LU = 0, 1, 2
_NO_PIVOTS = np.zeros(0, np.int32)


@dataclass
class FactorMemo:
    """The last Newton factor, kept between solves (`solve_on_memo` updates it).

    Attributes:
        kind: NO_FACTOR, CHOLESKY or LU.
        key: (m,) the contacts and statuses the factor was made for.
        factor: LAPACK's factor (Cholesky's lower triangle, or LU's packed L and U).
        pivots: LU's row swaps (as scipy gives LAPACK's), none for Cholesky.
        refined: solves done on a kept factor.
        factored: factorizations done.
    """

    kind: int = NO_FACTOR
    key: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    factor: np.ndarray | None = None
    pivots: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    refined: int = 0
    factored: int = 0

    @property
    def size(self) -> int:
        """The factor's unknowns m (0: none)."""
        return 0 if self.kind == NO_FACTOR else int(self.key.size)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """F^{-1} b with the kept factor F (a new array)."""
        if self.kind == CHOLESKY:  # two triangular solves: LAPACK's dpotrs is slower here
            return blas.dtrsv(self.factor, blas.dtrsv(self.factor, b, lower=1), lower=1, trans=1)
        return lapack.dgetrs(self.factor, self.pivots, b)[0]


def factor_memo() -> FactorMemo:
    """A memo holding no factor."""
    return FactorMemo()


def _factor(A: np.ndarray, symmetric: bool, key: np.ndarray, memo: FactorMemo) -> bool:
    """Factor A (m, m) into the memo, made for `key` (m,): Cholesky if `symmetric` and A is
    positive definite, else LU; False for a singular A (the memo then holds no factor)."""
    memo.kind = NO_FACTOR
    if symmetric:
        factor, info = lapack.dpotrf(A, lower=1, clean=0)
        if info == 0:
            memo.kind, memo.factor, memo.pivots = CHOLESKY, factor, _NO_PIVOTS
    if memo.kind == NO_FACTOR:
        factor, pivots, info = lapack.dgetrf(A)
        if info != 0:
            return False
        memo.kind, memo.factor, memo.pivots = LU, factor, pivots
    memo.key = key.copy()
    return True


def _refined(A: np.ndarray, b: np.ndarray, memo: FactorMemo) -> np.ndarray | None:
    """A^{-1} b by iterative refinement on the memo's factor, or None if it will not reach
    LAGGED_BACKWARD_ERROR within the corrections that cost less than a new factor. The
    backward error is |b - A x| / (|A| |x| + |b|), max norms (|A| the largest row sum)."""
    m = b.size
    budget = max(LAGGED_CORRECTIONS, m // LAGGED_UNKNOWNS_PER_CORRECTION)
    norm, size_b = np.abs(A).sum(axis=1).max(), np.abs(b).max()
    x = memo.solve(b)
    last = math.inf
    for done in range(budget + 1):
        r = b - A @ x
        scale = norm * np.abs(x).max() + size_b
        error = np.abs(r).max() / (scale if scale > 0.0 else 1.0)
        if error <= LAGGED_BACKWARD_ERROR:
            return x
        rate = error / last
        if done == budget or (done and not rate < LAGGED_RATE):
            return None
        # corrections still needed at this rate: rate^n error <= the tolerance
        if done and rate > 0.0:
            needed = math.log(LAGGED_BACKWARD_ERROR / error) / math.log(rate)
            if needed > budget - done:
                return None
        x += memo.solve(r)
        last = error
    return None


def solve_on_memo(
    A: np.ndarray, b: np.ndarray, symmetric: bool, key: np.ndarray, memo: FactorMemo
) -> bool:
    """b = A^{-1} b in place, A (m, m); False (b untouched) if A is singular.

    If the memo holds a factor made for the same key and A has LAGGED_MIN_UNKNOWNS or more,
    A is solved on it by iterative refinement (`_refined`): exact in one correction when A
    is the matrix factored, a few when it moved a little. Otherwise, or if the refinement
    will not get there within the corrections that cost less than a factorization, A is
    factored into the memo (`_factor`) and solved directly.
    """
    m = b.size
    if m >= LAGGED_MIN_UNKNOWNS and memo.size == m and (memo.key == key).all():
        x = _refined(A, b, memo)
        if x is not None:
            b[:] = x
            memo.refined += 1
            return True
    memo.factored += 1
    if not _factor(A, symmetric, key, memo):
        return False
    b[:] = memo.solve(b)
    return True


def least_squares(A: np.ndarray, b: np.ndarray) -> bool:
    """b = the least-norm least-squares solution of A x = b, in place (np.linalg.lstsq,
    singular values below LEAST_SQUARES_RCOND of the largest dropped); False (b untouched)
    if A or b is not finite or the SVD did not converge."""
    if not (np.isfinite(A).all() and np.isfinite(b).all()):
        return False
    try:
        b[:] = np.linalg.lstsq(A, b, LEAST_SQUARES_RCOND)[0]
    except np.linalg.LinAlgError:
        return False
    return True
