"""`softmj bench contact` on its smallest cube in quick mode: finite, positive figures and the
contact counts the geometry implies."""

from __future__ import annotations

import math

import numpy as np

from softmj.bench import contact


def test_the_smallest_case_gives_positive_figures_and_the_geometrys_contacts():
    n = contact.QUICK_SIZES[0]
    result = contact.run(quick=True, sizes=(n,))
    rows = {row["scenario"]: row for row in result["rows"]}
    assert set(rows) == {"pad", "sphere"}
    points = contact.cube(n).mesh.points
    top_face = int(np.sum(np.isclose(points[:, 2], points[:, 2].max())))
    assert rows["pad"]["contacts"] == top_face == n * n  # the pad covers the whole top face
    assert 1 <= rows["sphere"]["contacts"] < top_face  # a patch around the centre
    for row in rows.values():
        assert not row["capped"]
        assert row["n_dofs"] == 3 * n**3
        assert math.isfinite(row["bare_ms"]) and row["bare_ms"] > 0
        for name in ("held", "first"):  # every scenario holds a contact and starts one
            figures = row["classes"][name]
            assert figures["steps"] >= 1
            assert math.isfinite(figures["ms"]) and figures["ms"] > 0
            assert figures["x_bare"] == figures["ms"] / row["bare_ms"]
    assert rows["pad"]["classes"]["first"]["steps"] == 1
    for name in ("grip_start", "grip_end", "constraint"):
        figures = rows["pad"]["classes"][name]
        assert figures["steps"] == 1 and math.isfinite(figures["ms"]) and figures["ms"] > 0
        assert figures["factorizations"] in (0, 1)
    assert "held" in contact.report(result)
