"""Structured mesh generators: the lecture's rectangle, and a tetrahedral box.

Node numbering is row-major from the lower-left (lower-left-front in 3D) corner, x fastest,
as in the lecture's sample program: node (i, j) of an nx-by-ny grid has index j * nx + i.
"""

from __future__ import annotations

from itertools import permutations
from typing import Literal

import numpy as np

from softmj.core.mesh import Mesh
from softmj.errors import MeshError

Diagonal = Literal["lecture", "other", "alternating"]


def _grid_counts(counts: tuple[int, ...], names: str) -> None:
    for count, name in zip(counts, names, strict=True):
        if int(count) != count or count < 2:
            raise MeshError(f"node count {name} must be an integer >= 2, got {count!r}")


def rectangle(
    width: float,
    height: float,
    nx: int,
    ny: int,
    diagonal: Diagonal = "lecture",
    origin: tuple[float, float] = (0.0, 0.0),
) -> Mesh:
    """A width-by-height rectangle [m] with nx-by-ny nodes, each square split in two triangles.

    Args:
        diagonal: "lecture" splits each square along its lower-right/upper-left diagonal, as the
            lecture's sample does; "other" along lower-left/upper-right; "alternating" switches
            between the two in a checkerboard, which removes the directional bias.
    """
    _grid_counts((nx, ny), ("nx", "ny"))
    if not (width > 0 and height > 0):
        raise MeshError(f"rectangle size must be positive, got width={width}, height={height}")
    xs = origin[0] + np.linspace(0.0, width, nx)
    ys = origin[1] + np.linspace(0.0, height, ny)
    points = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="xy")
    i, j = i.ravel(), j.ravel()
    bl = j * nx + i
    br, tl, tr = bl + 1, bl + nx, bl + nx + 1
    lecture = np.stack([np.stack([bl, br, tl], 1), np.stack([br, tr, tl], 1)], axis=1)
    other = np.stack([np.stack([bl, br, tr], 1), np.stack([bl, tr, tl], 1)], axis=1)
    if diagonal == "lecture":
        use_other = np.zeros(len(bl), bool)
    elif diagonal == "other":
        use_other = np.ones(len(bl), bool)
    elif diagonal == "alternating":
        use_other = (i + j) % 2 == 1
    else:
        raise MeshError(
            f"diagonal must be 'lecture', 'other' or 'alternating', got {diagonal!r}"
        )
    cells = np.where(use_other[:, None, None], other, lecture).reshape(-1, 3)
    return Mesh(points=points, cells=cells)


def box(
    size: tuple[float, float, float],
    counts: tuple[int, int, int],
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Mesh:
    """A box [m] with nx-by-ny-by-nz nodes, each hexahedron split into 6 tetrahedra.

    The split (Kuhn's) runs every tetrahedron along the cube's main diagonal, so neighbouring
    cubes share faces conformingly.
    """
    nx, ny, nz = counts
    _grid_counts((nx, ny, nz), ("nx", "ny", "nz"))
    if not all(s > 0 for s in size):
        raise MeshError(f"box size must be positive, got {size}")
    axes = [o + np.linspace(0.0, s, n) for o, s, n in zip(origin, size, counts, strict=True)]
    grid = np.meshgrid(*axes, indexing="ij")
    # x fastest: index = (k * ny + j) * nx + i.
    points = np.stack([g.transpose(2, 1, 0).ravel() for g in grid], axis=1)
    i, j, k = (a.ravel() for a in np.meshgrid(
        np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1), indexing="ij"
    ))
    base = (k * ny + j) * nx + i
    step = np.array([1, nx, nx * ny])
    cells = []
    for perm in permutations(range(3)):
        a, b, _ = perm
        tet = [base, base + step[a], base + step[a] + step[b], base + step.sum()]
        parity = np.linalg.det(np.eye(3)[list(perm)])
        if parity < 0:
            tet[1], tet[2] = tet[2], tet[1]
        cells.append(np.stack(tet, axis=1))
    return Mesh(points=points, cells=np.concatenate(cells))
