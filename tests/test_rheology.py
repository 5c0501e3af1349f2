"""Closed-form relaxation, creep and recovery of every preset on a homogeneous FE bar.

The simulations are `examples/rheology_bar.py`: a 3D box on roller supports, quasi-static, so the
stress is uniaxial and uniform and the FE response must be the preset's 1D law (every branch
shares one Poisson ratio). The closed forms below are derived here, by hand, from each preset's
1D law (the three-element model from the lecture's ODE), independently of the code's normal
form. They are written for ramp-then-hold histories as superpositions of ramps: an input whose
rate changes by dr_k at t_k answers with sum_k dr_k U(t - t_k), U the response to a unit-rate
ramp started at 0 (U = 0 for t <= 0), because the laws are linear and time invariant.

Errors are relative to the largest magnitude of the exact history,
max_t |sim - exact| / max_t |exact|, taken at every step unless a test says otherwise.

What the implicit integrator promises and what is measured (dt in s; relaxation times ~1 s):

* relaxation (strain driven), backward Euler: exact to round-off at any dt (< 1e-12 at dt =
  0.1, 0.02, 0.004), because the displacement really is linear over each step.
* creep and recovery (stress driven), trapezoid (theta = 1/2): second order; <= 1e-6 at every
  step needs dt = 1e-3 (tested at 1e-3 and 5e-4; 2.5e-3 gives up to 3.5e-6). Backward Euler
  is first order for the presets whose normal form has a dashpot (KelvinVoigt, ThreeElement)
  and, measured, second order for those made of springs and Maxwell modes only (Maxwell, SLS,
  GeneralizedMaxwell): the modes are integrated exactly for a linear displacement and
  balanced at the step end, leaving an O(dt^3) local error. So Maxwell creep under a ramp is
  *not* exact (only while the stress is held): 2e-4, 8.6e-6, 3.4e-7 at dt = 0.1, 0.02, 0.004.
* a load applied as a step at t = 0: backward Euler only sees f(t_1), so a step and a ramp
  over the first step give identical results, and the error against the true step response
  is the O(dt) difference between the two. The trapezoid sees the step at full size in the
  first step while u(0) = 0, an inconsistent start for a quasi-static body with Maxwell
  modes: the strain then rings (2 sigma0/E, 0, 2 sigma0/E, ...) at every dt; see the xfail.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import math
import pathlib
import re

import numpy as np
import pytest

from softmj.core.rheology import (
    Elastic,
    GeneralizedMaxwell,
    KelvinVoigt,
    Maxwell,
    StandardLinearSolid,
    ThreeElement,
    lame,
)
from softmj.errors import MaterialError, SoftMJError


def _load_example():
    path = pathlib.Path(__file__).resolve().parents[1] / "examples" / "rheology_bar.py"
    spec = importlib.util.spec_from_file_location("rheology_bar_example", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bar = _load_example()
PRESETS = list(bar.PRESETS)
SIGMA0, EPS0, T_RAMP, T_UNLOAD = bar.SIGMA0, bar.EPS0, bar.T_RAMP, bar.T_UNLOAD


# --- closed forms -------------------------------------------------------------------------


def gm_creep_poles(p: dict) -> tuple[tuple[float, float], tuple[float, float]]:
    """Poles p_k and coefficients c_k of the 2-term generalized Maxwell creep (see below).

    Relaxation law in Laplace form: sigma = Q(s) eps, Q = E_inf + sum_i E_i s / (s + 1/tau_i)
    = N(s) / D(s), D = (s + 1/tau_1)(s + 1/tau_2), N = E0 s^2 + b s + E_inf / (tau_1 tau_2),
    E0 = E_inf + E_1 + E_2, b = E_inf (1/tau_1 + 1/tau_2) + E_1/tau_2 + E_2/tau_1. For a
    unit-rate stress ramp, eps = D / (s^2 N) = 1/(E_inf s^2) + b0/s + sum_k c_k / (s - p_k) with
    N's two real negative roots p_k and c_k = D(p_k) / (E0 p_k^2 (p_k - p_j)).
    """
    E_inf = p["E_inf"]
    (E1, tau1), (E2, tau2) = p["terms"]
    E0 = E_inf + E1 + E2
    b = E_inf * (1 / tau1 + 1 / tau2) + E1 / tau2 + E2 / tau1
    c = E_inf / (tau1 * tau2)
    disc = math.sqrt(b * b - 4 * E0 * c)
    roots = ((-b - disc) / (2 * E0), (-b + disc) / (2 * E0))

    def D(s: float) -> float:
        return (s + 1 / tau1) * (s + 1 / tau2)

    coefficients = tuple(D(pk) / (E0 * pk**2 * (pk - roots[1 - k])) for k, pk in enumerate(roots))
    return roots, coefficients


def relaxation_unit(preset: str, p: dict, t: np.ndarray) -> np.ndarray:
    """Stress [Pa] for the strain ramp eps = t (unit rate) from rest, t [s]; 0 for t <= 0.

    A dashpot term eta eps' counts with its left limit at a kink (the stress of the step that
    ends there), which is what a step-end state reports.
    """
    t = np.asarray(t, float)
    out = np.zeros_like(t)
    on = t > 0
    s = t[on]
    if preset == "Elastic":  # sigma = E eps
        out[on] = p["E"] * s
    elif preset == "KelvinVoigt":  # sigma = E eps + c eps'
        out[on] = p["E"] * s + p["c"]
    elif preset == "Maxwell":  # sigma' + (E/c) sigma = E eps'  ->  c (1 - exp(-E t / c))
        out[on] = p["c"] * -np.expm1(-p["E"] * s / p["c"])
    elif preset == "StandardLinearSolid":  # E_inf eps + Maxwell (E1, c1)
        out[on] = p["E_inf"] * s + p["c1"] * -np.expm1(-p["E1"] * s / p["c1"])
    elif preset == "GeneralizedMaxwell":  # E_inf eps + sum of Maxwell (E_i, tau_i)
        out[on] = p["E_inf"] * s + sum(E * tau * -np.expm1(-s / tau) for E, tau in p["terms"])
    elif preset == "ThreeElement":
        # Lecture: sigma' + a sigma = b eps' + beta eps'', a = E/(c1+c2), b = E c2/(c1+c2),
        # beta = c1 c2/(c1+c2). With eps' = 1 from t = 0+, eps'' = delta(t): sigma jumps to
        # beta at 0+, then sigma' + a sigma = b, so sigma = b/a + (beta - b/a) exp(-a t), b/a = c2.
        E, c1, c2 = p["E"], p["c1"], p["c2"]
        a, beta = E / (c1 + c2), c1 * c2 / (c1 + c2)
        out[on] = c2 + (beta - c2) * np.exp(-a * s)
    else:
        raise KeyError(preset)
    return out


def creep_unit(preset: str, p: dict, t: np.ndarray) -> np.ndarray:
    """Strain [-] for the stress ramp sigma = t (unit rate, Pa/s) from rest; 0 for t <= 0.

    This is K(t) = integral_0^t J, J the creep compliance.
    """
    t = np.asarray(t, float)
    out = np.zeros_like(t)
    on = t > 0
    s = t[on]
    if preset == "Elastic":
        out[on] = s / p["E"]
    elif preset == "KelvinVoigt":  # c eps' + E eps = t  ->  t/E - (c/E^2)(1 - exp(-E t/c))
        E, c = p["E"], p["c"]
        out[on] = s / E - c / E**2 * -np.expm1(-E * s / c)
    elif preset == "Maxwell":  # eps' = sigma'/E + sigma/c
        out[on] = s / p["E"] + s**2 / (2 * p["c"])
    elif preset == "ThreeElement":
        # Lecture ODE with sigma = t: beta y' + b y = 1 + a t for y = eps'. sigma is continuous
        # at 0, so eps' is too: y(0) = 0. Particular y = 1/E + t/c2 (a/b = 1/c2,
        # (1 - beta/c2)/b = 1/E), homogeneous exp(-(b/beta) t) = exp(-E t/c1):
        # y = (1 - exp(-E t/c1))/E + t/c2, integrated from eps(0) = 0.
        E, c1, c2 = p["E"], p["c1"], p["c2"]
        out[on] = s / E - c1 / E**2 * -np.expm1(-E * s / c1) + s**2 / (2 * c2)
    elif preset == "StandardLinearSolid":
        # Laplace: sigma = (E0 s + E_inf/tau1)/(s + 1/tau1) eps, E0 = E_inf + E1, tau1 = c1/E1:
        # J = 1/E_inf - (1/E_inf - 1/E0) exp(-t/tau_c), retardation tau_c = E0 tau1 / E_inf.
        E_inf, E1, c1 = p["E_inf"], p["E1"], p["c1"]
        E0 = E_inf + E1
        tau_c = c1 * E0 / (E1 * E_inf)
        out[on] = s / E_inf - (1 / E_inf - 1 / E0) * tau_c * -np.expm1(-s / tau_c)
    elif preset == "GeneralizedMaxwell":
        roots, coefficients = gm_creep_poles(p)
        value = s / p["E_inf"]
        for pk, ck in zip(roots, coefficients, strict=True):
            value = value + ck * np.expm1(pk * s)
        out[on] = value
    else:
        raise KeyError(preset)
    return out


def kinks(test: str, rate: float, t_ramp: float, t_unload: float) -> list[tuple[float, float]]:
    """(time [s], change of input rate) of the ramp-hold(-unload) history."""
    if test in ("relaxation", "creep"):
        return [(0.0, rate), (t_ramp, -rate)]
    return [(0.0, rate), (t_ramp, -rate), (t_unload, -rate), (t_unload + t_ramp, rate)]


def exact(preset: str, test: str, t: np.ndarray, t_ramp: float = T_RAMP) -> np.ndarray:
    """Closed-form stress [Pa] (relaxation) or strain [-] (creep, recovery) at times t [s]."""
    p = bar.PARAMETERS[preset]
    unit = relaxation_unit if test == "relaxation" else creep_unit
    amplitude = EPS0 if test == "relaxation" else SIGMA0
    t = np.asarray(t, float)
    return sum(
        r * unit(preset, p, t - t0) for t0, r in kinks(test, amplitude / t_ramp, t_ramp, T_UNLOAD)
    )


def step_creep(preset: str, t: np.ndarray) -> np.ndarray:
    """Strain for a stress step sigma0 at t = 0+: sigma0 J(t) = sigma0 dK/dt (K analytic)."""
    p = bar.PARAMETERS[preset]
    t = np.asarray(t, float)
    if preset == "KelvinVoigt":
        J = -np.expm1(-p["E"] * t / p["c"]) / p["E"]
    elif preset == "Maxwell":
        J = 1 / p["E"] + t / p["c"]
    elif preset == "ThreeElement":
        J = -np.expm1(-p["E"] * t / p["c1"]) / p["E"] + t / p["c2"]
    elif preset == "StandardLinearSolid":
        E0 = p["E_inf"] + p["E1"]
        tau_c = p["c1"] * E0 / (p["E1"] * p["E_inf"])
        J = 1 / p["E_inf"] - (1 / p["E_inf"] - 1 / E0) * np.exp(-t / tau_c)
    else:
        raise KeyError(preset)
    return np.where(t > 0, SIGMA0 * J, 0.0)


# --- simulations (cached: several tests read one run) --------------------------------------


@functools.cache
def simulate(
    preset: str, test: str, dt: float, integrator: str, until: float, t_ramp: float = T_RAMP
) -> dict:
    """The example's run at every step up to `until` [s], as arrays.

    "times" are the nominal step times n dt rounded to 1e-12 s, so a closed form evaluated there
    sees a kink exactly at a step end (and takes its left limit, as the step-end state does);
    the accumulated simulation clock agrees with them to 1e-9 s.
    """
    n = int(round(until / dt))
    times = np.round(np.arange(n + 1) * dt, 12)
    result = bar.run(preset, test, times, dt, integrator=integrator, t_ramp=t_ramp)
    out = {k: np.array(v) if isinstance(v, list) else v for k, v in result.items()}
    assert np.abs(out["times"] - times).max() < 1e-9
    out["times"] = times
    return out


def error(preset: str, test: str, dt: float, integrator: str, until: float) -> float:
    result = simulate(preset, test, dt, integrator, until)
    driven = "stress" if test == "relaxation" else "strain"
    reference = exact(preset, test, result["times"])
    return float(np.abs(result[driven] - reference).max() / np.abs(reference).max())


def observed_orders(errors: list[float], ratio: float = 2.0) -> np.ndarray:
    errors = np.asarray(errors)
    return np.log(errors[:-1] / errors[1:]) / math.log(ratio)


# --- relaxation ---------------------------------------------------------------------------


@pytest.mark.parametrize("dt", [0.1, 0.02, 0.004])
@pytest.mark.parametrize("preset", PRESETS)
def test_relaxation_is_exact_at_any_dt(preset, dt):
    """Strain ramp to eps0 over 0.2 s, held to 3 s; backward Euler; kinks on step boundaries.

    The displacement is linear over every step, so the exponential modes and the dashpot rate
    are exact: the error is round-off (measured <= 3e-14) at every dt.
    """
    assert error(preset, "relaxation", dt, "implicit", 3.0) <= 1e-12


@pytest.mark.parametrize("preset", PRESETS)
def test_bar_is_uniaxial_and_uniform(preset):
    """Every element carries the same strain and the lateral strain is -nu times the axial one,
    so the 3D body is the 1D law (shared Poisson ratio in every branch)."""
    for test, integrator, dt in (("relaxation", "implicit", 0.02), ("recovery", "trapezoid", 1e-3)):
        result = simulate(preset, test, dt, integrator, 3.0 if test == "relaxation" else 2.5)
        scale = np.abs(result["strain"]).max()
        assert result["nonuniformity"] <= 1e-12 * scale
        np.testing.assert_allclose(
            result["lateral_strain"], -bar.NU * result["strain"], rtol=0, atol=1e-12 * scale
        )


def test_three_element_relaxation_jumps_by_the_series_viscosity():
    """The lecture ODE's eps'' term: the stress jumps by beta eps' = c1 c2/(c1+c2) r at the
    start and end of the strain ramp; the FE body shows the drop at t_ramp within one step."""
    p = bar.PARAMETERS["ThreeElement"]
    beta, rate, dt = p["c1"] * p["c2"] / (p["c1"] + p["c2"]), EPS0 / T_RAMP, 1e-3
    stress = simulate("ThreeElement", "relaxation", dt, "implicit", 0.5)["stress"]
    n = int(round(T_RAMP / dt))
    smooth_change = abs(stress[n - 1] - stress[n - 2])  # the O(dt) change of the smooth part
    assert stress[n] - stress[n + 1] == pytest.approx(beta * rate, abs=3 * smooth_change)
    assert stress[1] == pytest.approx(beta * rate, rel=1e-2)  # rises from 0 in one step


# --- creep and recovery -------------------------------------------------------------------


@pytest.mark.parametrize("dt", [1e-3, 5e-4])
@pytest.mark.parametrize("preset", PRESETS)
def test_creep_matches_closed_form_with_trapezoid(preset, dt):
    """Stress ramp to sigma0 over 0.2 s, held to 1.5 s; theta = 1/2 (second order).

    dt = 2.5e-3 is not enough (Maxwell 2.2e-6, GeneralizedMaxwell 2.9e-6 at the worst step);
    dt = 1e-3 is: measured <= 4.6e-7 for every preset (<= 1.2e-7 at 5e-4).
    """
    assert error(preset, "creep", dt, "trapezoid", 1.5) <= 1e-6


@pytest.mark.parametrize("dt", [1e-3, 5e-4])
@pytest.mark.parametrize("preset", PRESETS)
def test_recovery_matches_closed_form_with_trapezoid(preset, dt):
    """Stress ramp to sigma0 over [0, 0.2], held to 1.0, ramped to 0 over [1.0, 1.2], zero to
    2.5 s; theta = 1/2: measured <= 5.6e-7 at dt = 1e-3 and <= 1.4e-7 at 5e-4 (3.5e-6 at 2.5e-3).
    """
    assert error(preset, "recovery", dt, "trapezoid", 2.5) <= 1e-6


CREEP_ORDER_BACKWARD_EULER = {
    # a dashpot balanced at the step end with the step's mean rate: first order
    "KelvinVoigt": 1.0,
    "ThreeElement": 1.0,
    # springs + exact exponential modes only: measured second order
    "Maxwell": 2.0,
    "StandardLinearSolid": 2.0,
    "GeneralizedMaxwell": 2.0,
}


@pytest.mark.parametrize("preset", list(CREEP_ORDER_BACKWARD_EULER))
def test_creep_error_order_backward_euler(preset):
    """Observed order of backward Euler ("implicit") creep from dt = 0.02, 0.01, 0.005 (creep to
    1 s, all steps): 1 with a dashpot in the normal form, 2 without (see module docstring)."""
    errors = [error(preset, "creep", dt, "implicit", 1.0) for dt in (0.02, 0.01, 0.005)]
    orders = observed_orders(errors)
    assert np.all(np.abs(orders - CREEP_ORDER_BACKWARD_EULER[preset]) < 0.15), (errors, orders)


@pytest.mark.parametrize("preset", list(CREEP_ORDER_BACKWARD_EULER))
def test_creep_error_order_trapezoid(preset):
    """Observed order of the trapezoid ("trapezoid") creep from dt = 0.01, 0.005, 0.0025: 2.

    With Maxwell modes its error alternates in sign from step to step (it is not L-stable and a
    mode balanced at the midpoint is an algebraic relation), so odd steps carry most of it; the
    amplitude still falls as dt^2.
    """
    errors = [error(preset, "creep", dt, "trapezoid", 1.0) for dt in (0.01, 0.005, 0.0025)]
    orders = observed_orders(errors)
    assert np.all(np.abs(orders - 2.0) < 0.15), (errors, orders)


@pytest.mark.parametrize("integrator", ["implicit", "trapezoid"])
def test_elastic_creep_is_exact(integrator):
    """A spring has no history: both theta rules give sigma/E at every step."""
    assert error("Elastic", "creep", 0.05, integrator, 1.0) <= 1e-12


# --- a load applied as a step -------------------------------------------------------------

STEP_PRESETS = ["KelvinVoigt", "Maxwell", "StandardLinearSolid", "ThreeElement"]


@pytest.mark.parametrize("preset", STEP_PRESETS)
def test_backward_euler_sees_a_step_load_as_a_ramp_over_the_first_step(preset):
    """A creep load switched on at t = 0 (f = sigma0 for t >= 0) under backward Euler.

    Only f(t_1) enters the first step, so the run is identical to a ramp over [0, dt]. The error
    against the true step response sigma0 J(t) is the O(dt) gap between a step and that ramp;
    it falls at order 1 and vanishes as dt -> 0 (observed at t = 0.1, 0.2, ..., 1 s).
    """
    errors = []
    for dt in (0.02, 0.01, 0.005):
        step = simulate(preset, "creep", dt, "implicit", 1.0, t_ramp=0.0)
        ramp = simulate(preset, "creep", dt, "implicit", 1.0, t_ramp=dt)
        np.testing.assert_array_equal(step["strain"], ramp["strain"])
        every = int(round(0.1 / dt))
        t, strain = step["times"][every::every], step["strain"][every::every]
        reference = step_creep(preset, t)
        errors.append(float(np.abs(strain - reference).max() / np.abs(reference).max()))
    orders = observed_orders(errors)
    assert np.all(np.abs(orders - 1.0) < 0.1), (errors, orders)
    assert errors[-1] < 2e-3


@pytest.mark.parametrize(
    "preset",
    [
        "KelvinVoigt",
        "ThreeElement",
        pytest.param(
            "Maxwell",
            marks=pytest.mark.xfail(
                strict=True,
                reason="core: Implicit(theta=0.5) quasi-static with a Maxwell mode rings "
                "(strain 2 sigma0/E, 0, 2 sigma0/E, ...) after a load step at t=0 at any dt",
            ),
        ),
        pytest.param(
            "StandardLinearSolid",
            marks=pytest.mark.xfail(
                strict=True,
                reason="core: Implicit(theta=0.5) quasi-static with a Maxwell mode rings "
                "after a load step at t=0; the error (~60%) does not fall with dt",
            ),
        ),
    ],
)
def test_trapezoid_step_load_converges_to_the_step_response(preset):
    """A creep load switched on at t = 0 under the trapezoid: f(0) = sigma0 enters the first
    step at full size, so it is a true step; the error against sigma0 J(t) at every step should
    fall as dt -> 0. It does for KelvinVoigt and ThreeElement (a dashpot in parallel makes the
    start consistent); with a bare Maxwell mode in quasi-static balance it does not."""
    errors = []
    for dt in (0.01, 0.005):
        result = simulate(preset, "creep", dt, "trapezoid", 1.0, t_ramp=0.0)
        reference = step_creep(preset, result["times"])
        errors.append(
            float(np.abs(result["strain"] - reference)[1:].max() / np.abs(reference).max())
        )
    assert errors[-1] < 1e-3 and errors[-1] < 0.5 * errors[0], errors


# --- recovery: what is left after the load is removed --------------------------------------

RESIDUAL = {  # lim t->inf of the recovery strain for sigma0 held over [0, t_unload + t_ramp]
    # the area under sigma(t) is sigma0 t_unload; a series dashpot keeps its share for good
    "Elastic": 0.0,
    "KelvinVoigt": 0.0,
    "StandardLinearSolid": 0.0,
    "GeneralizedMaxwell": 0.0,
    "Maxwell": SIGMA0 * T_UNLOAD / bar.PARAMETERS["Maxwell"]["c"],
    "ThreeElement": SIGMA0 * T_UNLOAD / bar.PARAMETERS["ThreeElement"]["c2"],
}


@pytest.mark.parametrize("preset", PRESETS)
def test_recovery_residual(preset):
    """After unloading, Maxwell and ThreeElement keep a residual strain sigma0 t_unload / c
    (their series dashpot); Elastic, KelvinVoigt, SLS and GeneralizedMaxwell recover fully.

    The closed forms tend to RESIDUAL (checked at t = 200 s); the FE run (trapezoid, dt = 1e-3)
    follows the closed form through the decay (that is the recovery test above) and, where the
    decay is one exponential, decays at its rate: exp(-t E/c) for KelvinVoigt, exp(-t/tau_c)
    for SLS, exp(-t E/c1) towards the residual for ThreeElement.
    """
    p = bar.PARAMETERS[preset]
    result = simulate(preset, "recovery", 1e-3, "trapezoid", 2.5)
    t, strain = result["times"], result["strain"]
    peak = np.abs(strain).max()
    residual = RESIDUAL[preset]
    assert exact(preset, "recovery", [200.0])[0] == pytest.approx(residual, abs=1e-9 * peak)
    free = t >= T_UNLOAD + T_RAMP - 1e-9
    if residual:
        assert residual > 0.1 * peak
        assert np.all(strain[free] > 0.9 * residual)
    if preset == "Elastic":
        assert np.abs(strain[free]).max() <= 1e-12 * peak
    elif preset == "Maxwell":
        np.testing.assert_allclose(strain[free], residual, rtol=0, atol=1e-6 * peak)
    else:
        assert np.all(np.diff(strain[free]) < 0)  # decays monotonically towards the residual
    tau = retardation_time(preset, p)
    if tau is not None:
        i, j = np.flatnonzero(free)[0], len(t) - 1
        ratio = (strain[j] - residual) / (strain[i] - residual)
        assert ratio == pytest.approx(math.exp(-(t[j] - t[i]) / tau), rel=1e-4)


def retardation_time(preset: str, p: dict) -> float | None:
    """The single time constant [s] of free recovery, for the presets that have one."""
    if preset == "KelvinVoigt":
        return p["c"] / p["E"]
    if preset == "ThreeElement":  # the Voigt element relaxes; the series dashpot stays put
        return p["c1"] / p["E"]
    if preset == "StandardLinearSolid":
        return p["c1"] * (p["E_inf"] + p["E1"]) / (p["E1"] * p["E_inf"])
    return None


def test_generalized_maxwell_creep_compliance_limits():
    """The GM creep closed form starts at J(0) = 1/(E_inf + sum E_i) (J = K', analytic:
    1/E_inf + sum c_k p_k) and grows at the rate 1/E_inf at late times."""
    p = bar.PARAMETERS["GeneralizedMaxwell"]
    roots, coefficients = gm_creep_poles(p)
    assert all(pk < 0 for pk in roots)
    j0 = 1 / p["E_inf"] + sum(ck * pk for pk, ck in zip(roots, coefficients, strict=True))
    E0 = p["E_inf"] + sum(E for E, _ in p["terms"])
    assert j0 == pytest.approx(1 / E0, rel=1e-12)
    far = creep_unit("GeneralizedMaxwell", p, [1e4, 1e4 + 1])
    assert far[1] - far[0] == pytest.approx(1 / p["E_inf"], rel=1e-9)


# --- parameters ---------------------------------------------------------------------------


@pytest.mark.parametrize("E, nu", [(1.0e5, 0.3), (2.5e6, 0.0), (7.0, 0.49), (3.0e3, -0.5)])
def test_lame_matches_the_lecture_formulas(E, nu):
    """lam = nu E / ((1 + nu)(1 - 2 nu)), mu = E / (2 (1 + nu)); and back: E = mu (3 lam + 2 mu)
    / (lam + mu), nu = lam / (2 (lam + mu)), the uniaxial modulus and ratio of that pair."""
    pair = lame(E, nu)
    assert pair.lam == pytest.approx(nu * E / ((1 + nu) * (1 - 2 * nu)), rel=1e-14, abs=0)
    assert pair.mu == pytest.approx(E / (2 * (1 + nu)), rel=1e-14)
    lam, mu = pair.lam, pair.mu
    assert mu * (3 * lam + 2 * mu) / (lam + mu) == pytest.approx(E, rel=1e-12)
    assert lam / (2 * (lam + mu)) == pytest.approx(nu, rel=1e-12, abs=1e-15)


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "make, text",
    [
        (lambda: lame(1e5, 0.5), "nu must be in (-1, 0.5), got 0.5"),
        (lambda: lame(1e5, 0.7), "got 0.7"),
        (lambda: lame(1e5, -1.0), "got -1.0"),
        (lambda: lame(1e5, -1.5), "got -1.5"),
        (lambda: lame(1e5, NAN), "got nan"),
        (lambda: lame(0.0, 0.3), "E must be > 0, got 0.0"),
        (lambda: lame(-2.0, 0.3), "E must be > 0, got -2.0"),
        (lambda: lame(NAN, 0.3), "E must be finite, got nan"),
        (lambda: lame(INF, 0.3), "E must be finite, got inf"),
        (lambda: Elastic(1e5, 0.5), "got 0.5"),
        (lambda: Elastic(-1e5, 0.3), "got -100000.0"),
        (lambda: KelvinVoigt(1e5, 0.0, 0.3), "c must be > 0, got 0.0"),
        (lambda: KelvinVoigt(1e5, NAN, 0.3), "c must be finite, got nan"),
        (lambda: Maxwell(1e5, -3.0, 0.3), "c must be > 0, got -3.0"),
        (lambda: ThreeElement(1e5, 0.0, 1e5, 0.3), "c1 must be > 0, got 0.0"),
        (lambda: ThreeElement(1e5, 1e5, -1.0, 0.3), "c2 must be > 0, got -1.0"),
        (lambda: ThreeElement(1e5, 1e5, 1e5, 0.5), "got 0.5"),
        (lambda: StandardLinearSolid(0.0, 1e5, 1e5, 0.3), "E_inf must be > 0, got 0.0"),
        (lambda: StandardLinearSolid(1e5, 1e5, 0.0, 0.3), "c1 must be > 0, got 0.0"),
        (lambda: GeneralizedMaxwell(1e5, [(1e5, 0.0)], 0.3), "tau of term 0 must be > 0, got 0.0"),
        (
            lambda: GeneralizedMaxwell(1e5, [(1e5, 1.0), (-1.0, 1.0)], 0.3),
            "E of term 1 must be > 0",
        ),
        (lambda: GeneralizedMaxwell(1e5, [(1e5, 1.0)], 0.5), "got 0.5"),
    ],
)
def test_bad_parameters_raise_material_error_naming_the_value(make, text):
    with pytest.raises(MaterialError, match=re.escape(text)) as info:
        make()
    assert isinstance(info.value, SoftMJError)


# --- the example's command line -----------------------------------------------------------


def test_example_main_prints_one_json_object_last(capsys):
    argv = ["--preset", "Maxwell", "--test", "relaxation", "--times", "0", "0.2", "1"]
    assert bar.main([*argv, "--dt", "0.05", "--json"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(last)
    assert result["preset"] == "Maxwell" and result["test"] == "relaxation"
    np.testing.assert_allclose(
        result["stress"], exact("Maxwell", "relaxation", [0.0, 0.2, 1.0]), rtol=1e-12
    )


def test_example_refuses_times_off_the_step_grid():
    with pytest.raises(ValueError, match="not a whole number of steps"):
        bar.run("Elastic", "creep", [0.015], 0.01)
    with pytest.raises(ValueError, match="unknown preset"):
        bar.run("Bingham", "creep", [0.0], 0.01)
