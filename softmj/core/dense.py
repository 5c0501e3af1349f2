"""Dense linear algebra of the contact solve: a kept factor and solves refined on it.

The contact solve's Newton steps solve dense systems A x = b of the contacts not separated
(`softmj.core.delassus`). Consecutive steps of a persistent contact set solve matrices for
the same contacts and statuses that move only with the contact frames, so the last factor
is kept (`FactorMemo`) and such a matrix is solved on it by iterative refinement while that
costs less than factoring it again (`solve_on_memo`). The factor is numba's
np.linalg.cholesky for a symmetric matrix (it raises when the matrix is not positive
definite: LU then), or LAPACK's dgetrf through scipy's public Cython LAPACK (`DGETRF`:
numba has no public LU that returns its factor). Its triangles are kept as two lower
triangular C-order matrices, so the refinement's residuals and triangular solves are
contiguous, vectorized dot products. A singular matrix is reported (the Newton attempt then
ends); `least_squares` is the least-norm solve of a Newton step when a node has several
contacts.
"""

from __future__ import annotations

import ctypes
import math
from typing import NamedTuple

import numba
import numpy as np
from numba.extending import get_cython_function_address

#: A Newton matrix for the same contacts and statuses as the factor kept from the last one
#: (the next Newton step of a solve, or the next coupling step of a persistent contact set,
#: whose matrix moves with the contact frames and, in 3D, the sliding directions) is solved
#: on that factor by iterative refinement, with up to max(LAGGED_CORRECTIONS, m //
#: LAGGED_UNKNOWNS_PER_CORRECTION) corrections for m unknowns (a correction, one triangular
#: solve and one residual, costs about 4 m^2 flops; a new LU factor about 2 m^3 / 3, so m / 6
#: corrections cost as much) ...
LAGGED_CORRECTIONS, LAGGED_UNKNOWNS_PER_CORRECTION = 3, 8
#: ... until the backward error |b - A x| / (|A| |x| + |b|) (max norms) is below this (a
#: direct solve reaches about 1e-16); the matrix is factored anew when the errors' rate
#: (each correction's error over the last) predicts that the corrections left will not get
#: there, or is not below LAGGED_RATE.
LAGGED_BACKWARD_ERROR, LAGGED_RATE = 1e-13, 0.5

#: Singular values below this fraction of the largest are dropped by the least-squares step.
LEAST_SQUARES_RCOND = 1e-12
#: Kinds of factor a memo holds (`FactorMemo.kind`).
NO_FACTOR, CHOLESKY, LU = 0, 1, 2


class FactorMemo(NamedTuple):
    """The last Newton factor, kept between solves (`factor_memo`; its arrays are written in
    place, the one-element ones hold a number).

    Attributes:
        size: (1,) the factor's unknowns m.
        kind: (1,) NO_FACTOR, CHOLESKY or LU.
        refined: (1,) solves done on a kept factor (`solve_on_memo`).
        factored: (1,) factorizations done.
        key: (k,) the contacts and statuses the factor was made for (its first m).
        pivots: (k,) LU's row swaps: row i was swapped with row pivots[i], in order.
        triangles: (2, k k) the factor's two triangles as the solves read them (`_triangles`).
        getrf: LAPACK's dgetrf (`DGETRF`), which kernels call for the LU.
    """

    size: np.ndarray
    kind: np.ndarray
    refined: np.ndarray
    factored: np.ndarray
    key: np.ndarray
    pivots: np.ndarray
    triangles: np.ndarray
    getrf: object


#: LAPACK's LU, dgetrf(m, n, a, lda, ipiv, info) (every argument a pointer; Fortran order,
#: 32-bit integers, 1-based row swaps), from scipy's public Cython LAPACK: numba's own
#: np.linalg has no LU that returns its factor. Kernels take it as an argument (in the
#: memo): a function pointer in a global would keep numba from caching them.
DGETRF = ctypes.CFUNCTYPE(None, *[ctypes.c_void_p] * 6)(
    get_cython_function_address("scipy.linalg.cython_lapack", "dgetrf")
)


