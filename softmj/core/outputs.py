"""Element strain and stress of a state: total and per branch term, and von Mises.

P1 gradients are constant, so one evaluation per element is exact. Stress of a branch term is
(lam I_lam + mu I_mu) B x, with x the term's variable (u, the step velocity w, or a mode's
zeta); the total stress is their sum. Voigt order (xx, yy, xy) in 2D and
(xx, yy, zz, yz, zx, xy) in 3D, engineering shear strain.

A corotational body's strains and stresses are those of its elements' co-rotated frames
(`softmj.core.corotation`, with each element's rotation at the state's u): the strain of
R^T x - X, the rate B R^T w, and its modes' memory as it is kept (a strain per element).
Invariants such as von Mises do not depend on the frame.
"""

from __future__ import annotations

import numpy as np

from softmj.core.body import Body, Term
from softmj.core.fem import cell_dofs, lame_operators
from softmj.core.problem import State


def lame_products(pairs: np.ndarray, strain: np.ndarray, dim: int) -> np.ndarray:
    """(lam I_lam + mu I_mu) eps of each element, pairs [lam, mu] (n_cells, 2) and strains
    (n_cells, n_strain)."""
    I_lam, I_mu = lame_operators(dim)
    return pairs[:, :1] * (strain @ I_lam.T) + pairs[:, 1:] * (strain @ I_mu.T)


def channel_stress(body: Body, pairs: np.ndarray, strain: np.ndarray) -> np.ndarray:
    """The stress of element strains (n_cells, n_strain) under Lamé pairs (n_cells, 2) as the
    body's channels make it: `lame_products`, except that an "averaged" body's lambda part is
    lam times the nodally averaged trace (`softmj.core.volumetric.TraceAverage.smoothed`), so
    that sum_e V_e a_e . stress_e is its averaged energy form."""
    if body.volumetric == "standard":
        return lame_products(pairs, strain, body.dim)
    if body.volumetric != "averaged":
        raise ValueError(
            f"body {body.name!r}: volumetric = {body.volumetric!r} has no element stress form"
        )
    I_lam, I_mu = lame_operators(body.dim)
    trace = I_lam[0]  # I_lam = t t^T, t the normal components' indicator
    averaged = body.trace_average.smoothed(pairs[:, 0] * (strain @ trace))
    return pairs[:, 1:] * (strain @ I_mu.T) + averaged[:, None] * trace


def term_form(body: Body, term: Term, a: np.ndarray, b: np.ndarray) -> float:
    """sum_e V_e a_e . (lam I_lam + mu I_mu) b_e over the term's region [J for strains and
    stresses]: the energy form of one stress term on element strains (n_cells, n_strain),
    its lambda part nodally averaged for an "averaged" body (`channel_stress`)."""
    inside = body.mesh.regions == term.region
    pair = np.where(inside[:, None], [[term.lam, term.mu]], 0.0)
    return stress_form(body, a, channel_stress(body, pair, b))


def stress_form(body: Body, a: np.ndarray, stress: np.ndarray) -> float:
    """sum_e V_e a_e . stress_e of element strains and stresses (n_cells, n_strain) [J]."""
    return float(body.volumes @ np.einsum("ek,ek->e", a, stress))


def corotated_strain(body: Body, R: np.ndarray, u: np.ndarray) -> np.ndarray:
    """B (R^T x - X) of each element with its rotation R (n_cells, d, d), (n_cells, n_strain)."""
    return np.matmul(body.B, body.corotation.corotated(R, u)[:, :, None])[:, :, 0]


