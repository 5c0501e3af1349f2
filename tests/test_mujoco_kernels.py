"""The compiled per-step kernels of the MuJoCo side (softmj.coupling.mujoco_compiled,
softmj.coupling.exchange_compiled) against their numpy twins in softmj.coupling.mujoco_side
and softmj.coupling.exchange, on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from softmj.coupling.exchange import received_wrenches_numpy
from softmj.coupling.exchange_compiled import received_wrenches
from softmj.coupling.mujoco_side import (
    _DIVERGENCE_INDEX,
    settled,
    settled_numpy,
    write_rows,
    write_rows_numpy,
)


def test_compiled_wrench_writes_equal_their_numpy_twin() -> None:
    rng = np.random.default_rng(4)
    for trial in range(50):
        wrenches = rng.normal(size=(7, 6)) * (rng.random((7, 1)) < 0.5)
        if trial % 5 == 0:
            wrenches[rng.integers(7), rng.integers(6)] = [np.nan, np.inf][trial % 2]
        last = rng.random(7) < 0.5
        start = rng.normal(size=(7, 6))
        written, rows = [], []
        for kernel in (write_rows, write_rows_numpy):
            xfrc, row = start.copy(), np.empty(7, np.bool_)
            ok = kernel(xfrc, wrenches, last, row)
            written.append((ok, xfrc))
            rows.append(row if ok else None)
        assert written[0][0] == written[1][0]
        np.testing.assert_array_equal(written[0][1], written[1][1])
        if written[0][0]:
            np.testing.assert_array_equal(rows[0], rows[1])


def test_compiled_state_check_equals_its_numpy_twin() -> None:
    rng = np.random.default_rng(5)
    for trial in range(50):
        qpos, qvel = rng.normal(size=9) * 10.0 ** rng.integers(0, 308), rng.normal(size=8)
        if trial % 4 == 1:
            qvel[rng.integers(8)] = [np.nan, np.inf, -np.inf][trial % 3]
        counts = np.zeros(int(_DIVERGENCE_INDEX.max()) + 1, np.int32)
        if trial % 6 == 2:
            counts[rng.choice(_DIVERGENCE_INDEX)] = 1
        args = (qpos, qvel, counts, _DIVERGENCE_INDEX)
        assert settled(*args) == settled_numpy(*args)


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_received_wrenches_equal_their_numpy_twin(dim: int) -> None:
    """Contacts (some carrying no force) and held nodes on random bodies of a placed body:
    the same wrenches per MuJoCo body, summed in the same order, and the same counts."""
    rng = np.random.default_rng(dim)
    for _ in range(40):
        n, c, h, nbody = 30, int(rng.integers(0, 12)), int(rng.integers(0, 6)), 5
        forces = rng.normal(size=(c, dim)) * (rng.random((c, 1)) < 0.7)
        nodes, owners = rng.integers(n, size=c), rng.integers(nbody, size=c)
        held, held_owners = rng.choice(n, h, replace=False), rng.integers(nbody, size=h)
        multipliers = rng.normal(size=(h, dim))
        rest, u = rng.normal(size=(n, dim)), rng.normal(size=n * dim) * 1e-2
        frame = np.linalg.qr(rng.normal(size=(3, 3)))[0][:, :dim]
        origin, centres = rng.normal(size=3), rng.normal(size=(nbody, 3))
        arguments = (forces, nodes, owners, held, multipliers, held_owners)
        arguments += (rest, u, frame, origin, centres)
        compiled, plain = received_wrenches(*arguments), received_wrenches_numpy(*arguments)
        np.testing.assert_allclose(compiled[0], plain[0], rtol=1e-13, atol=1e-13)
        np.testing.assert_array_equal(compiled[1], plain[1])
