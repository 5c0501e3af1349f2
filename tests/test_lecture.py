"""The lecture's sample program: a pushed square keeps a dent only if a dashpot sits in series.

Scene (SI units, after the lecture's MATLAB in g-cm-s): a 0.3 m x 0.3 m square, 1 cm thick,
density 1000 kg/m^3, bottom row fixed, the middle top nodes pushed 8 cm down at constant speed
over 1 s (x held too), held 1 s, released at t = 2 s and left until 7 s.

The reference for the residual dent is a closed form. The lecture's Lamé conversion gives both
channels of a Maxwell (or three-element) branch the same relaxation time tau = c / E, so, when
inertia is negligible, the body obeys the correspondence principle: the displacement field is
the elastic field of a unit push times a history factor g(t), and the release (zero force on the
pushed nodes) sets the memory integral to zero. The pushed nodes then keep exactly the viscous
part of a 1D Maxwell element driven by the same ramp-and-hold:

    residual / push = 1 - (tau / T_push) (1 - exp(-T_push / tau)) exp(-T_hold / tau)

which for tau = 2 s is 0.5227, i.e. a dent of -4.1816 cm, independent of the mesh. The
integrator's dent (-4.1826 cm at dt = 1e-3) differs from it by the dynamics around the release,
which the closed form ignores, and by the O(dt) error of backward Euler (2.3e-4 relative at
dt = 1e-3, 4.6e-4 at dt = 2e-3).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from softmj import (
    Body,
    Elastic,
    KelvinVoigt,
    Maxwell,
    Simulation,
    State,
    ThreeElement,
    rectangle,
)

SIZE, THICKNESS, DENSITY = 0.3, 0.01, 1000.0
E, C1, C2, NU = 1e6, 40.0, 2e6, 0.48
PUSH = 0.08  # [m]
T_PUSH, T_HOLD = 1.0, 1.0  # [s]
T_RELEASE = T_PUSH + T_HOLD
T_END = 7.0
#: Pushed nodes (0-based) of the 10x10 and 4x4 grids: 1-based 94-97 and 14-15 in the lecture.
PUSHED = {10: np.arange(93, 97), 4: np.array([13, 14])}
DT = 1e-3

_runs: dict[tuple, tuple[np.ndarray, np.ndarray, Simulation]] = {}


def maxwell_residual(tau: float) -> float:
    """Residual dent / push of a 1D Maxwell element after the lecture's ramp, hold and release."""
    return 1.0 - tau / T_PUSH * -math.expm1(-T_PUSH / tau) * math.exp(-T_HOLD / tau)


def middle_strip(mesh):
    """Region 1 for the triangles whose centroid lies in the middle third of the height.

    That is the middle row of squares of the 4x4 grid and rows 4-6 (of 9) of the 10x10 one.
    """
    centroid_y = mesh.points[mesh.cells].mean(axis=1)[:, 1]
    return mesh.with_regions(((centroid_y > SIZE / 3) & (centroid_y < 2 * SIZE / 3)).astype(int))


MATERIALS: dict[str, Callable[[], object]] = {
    "ThreeElement": lambda: ThreeElement(E=E, c1=C1, c2=C2, nu=NU),
    "Maxwell": lambda: Maxwell(E=E, c=C2, nu=NU),
    # c = 1e3 Pa s. With one nu for spring and dashpot, C = (c / E) K exactly, so a mode of
    # frequency omega decays at the rate c omega^2 / (2 E): 3.2 1/s for the slowest (12.8 Hz
    # on 10x10, 14.3 Hz on 4x4), e^-16 or less over the 5 s after the release.
    "KelvinVoigt": lambda: KelvinVoigt(E=E, c=1e3, nu=NU),
    "Elastic": lambda: Elastic(E=E, nu=NU),
    # The lecture's layered variant: the middle strip has 0.2 E (same viscosities).
    "layered": lambda: {
        0: ThreeElement(E=E, c1=C1, c2=C2, nu=NU),
        1: ThreeElement(E=0.2 * E, c1=C1, c2=C2, nu=NU),
    },
    # Control: 0.2 E and 0.2 c, so every region relaxes with the same tau.
    "layered_same_tau": lambda: {
        0: ThreeElement(E=E, c1=C1, c2=C2, nu=NU),
        1: ThreeElement(E=0.2 * E, c1=0.2 * C1, c2=0.2 * C2, nu=NU),
    },
}