def factor_memo(k: int) -> FactorMemo:
    """Room for the Newton factor of up to k unknowns, holding none."""
    return FactorMemo(
        size=np.zeros(1, np.int64),
        kind=np.full(1, NO_FACTOR, np.int64),
        refined=np.zeros(1, np.int64),
        factored=np.zeros(1, np.int64),
        key=np.zeros(k, np.int64),
        pivots=np.zeros(k, np.int64),
        triangles=np.zeros((2, k * k)),
        getrf=DGETRF,
    )


@numba.njit(cache=True)
def _triangles(factor: np.ndarray, m: int, cholesky: bool, out: np.ndarray) -> None:
    """The factor's triangles as two lower triangular m x m matrices in C order, out[0] and
    out[1] (flat): the lower one (L; unit diagonal, not stored, for LU) and the upper one
    reversed in both axes (J U J, or J L^T J for Cholesky, J the reversal), so both solves
    are forward substitutions over rows that follow each other in memory."""
    lower, upper = out[0, : m * m].reshape((m, m)), out[1, : m * m].reshape((m, m))
    for i in range(m):
        for j in range(i + 1):
            lower[i, j] = factor[i, j]
            # row i of J U J is row m-1-i of U reversed; of J L^T J, column m-1-i of L
            a, b = m - 1 - i, m - 1 - j
            upper[i, j] = factor[b, a] if cholesky else factor[a, b]


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _forward(rows: np.ndarray, x: np.ndarray, unit: bool) -> None:
    """x = T^{-1} x in place, T = rows (m, m) lower triangular (C order; a unit diagonal if
    `unit`), by rows: one contiguous dot product per unknown, reassociated (vectorized)."""
    for i in range(rows.shape[0]):
        row = rows[i]
        total = 0.0
        for j in range(i):
            total += row[j] * x[j]
        x[i] -= total
        if not unit:
            x[i] /= row[i]


@numba.njit(cache=True)
def _factor_solve(memo: FactorMemo, m: int, x: np.ndarray) -> None:
    """x = F^{-1} x in place with the memo's factor F of size m (Cholesky: L L^T; LU: P L U
    with unit lower L): the row swaps, L y = x, then U x = y (or L^T x = y) as the forward
    substitution J U J (J x) = J y on the reversed upper triangle (`_triangles`). The sums
    are reassociated: results move at round-off, and a solve on a kept factor is checked by
    its backward error anyway (`solve_on_memo`)."""
    triangles = memo.triangles
    lu = memo.kind[0] != CHOLESKY
    if lu:
        for i in range(m):  # the row swaps, in order
            j = memo.pivots[i]
            if j != i:
                x[i], x[j] = x[j], x[i]
    _forward(triangles[0, : m * m].reshape((m, m)), x, lu)
    _reverse(x, m)
    _forward(triangles[1, : m * m].reshape((m, m)), x, False)
    _reverse(x, m)


