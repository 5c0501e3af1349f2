"""The corotational step's tangent compiled (numba): `step_tangent_data` does in one loop over
the elements what `softmj.core.corotation_tangent` (`ElementTangent`) and
`softmj.core.integrators.corotational_newton.step_tangent_data_numpy` do in numpy, the data of
h theta (h theta [K_geo(sigma) + K_mat(springs)]_theta + K_mat(rates)) on the body's CSR
pattern. It exists because the numpy version costs dozens of batched calls on 3 x 3 and
12 x 12 blocks per Newton iteration (2.4x this kernel on the 10x10x10 box, README
"Elements"); tests/test_corotation_tangent.py compares the two.
"""

from __future__ import annotations

import numba
import numpy as np

from softmj.core.corotation_compiled import product, sym_voigt
from softmj.core.corotation_tangent import DENOMINATOR_FLOOR


@numba.njit(cache=True, inline="always")
def _safe(x: float) -> float:
    """x with its magnitude raised to DENOMINATOR_FLOOR, sign kept (0 -> +)."""
    if x < 0.0:
        return -max(-x, DENOMINATOR_FLOOR)
    return max(x, DENOMINATOR_FLOOR)


@numba.njit(cache=True, inline="always")
def _above_floor(M: np.ndarray) -> bool:
    """Whether the symmetric 3 x 3 M - DENOMINATOR_FLOOR I is positive definite (Sylvester:
    its leading minors), so that every eigenvalue of M exceeds the floor."""
    f = DENOMINATOR_FLOOR
    a, b, c = M[0, 0] - f, M[1, 1] - f, M[2, 2] - f
    minor = a * b - M[0, 1] * M[1, 0]
    det = (
        a * (b * c - M[1, 2] * M[2, 1])
        - M[0, 1] * (M[1, 0] * c - M[1, 2] * M[2, 0])
        + M[0, 2] * (M[1, 0] * M[2, 1] - b * M[2, 0])
    )
    return a > 0.0 and minor > 0.0 and det > 0.0


@numba.njit(cache=True, inline="always")
def _invert(M: np.ndarray) -> None:
    """M^-1 of a 3 x 3 M in place (cofactors over the determinant)."""
    C = np.empty((3, 3))
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            C[j, i] = M[i1, j1] * M[i2, j2] - M[i1, j2] * M[i2, j1]  # the adjugate
    det = M[0, 0] * C[0, 0] + M[0, 1] * C[1, 0] + M[0, 2] * C[2, 0]
    for i in range(3):
        for j in range(3):
            M[i, j] = C[i, j] / det


@numba.njit(cache=True)
def _frame(
    rest: np.ndarray,
    field: np.ndarray,
    dofs: np.ndarray,
    g: np.ndarray,
    e: int,
    R: np.ndarray,
    S: np.ndarray,
    inverse: np.ndarray,
) -> None:
    """Element e's stretch S = sym(R^T F) at corner positions rest + field, and inverse:
    (tr S I - S)^-1 with floored denominators (3D), 1 / tr S floored in [0, 0] (2D)."""
    n_corners, d = g.shape
    F = inverse  # scratch until the end
    F[:, :] = 0.0
    for i in range(d):
        for j in range(d):
            for a in range(n_corners):
                k = a * d + i
                F[i, j] += (rest[e, k] + field[dofs[e, k]]) * g[a, j]
    for i in range(d):
        for j in range(d):
            total = 0.0
            for k in range(d):
                total += 0.5 * (R[k, i] * F[k, j] + R[k, j] * F[k, i])
            S[i, j] = total
    trace = 0.0
    for i in range(d):
        trace += S[i, i]
    if d == 2:
        inverse[0, 0] = 1.0 / _safe(trace)
        return
    for i in range(3):  # M = tr S I - S, its eigenvalues the denominators s_j + s_k
        for j in range(3):
            inverse[i, j] = -S[i, j] + (trace if i == j else 0.0)
    if _above_floor(inverse):  # no denominator floored: the plain inverse
        _invert(inverse)
        return
    s, V = np.linalg.eigh(S)
    for i in range(3):
        for j in range(3):
            total = 0.0
            for k in range(3):
                total += V[i, k] * V[j, k] / _safe(trace - s[k])
            inverse[i, j] = total


@numba.njit(cache=True)
def _column(
    R: np.ndarray,
    S: np.ndarray,
    inverse: np.ndarray,
    g: np.ndarray,
    b: int,
    j: int,
    Omega: np.ndarray,
    strain: np.ndarray,
    turned: np.ndarray,
    A: np.ndarray,
) -> None:
    """For a unit motion of corner b along axis j (A = R^T e_j g_b^T, into the scratch A):
    the spin Omega, the co-rotated strain's derivative voigt(sym(A - Omega S)) and
    B' = voigt(sym(A)). Loops, not matmuls: numba's @ calls BLAS, slow on 3 x 3 blocks."""
    d = S.shape[0]
    for k in range(d):
        for m in range(d):
            A[k, m] = R[j, k] * g[b, m]
    sym_voigt(A, 0.0, turned)
    Omega[:, :] = 0.0
    if d == 2:
        rate = (A[1, 0] - A[0, 1]) * inverse[0, 0]
        Omega[1, 0], Omega[0, 1] = rate, -rate
    else:
        x, y, z = A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]
        w0 = inverse[0, 0] * x + inverse[0, 1] * y + inverse[0, 2] * z
        w1 = inverse[1, 0] * x + inverse[1, 1] * y + inverse[1, 2] * z
        w2 = inverse[2, 0] * x + inverse[2, 1] * y + inverse[2, 2] * z
        Omega[2, 1], Omega[1, 2] = w0, -w0
        Omega[0, 2], Omega[2, 0] = w1, -w1
        Omega[1, 0], Omega[0, 1] = w2, -w2
    for k in range(d):
        for m in range(d):
            spun = 0.0
            for n in range(d):
                spun += Omega[k, n] * S[n, m]
            A[k, m] -= spun
    sym_voigt(A, 0.0, strain)