def lecture(
    material: str, n: int = 10, integrator: str = "implicit", dt: float = DT, energy: bool = False
) -> tuple[np.ndarray, np.ndarray, Simulation]:
    """Run the lecture scene once (cached); returns times, mean y of the pushed nodes, sim."""
    key = (material, n, integrator, dt, energy)
    if key not in _runs:
        mesh = rectangle(SIZE, SIZE, n, n)
        if material.startswith("layered"):
            mesh = middle_strip(mesh)
        body = Body(mesh=mesh, material=MATERIALS[material](), density=DENSITY, thickness=THICKNESS)
        sim = Simulation(body, dt=dt, integrator=integrator, energy=energy)
        sim.fix("base", np.arange(n))
        path = ([0.0, T_PUSH, T_RELEASE], [[0.0, 0.0], [0.0, -PUSH], [0.0, -PUSH]])
        sim.prescribe("push", PUSHED[n], path, end=T_RELEASE)
        ys = 2 * PUSHED[n] + 1
        times, dents = [0.0], [0.0]

        def observe(state: State) -> None:
            times.append(state.t)
            dents.append(float(state.u[ys].mean()))

        sim.run(T_END, record=(), record_every=10**9, observe=observe)
        _runs[key] = (np.array(times), np.array(dents), sim)
    return _runs[key]


def last_second(t: np.ndarray, dent: np.ndarray) -> np.ndarray:
    return dent[t >= T_END - 1.0 - 1e-9]


@pytest.mark.parametrize("n", [10, 4])
@pytest.mark.parametrize("material", ["ThreeElement", "Maxwell"])
def test_series_dashpot_leaves_a_residual_dent(material, n):
    t, dent, _ = lecture(material, n)
    held = (t >= T_PUSH - 1e-9) & (t <= T_RELEASE + 1e-9)
    np.testing.assert_allclose(dent[held], -PUSH, rtol=0, atol=1e-9 * PUSH)
    # After the release the dent springs back part of the way and then stays put.
    tau = (C1 + C2) / E if material == "ThreeElement" else C2 / E
    expected = -PUSH * maxwell_residual(tau)
    assert expected == pytest.approx(-0.041816, abs=1e-6)
    assert dent[-1] == pytest.approx(expected, abs=1e-3 * PUSH)
    assert dent[-1] == pytest.approx(-0.0418, abs=1e-4)  # the lecture sample's -4.18 cm
    assert np.ptp(last_second(t, dent)) <= 1e-6 * PUSH


@pytest.mark.parametrize("material", ["ThreeElement", "Maxwell"])
def test_residual_dent_does_not_depend_on_the_mesh(material):
    """Correspondence principle: same tau everywhere, so the 4x4 and 10x10 dents coincide."""
    _, fine, _ = lecture(material, 10)
    _, coarse, _ = lecture(material, 4)
    assert abs(fine[-1] - coarse[-1]) <= 1e-8 * PUSH


def test_residual_dent_converges_with_dt():
    """Backward Euler is first order here: halving dt halves the gap to the closed form."""
    expected = -PUSH * maxwell_residual(C2 / E)
    gaps = [abs(lecture("Maxwell", 4, dt=dt)[1][-1] - expected) for dt in (2e-3, 1e-3)]
    assert gaps[1] < gaps[0] <= 1e-3 * PUSH
    assert gaps[0] / gaps[1] == pytest.approx(2.0, rel=0.05)