@numba.njit(cache=True)
def _reverse(x: np.ndarray, m: int) -> None:
    """x[:m] reversed, in place."""
    for i in range(m // 2):
        x[i], x[m - 1 - i] = x[m - 1 - i], x[i]


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _row_sum_norm(A: np.ndarray) -> float:
    """The largest row sum of |A| (A (m, m) in C order)."""
    largest = 0.0
    for i in range(A.shape[0]):
        row = A[i]
        total = 0.0
        for j in range(A.shape[1]):
            total += abs(row[j])
        largest = max(largest, total)
    return largest


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _backward_error(
    A: np.ndarray, x: np.ndarray, b: np.ndarray, r: np.ndarray, norm: float
) -> float:
    """r = b - A x (A (m, m) in C order, a dot product per row) and the backward error
    |r| / (|A| |x| + |b|), max norms, with |A| = `norm` (`_row_sum_norm`, the same for every
    correction of one solve)."""
    m = b.size
    worst = scale_x = scale_b = 0.0
    for i in range(m):
        row = A[i]
        total = 0.0
        for j in range(m):
            total += row[j] * x[j]
        r[i] = b[i] - total
        worst = max(worst, abs(r[i]))
        scale_x, scale_b = max(scale_x, abs(x[i])), max(scale_b, abs(b[i]))
    scale = norm * scale_x + scale_b
    return worst / scale if scale > 0.0 else worst


@numba.njit(cache=True)
def _lu(A: np.ndarray, pivots: np.ndarray, getrf: object) -> tuple[np.ndarray, bool]:
    """LAPACK's LU with partial pivoting of A (m, m), P A = L U (L unit lower, below the
    diagonal; U on and above it): the factor (a Fortran-order copy of A overwritten) and
    whether A is regular; pivots[j] (0-based) is the row swapped with row j, in order."""
    m = A.shape[0]
    factor = np.empty((m, m)).T  # Fortran order, as LAPACK reads it
    factor[:, :] = A
    numbers = np.array([m, m, m, 0], np.int32)  # m, n, lda, info
    swaps = np.empty(m, np.int32)
    getrf(
        numbers[0:].ctypes,
        numbers[1:].ctypes,
        factor.ctypes,
        numbers[2:].ctypes,
        swaps.ctypes,
        numbers[3:].ctypes,
    )
    for j in range(m):
        pivots[j] = swaps[j] - 1
    return factor, numbers[3] == 0


@numba.njit(cache=True)
def _factor(A: np.ndarray, symmetric: bool, key: np.ndarray, memo: FactorMemo) -> bool:
    """Factor A (m, m, C order) into the memo, made for `key` (m,): Cholesky if `symmetric`
    and A is positive definite (np.linalg.cholesky raises if not), else LU
    (`_lu`, LAPACK's); False for a singular A (the memo then holds no factor)."""
    m = A.shape[0]
    memo.kind[0] = NO_FACTOR
    factor = np.empty((0, 0))
    if symmetric:
        try:
            factor = np.linalg.cholesky(A)
            memo.kind[0] = CHOLESKY
        except Exception:  # not positive definite to round-off: LU
            pass
    if memo.kind[0] == NO_FACTOR:
        factor, regular = _lu(A, memo.pivots, memo.getrf)
        if not regular:
            return False
        memo.kind[0] = LU
    _triangles(factor, m, memo.kind[0] == CHOLESKY, memo.triangles)
    memo.size[0] = m
    memo.key[:m] = key
    return True


@numba.njit(cache=True)
def solve_on_memo(
    A: np.ndarray, b: np.ndarray, symmetric: bool, key: np.ndarray, memo: FactorMemo
) -> bool:
    """b = A^{-1} b in place, A (m, m) in C order; False (b untouched) if A is singular.

    If the memo holds a factor made for the same key, A is solved on it by iterative
    refinement (`LAGGED_CORRECTIONS`, `LAGGED_BACKWARD_ERROR`): exact in one correction when
    A is the matrix factored, a few when it moved a little. Otherwise, or if the refinement
    will not get there within the corrections that cost less than a factorization, A is
    factored into the memo (`_factor`) and solved directly.
    """
    m = b.size
    if memo.kind[0] != NO_FACTOR and memo.size[0] == m and (memo.key[:m] == key).all():
        x = b.copy()
        _factor_solve(memo, m, x)
        r = np.empty(m)
        norm = _row_sum_norm(A)
        error = _backward_error(A, x, b, r, norm)
        budget = max(LAGGED_CORRECTIONS, m // LAGGED_UNKNOWNS_PER_CORRECTION)
        for done in range(1, budget + 1):
            if not error > LAGGED_BACKWARD_ERROR:
                break
            _factor_solve(memo, m, r)
            x += r
            last, error = error, _backward_error(A, x, b, r, norm)
            rate = error / last
            if not rate < LAGGED_RATE:
                break
            # corrections still needed at this rate: rate^n error <= the tolerance
            if error > LAGGED_BACKWARD_ERROR and rate > 0.0:
                needed = math.log(LAGGED_BACKWARD_ERROR / error) / math.log(rate)
                if needed > budget - done:
                    break
        if error <= LAGGED_BACKWARD_ERROR:
            b[:] = x
            memo.refined[0] += 1
            return True
    memo.factored[0] += 1
    if not _factor(A, symmetric, key, memo):
        return False
    _factor_solve(memo, m, b)
    return True


@numba.njit(cache=True)
def least_squares(A: np.ndarray, b: np.ndarray) -> bool:
    """b = the least-norm least-squares solution of A x = b, in place (np.linalg.lstsq,
    singular values below LEAST_SQUARES_RCOND of the largest dropped); False (b untouched)
    if the SVD did not converge or A or b is not finite."""
    try:
        b[:] = np.linalg.lstsq(A, b, LEAST_SQUARES_RCOND)[0]
    except Exception:
        return False
    return True
