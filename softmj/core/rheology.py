"""Rheology as parallel branches per Lamé channel, and the lecture's named presets.

Every branch acts on the lambda channel (I_lam, volumetric) and the mu channel (I_mu, deviatoric)
with its own pair of constants, exactly as the lecture splits an isotropic operator:

    sigma = sum_branches (lam_b[eps] I_lam + mu_b[eps] I_mu) eps.

Branch kinds (1D laws, applied per channel with that channel's constant):

* `Spring`       sigma = k eps
* `Dashpot`      sigma = c eps'
* `MaxwellBranch`  sigma' = -(k/c) sigma + k eps'                      (lecture, Maxwell)
* `ThreeElementBranch`  sigma' = -k/(c1+c2) sigma + k c2/(c1+c2) eps' + c1 c2/(c1+c2) eps''
  (a Voigt element k || c1 in series with the dashpot c2, lecture's three-element model)

For the solver every material reduces to a *normal form* per channel: one spring constant, one
dashpot constant and a list of Maxwell modes (stiffness, relaxation time). A Maxwell branch is
one mode; a three-element branch is exactly a dashpot beta = c1 c2/(c1+c2) in parallel with a
Maxwell mode of stiffness k c2^2/(c1+c2)^2 and relaxation time (c1+c2)/k (substitute
sigma = beta eps' + q into its law). So a body carries one state vector per distinct relaxation
time and nothing for branches without state.

Constants given as Young's modulus and viscosities are converted to Lamé pairs the lecture's way,
the same Poisson ratio for the elastic and the viscous constants:
lam = nu E / ((1 + nu)(1 - 2 nu)), mu = E / (2 (1 + nu)).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from softmj.core.validate import positive
from softmj.errors import MaterialError


@dataclass(frozen=True, kw_only=True)
class LamePair:
    """A pair of constants for the lambda and mu channels [Pa] (springs) or [Pa s] (dashpots)."""

    lam: float
    mu: float

    def __post_init__(self) -> None:
        for name in ("lam", "mu"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise MaterialError(f"Lamé constant {name} must be a finite number, got {value!r}")
        if self.mu <= 0:
            raise MaterialError(f"Lamé constant mu must be > 0, got {self.mu!r}")
        # The volumetric constant lam + 2 mu / 3 must be positive for a stable 3D material.
        if self.lam + 2.0 * self.mu / 3.0 <= 0:
            raise MaterialError(
                f"Lamé constants need lam + 2 mu / 3 > 0, got lam={self.lam!r}, mu={self.mu!r}"
            )

    def scaled(self, factor: float) -> LamePair:
        return LamePair(lam=self.lam * factor, mu=self.mu * factor)


def lame(modulus: float, nu: float, what: str = "E") -> LamePair:
    """Convert a 1D modulus (Young's [Pa] or a viscosity [Pa s]) and Poisson ratio to Lamé pair."""
    modulus = positive(modulus, what, MaterialError)
    try:
        nu = float(nu)
    except (TypeError, ValueError):
        raise MaterialError(f"nu must be a number, got {nu!r}") from None
    if not (-1.0 < nu < 0.5):
        raise MaterialError(f"nu must be in (-1, 0.5), got {nu!r}")
    return LamePair(
        lam=nu * modulus / ((1.0 + nu) * (1.0 - 2.0 * nu)), mu=modulus / (2.0 * (1.0 + nu))
    )


@dataclass(frozen=True, kw_only=True)
class Spring:
    """Elastic branch: sigma = k eps per channel. k: Lamé pair [Pa]."""

    k: LamePair


@dataclass(frozen=True, kw_only=True)
class Dashpot:
    """Viscous branch: sigma = c eps' per channel. c: Lamé pair [Pa s]."""

    c: LamePair


@dataclass(frozen=True, kw_only=True)
class MaxwellBranch:
    """Spring k in series with dashpot c: sigma' = -(k/c) sigma + k eps'. [Pa], [Pa s]."""

    k: LamePair
    c: LamePair


@dataclass(frozen=True, kw_only=True)
class ThreeElementBranch:
    """Voigt (k || c1) in series with dashpot c2, the lecture's three-element model."""

    k: LamePair
    c1: LamePair
    c2: LamePair


Branch = Spring | Dashpot | MaxwellBranch | ThreeElementBranch


@dataclass(frozen=True)
class Mode:
    """One Maxwell mode of a channel: internal force q' = -q / tau + stiffness * eps'."""

    stiffness: float  # [Pa]
    tau: float  # relaxation time [s]


@dataclass(frozen=True)
class ChannelForm:
    """Normal form of one channel: sigma = spring eps + dashpot eps' + sum of mode forces."""

    spring: float = 0.0
    dashpot: float = 0.0
    modes: tuple[Mode, ...] = ()


def branch_channel_form(branch: Branch, channel: str) -> ChannelForm:
    """The normal form of one branch on channel "lam" or "mu"."""
    if isinstance(branch, Spring):
        return ChannelForm(spring=getattr(branch.k, channel))
    if isinstance(branch, Dashpot):
        return ChannelForm(dashpot=getattr(branch.c, channel))
    if isinstance(branch, MaxwellBranch):
        k, c = getattr(branch.k, channel), getattr(branch.c, channel)
        return ChannelForm(modes=(Mode(k, c / k),)) if k != 0.0 else ChannelForm()
    if isinstance(branch, ThreeElementBranch):
        k = getattr(branch.k, channel)
        c1, c2 = getattr(branch.c1, channel), getattr(branch.c2, channel)
        if k == 0.0:
            return ChannelForm(dashpot=c1 * c2 / (c1 + c2))
        return ChannelForm(
            dashpot=c1 * c2 / (c1 + c2),
            modes=(Mode(k * c2**2 / (c1 + c2) ** 2, (c1 + c2) / k),),
        )
    raise MaterialError(f"unknown branch type {type(branch).__name__}")


@dataclass(frozen=True)
class Material:
    """A rheological material: a parallel list of branches, each acting on both Lamé channels."""

    branches: tuple[Branch, ...]
    name: str = field(default="material")

    def __post_init__(self) -> None:
        branches = tuple(self.branches)
        if not branches:
            raise MaterialError(f"material {self.name!r} needs at least one branch")
        for index, branch in enumerate(branches):
            if not isinstance(branch, Spring | Dashpot | MaxwellBranch | ThreeElementBranch):
                raise MaterialError(
                    f"material {self.name!r} branch {index} is not a rheology branch: {branch!r}"
                )
        object.__setattr__(self, "branches", branches)

    @property
    def has_state(self) -> bool:
        """True if any branch carries an internal variable (a Maxwell mode)."""
        return any(isinstance(b, MaxwellBranch | ThreeElementBranch) for b in self.branches)


def Elastic(E: float, nu: float) -> Material:  # noqa: N802 - named preset
    """Hookean solid: one spring. E [Pa]."""
    return Material((Spring(k=lame(E, nu)),), name="Elastic")


def KelvinVoigt(E: float, c: float, nu: float) -> Material:  # noqa: N802
    """Spring E in parallel with dashpot c (the lecture's viscoelastic model). [Pa], [Pa s]."""
    return Material((Spring(k=lame(E, nu)), Dashpot(c=lame(c, nu, "c"))), name="KelvinVoigt")


def Maxwell(E: float, c: float, nu: float) -> Material:  # noqa: N802
    """Spring E in series with dashpot c: flows under load, keeps residual deformation."""
    return Material((MaxwellBranch(k=lame(E, nu), c=lame(c, nu, "c")),), name="Maxwell")


def ThreeElement(E: float, c1: float, c2: float, nu: float) -> Material:  # noqa: N802
    """The lecture's three-element model: Voigt (E || c1) in series with dashpot c2."""
    branch = ThreeElementBranch(k=lame(E, nu), c1=lame(c1, nu, "c1"), c2=lame(c2, nu, "c2"))
    return Material((branch,), name="ThreeElement")


def StandardLinearSolid(E_inf: float, E1: float, c1: float, nu: float) -> Material:  # noqa: N802
    """Zener solid: spring E_inf in parallel with a Maxwell branch (E1, c1); tau = c1 / E1."""
    spring = Spring(k=lame(E_inf, nu, "E_inf"))
    maxwell = MaxwellBranch(k=lame(E1, nu, "E1"), c=lame(c1, nu, "c1"))
    return Material((spring, maxwell), name="StandardLinearSolid")


def GeneralizedMaxwell(  # noqa: N802
    E_inf: float, terms: Sequence[tuple[float, float]], nu: float
) -> Material:
    """Prony series: spring E_inf (may be 0) plus Maxwell branches (E_i [Pa], tau_i [s])."""
    if not terms:
        raise MaterialError("GeneralizedMaxwell needs at least one (E_i, tau_i) term")
    branches: list[Branch] = []
    if float(E_inf) != 0.0:
        branches.append(Spring(k=lame(E_inf, nu, "E_inf")))
    for index, (E_i, tau_i) in enumerate(terms):
        tau_i = positive(tau_i, f"tau of term {index}", MaterialError)
        k = lame(E_i, nu, f"E of term {index}")
        branches.append(MaxwellBranch(k=k, c=k.scaled(tau_i)))
    return Material(tuple(branches), name="GeneralizedMaxwell")