@pytest.mark.parametrize("n", [10, 4])
def test_kelvin_voigt_recovers_completely(n):
    """The trapezoidal rule has no numerical damping: the dashpot alone settles the body."""
    t, dent, sim = lecture("KelvinVoigt", n, integrator="trapezoid")
    assert dent[np.searchsorted(t, T_RELEASE - 1e-9)] == pytest.approx(-PUSH, abs=1e-9 * PUSH)
    assert np.abs(last_second(t, dent)).max() <= 1e-6 * PUSH


@pytest.mark.parametrize("n", [10, 4])
def test_elastic_body_vibrates_about_its_rest_shape(n):
    """No damping at all (trapezoid): the dent oscillates with ~0.9 x push amplitude about 0.

    The tolerance on the mean: a sine of amplitude A and frequency f averaged over W seconds
    has |mean| <= A / (pi f W). With A ~ 0.072 m and the dominant f ~ 33 Hz (the second mode;
    36 Hz for 4x4) over W = 1 s
    this is ~7e-4 m, below the 1%-of-push bound used here; the measured means are 3e-4 m
    (10x10) and 3e-5 m (4x4). A residual dent like the Maxwell body's would be 52% of push.
    """
    t, dent, _ = lecture("Elastic", n, integrator="trapezoid")
    window = last_second(t, dent)
    amplitude = 0.5 * np.ptp(window)
    assert amplitude >= 0.5 * PUSH  # still vibrating 5 s after the release: nothing damps it
    assert abs(window.mean()) <= 0.01 * PUSH


def test_elastic_body_under_backward_euler_comes_to_rest_by_numerical_damping():
    """Backward Euler damps the vibration numerically, and the energy account says so.

    Per step a mode of frequency omega shrinks by 1 / sqrt(1 + (omega h)^2): for the slowest
    mode of the 4x4 square (14.3 Hz) at h = 2e-3, a factor 0.984 per step, about e^-40 over the
    5 s after the release; faster modes go faster. There is no dashpot, so every joule the body
    holds at the release must end up as numerical dissipation.
    """
    t, dent, sim = lecture("Elastic", 4, integrator="implicit", dt=2e-3, energy=True)
    assert np.abs(last_second(t, dent)).max() <= 1e-6 * PUSH
    totals = sim.account.totals()
    assert totals["dissipated"] == 0.0
    assert sim.account.balance_error() <= 1e-6
    # All the work the push did is gone into numerical dissipation: nothing is left.
    assert totals["numerical"] == pytest.approx(totals["work"], rel=1e-6)
    assert totals["kinetic"] + totals["stored"] <= 1e-9 * totals["work"]


@pytest.mark.parametrize("n", [10, 4])
def test_layered_body_keeps_a_shallower_dent(n):
    """A soft middle strip (0.2 E, same viscosity) changes the dent: here it gets shallower.

    Why: with the same c2, the soft strip relaxes with tau = c2 / (0.2 E) = 10 s instead of 2 s,
    so during the 1 s hold it converts less of its elastic strain into dashpot strain, and
    springs back more. By the closed form, a body made entirely of either material would keep
    52.3% (tau = 2 s) or 13.9% (tau = 10 s) of the push; the layered body sits in between
    (measured 35.5% on 10x10, 37.3% on 4x4 at 7 s, still creeping back slowly because the two
    layers relax at different rates). The control with 0.2 E and 0.2 c keeps tau = 2 s
    everywhere and, by the correspondence principle, the homogeneous dent (to 5e-13 m).
    """
    t, layered, _ = lecture("layered", n, dt=2e-3)
    _, homogeneous, _ = lecture("ThreeElement", n, dt=2e-3)
    _, same_tau, _ = lecture("layered_same_tau", n, dt=2e-3)
    assert layered[np.searchsorted(t, T_RELEASE - 1e-9)] == pytest.approx(-PUSH, abs=1e-9)
    assert abs(layered[-1] - homogeneous[-1]) >= 0.1 * PUSH
    fast, slow = maxwell_residual(C2 / E), maxwell_residual(C2 / (0.2 * E))
    assert -fast * PUSH < layered[-1] < -slow * PUSH
    assert same_tau[-1] == pytest.approx(homogeneous[-1], abs=1e-8 * PUSH)
