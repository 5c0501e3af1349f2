"""The "averaged" lambda channel (`softmj.core.volumetric`) on corotational elements.

Each element's co-rotated strain eps~_e = B_e (R_e^T x - X) has the trace tr(R_e^T F_e) - d,
the sum of the signed singular values of F_e less d: a rotation-invariant scalar, so averaging it
across elements that turn differently is meaningful. The lambda channel then averages it at the
nodes exactly as the linear averaged path averages tr(B_e u) (per region, `TraceAverage`),

    theta_n = sum_{e at n} V_e / (d + 1) tr(eps~_e) / V_n,   stored 0.5 lam sum_n V_n theta_n^2,

and its force is lam G'^T theta with G'_n = sum_{e at n} V_e / (d + 1) tr(B_e) R_e^T, the
linear G with each element's trace row turned (its corner a: V_e / (d + 1) R_e grad N_a). That
force is the exact gradient of the stored energy: d tr(R^T F) = tr(R^T dF), since the polar
rotation's own change R Omega (Omega skew) adds tr(Omega^T U) = 0 with U = R^T F symmetric. So
lam G'^T diag(1 / V_n) G' is the lambda channel's exact material tangent, the step's matrix takes
it in place of the element one, and at R = I all of it is the linear averaged body's. The mu
channel keeps the element operator on eps~_e.

Per element, the averaged lambda stress is lam times the mean of theta over its corners
(`outputs.channel_stress`), so forces keep their element form V B'^T sigma. Memory follows by
linearity: each mode keeps its strain per element in that element's frame, as for "standard",
and the nodal average of its trace obeys the mode's law with the averaged rate, which is what
the linear averaged path's nodal zeta holds (its lambda channel sees G zeta / V_n); dashpots
take the averaged trace of the co-rotated strain's rate alike.

Rotations come from the step's element pass (lagged or settled; `Implicit(rotations="newton")`
is refused for these bodies by `Simulation`: its consistent tangent has no averaged lambda
part).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

if TYPE_CHECKING:
    from softmj.core.body import Body

#: Keeps the mu column of Lamé pairs [lam, mu] and drops the lambda one.
MU_ONLY = np.array([0.0, 1.0])


def turned_traces(body: Body, R: np.ndarray) -> np.ndarray:
    """tr(B_e) R_e^T of each element (n_cells, nd): corner a's entries R_e grad N_a."""
    gradients = body.corotation.gradients
    turned = (R[:, None, :, :] * gradients[:, :, None, :]).sum(axis=3)
    return turned.reshape(gradients.shape[0], -1)


def lambda_forces(body: Body, R: np.ndarray, scalars: np.ndarray) -> np.ndarray:
    """The averaged lambda channel's nodal force (n_dofs,) [N] of element scalars lam tr(eps)
    (n_cells,) [Pa] on rotations R (n_cells, d, d): sum_e V_e smoothed(s)_e tr(B_e) R_e^T."""
    averaged = body.volumes * body.trace_average.smoothed(scalars)
    return body.corotation.scatter(averaged[:, None] * turned_traces(body, R))


def turned_collection(body: Body, R: np.ndarray) -> sp.csr_matrix:
    """G' (n_rows, n_dofs): row n's entries sum_{e at n} V_e / (d + 1) tr(B_e) R_e^T."""
    average = body.trace_average
    traces = turned_traces(body, R) * average.shares[:, None]
    corners = average.corner_rows.shape[1]
    return average.collection(
        np.broadcast_to(traces[:, None, :], (traces.shape[0], corners, traces.shape[1]))
    )


def lambda_matrix_data(body: Body, R: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """G'^T diag(lam_n / V_n) G' as CSR data on the body's pattern (nnz,), lam (n_cells,)
    [Pa, or Pa s^2 scaled as the step's pairs] uniform per region (lam_n: its row's)."""
    average, pattern = body.trace_average, body.pattern
    G = turned_collection(body, R)
    weights = sp.diags(average.nodal(lam) / average.row_volumes)
    product = (G.T @ (weights @ G)).T  # G.T is CSC, so is the product: its transpose is CSR
    product.sort_indices()
    if np.array_equal(product.indptr, pattern.indptr) and np.array_equal(
        product.indices, pattern.indices
    ):  # the usual case: no entry of the pattern summed to an exact zero, one region
        return product.data
    return pattern.scatter(product, f"body {body.name!r} averaged lambda matrix")


def lambda_force(
    body: Body,
    R: np.ndarray,
    strains: tuple[np.ndarray, np.ndarray, np.ndarray],
    h: float,
    spring: np.ndarray,
    rate_pairs: np.ndarray,
) -> np.ndarray:
    """The averaged lambda channel's force (n_dofs,) [N] in a corotational step's element pass
    (`softmj.core.integrators.corotational.element_pass`, which leaves that channel out of
    its compiled pass): the springs' lam tr(eps~) at the theta point and the dashpots' lam
    tr of the mean rate over the step (h [s]), from the pass's co-rotated strains at the
    theta point, the end and the start (n_cells, n_strain) each, on its theta-point
    rotations R; spring, rate_pairs the Lamé pairs (n_cells, 2)."""
    theta, end, start = strains
    d = body.dim  # the Voigt strain's first d components are its normal ones
    scalars = spring[:, 0] * theta[:, :d].sum(axis=1)
    scalars += rate_pairs[:, 0] * (end[:, :d] - start[:, :d]).sum(axis=1) / h
    return lambda_forces(body, R, scalars)


class LambdaProduct:
    """x -> G'^T diag(lam_n / V_n) G' x, the lambda channel's part of a step's matrix applied
    as two sparse products (no G'^T G' formed), for lam (n_cells,) on rotations R."""

    def __init__(self, body: Body, R: np.ndarray, lam: np.ndarray) -> None:
        average = body.trace_average
        self.G = turned_collection(body, R)
        self.weights = average.nodal(lam) / average.row_volumes

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.G.T @ (self.weights * (self.G @ x))
