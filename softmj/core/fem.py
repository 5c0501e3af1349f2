"""Linear simplex finite elements, vectorized over cells: gradients, B matrices, J_lam, J_mu, mass.

Following the lecture, strain is in Voigt form with engineering shear, (xx, yy, xy) in 2D and
(xx, yy, zz, yz, zx, xy) in 3D, and the two isotropic connection matrices are

    J_lam = sum_e V_e B_e^T I_lam B_e,   J_mu = sum_e V_e B_e^T I_mu B_e,

with I_lam = ones on the normal block and I_mu = diag(2, ..., 2, 1, ..., 1). V_e is area times
thickness in 2D and volume in 3D. All global matrices share one CSR sparsity pattern (the
node-block pattern of the mesh), so any combination a J_lam + b J_mu + c M is a sum of data
vectors; `SparsePattern.matrix(data)` turns one into a scipy CSR matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from softmj.core.mesh import Mesh


def shape_gradients(mesh: Mesh) -> np.ndarray:
    """Gradients of the P1 shape functions [1/m], shape (n_cells, dim + 1, dim)."""
    corners = mesh.points[mesh.cells]
    edges = np.swapaxes(corners[:, 1:] - corners[:, :1], 1, 2)  # columns are edge vectors
    inverse = np.linalg.inv(edges)  # rows are gradients of the barycentrics 1..dim
    return np.concatenate([-inverse.sum(axis=1, keepdims=True), inverse], axis=1)


def strain_matrices(gradients: np.ndarray) -> np.ndarray:
    """Voigt strain-displacement matrices B, shape (n_cells, 3, 6) in 2D or (n_cells, 6, 12)."""
    n_cells, n_corners, dim = gradients.shape
    n_strain = 3 if dim == 2 else 6
    B = np.zeros((n_cells, n_strain, n_corners, dim))
    for axis in range(dim):
        B[:, axis, :, axis] = gradients[:, :, axis]
    shear_pairs = [(0, 1)] if dim == 2 else [(1, 2), (2, 0), (0, 1)]
    for row, (i, j) in enumerate(shear_pairs, start=dim):
        B[:, row, :, i] = gradients[:, :, j]
        B[:, row, :, j] = gradients[:, :, i]
    return B.reshape(n_cells, n_strain, n_corners * dim)


def lame_operators(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """The lecture's I_lam and I_mu for `dim` dimensions (engineering shear)."""
    n_strain = 3 if dim == 2 else 6
    I_lam = np.zeros((n_strain, n_strain))
    I_lam[:dim, :dim] = 1.0
    I_mu = np.diag([2.0] * dim + [1.0] * (n_strain - dim))
    return I_lam, I_mu


def cell_dofs(mesh: Mesh) -> np.ndarray:
    """Global DOF indices of each element, node-interleaved, shape (n_cells, (dim + 1) * dim)."""
    dim = mesh.dim
    return (mesh.cells[:, :, None] * dim + np.arange(dim)).reshape(mesh.n_cells, -1)


@dataclass(frozen=True, eq=False)
class SparsePattern:
    """The shared CSR pattern of all global matrices and the map from element entries into it."""

    n_dofs: int
    indptr: np.ndarray
    indices: np.ndarray
    entry_slot: np.ndarray  # for each (cell, i, j) element entry, its index in the CSR data

    @classmethod
    def of(cls, mesh: Mesh) -> SparsePattern:
        dofs = cell_dofs(mesh)
        nd = dofs.shape[1]
        rows = np.repeat(dofs, nd, axis=1).ravel()
        cols = np.tile(dofs, (1, nd)).ravel()
        keys = rows * mesh.n_dofs + cols
        unique_keys, slot = np.unique(keys, return_inverse=True)
        unique_rows = unique_keys // mesh.n_dofs
        indptr = np.searchsorted(unique_rows, np.arange(mesh.n_dofs + 1)).astype(np.int64)
        indices = (unique_keys % mesh.n_dofs).astype(np.int64)
        for array in (indptr, indices, slot):
            array.setflags(write=False)
        return cls(mesh.n_dofs, indptr, indices, slot.ravel())

    @property
    def nnz(self) -> int:
        return int(self.indices.size)

    def assemble(self, element_matrices: np.ndarray) -> np.ndarray:
        """Sum element matrices, shape (n_cells, nd, nd), into a CSR data vector (nnz,)."""
        return np.bincount(self.entry_slot, element_matrices.ravel(), minlength=self.nnz)

    def diagonal_slots(self) -> np.ndarray:
        """Index in the CSR data of each diagonal entry, shape (n_dofs,)."""
        rows = np.repeat(np.arange(self.n_dofs), np.diff(self.indptr))
        return np.flatnonzero(rows == self.indices)

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """A CSR matrix on this pattern with the given data vector (nnz,)."""
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_dofs,) * 2)


def element_lame_matrices(
    B: np.ndarray, volumes: np.ndarray, dim: int
) -> tuple[np.ndarray, np.ndarray]:
    """Element V_e B^T I_lam B and V_e B^T I_mu B, each shape (n_cells, nd, nd)."""
    I_lam, I_mu = lame_operators(dim)
    J_lam = np.einsum("e,eki,kl,elj->eij", volumes, B, I_lam, B, optimize=True)
    J_mu = np.einsum("e,eki,kl,elj->eij", volumes, B, I_mu, B, optimize=True)
    return J_lam, J_mu


def element_mass_matrices(volumes: np.ndarray, density: np.ndarray, dim: int) -> np.ndarray:
    """Consistent P1 mass rho V/((n+1)(n+2)) (1 + delta_ij) per component, (n_cells, nd, nd)."""
    n_corners = dim + 1
    scalar = (np.ones((n_corners, n_corners)) + np.eye(n_corners)) / (n_corners * (n_corners + 1))
    block = np.kron(scalar, np.eye(dim))
    return (density * volumes)[:, None, None] * block


def lumped_node_masses(mesh: Mesh, volumes: np.ndarray, density: np.ndarray) -> np.ndarray:
    """Row-sum lumped node masses [kg], shape (n_nodes,): each node gets rho V/(dim+1)."""
    share = np.repeat((density * volumes / (mesh.dim + 1))[:, None], mesh.dim + 1, axis=1)
    return np.bincount(mesh.cells.ravel(), share.ravel(), minlength=mesh.n_nodes)
