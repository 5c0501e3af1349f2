"""A discrete gradient of the corotational element energy (Gonzalez 2000): element forces
whose work over a step is exactly the change of stored energy.

A corotational spring's energy per unit volume is psi = eps : D : eps / 2 with eps = U - I,
U = sqrt(C) the stretch of F = R U and C = F^T F (`softmj.core.corotation`, for det F > 0):
with the principal stretches s_i = sqrt(c_i) of C's eigenvalues c_i,

    psi = lam / 2 (sum_i (s_i - 1))^2 + mu sum_i (s_i - 1)^2,
    dpsi/dC = sum_i sigma_i / (2 s_i) n_i n_i^T,   sigma_i = lam sum_j (s_j - 1) + 2 mu (s_i - 1),

and its force on corner a is V F S g_a with S = 2 dpsi/dC (= V R sigma g_a). Over a step from
F_0 to F_1 (P1: constant per element), Gonzalez' algorithmic stress

    S_alg = 2 dpsi/dC(C_m) + 2 gap dC / (dC : dC),   gap = psi(C_1) - psi(C_0) - dpsi/dC(C_m) : dC,

with C_m = (C_0 + C_1) / 2 and dC = C_1 - C_0, and the force V F_m S_alg g_a with
F_m = (F_0 + F_1) / 2 do work V S_alg : dC / 2 = V (psi(C_1) - psi(C_0)) on the corners' motion
(since dC = F_m^T dF + dF^T F_m): exactly the change of stored energy. S_alg is symmetric, so the
forces carry no net torque about any point at F_m's positions (sum_a x_a g_a^T = F_m), and sum
to zero (sum_a g_a = 0): a step that balances them at the midpoint keeps linear and angular
momentum too. The gap is O(|dC|^3); it is dropped where it is within GAP_ULPS roundings of the
terms it is the difference of (psi's, and the rounding of the stretches, GAP_ULPS eps^2
(lam + 2 mu); then the work differs from the energy change by that rounding only), so
dC -> 0 needs no division by a vanishing dC : dC.

The forces' derivative with respect to the end positions x1 (`step_matrices`): with
S(C) = 2 dpsi/dC = lam (tr U - d) U^-1 + 2 mu (I - U^-1), moving corner b along axis j by dx
(dF = e_j g_b^T dx) changes f_a by

    df_a = V [dF / 2 S_alg g_a + F_m DS(C_m)[sym(F1^T dF)] g_a],

with S_alg's derivative DS(C_m)[dC1 / 2] (DS from U's eigenbasis, dU_ij = dC_ij / (s_i + s_j),
d(U^-1) = -U^-1 dU U^-1) plus the kept gap term's (its derivative is O(|dC|), not small next
to the rest's error; left out where |dC| < TANGENT_GAP_FLOOR |C_m|). It is unsymmetric (F_m
on the left, F1 inside): its antisymmetric part is of the order of the step's turn, which a
symmetric midpoint tangent misses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softmj.core.corotation import Corotation

#: The gap is dropped where it is within this many roundings of the energies it is made of.
GAP_ULPS = 100.0
#: The gap term's derivative is left out of the tangent where |dC| < TANGENT_GAP_FLOOR |C_m|:
#: its rounding (eps |sigma| / |dC|^2) would swamp it there, and leaving it out is a tangent
#: error of O(|dC|) only (Newton then converges linearly, by that factor an iteration).
TANGENT_GAP_FLOOR = 1e-6


def stretch_energy(pairs: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """psi(C) [Pa] (n,) and dpsi/dC (n, d, d) of the corotational spring with Lamé pairs
    [lam, mu] (n, 2) at right Cauchy-Green tensors C (n, d, d) (module docstring). dpsi/dC
    needs C positive definite (the energy alone takes any C >= 0)."""
    values, vectors = np.linalg.eigh(C)
    s = np.sqrt(np.maximum(values, 0.0))
    strain = s - 1.0
    trace = strain.sum(axis=1)
    lam, mu = pairs[:, 0], pairs[:, 1]
    psi = 0.5 * lam * trace**2 + mu * (strain**2).sum(axis=1)
    sigma = lam[:, None] * trace[:, None] + 2.0 * mu[:, None] * strain
    gradient = (vectors * (0.5 * sigma / s)[:, None, :]) @ np.swapaxes(vectors, 1, 2)
    return psi, gradient


@dataclass(frozen=True)
class StepStress:
    """Gonzalez' stress over a step from C0 to C1 (module docstring), per element: S (n, d,
    d) = S_alg, S_mid = 2 dpsi/dC(C_mid), factor = 2 gap / (dC : dC) (0 where the gap is
    dropped, `kept` False), dC = C1 - C0, C_mid, C1 (n, d, d), psi1 = psi(C1) (n,)."""

    S: np.ndarray
    S_mid: np.ndarray
    factor: np.ndarray
    kept: np.ndarray
    gap: np.ndarray
    dC: np.ndarray
    C_mid: np.ndarray
    C1: np.ndarray
    psi1: np.ndarray


def algorithmic_stress(
    pairs: np.ndarray, C0: np.ndarray, C1: np.ndarray, psi0: np.ndarray
) -> StepStress:
    """Gonzalez' stress between C0 and C1 (n, d, d), psi0 = psi(C0) (n,) given (a step's
    start is the same for all its iterations)."""
    dC = C1 - C0
    C_mid = 0.5 * (C0 + C1)
    psi1, _ = stretch_energy(pairs, C1)
    _, gradient = stretch_energy(pairs, C_mid)
    along = np.einsum("eij,eij->e", gradient, dC)
    gap = psi1 - psi0 - along
    squared = np.einsum("eij,eij->e", dC, dC)
    norm_mid = np.linalg.norm(C_mid, axis=(1, 2))
    modulus = np.abs(pairs[:, 0]) + 2.0 * np.abs(pairs[:, 1])
    size = (
        np.abs(psi0)
        + np.abs(psi1)
        + (np.linalg.norm(gradient, axis=(1, 2)) + modulus * np.finfo(float).eps) * norm_mid
    )
    kept = (np.abs(gap) > GAP_ULPS * np.finfo(float).eps * size) & (squared > 0.0)
    factor = np.divide(2.0 * gap, squared, out=np.zeros_like(gap), where=kept)
    S_mid = 2.0 * gradient
    S = S_mid + factor[:, None, None] * dC
    return StepStress(S, S_mid, factor, kept, gap, dC, C_mid, C1, psi1)


def right_cauchy_green(F: np.ndarray) -> np.ndarray:
    """C = F^T F of each element (n, d, d)."""
    return np.swapaxes(F, 1, 2) @ F


def corner_forces(
    corotation: Corotation, volumes: np.ndarray, F0: np.ndarray, F1: np.ndarray, S: np.ndarray
) -> np.ndarray:
    """V F_m S g_a of every corner (n_cells, nd), node-interleaved like `Corotation.dofs`,
    F_m = (F0 + F1) / 2: the discrete gradient's element forces for S = S_alg."""
    stress = 0.5 * (F0 + F1) @ S  # (n, d, d)
    forces = np.einsum("eij,eaj->eai", stress, corotation.gradients) * volumes[:, None, None]
    return forces.reshape(volumes.size, -1)


