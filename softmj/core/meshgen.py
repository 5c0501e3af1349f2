"""Mesh generators: the lecture's rectangle, a tetrahedral box, a ring-built disk and cylinder.

Grid numbering is row-major from the lower-left (lower-left-front in 3D) corner, x fastest,
as in the lecture's sample program: node (i, j) of an nx-by-ny grid has index j * nx + i.
Disks are numbered from the centre outward, ring by ring, counter-clockwise from +x.
"""

from __future__ import annotations

from itertools import permutations
from typing import Literal

import numpy as np

from softmj.core.mesh import Mesh
from softmj.core.validate import positive
from softmj.errors import MeshError

Diagonal = Literal["lecture", "other", "alternating", "crossed"]


def _count(value: object, name: str, minimum: int) -> int:
    """`value` as an int >= minimum, else MeshError naming `name`."""
    try:
        number = int(value)  # type: ignore[call-overload]
        exact = number == value and not isinstance(value, bool)
    except (TypeError, ValueError, OverflowError):
        exact = False
    if not exact or number < minimum:
        raise MeshError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return number


def _grid_counts(counts: tuple[int, ...], names: tuple[str, ...]) -> None:
    for count, name in zip(counts, names, strict=True):
        _count(count, f"node count {name}", 2)


def _point(value: object, dim: int, name: str) -> np.ndarray:
    """`value` as a finite float vector of length `dim`, else MeshError naming `name`."""
    try:
        vector = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise MeshError(f"{name} must be {dim} numbers, got {value!r}") from None
    if vector.shape != (dim,) or not np.all(np.isfinite(vector)):
        raise MeshError(f"{name} must be {dim} finite numbers, got {value!r}")
    return vector


