"""The compiled per-step kernels of the MuJoCo side (softmj.coupling.mujoco_compiled) against
their numpy twins in softmj.coupling.mujoco_side, on random inputs."""

from __future__ import annotations

import numpy as np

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
