"""The discrete gradient's forces and tangent compiled (numba): `step_system` does in one loop
over the elements what `softmj.core.discrete_gradient` (`algorithmic_stress`,
`corner_forces`, `step_matrices`) does in numpy, its twin: the forces sum_e V F_m S_alg g_a
and the CSR data of their derivative by the end positions. It exists because the numpy
version's batched 3 x 3 eigen-decompositions and (n, 12, 3, 3) products made the step 2.8-3x
the midpoint Newton step (6x6x6 box, `softmj.bench conserving`; README "Elements");
tests/test_discrete_gradient.py compares the two.
"""

from __future__ import annotations

import numba
import numpy as np

from softmj.core.corotation_compiled import product
from softmj.core.discrete_gradient import GAP_ULPS, TANGENT_GAP_FLOOR

EPS = np.finfo(np.float64).eps


@numba.njit(cache=True)
def _energy(lam: float, mu: float, s: np.ndarray) -> float:
    """psi of principal stretches s."""
    trace = 0.0
    squares = 0.0
    for i in range(s.size):
        trace += s[i] - 1.0
        squares += (s[i] - 1.0) ** 2
    return 0.5 * lam * trace * trace + mu * squares


@numba.njit(cache=True)
def _gradient(lam: float, mu: float, s: np.ndarray, N: np.ndarray, out: np.ndarray) -> None:
    """dpsi/dC = sum_i sigma_i / (2 s_i) n_i n_i^T into out (d, d)."""
    d = s.size
    trace = 0.0
    for i in range(d):
        trace += s[i] - 1.0
    out[:, :] = 0.0
    for k in range(d):
        weight = 0.5 * (lam * trace + 2.0 * mu * (s[k] - 1.0)) / s[k]
        for i in range(d):
            for j in range(d):
                out[i, j] += weight * N[i, k] * N[j, k]


#: Jacobi sweeps after which an eigen-decomposition stops (each squares the off-diagonal part).
MAX_SWEEPS = 30


@numba.njit(cache=True)
def _stretches(C: np.ndarray, s: np.ndarray, N: np.ndarray, W: np.ndarray) -> None:
    """The principal stretches s = sqrt(eig C) (clipped at 0) and eigenvectors N (columns)
    of the symmetric C (d, d), by cyclic Jacobi rotations on the scratch W (d, d): no
    allocation, and accurate to round-off of |C| (LAPACK's per-element call costs more here
    than the rest of the element's work)."""
    d = C.shape[0]
    total = 0.0
    for i in range(d):
        for j in range(d):
            W[i, j] = C[i, j]
            N[i, j] = 1.0 if i == j else 0.0
            total += C[i, j] * C[i, j]
    for _ in range(MAX_SWEEPS):
        off = 0.0
        for p in range(d - 1):
            for q in range(p + 1, d):
                off += W[p, q] * W[p, q]
        if off <= 1e-4 * EPS * EPS * total:
            break
        for p in range(d - 1):
            for q in range(p + 1, d):
                if W[p, q] == 0.0:
                    continue
                theta = (W[q, q] - W[p, p]) / (2.0 * W[p, q])
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(d):  # W P, then P^T (W P), and N P
                    wp, wq = W[k, p], W[k, q]
                    W[k, p], W[k, q] = c * wp - sn * wq, sn * wp + c * wq
                for k in range(d):
                    wp, wq = W[p, k], W[q, k]
                    W[p, k], W[q, k] = c * wp - sn * wq, sn * wp + c * wq
                for k in range(d):
                    vp, vq = N[k, p], N[k, q]
                    N[k, p], N[k, q] = c * vp - sn * vq, sn * vp + c * vq
    for i in range(d):
        s[i] = np.sqrt(max(W[i, i], 0.0))


