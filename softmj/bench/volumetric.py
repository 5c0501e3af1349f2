"""`softmj bench volumetric`: what the locking-free options cost beside the standard element.

For each mesh (a 2D square of 64 x 64 squares, "other" diagonal, and a 3D box of 10 x 10 x 10
cubes of 6 tetrahedra; quick: 16 x 16 and 5 x 5 x 5) and each `volumetric` option, measured in
this one process with the options alternating in rounds, best of each: the matrix pattern's
nnz, Body construction, one factorization of the step matrix M + h^2 K, one solve with it, and
a whole Maxwell step (base fixed, gravity, dt = 1 ms, factor kept). Ratios are against the
standard option of the same mesh. Then the corotational step (lagged rotations) of the same
body with "standard" and "averaged" (`softmj.core.corotation_volumetric`; "nodal" is refused
there), alternating in the same rounds, its ratio against the standard corotational step.
"""

from __future__ import annotations

import numpy as np

from softmj.bench.core import DT, measure_steps
from softmj.bench.timing import seconds_per_call
from softmj.core.body import Body
from softmj.core.linsolve import Factorization
from softmj.core.mesh import Mesh
from softmj.core.meshgen import box, rectangle
from softmj.core.rheology import Maxwell
from softmj.core.simulation import Simulation
from softmj.core.volumetric import VOLUMETRIC

#: Nearly incompressible dough: E [Pa], c [Pa s], nu, density [kg/m^3].
DOUGH = dict(E=1e5, c=1e5, nu=0.499, density=1000.0)


def meshes(quick: bool) -> dict[str, Mesh]:
    """The measured meshes by name."""
    n2, n3 = (16, 5) if quick else (64, 10)
    return {
        f"square {n2}x{n2} (2D)": rectangle(0.1, 0.1, n2 + 1, n2 + 1, diagonal="other"),
        f"box {n3}x{n3}x{n3} (3D)": box((0.1, 0.1, 0.1), (n3 + 1,) * 3),
    }


#: The options a corotational body takes.
COROTATIONAL = ("standard", "averaged")


def make_body(mesh: Mesh, volumetric: str, kinematics: str = "linear") -> Body:
    material = Maxwell(DOUGH["E"], DOUGH["c"], DOUGH["nu"])
    return Body(
        mesh=mesh,
        material=material,
        density=DOUGH["density"],
        thickness=0.01,
        kinematics=kinematics,  # type: ignore[arg-type]
        volumetric=volumetric,  # type: ignore[arg-type]
    )


def make_simulation(body: Body) -> Simulation:
    """The body stepped at DT under gravity with its base (lowest coordinate 0) fixed."""
    points = body.mesh.points
    gravity = np.zeros(body.dim)
    gravity[-1] = -9.81
    sim = Simulation(body, dt=DT, gravity=gravity)
    sim.fix("base", np.flatnonzero(points[:, -1] <= 1e-12))
    return sim


def measure(mesh: Mesh, volumetric: str, quick: bool) -> dict:
    """One round of every figure for one option on one mesh."""
    build_s = seconds_per_call(lambda: make_body(mesh, volumetric), 1, 1 if quick else 3)
    body = make_body(mesh, volumetric)
    step_matrix = body.matrix(body.mass_data + DT**2 * body.spring_data)
    free = np.flatnonzero(body.mesh.points[:, -1] > 1e-12)
    dofs = (free[:, None] * body.dim + np.arange(body.dim)).ravel()
    step_matrix = step_matrix[dofs][:, dofs]
    factor_s = seconds_per_call(lambda: Factorization(step_matrix, "bench"), 1, 2 if quick else 5)
    factor = Factorization(step_matrix, "bench")
    rhs = np.random.default_rng(0).standard_normal(dofs.size)
    solve_s = seconds_per_call(lambda: factor.solve(rhs), 5 if quick else 20, 3)
    step = measure_steps(make_simulation(body), 0.05 if quick else 0.3)
    return {
        "n_dofs": body.n_dofs,
        "nnz": body.pattern.nnz,
        "build_ms": 1e3 * build_s,
        "factor_ms": 1e3 * factor_s,
        "solve_ms": 1e3 * solve_s,
        "step_us": step["us_per_step"],
    }


def measure_corotational(mesh: Mesh, volumetric: str, quick: bool) -> float:
    """One round's corotational step [us] (lagged rotations) of the option's body."""
    sim = make_simulation(make_body(mesh, volumetric, "corotational"))
    return measure_steps(sim, 0.05 if quick else 0.3)["us_per_step"]


def run(quick: bool = False) -> dict:
    """Best of alternating rounds per mesh and option, with ratios to the standard option."""
    rounds = 1 if quick else 3
    out, corotational = {}, {}
    for name, mesh in meshes(quick).items():
        best: dict[str, dict] = {}
        steps = {option: np.inf for option in COROTATIONAL}
        for _ in range(rounds):
            for option in VOLUMETRIC:
                figures = measure(mesh, option, quick)
                kept = best.setdefault(option, figures)
                for key, value in figures.items():
                    kept[key] = min(kept[key], value)
            for option in COROTATIONAL:
                steps[option] = min(steps[option], measure_corotational(mesh, option, quick))
        corotational[name] = {
            option: {"step_us": us, "step_us_x": us / steps["standard"]}
            for option, us in steps.items()
        }
        standard = best["standard"]
        out[name] = {
            option: {
                **figures,
                **{
                    f"{key}_x": figures[key] / standard[key]
                    for key in ("nnz", "factor_ms", "solve_ms", "step_us")
                },
            }
            for option, figures in best.items()
        }
    return {"dt": DT, "cases": out, "corotational": corotational}


def report(result: dict) -> str:
    lines = [
        "volumetric options (best of alternating rounds; x = ratio to standard, same mesh)",
        "| mesh | option | DOFs | nnz | build ms | factor ms | solve ms | step us |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, options in result["cases"].items():
        for option, f in options.items():
            lines.append(
                f"| {name} | {option} | {f['n_dofs']} | {f['nnz']} ({f['nnz_x']:.1f}x) | "
                f"{f['build_ms']:.0f} | {f['factor_ms']:.0f} ({f['factor_ms_x']:.1f}x) | "
                f"{f['solve_ms']:.2f} ({f['solve_ms_x']:.1f}x) | "
                f"{f['step_us']:.0f} ({f['step_us_x']:.1f}x) |"
            )
    lines += [
        "",
        "corotational step, lagged (x = ratio to the standard corotational step, same mesh)",
        "| mesh | option | step us |",
        "|---|---|---:|",
    ]
    for name, options in result["corotational"].items():
        for option, f in options.items():
            lines.append(f"| {name} | {option} | {f['step_us']:.0f} ({f['step_us_x']:.1f}x) |")
    return "\n".join(lines)
