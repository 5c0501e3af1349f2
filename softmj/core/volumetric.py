"""Locking-free P1 elements: nodally averaged volumetric strain ("averaged") or strain ("nodal").

The lecture's volumetric operator J_lam = sum_e V_e B_e^T I_lam B_e asks every element to keep
its own volume. As nu -> 0.5 (lam / mu -> infinity) that is one constraint per element, more than
a P1 mesh has free motions to satisfy, and the elements lock: on Cook's membrane at nu = 0.4999
standard triangles reach about a third of the true deflection.

The averaged operator asks it of every node instead (Bonet and Burton, "A simple average nodal
pressure tetrahedral element for incompressible and nearly incompressible dynamic explicit
applications", Commun. Numer. Meth. Engng 14, 437-449, 1998; the same operator is the volumetric
part of the node-based uniform strain element of Dohrmann, Heinstein, Jung, Key and Witkowski,
"Node-based uniform strain elements for three-node triangular and four-node tetrahedral meshes",
Int. J. Numer. Meth. Engng 47, 1549-1568, 2000). Each element gives a share V_e / (d + 1) of its
volume and of its volume change to each of its d + 1 corners; a node's volumetric strain is its
collected volume change over its collected volume:

    theta_n = (G u)_n / V_n,   G_n = sum_{e at n} V_e / (d + 1) tr(B_e),   V_n = sum V_e / (d + 1),

with tr(B_e) the trace row of B_e (the sum of its normal rows). The lambda channel then stores
0.5 lam sum_n V_n theta_n^2, so

    J_lam_avg = G^T diag(1 / V_n) G

replaces J_lam everywhere it appears (springs, dashpots and Maxwell modes alike), while the mu
channel keeps the lecture's element operator. One constraint per node in place of one per element
is the constraint ratio of the continuum (2 in 2D, 3 in 3D), which is what removes the locking.
Under a uniform strain theta_n equals every element's trace, so J_lam_avg u = J_lam u there: the
averaged element passes the patch test. J_lam_avg is symmetric positive semi-definite, and with
the element J_mu positive definite on a supported body no zero-energy mode appears.

The price is the stencil: G couples a node with its element neighbours, so G^T G couples nodes
two rings apart (`fem.SparsePattern.two_ring`), and every matrix of such a body lives on that
wider pattern. Per-region materials average per region: a node shared by two regions carries one
averaged strain per region, each collected from that region's elements only, so a soft region
next to a stiff one sees its own volume change.

"nodal" goes one step further, to the node-based uniform strain element itself: the mu channel
too is mostly integrated at the nodes, with every strain component averaged like the trace,

    eps_n = (S u)_n / V_n,   S_n = sum_{e at n} V_e / (d + 1) B_e,
    J_mu_nod = sum_n V_n eps_n^T I_mu eps_n = S^T (diag(1 / V_n) kron I_mu) S,

and blended with the lecture's element operator,

    J_mu = alpha J_mu_elem + (1 - alpha) J_mu_nod,   alpha = NODAL_STABILIZATION,

while J_lam is the averaged one above. The averaged lambda channel alone still leaves the
element's bending stiff on coarse meshes (Cook at 32 x 32: 5.6 % low); pure nodal integration
(alpha = 0) is far closer (0.7 %) but has spurious low-energy modes, which the element share
alpha removes: by Jensen's inequality on each node's weighted average, J_mu_nod <= J_mu_elem,
so alpha J_mu_elem <= J_mu <= J_mu_elem, and a supported body keeps at least the fraction alpha
of the lecture's mu-channel stiffness in every mode. The same blend (nodal stress times
1 - alpha plus the element's times alpha, default alpha = 0.05) is FEBio's UT4 tetrahedron
(FEBioMech/FEUT4Domain.cpp, after Gee, Dohrmann, Key and Wall 2009); here the element share
is the mu channel's only, so the lambda channel stays fully averaged and does not lock.
alpha = 0.1 was chosen to keep Cook's membrane at 32 x 32 within 2 % (alpha = 0.2: 2.5 %) with
a floor (0.12 to 0.13 of the element energy on the test meshes) four to six times the
unstabilized element's own softest mode (0.020 to 0.032; docs/volumetric.md).
Uniform strains are reproduced (eps_n is then every element's strain), so the patch test holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import scipy.sparse as sp

from softmj.core.fem import cell_dofs, lame_operators
from softmj.core.mesh import Mesh

Volumetric = Literal["standard", "averaged", "nodal"]
VOLUMETRIC: tuple[str, ...] = get_args(Volumetric)

#: alpha, the share of the element's own mu-channel energy in a "nodal" body (module docstring).
NODAL_STABILIZATION = 0.1


def nodal_strain_integrals(
    mesh: Mesh, B: np.ndarray, volumes: np.ndarray, cells: np.ndarray
) -> tuple[sp.csr_matrix, np.ndarray]:
    """S (n_nodes * n_strain, n_dofs) and V_n (n_nodes,) collected from the elements in `cells`.

    (S u)[n * n_strain + k] = sum_{e at n} V_e / (d + 1) (B_e u)_k is node n's share of the
    volume integral of strain component k; V_n its share of the volume. Both are zero at a node
    no flagged element touches.
    """
    corners = mesh.dim + 1
    n_strain = B.shape[1]
    share = np.where(cells, volumes / corners, 0.0)
    # entry (cell, corner, k, dof): row corner_node * n_strain + k, column the cell's dof
    rows = mesh.cells[:, :, None, None] * n_strain + np.arange(n_strain)[None, None, :, None]
    rows = np.broadcast_to(rows, (mesh.n_cells, corners, n_strain, B.shape[2]))
    cols = np.broadcast_to(cell_dofs(mesh)[:, None, None, :], rows.shape)
    data = np.broadcast_to((share[:, None, None] * B)[:, None], rows.shape)
    S = sp.csr_matrix(
        (data.ravel(), (rows.ravel(), cols.ravel())),
        shape=(mesh.n_nodes * n_strain, mesh.n_dofs),
    )
    node_volumes = np.bincount(
        mesh.cells.ravel(), np.repeat(share, corners), minlength=mesh.n_nodes
    )
    return S, node_volumes


def nodal_volume_changes(
    mesh: Mesh, B: np.ndarray, volumes: np.ndarray, cells: np.ndarray
) -> tuple[sp.csr_matrix, np.ndarray]:
    """G (n_nodes, n_dofs) and V_n (n_nodes,) collected from the elements flagged in `cells`.

    (G u)_n is node n's share of the volume change of displacement u [m^3 in 3D]: the trace of
    its strain integral (`nodal_strain_integrals`); V_n its share of the volume.
    """
    S, node_volumes = nodal_strain_integrals(mesh, B, volumes, cells)
    I_lam, _ = lame_operators(mesh.dim)
    trace = sp.kron(sp.eye(mesh.n_nodes), I_lam[:1], format="csr")  # per node: sum of normals
    return (trace @ S).tocsr(), node_volumes


def _inverse_volumes(node_volumes: np.ndarray) -> np.ndarray:
    """1 / V_n where V_n > 0, 0 at the nodes no flagged element touches."""
    inverse = np.zeros_like(node_volumes)
    touched = node_volumes > 0.0
    inverse[touched] = 1.0 / node_volumes[touched]
    return inverse


def averaged_lambda_operator(
    mesh: Mesh, B: np.ndarray, volumes: np.ndarray, cells: np.ndarray
) -> sp.csr_matrix:
    """J_lam_avg = G^T diag(1 / V_n) G over the elements flagged in `cells` (module docstring)."""
    G, node_volumes = nodal_volume_changes(mesh, B, volumes, cells)
    return (G.T @ sp.diags(_inverse_volumes(node_volumes)) @ G).tocsr()


def nodal_mu_operator(
    mesh: Mesh, B: np.ndarray, volumes: np.ndarray, cells: np.ndarray
) -> sp.csr_matrix:
    """J_mu_nod = S^T (diag(1 / V_n) kron I_mu) S over the elements flagged in `cells`.

    The mu channel of the node-based uniform strain element: sum_n V_n eps_n^T I_mu eps_n with
    eps_n = (S u)_n / V_n the node's averaged strain (module docstring).
    """
    S, node_volumes = nodal_strain_integrals(mesh, B, volumes, cells)
    _, I_mu = lame_operators(mesh.dim)
    weight = sp.kron(sp.diags(_inverse_volumes(node_volumes)), I_mu, format="csr")
    return (S.T @ weight @ S).tocsr()


@dataclass(frozen=True, eq=False)
class TraceAverage:
    """The nodal averaging of element scalars behind J_lam_avg (module docstring), made once per
    body: theta_n = sum_{e at n} V_e / (d + 1) s_e / V_n, per region like the operators above.

    A corotational "averaged" body averages its elements' co-rotated volumetric strains with it
    (`softmj.core.corotation_volumetric`), which no fixed matrix G can: G turns with the elements.

    Attributes:
        corner_rows: (n_cells, d + 1) the averaging row of each element corner, one row per
            (region, node) pair the mesh has.
        shares: (n_cells,) V_e / (d + 1), each element's share at each corner [m^3 in 3D].
        row_volumes: (n_rows,) V_n, each row's collected volume (all positive).
        indptr, indices: the CSR structure (n_rows, n_dofs) of a collection matrix such as G,
            whose entry (row of corner a of element e, DOF k of e) is summed into the slot
            entry_slot[e, a, k] of its data (`collection`).
    """

    corner_rows: np.ndarray
    shares: np.ndarray
    row_volumes: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    entry_slot: np.ndarray
    n_dofs: int

    @classmethod
    def of(cls, mesh: Mesh, volumes: np.ndarray) -> TraceAverage:
        keys = mesh.regions.astype(np.int64)[:, None] * mesh.n_nodes + mesh.cells
        _, rows = np.unique(keys, return_inverse=True)
        rows = rows.reshape(mesh.cells.shape)
        shares = volumes / mesh.cells.shape[1]
        row_volumes = np.bincount(rows.ravel(), np.repeat(shares, mesh.cells.shape[1]))
        dofs = cell_dofs(mesh)
        entries = rows[:, :, None].astype(np.int64) * mesh.n_dofs + dofs[:, None, :]
        unique, slot = np.unique(entries.ravel(), return_inverse=True)
        indptr = np.searchsorted(unique // mesh.n_dofs, np.arange(row_volumes.size + 1))
        indices = unique % mesh.n_dofs
        return cls(
            rows, shares, row_volumes, indptr, indices, slot.reshape(entries.shape), mesh.n_dofs
        )

    @property
    def n_rows(self) -> int:
        return int(self.row_volumes.size)

    def nodal(self, scalars: np.ndarray) -> np.ndarray:
        """theta (n_rows,) of element scalars s (n_cells,): each row's volume-weighted mean."""
        corners = self.corner_rows.shape[1]
        collected = np.bincount(
            self.corner_rows.ravel(), np.repeat(self.shares * scalars, corners), self.n_rows
        )
        return collected / self.row_volumes

    def collection(self, entries: np.ndarray) -> sp.csr_matrix:
        """The (n_rows, n_dofs) matrix summing entries[e, a, k] (n_cells, d + 1, nd) at the row
        of element e's corner a and its DOF k: G has entries V_e / (d + 1) tr(B_e)."""
        data = np.bincount(self.entry_slot.ravel(), entries.ravel(), self.indices.size)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_rows, self.n_dofs))

    def smoothed(self, scalars: np.ndarray) -> np.ndarray:
        """Each element's mean over its corners of theta (n_cells,): sum_e V_e a_e smoothed(b)_e
        = sum_n V_n theta_n(a) theta_n(b), the averaged channel's energy form."""
        return self.nodal(scalars)[self.corner_rows].mean(axis=1)
