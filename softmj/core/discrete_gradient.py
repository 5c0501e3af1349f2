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
terms it is the difference of (then the work differs from the energy change by that rounding
only), so dC -> 0 needs no division by a vanishing dC : dC.
"""

from __future__ import annotations

import numpy as np

from softmj.core.corotation import Corotation

#: The gap is dropped where it is within this many roundings of the energies it is made of.
GAP_ULPS = 100.0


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


def algorithmic_stress(
    pairs: np.ndarray, C0: np.ndarray, C1: np.ndarray, psi0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gonzalez' S_alg (n, d, d) between C0 and C1 (n, d, d), psi0 = psi(C0) (n,) given (a
    step's start is the same for all its iterations), and psi(C1) (n,)."""
    dC = C1 - C0
    C_mid = 0.5 * (C0 + C1)
    psi1, _ = stretch_energy(pairs, C1)
    _, gradient = stretch_energy(pairs, C_mid)
    along = np.einsum("eij,eij->e", gradient, dC)
    gap = psi1 - psi0 - along
    squared = np.einsum("eij,eij->e", dC, dC)
    size = (
        np.abs(psi0)
        + np.abs(psi1)
        + np.linalg.norm(gradient, axis=(1, 2)) * np.linalg.norm(C_mid, axis=(1, 2))
    )
    kept = (np.abs(gap) > GAP_ULPS * np.finfo(float).eps * size) & (squared > 0.0)
    factor = np.divide(2.0 * gap, squared, out=np.zeros_like(gap), where=kept)
    return 2.0 * gradient + factor[:, None, None] * dC, psi1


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