@numba.njit(cache=True)
def step_system(
    rest: np.ndarray,
    dofs: np.ndarray,
    gradients: np.ndarray,
    volumes: np.ndarray,
    pairs: np.ndarray,
    F0: np.ndarray,
    C0: np.ndarray,
    psi0: np.ndarray,
    u1: np.ndarray,
    assemble: bool,
    scale: float,
    entry_slot: np.ndarray,
    nnz: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The discrete gradient's forces (n_dofs,) over a step from F0, C0 (c, d, d), psi0 (c,)
    to the displacement u1 (n_dofs,), with rest, dofs (c, nd), gradients (c, d + 1, d),
    volumes (c,) of `softmj.core.corotation.Corotation` and Lamé pairs (c, 2); if
    `assemble`, scale times the CSR data (nnz,) of their derivative by the end positions
    (`discrete_gradient.step_matrices`), else an empty array."""
    n_cells, n_corners, d = gradients.shape
    nd = n_corners * d
    forces = np.zeros(u1.size)
    data = np.zeros(nnz if assemble else 0)
    F1, F_mid = np.empty((d, d)), np.empty((d, d))
    C1, C_mid, dC = np.empty((d, d)), np.empty((d, d)), np.empty((d, d))
    s_end, N_end = np.empty(d), np.empty((d, d))
    s, N = np.empty(d), np.empty((d, d))
    half_S, S, end_gradient = np.empty((d, d)), np.empty((d, d)), np.empty((d, d))
    X, hat, dU = np.empty((d, d)), np.empty((d, d)), np.empty((d, d))
    dS, T, W = np.empty((d, d)), np.empty((d, d)), np.empty((d, d))
    for e in range(n_cells):
        g = gradients[e]
        lam, mu = pairs[e, 0], pairs[e, 1]
        for i in range(d):
            for j in range(d):
                total = 0.0
                for a in range(n_corners):
                    k = a * d + i
                    total += (rest[e, k] + u1[dofs[e, k]]) * g[a, j]
                F1[i, j] = total
        for i in range(d):
            for j in range(d):
                total = 0.0
                for k in range(d):
                    total += F1[k, i] * F1[k, j]
                C1[i, j] = total
                dC[i, j] = total - C0[e, i, j]
                C_mid[i, j] = 0.5 * (total + C0[e, i, j])
                F_mid[i, j] = 0.5 * (F0[e, i, j] + F1[i, j])
        _stretches(C1, s_end, N_end, W)
        psi1 = _energy(lam, mu, s_end)
        _stretches(C_mid, s, N, W)
        _gradient(lam, mu, s, N, half_S)
        along, squared, norm_gradient, norm_mid = 0.0, 0.0, 0.0, 0.0
        for i in range(d):
            for j in range(d):
                along += half_S[i, j] * dC[i, j]
                squared += dC[i, j] * dC[i, j]
                norm_gradient += half_S[i, j] ** 2
                norm_mid += C_mid[i, j] ** 2
        gap = psi1 - psi0[e] - along
        modulus = abs(lam) + 2.0 * abs(mu)
        size = (
            abs(psi0[e]) + abs(psi1) + (np.sqrt(norm_gradient) + modulus * EPS) * np.sqrt(norm_mid)
        )
        kept = abs(gap) > GAP_ULPS * EPS * size and squared > 0.0
        factor = 2.0 * gap / squared if kept else 0.0
        for i in range(d):
            for j in range(d):
                S[i, j] = 2.0 * half_S[i, j] + factor * dC[i, j]
        V = volumes[e]
        product(F_mid, S, T)  # T = F_m S
        for a in range(n_corners):
            for i in range(d):
                total = 0.0
                for j in range(d):
                    total += T[i, j] * g[a, j]
                forces[dofs[e, a * d + i]] += V * total
        if not assemble:
            continue
        resolved = kept and squared > TANGENT_GAP_FLOOR**2 * norm_mid
        if resolved:
            _gradient(lam, mu, s_end, N_end, end_gradient)
        trace_U = 0.0
        for i in range(d):
            trace_U += s[i]
        base = e * nd * nd
        for c in range(nd):
            b, jj = c // d, c % d
            for i in range(d):  # X = 2 sym(F1^T e_jj g_b^T), the column's dC1
                for m in range(d):
                    X[i, m] = F1[jj, i] * g[b, m] + g[b, i] * F1[jj, m]
            for p in range(d):  # hat = N^T (X / 2) N
                for q in range(d):
                    total = 0.0
                    for i in range(d):
                        for m in range(d):
                            total += N[i, p] * X[i, m] * N[m, q]
                    hat[p, q] = 0.5 * total
            d_trace = 0.0
            for p in range(d):
                d_trace += hat[p, p] / (2.0 * s[p])
            for p in range(d):  # d_hat of S into dU's place
                for q in range(d):
                    du = hat[p, q] / (s[p] + s[q])
                    du_inverse = -du / (s[p] * s[q])
                    value = (lam * (trace_U - d) - 2.0 * mu) * du_inverse
                    if p == q:
                        value += lam * d_trace / s[p]
                    dU[p, q] = value
            for i in range(d):  # dS = N d_hat N^T
                for m in range(d):
                    total = 0.0
                    for p in range(d):
                        for q in range(d):
                            total += N[i, p] * dU[p, q] * N[m, q]
                    dS[i, m] = total
            if resolved:
                d_gap, along_X, dS_dC = 0.0, 0.0, 0.0
                for i in range(d):
                    for m in range(d):
                        d_gap += (end_gradient[i, m] - half_S[i, m]) * X[i, m]
                        dS_dC += dS[i, m] * dC[i, m]
                        along_X += dC[i, m] * X[i, m]
                d_gap -= 0.5 * dS_dC
                d_factor = (2.0 * d_gap - 2.0 * factor * along_X) / squared
                for i in range(d):
                    for m in range(d):
                        dS[i, m] += d_factor * dC[i, m] + factor * X[i, m]
            product(F_mid, dS, T)  # T = F_m dS
            for a in range(n_corners):
                coupling = 0.0  # g_a . S g_b
                for k in range(d):
                    for m in range(d):
                        coupling += g[a, k] * S[k, m] * g[b, m]
                for i in range(d):
                    material = 0.0
                    for m in range(d):
                        material += T[i, m] * g[a, m]
                    value = material + (0.5 * coupling if i == jj else 0.0)
                    r = a * d + i
                    data[entry_slot[base + r * nd + c]] += scale * V * value
    return forces, data