def rectangle(
    width: float,
    height: float,
    nx: int,
    ny: int,
    diagonal: Diagonal = "lecture",
    origin: tuple[float, float] = (0.0, 0.0),
) -> Mesh:
    """A width-by-height rectangle [m] with nx-by-ny grid nodes, each square split in triangles.

    Args:
        width: extent along x [m], > 0.
        height: extent along y [m], > 0.
        nx: grid nodes along x, >= 2.
        ny: grid nodes along y, >= 2.
        diagonal: "lecture" splits each square along its lower-right/upper-left diagonal, as the
            lecture's sample does; "other" along lower-left/upper-right; "alternating" switches
            between the two in a checkerboard, which removes the directional bias; "crossed"
            adds a node at each square's centre and splits the square into 4 triangles
            (bottom, right, top, left). Centre nodes are numbered after all nx * ny grid nodes,
            square (i, j) getting nx * ny + j * (nx - 1) + i, so grid numbering is unchanged.
        origin: lower-left corner [m], shape (2,).

    Returns:
        A mesh of 2 (nx - 1)(ny - 1) triangles, or 4 (nx - 1)(ny - 1) when crossed.

    Raises:
        MeshError: a count below 2, a non-positive size, a bad origin or an unknown diagonal.
    """
    _grid_counts((nx, ny), ("nx", "ny"))
    width = positive(width, "rectangle width", MeshError)
    height = positive(height, "rectangle height", MeshError)
    origin_xy = _point(origin, 2, "rectangle origin")
    xs = origin_xy[0] + np.linspace(0.0, width, nx)
    ys = origin_xy[1] + np.linspace(0.0, height, ny)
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
    elif diagonal == "crossed":
        centre = nx * ny + np.arange(len(bl))
        centres = 0.5 * (points[bl] + points[tr])
        cells = np.stack(
            [
                np.stack([bl, br, centre], 1),
                np.stack([br, tr, centre], 1),
                np.stack([tr, tl, centre], 1),
                np.stack([tl, bl, centre], 1),
            ],
            axis=1,
        ).reshape(-1, 3)
        return Mesh(points=np.concatenate([points, centres]), cells=cells)
    else:
        raise MeshError(
            f"diagonal must be 'lecture', 'other', 'alternating' or 'crossed', got {diagonal!r}"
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

    Args:
        size: extents (lx, ly, lz) [m], each > 0.
        counts: grid nodes (nx, ny, nz), each >= 2.
        origin: lower-left-front corner [m], shape (3,).

    Returns:
        A mesh of 6 (nx - 1)(ny - 1)(nz - 1) tetrahedra.

    Raises:
        MeshError: a count below 2, a non-positive size or a bad origin.
    """
    if len(counts) != 3 or len(size) != 3:
        raise MeshError(f"box needs 3 sizes and 3 counts, got size={size}, counts={counts}")
    nx, ny, nz = counts
    _grid_counts((nx, ny, nz), ("nx", "ny", "nz"))
    size = tuple(positive(s, f"box size[{a}]", MeshError) for a, s in enumerate(size))
    origin = tuple(_point(origin, 3, "box origin"))
    axes = [o + np.linspace(0.0, s, n) for o, s, n in zip(origin, size, counts, strict=True)]
    grid = np.meshgrid(*axes, indexing="ij")
    # x fastest: index = (k * ny + j) * nx + i.
    points = np.stack([g.transpose(2, 1, 0).ravel() for g in grid], axis=1)
    i, j, k = (
        a.ravel()
        for a in np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1), indexing="ij")
    )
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


def disk(radius: float, n_rings: int, center: tuple[float, float] = (0.0, 0.0)) -> Mesh:
    """A triangulated disk [m] of roughly uniform element size h = radius / n_rings.

    Node 0 is the centre; ring k = 1..n_rings has 6k nodes at radius k h, evenly spaced
    counter-clockwise from +x, and starts at index 1 + 3k(k - 1). Ring 1 and the centre form
    6 equilateral triangles; between rings k - 1 and k a zipper advances along whichever ring
    has the nearer next edge midpoint (by angle), giving 12k - 6 triangles. The boundary is the
    regular 6 n_rings-gon inscribed in the circle, whose area
    3 n_rings radius^2 sin(pi / (3 n_rings)) the elements sum to.

    Args:
        radius: disk radius [m], > 0.
        n_rings: number of node rings around the centre, >= 1.
        center: disk centre [m], shape (2,).

    Returns:
        A mesh of 1 + 3 n(n + 1) nodes and 6 n^2 triangles, n = n_rings, counter-clockwise.

    Raises:
        MeshError: a non-positive radius, n_rings < 1 or a bad center.
    """
    radius = positive(radius, "disk radius", MeshError)
    n = _count(n_rings, "disk n_rings", 1)
    centre = _point(center, 2, "disk center")
    rings = np.arange(1, n + 1)
    ring_of_node = np.repeat(rings, 6 * rings)
    start = 1 + 3 * rings * (rings - 1)  # first node of each ring
    local = np.arange(1, 1 + 3 * n * (n + 1)) - start[ring_of_node - 1]
    angle = 2.0 * np.pi * local / (6 * ring_of_node)
    r = radius * ring_of_node / n
    ring_points = np.stack([r * np.cos(angle), r * np.sin(angle)], axis=1)
    points = centre + np.concatenate([np.zeros((1, 2)), ring_points])

    j = np.arange(6)
    cells = [np.stack([np.zeros(6, np.int64), 1 + j, 1 + (j + 1) % 6], axis=1)]
    if n > 1:
        k = rings[1:]
        a, b = 6 * (k - 1), 6 * k  # nodes on the inner and outer ring
        inner0, outer0 = start[k - 2], start[k - 1]
        # Steps along the inner ring: edge (i, i+1) at angle (i + 1/2) / a turns; the outer
        # node in use is the number of outer edges whose midpoint comes earlier.
        ring = np.repeat(np.arange(len(k)), a)
        i = np.arange(a.sum()) - np.repeat(np.cumsum(a) - a, a)
        aa, bb = a[ring], b[ring]
        jo = np.clip(-((aa - (2 * i + 1) * bb) // (2 * aa)), 0, bb) % bb
        inner_steps = np.stack(
            [inner0[ring] + (i + 1) % aa, inner0[ring] + i, outer0[ring] + jo], axis=1
        )
        ring = np.repeat(np.arange(len(k)), b)
        j = np.arange(b.sum()) - np.repeat(np.cumsum(b) - b, b)
        aa, bb = a[ring], b[ring]
        ii = np.clip(-((bb - (2 * j + 1) * aa) // (2 * bb)), 0, aa) % aa
        outer_steps = np.stack(
            [outer0[ring] + j, outer0[ring] + (j + 1) % bb, inner0[ring] + ii], axis=1
        )
        cells += [inner_steps, outer_steps]
    return Mesh(points=points, cells=np.concatenate(cells))


def cylinder(
    radius: float,
    height: float,
    n_rings: int,
    n_layers: int,
    center: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Mesh:
    """A cylinder [m] along +z: `disk(radius, n_rings)` extruded into prisms, 3 tetrahedra each.

    Node (layer l, disk node d) has index l * n_disk + d, layer 0 at the base z = center[2].
    Each prism over disk triangle (a < b < c by index), with tops A, B, C, is split into
    (a, b, c, A), (b, c, A, B), (c, A, B, C): on every quad side face the diagonal joins the
    top of the lower-index node to the bottom of the higher-index one, a rule that depends on
    the two shared nodes only, so neighbouring prisms match. Tetrahedra are then ordered
    positively. The elements fill the prism over the inscribed 6 n_rings-gon exactly.

    Args:
        radius: cylinder radius [m], > 0.
        height: extent along z [m], > 0.
        n_rings: node rings of the cross-section disk, >= 1.
        n_layers: element layers along z, >= 1.
        center: centre of the base disk [m], shape (3,).

    Returns:
        A mesh of (n_layers + 1)(1 + 3 n(n + 1)) nodes and 18 n^2 n_layers tetrahedra.

    Raises:
        MeshError: a non-positive radius or height, a count below 1 or a bad center.
    """
    height = positive(height, "cylinder height", MeshError)
    layers = _count(n_layers, "cylinder n_layers", 1)
    base = _point(center, 3, "cylinder center")
    section = disk(radius, n_rings, center=(base[0], base[1]))
    n_disk = section.n_nodes
    zs = base[2] + np.linspace(0.0, height, layers + 1)
    points = np.concatenate(
        [np.tile(section.points, (layers + 1, 1)), np.repeat(zs, n_disk)[:, None]], axis=1
    )
    tri = np.sort(section.cells, axis=1)
    corners = section.points[tri]
    edges = corners[:, 1:] - corners[:, :1]
    clockwise = edges[:, 0, 0] * edges[:, 1, 1] - edges[:, 0, 1] * edges[:, 1, 0] < 0
    offset = (np.arange(layers) * n_disk)[:, None, None]
    a, b, c = (tri[None, :, col] + offset[..., 0] for col in range(3))
    A, B, C = a + n_disk, b + n_disk, c + n_disk
    tets = np.stack(
        [np.stack(t, axis=-1) for t in ((a, b, c, A), (b, c, A, B), (c, A, B, C))], axis=2
    )  # (layers, n_triangles, 3, 4)
    # All three tetrahedra share the sign of the sorted base triangle: swap two nodes if CW.
    flip = np.broadcast_to(clockwise[None, :, None], tets.shape[:3])
    tets[flip] = tets[flip][:, [1, 0, 2, 3]]
    return Mesh(points=points, cells=tets.reshape(-1, 4))