def corotated_rate(body: Body, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The rate of each element's co-rotated stretch U = R^T F at u when its corners move at
    w, Voigt (n_cells, n_strain): with A = R^T dF (dF the gradient of w) and the spin
    Omega = R^T dR solving Omega U + U Omega = A - A^T, dU = A - Omega U. Zero for rigid
    spin of a strained element, whatever its strain."""
    corotation, d = body.corotation, body.dim
    F = corotation.deformation_gradients(u)
    R = corotation.rotations(u)[0]
    corners = corotation.gather(w).reshape(corotation.gradients.shape)
    A = np.swapaxes(R, 1, 2) @ np.einsum("eai,eaj->eij", corners, corotation.gradients)
    U = np.swapaxes(R, 1, 2) @ F
    skew = A - np.swapaxes(A, 1, 2)
    trace = np.trace(U, axis1=1, axis2=2)
    Omega = np.zeros_like(A)
    if d == 2:
        spin = skew[:, 1, 0] / trace
        Omega[:, 1, 0], Omega[:, 0, 1] = spin, -spin
    else:
        axial = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
        system = trace[:, None, None] * np.eye(3) - U
        omega = np.linalg.solve(system, axial[:, :, None])[:, :, 0]
        Omega[:, 2, 1], Omega[:, 1, 2] = omega[:, 0], -omega[:, 0]
        Omega[:, 0, 2], Omega[:, 2, 0] = omega[:, 1], -omega[:, 1]
        Omega[:, 1, 0], Omega[:, 0, 1] = omega[:, 2], -omega[:, 2]
    rate = A - Omega @ U
    rate = 0.5 * (rate + np.swapaxes(rate, 1, 2))
    diagonal = np.diagonal(rate, axis1=1, axis2=2)
    if d == 2:
        return np.column_stack([diagonal, 2.0 * rate[:, 0, 1]])
    shear = 2.0 * np.stack([rate[:, 1, 2], rate[:, 2, 0], rate[:, 0, 1]], axis=1)
    return np.concatenate([diagonal, shear], axis=1)


def element_strain(body: Body, u: np.ndarray) -> np.ndarray:
    """Voigt strain of each element [-], shape (n_cells, 3) in 2D or (n_cells, 6) (of a
    corotational body: in each element's frame)."""
    if body.kinematics == "corotational":
        return corotated_strain(body, body.corotation.rotations(u)[0], u)
    return np.einsum("eij,ej->ei", body.B, u[cell_dofs(body.mesh)])


def _term_strain(body: Body, term: Term, state: State) -> np.ndarray:
    if term.source == "u":
        return element_strain(body, state.u)
    if body.kinematics == "linear":
        x = state.w if term.source == "w" else state.zeta[int(term.source)]
        return element_strain(body, x)
    if term.source == "w":
        return corotated_rate(body, state.u, state.w)
    return state.zeta[int(term.source)]


def term_stress(body: Body, term: Term, state: State) -> np.ndarray:
    """Stress of one branch term [Pa], shape (n_cells, n_strain); zero outside its region."""
    I_lam, I_mu = lame_operators(body.dim)
    strain = _term_strain(body, term, state)
    stress = strain @ (term.lam * I_lam + term.mu * I_mu).T
    stress[body.mesh.regions != term.region] = 0.0
    return stress


def branch_stresses(body: Body, state: State) -> dict[str, np.ndarray]:
    """Stress of each branch [Pa] keyed "region r: label", shape (n_cells, n_strain) each."""
    out: dict[str, np.ndarray] = {}
    for term in body.terms:
        key = f"region {term.region}: {term.label}"
        out[key] = out.get(key, 0.0) + term_stress(body, term, state)
    return out


def element_stress(body: Body, state: State) -> np.ndarray:
    """Total Cauchy stress of each element [Pa], shape (n_cells, 3) in 2D or (n_cells, 6)."""
    return sum(term_stress(body, term, state) for term in body.terms)


def out_of_plane_stress(body: Body, state: State) -> np.ndarray:
    """sigma_zz of a 2D body [Pa], shape (n_cells,): lam-channel trace in plane strain, 0 in
    plane stress."""
    if body.dim != 2 or body.plane == "stress":
        return np.zeros(body.mesh.n_cells)
    total = np.zeros(body.mesh.n_cells)
    for term in body.terms:
        strain = _term_strain(body, term, state)
        trace = strain[:, 0] + strain[:, 1]
        total += np.where(body.mesh.regions == term.region, term.lam * trace, 0.0)
    return total


def inverted_elements(body: Body, u: np.ndarray) -> np.ndarray:
    """Whether each element is inverted or flat at displacement u (det F <= 0), (n_cells,)."""
    return np.linalg.det(body.corotation.deformation_gradients(u)) <= 0.0


def von_mises(body: Body, state: State) -> np.ndarray:
    """Von Mises equivalent stress of each element [Pa], shape (n_cells,)."""
    s = element_stress(body, state)
    if body.dim == 2:
        sxx, syy, sxy = s.T
        szz = out_of_plane_stress(body, state)
        syz = szx = np.zeros_like(sxx)
    else:
        sxx, syy, szz, syz, szx, sxy = s.T
    return np.sqrt(
        0.5 * ((sxx - syy) ** 2 + (syy - szz) ** 2 + (szz - sxx) ** 2)
        + 3.0 * (sxy**2 + syz**2 + szx**2)
    )
