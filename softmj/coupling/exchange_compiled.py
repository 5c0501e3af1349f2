"""The wrenches a soft body's step gives the MuJoCo bodies, in one compiled pass (numba).

`received_wrenches` computes what its numpy twin, softmj.coupling.exchange.received_wrenches_numpy
(the record's `carrying`, `to_world` and `wrenches`), computes: the forces of the contacts that
carry one and of the held nodes, mapped to the world, summed per MuJoCo body with their torques
about its centre of mass, and counted. numpy spends about 25 calls of a few microseconds on it
every coupling step (0.05-0.06 ms, a tenth of the bundled grasp-lift's step); compiled it takes
a few microseconds. tests/test_mujoco_kernels.py compares the two.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def received_wrenches(
    forces: np.ndarray,
    nodes: np.ndarray,
    owners: np.ndarray,
    held: np.ndarray,
    multipliers: np.ndarray,
    held_owners: np.ndarray,
    rest: np.ndarray,
    u: np.ndarray,
    frame: np.ndarray,
    origin: np.ndarray,
    centres: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Per MuJoCo body b, [sum f, sum (p - centres[b]) x f] [N, N m] of the world forces f at
    the world points p of the contacts (forces (c, dim) on `nodes`, owned by `owners`; those
    with no nonzero component skipped) then the held nodes (multipliers (h, dim), owned by
    `held_owners`), summed in that order, shape (nbody, 6), and their counts (nbody,).
    Points are origin + frame (rest + u), forces frame f (frame (3, dim))."""
    dim = rest.shape[1]
    received = np.zeros((centres.shape[0], 6))
    counts = np.zeros(centres.shape[0], np.int64)
    c = forces.shape[0]
    f, arm = np.empty(3), np.empty(3)  # one force and its arm, in the world
    for i in range(c + held.size):
        if i < c:
            node, body, source, row = nodes[i], owners[i], forces, i
            carries = False
            for a in range(dim):
                carries = carries or forces[i, a] != 0.0
            if not carries:
                continue
        else:
            node, body, source, row = held[i - c], held_owners[i - c], multipliers, i - c
        for j in range(3):
            f[j] = point = 0.0
            for a in range(dim):
                f[j] += frame[j, a] * source[row, a]
                point += frame[j, a] * (rest[node, a] + u[node * dim + a])
            arm[j] = origin[j] + point - centres[body, j]
        for j in range(3):
            received[body, j] += f[j]
        received[body, 3] += arm[1] * f[2] - arm[2] * f[1]
        received[body, 4] += arm[2] * f[0] - arm[0] * f[2]
        received[body, 5] += arm[0] * f[1] - arm[1] * f[0]
        counts[body] += 1
    return received, counts
