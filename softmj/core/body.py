"""A soft body: mesh + materials per region + density, compiled once into the operators it needs.

`Body` is immutable. On construction it computes, vectorized over elements, the per-region
connection matrices J_lam^r and J_mu^r (as data vectors on one shared CSR pattern), the mass, and
the rheology normal form of its materials:

    elastic force  -K u,  K = sum_r spring_lam^r J_lam^r + spring_mu^r J_mu^r
    viscous force  -C w,  C likewise from the dashpot constants
    mode forces    -K_m zeta_m,  zeta_m' = -zeta_m / tau_m + v   (one per relaxation time)

zeta_m is the lecture's internal force f of a Maxwell mode divided by its spring constant, so
f_lam = k_lam zeta and f_mu = k_mu zeta share one nodal vector when both channels relax with the
same time (the lecture's conversion makes them equal). Modes with equal relaxation times are
merged across branches and regions, so a body carries exactly one state vector per distinct tau.

`kinematics` says how the elements see motion: "linear" (the lecture's elements on the
displacement, whose forces are linear in u and grow under rigid rotation) or "corotational"
(the same elements on each element's co-rotated displacement, `softmj.core.corotation`, whose
Maxwell memory is then a strain per element in its own frame, `element_constants`).

`volumetric` says which Lamé-channel operators the body uses: "standard" (the lecture's J_lam),
"averaged" (J_lam from the nodally averaged volumetric strain of `softmj.core.volumetric`, which
does not lock as nu -> 0.5) or "nodal" (that J_lam, and J_mu mostly from the nodally averaged
strain as well, which also frees coarse meshes in bending); the last two live on the 2-ring
pattern. A corotational body takes "standard" or "averaged" (`softmj.core.corotation_volumetric`:
its averaged volumetric strain is that of the elements' co-rotated strains, frame-invariant);
"nodal" is refused there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, get_args

import numpy as np
import scipy.sparse as sp

from softmj.core import fem
from softmj.core.corotation import Corotation
from softmj.core.mesh import Mesh
from softmj.core.rheology import (
    Branch,
    Dashpot,
    LamePair,
    Material,
    MaxwellBranch,
    Spring,
    ThreeElementBranch,
    branch_channel_form,
)
from softmj.core.validate import positive
from softmj.core.volumetric import (
    NODAL_STABILIZATION,
    VOLUMETRIC,
    TraceAverage,
    Volumetric,
    averaged_lambda_operator,
    nodal_mu_operator,
)
from softmj.errors import MaterialError

#: Relaxation times closer than this (relative) are one mode.
TAU_MERGE_RTOL = 1e-12

Kinematics = Literal["linear", "corotational"]
KINEMATICS: tuple[str, ...] = get_args(Kinematics)


@dataclass(frozen=True)
class Term:
    """One stress term of a branch: (lam I_lam + mu I_mu) B x, with x the variable `source`.

    source is "u" (displacement), "w" (velocity over the last step) or the index of a mode.
    """

    region: int
    branch: int
    label: str
    source: str | int
    lam: float
    mu: float


def _plane_stress(pair: LamePair) -> LamePair:
    """Plane-stress Lamé pair: lam* = 2 lam mu / (lam + 2 mu), mu unchanged."""
    return LamePair(lam=2.0 * pair.lam * pair.mu / (pair.lam + 2.0 * pair.mu), mu=pair.mu)


def _convert_branch(branch: Branch, plane: str) -> Branch:
    if plane == "strain":
        return branch
    if isinstance(branch, Spring):
        return Spring(k=_plane_stress(branch.k))
    if isinstance(branch, Dashpot):
        return Dashpot(c=_plane_stress(branch.c))
    if isinstance(branch, MaxwellBranch):
        return MaxwellBranch(k=_plane_stress(branch.k), c=_plane_stress(branch.c))
    return ThreeElementBranch(
        k=_plane_stress(branch.k), c1=_plane_stress(branch.c1), c2=_plane_stress(branch.c2)
    )


def _per_region(value: object, regions: np.ndarray, what: str) -> dict[int, object]:
    """Expand a scalar-or-mapping setting into {region: value}, checking every region is set."""
    present = sorted(int(r) for r in np.unique(regions))
    if isinstance(value, Mapping):
        missing = [r for r in present if r not in value]
        if missing:
            raise MaterialError(f"{what} has no entry for mesh regions {missing}")
        return {r: value[r] for r in present}
    return {r: value for r in present}


@dataclass(frozen=True)
class ElementConstants:
    """Each element's Lamé pair [lam, mu] per stress source (zero outside its terms' regions):
    springs (n_cells, 2) [Pa], dashpots (n_cells, 2) [Pa s], modes (n_modes, n_cells, 2) [Pa]."""

    spring: np.ndarray
    dashpot: np.ndarray
    modes: np.ndarray


@dataclass(frozen=True, kw_only=True, eq=False)
class Body:
    """A soft body.

    Attributes:
        mesh: the simplex mesh (2D triangles or 3D tetrahedra).
        material: one `Material`, or a mapping region tag -> Material (layered bodies).
        density: mass density [kg/m^3], scalar or mapping region tag -> density.
        thickness: out-of-plane thickness of a 2D body [m]; ignored in 3D.
        plane: "strain" (the lecture's 2D model) or "stress" for 2D bodies.
        mass: "consistent" or "lumped" mass matrix.
        kinematics: "linear" or "corotational" (module docstring).
        volumetric: "standard", "averaged" or "nodal" channel operators (module docstring).
        name: used in messages and recordings.
    """

    mesh: Mesh
    material: Material | Mapping[int, Material]
    density: float | Mapping[int, float]
    thickness: float = 1.0
    plane: Literal["strain", "stress"] = "strain"
    mass: Literal["consistent", "lumped"] = "consistent"
    kinematics: Kinematics = "linear"
    volumetric: Volumetric = "standard"
    name: str = "body"

    # Derived, set in __post_init__.
    volumes: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    pattern: fem.SparsePattern = field(init=False, repr=False)
    J_lam: dict[int, np.ndarray] = field(init=False, repr=False)
    J_mu: dict[int, np.ndarray] = field(init=False, repr=False)
    mass_data: np.ndarray = field(init=False, repr=False)
    node_masses: np.ndarray = field(init=False, repr=False)
    spring_data: np.ndarray = field(init=False, repr=False)
    dashpot_data: np.ndarray = field(init=False, repr=False)
    mode_taus: np.ndarray = field(init=False, repr=False)
    mode_data: np.ndarray = field(init=False, repr=False)
    terms: tuple[Term, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, Mesh):
            raise MaterialError(f"body {self.name!r}: mesh must be a Mesh, got {self.mesh!r}")
        if self.plane not in ("strain", "stress"):
            raise MaterialError(f"plane must be 'strain' or 'stress', got {self.plane!r}")
        if self.mass not in ("consistent", "lumped"):
            raise MaterialError(f"mass must be 'consistent' or 'lumped', got {self.mass!r}")
        if self.kinematics not in KINEMATICS:
            raise MaterialError(
                f"body {self.name!r}: kinematics must be one of {KINEMATICS}, "
                f"got {self.kinematics!r}"
            )
        if self.volumetric not in VOLUMETRIC:
            raise MaterialError(
                f"body {self.name!r}: volumetric must be one of {VOLUMETRIC}, "
                f"got {self.volumetric!r}"
            )
        if self.volumetric == "nodal" and self.kinematics == "corotational":
            raise MaterialError(
                f"body {self.name!r}: volumetric = 'nodal' is not supported with corotational "
                "kinematics (its mu channel averages whole strain tensors at the nodes, which "
                "the elements' co-rotated frames do not share); use volumetric = 'averaged', "
                "whose volumetric strain is frame-invariant"
            )
        mesh = self.mesh
        regions = mesh.regions
        materials = _per_region(self.material, regions, f"body {self.name!r} material")
        for region, material in materials.items():
            if not isinstance(material, Material):
                raise MaterialError(
                    f"body {self.name!r} region {region}: material must be a Material, "
                    f"got {material!r}"
                )
        densities = {
            r: positive(d, f"body {self.name!r} density of region {r}", MaterialError)
            for r, d in _per_region(self.density, regions, f"body {self.name!r} density").items()
        }
        thickness = positive(self.thickness, f"body {self.name!r} thickness", MaterialError)
        volumes = mesh.signed_measures() * (thickness if mesh.dim == 2 else 1.0)
        B = fem.strain_matrices(fem.shape_gradients(mesh))
        averaged = self.volumetric != "standard"  # "averaged" and "nodal" average J_lam
        pattern = fem.SparsePattern.two_ring(mesh) if averaged else fem.SparsePattern.of(mesh)
        element_J_lam, element_J_mu = fem.element_lame_matrices(B, volumes, mesh.dim)
        density = np.array([densities[int(r)] for r in regions])
        J_lam, J_mu = {}, {}
        for region in materials:
            mask = (regions == region).astype(float)[:, None, None]
            if averaged:
                J_avg = averaged_lambda_operator(mesh, B, volumes, regions == region)
                J_lam[region] = pattern.scatter(J_avg, f"body {self.name!r} averaged J_lam")
            else:
                J_lam[region] = pattern.assemble(element_J_lam * mask)
            J_mu[region] = pattern.assemble(element_J_mu * mask)
            if self.volumetric == "nodal":
                J_nod = nodal_mu_operator(mesh, B, volumes, regions == region)
                J_mu[region] = NODAL_STABILIZATION * J_mu[region] + (
                    1.0 - NODAL_STABILIZATION
                ) * pattern.scatter(J_nod, f"body {self.name!r} nodal J_mu")
        setattr_ = object.__setattr__
        setattr_(self, "volumes", volumes)
        setattr_(self, "B", B)
        setattr_(self, "pattern", pattern)
        setattr_(self, "J_lam", J_lam)
        setattr_(self, "J_mu", J_mu)
        node_masses = fem.lumped_node_masses(mesh, volumes, density)
        if self.mass == "lumped":
            mass_data = np.zeros(pattern.nnz)
            mass_data[pattern.diagonal_slots()] = np.repeat(node_masses, mesh.dim)
        else:
            mass_data = pattern.assemble(fem.element_mass_matrices(volumes, density, mesh.dim))
        setattr_(self, "mass_data", mass_data)
        setattr_(self, "node_masses", node_masses)
        self._compile_rheology(materials)
        for name in (
            "volumes",
            "B",
            "mass_data",
            "node_masses",
            "spring_data",
            "dashpot_data",
            "mode_taus",
            "mode_data",
        ):
            getattr(self, name).setflags(write=False)

    def _compile_rheology(self, materials: dict[int, Material]) -> None:
        nnz = self.pattern.nnz
        spring = np.zeros(nnz)
        dashpot = np.zeros(nnz)
        taus: list[float] = []
        mode_data: list[np.ndarray] = []
        terms: list[Term] = []

        def mode_index(tau: float) -> int:
            for index, known in enumerate(taus):
                if abs(known - tau) <= TAU_MERGE_RTOL * max(known, tau):
                    return index
            taus.append(tau)
            mode_data.append(np.zeros(nnz))
            return len(taus) - 1

        for region, material in materials.items():
            J_lam, J_mu = self.J_lam[region], self.J_mu[region]
            for index, raw in enumerate(material.branches):
                branch = _convert_branch(raw, self.plane)
                label = f"{material.name}[{index}]:{type(raw).__name__}"
                lam_form = branch_channel_form(branch, "lam")
                mu_form = branch_channel_form(branch, "mu")
                if lam_form.spring or mu_form.spring:
                    spring += lam_form.spring * J_lam + mu_form.spring * J_mu
                    terms.append(Term(region, index, label, "u", lam_form.spring, mu_form.spring))
                if lam_form.dashpot or mu_form.dashpot:
                    dashpot += lam_form.dashpot * J_lam + mu_form.dashpot * J_mu
                    terms.append(Term(region, index, label, "w", lam_form.dashpot, mu_form.dashpot))
                for channel, form in (("lam", lam_form), ("mu", mu_form)):
                    for mode in form.modes:
                        m = mode_index(mode.tau)
                        J = J_lam if channel == "lam" else J_mu
                        mode_data[m] += mode.stiffness * J
                        lam = mode.stiffness if channel == "lam" else 0.0
                        mu = mode.stiffness if channel == "mu" else 0.0
                        terms.append(Term(region, index, label, m, lam, mu))
        if not np.any(spring) and not mode_data and not np.any(dashpot):
            raise MaterialError(f"body {self.name!r} has no stiffness and no viscosity")
        setattr_ = object.__setattr__
        setattr_(self, "spring_data", spring)
        setattr_(self, "dashpot_data", dashpot)
        setattr_(self, "mode_taus", np.array(taus, dtype=float))
        setattr_(self, "mode_data", np.array(mode_data).reshape(len(taus), nnz))
        setattr_(self, "terms", tuple(terms))

    # Convenience accessors --------------------------------------------------------------------

    @property
    def dim(self) -> int:
        return self.mesh.dim

    @property
    def n_dofs(self) -> int:
        return self.mesh.n_dofs

    @property
    def n_modes(self) -> int:
        return int(self.mode_taus.size)

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """A global matrix on the body's pattern from a data vector."""
        return self.pattern.matrix(data)

    @cached_property
    def term_matrices(self) -> tuple[sp.csr_matrix, ...]:
        """The global matrix of each stress term (same order as `terms`), built once."""
        return tuple(self.matrix(self.term_data(term)) for term in self.terms)

    @cached_property
    def element_constants(self) -> ElementConstants:
        """Each element's Lamé pairs per stress source (`ElementConstants`), from the terms."""
        n_cells = self.mesh.n_cells
        spring, dashpot = np.zeros((n_cells, 2)), np.zeros((n_cells, 2))
        modes = np.zeros((self.n_modes, n_cells, 2))
        for term in self.terms:
            inside = self.mesh.regions == term.region
            if term.source == "u":
                target = spring
            elif term.source == "w":
                target = dashpot
            else:
                target = modes[int(term.source)]
            target[inside] += (term.lam, term.mu)
        for array in (spring, dashpot, modes):
            array.setflags(write=False)
        return ElementConstants(spring, dashpot, modes)

    @cached_property
    def corotation(self) -> Corotation:
        """The elements as corotational kinematics needs them (`softmj.core.corotation`)."""
        return Corotation.of(self.mesh)

    @cached_property
    def trace_average(self) -> TraceAverage:
        """The nodal averaging of element volumetric strains of an "averaged" corotational body
        (`softmj.core.volumetric.TraceAverage`, `softmj.core.corotation_volumetric`)."""
        return TraceAverage.of(self.mesh, self.volumes)

    @property
    def n_strain(self) -> int:
        """Voigt strain components: 3 in 2D, 6 in 3D."""
        return 3 if self.dim == 2 else 6

    def term_data(self, term: Term) -> np.ndarray:
        """The global matrix data of one stress term, lam J_lam^r + mu J_mu^r."""
        return term.lam * self.J_lam[term.region] + term.mu * self.J_mu[term.region]

    def mass_matrix(self) -> sp.csr_matrix:
        """The mass matrix [kg] the body was built with (consistent or lumped)."""
        return self.matrix(self.mass_data)

    def gravity_load(self, gravity: np.ndarray) -> np.ndarray:
        """Nodal gravity forces [N] for acceleration `gravity` [m/s^2], shape (n_dofs,)."""
        return (self.node_masses[:, None] * np.asarray(gravity, float)[None, :]).ravel()

    def total_mass(self) -> float:
        return float(self.node_masses.sum())