@numba.njit(cache=True, inline="always")
def _lame(lam: float, mu: float, strain: np.ndarray, d: int, out: np.ndarray) -> None:
    """out += (lam I_lam + mu I_mu) strain."""
    trace = 0.0
    for i in range(d):
        trace += strain[i]
    for k in range(strain.size):
        out[k] += (2.0 if k < d else 1.0) * mu * strain[k]
        if k < d:
            out[k] += lam * trace


@numba.njit(cache=True)
def step_tangent_data(
    rest: np.ndarray,
    dofs: np.ndarray,
    gradients: np.ndarray,
    volumes: np.ndarray,
    u_theta: np.ndarray,
    u_end: np.ndarray,
    end_is_theta: bool,
    R_theta: np.ndarray,
    R_end: np.ndarray,
    stress: np.ndarray,
    spring: np.ndarray,
    rate_pairs: np.ndarray,
    hth: float,
    entry_slot: np.ndarray,
    nnz: int,
) -> np.ndarray:
    """The CSR data (nnz,) of h theta (h theta [K_geo + K_mat(spring)] + K_mat(rate_pairs))
    (module docstring): rest, dofs (c, nd), gradients (c, d + 1, d), volumes (c,) as in
    `softmj.core.corotation_compiled.turned_system`; the displacements (n,) at the theta point
    and the end (end_is_theta for theta = 1) with the rotations there (c, d, d); the theta
    point's stress (c, n_strain); the Lamé pairs (c, 2) of the springs and of the rates."""
    n_cells, n_corners, d = gradients.shape
    nd = n_corners * d
    n_strain = stress.shape[1]
    data = np.zeros(nnz)
    S, S_end = np.empty((d, d)), np.empty((d, d))
    inverse, inverse_end = np.empty((d, d)), np.empty((d, d))
    Omega, Omega_end = np.empty((d, d)), np.empty((d, d))
    scratch = np.empty(n_strain)
    A, P = np.empty((d, d)), np.empty((d, d))
    turned_B = np.empty((nd, n_strain))
    strain, strain_end = np.empty(n_strain), np.empty(n_strain)
    change = np.empty(n_strain)
    sigma = np.empty((d, d))
    sigma_g = np.empty((n_corners, d))
    for e in range(n_cells):
        g = gradients[e]
        R = R_theta[e]
        _frame(rest, u_theta, dofs, g, e, R, S, inverse)
        if not end_is_theta:
            _frame(rest, u_end, dofs, g, e, R_end[e], S_end, inverse_end)
        for i in range(d):
            sigma[i, i] = stress[e, i]
        if d == 2:
            sigma[0, 1] = sigma[1, 0] = stress[e, 2]
        else:
            sigma[1, 2] = sigma[2, 1] = stress[e, 3]
            sigma[2, 0] = sigma[0, 2] = stress[e, 4]
            sigma[0, 1] = sigma[1, 0] = stress[e, 5]
        for a in range(n_corners):
            for i in range(d):
                total = 0.0
                for k in range(d):
                    total += sigma[i, k] * g[a, k]
                sigma_g[a, i] = total
        for c in range(nd):  # B' = voigt(sym(R^T e_j g_b^T)) first: the rows need it
            b, j = c // d, c % d
            for k in range(d):
                for m in range(d):
                    A[k, m] = R[j, k] * g[b, m]
            sym_voigt(A, 0.0, turned_B[c])
        V = volumes[e]
        base = e * nd * nd
        for c in range(nd):
            b, j = c // d, c % d
            _column(R, S, inverse, g, b, j, Omega, strain, scratch, A)
            if end_is_theta:
                strain_end[:] = strain
            else:
                _column(R_end[e], S_end, inverse_end, g, b, j, Omega_end, strain_end, scratch, A)
            change[:] = 0.0  # the stress change of the column's motion (w units)
            _lame(hth * spring[e, 0], hth * spring[e, 1], strain, d, change)
            _lame(rate_pairs[e, 0], rate_pairs[e, 1], strain_end, d, change)
            product(R, Omega, P)  # P = R Omega
            for a in range(n_corners):
                for i in range(d):
                    geometric = 0.0  # (R Omega sigma g_a)_i
                    for m in range(d):
                        geometric += P[i, m] * sigma_g[a, m]
                    r = a * d + i
                    material = 0.0
                    for k in range(n_strain):
                        material += turned_B[r, k] * change[k]
                    value = hth * V * (hth * geometric + material)
                    data[entry_slot[base + r * nd + c]] += value
    return data