def stress_derivatives(pairs: np.ndarray, C: np.ndarray, dC: np.ndarray) -> np.ndarray:
    """DS(C)[dC] (n, k, d, d) of S = 2 dpsi/dC (module docstring) at C (n, d, d) positive
    definite, along k symmetric directions dC (n, k, d, d) per element."""
    values, N = np.linalg.eigh(C)
    s = np.sqrt(values)
    d = s.shape[1]
    lam, mu = pairs[:, 0, None, None, None], pairs[:, 1, None, None, None]
    Nt = np.swapaxes(N, 1, 2)[:, None]
    hat = Nt @ dC @ N[:, None]  # dC in U's eigenbasis
    dU = hat / (s[:, None, :, None] + s[:, None, None, :])
    dU_inverse = -dU / (s[:, None, :, None] * s[:, None, None, :])
    d_trace = np.einsum("ekii->ek", dU)[:, :, None, None]
    trace = (s.sum(axis=1) - d)[:, None, None, None]
    inverse = np.eye(d) / s[:, None, None, :]  # diag(1 / s), (n, 1, d, d)
    d_hat = lam * (d_trace * inverse + trace * dU_inverse) - 2.0 * mu * dU_inverse
    return N[:, None] @ d_hat @ Nt


def step_matrices(
    gradients: np.ndarray,
    volumes: np.ndarray,
    pairs: np.ndarray,
    F0: np.ndarray,
    F1: np.ndarray,
    stress: StepStress,
) -> np.ndarray:
    """d f_a / d x1_b of each element (n_cells, nd, nd), rows and columns node-interleaved
    (corner a, axis i at a d + i): the discrete gradient's forces (`corner_forces` with
    `stress` between F0 and F1) differentiated by the step's end positions (module
    docstring)."""
    n_cells, n_corners, d = gradients.shape
    nd = n_corners * d
    # F1^T dF for dF = e_j g_b^T: column (b, j) is the outer product of F1's row j and g_b
    moved = np.einsum("eji,ebl->ebjil", F1, gradients).reshape(n_cells, nd, d, d)
    dC = moved + np.swapaxes(moved, 2, 3)  # 2 sym(F1^T dF): dC1 and d(dC); dC_mid = dC / 2
    dS = stress_derivatives(pairs, stress.C_mid, 0.5 * dC)
    resolved = stress.kept & (
        np.einsum("eij,eij->e", stress.dC, stress.dC)
        > (TANGENT_GAP_FLOOR**2) * np.einsum("eij,eij->e", stress.C_mid, stress.C_mid)
    )
    kept = np.flatnonzero(resolved)
    if kept.size:  # the gap's derivative: factor = 2 gap / q, q = dC : dC
        X, delta = dC[kept], stress.dC[kept, None]
        _, end_gradient = stretch_energy(pairs[kept], stress.C1[kept])
        d_gap = np.einsum("eij,ekij->ek", end_gradient - 0.5 * stress.S_mid[kept], X)
        d_gap -= 0.5 * np.einsum("ekij,ekij->ek", dS[kept], delta)
        q = np.einsum("ekij,ekij->ek", delta, delta)[:, :1]
        factor = stress.factor[kept, None]
        d_factor = (2.0 * d_gap - factor * 2.0 * np.einsum("ekij,ekij->ek", delta, X)) / q
        dS[kept] += d_factor[:, :, None, None] * delta + factor[:, :, None, None] * X
    F_mid = 0.5 * (F0 + F1)
    # material: F_m dS_alg g_a, rows (a, i), columns k
    material = np.einsum("eij,ekjl,eal->eaik", F_mid, dS, gradients).reshape(n_cells, nd, nd)
    # geometric: dF / 2 S_alg g_a = e_j (g_b . S_alg g_a) / 2 for column (b, j)
    coupling = np.einsum("eal,elm,ebm->eab", gradients, stress.S, gradients)
    geometric = 0.5 * np.einsum("eab,ij->eaibj", coupling, np.eye(d)).reshape(n_cells, nd, nd)
    return volumes[:, None, None] * (material + geometric)
