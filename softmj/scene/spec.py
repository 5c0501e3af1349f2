"""The scene file: what it holds, read from TOML and validated in one pass. No code runs.

Top-level keys (each table documented where it is read):

    name, description        strings
    [solver]                 integrator, dt [s], duration [s], alpha [1/s], substeps
    [effects]                switches: inertia, gravity, energy, spring, dashpot, maxwell,
                             three_element, contact, friction, grasp
    [world]                  gravity [m/s^2] (3,), world frame, z up
    [[bodies]]               soft bodies (softmj.scene.bodies)
    [[measures]]             named scalar outputs of the summary (e.g. residual_cm)
    [logging]                channels, every, path, stress_range
    [mujoco]                 model (an MJCF file or a bundled model), keyframe,
                             [[mujoco.contacts]]
    [[scenario]]             timed phases (softmj.coupling.scenario's plain-data form)

Every path in a scene (a body's mesh `file`, `mujoco.model`, `logging.path`) is relative to
the scene file's folder, so a scene means the same files from any working folder.

Any problem raises SceneError naming the file and the dotted key, e.g.
`hirai.toml: bodies[0].material.E: must be > 0, got -1.0`.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from softmj.core.integrators import IMPLICIT_THETAS, INTEGRATORS, ROTATIONS
from softmj.core.integrators.corotational_conserving import ENERGY_MOMENTUM
from softmj.core.problem import DEFAULT_ALPHA
from softmj.errors import SceneError
from softmj.scene.bodies import BodySpec, component, read_body, read_nodes
from softmj.scene.coupled import COUPLED_INTEGRATORS, MujocoSpec, read_mujoco, read_scenario
from softmj.scene.materials import BRANCH_KINDS, branch_kind
from softmj.scene.schema import (
    Invalid,
    Table,
    array,
    boolean,
    bounded,
    integer,
    number,
    one_of,
    positive,
    scene_error,
    string,
)
from softmj.scene.settings import Setting, apply_settings, parse_setting

#: Logging channels: what each records (see softmj.scene.channels).
CHANNELS = {
    "mesh": "soft meshes coloured by von Mises stress",
    "deformation": "largest displacement and inverted elements of each body",
    "constraints": "constraint forces and drift",
    "measures": "the scene's measures",
    "energy": "energies by kind (needs effects.energy)",
    "geoms": "MuJoCo geoms and their poses",
    "contacts": "contact points, force arrows and totals",
    "grasp": "grasp points and multipliers",
    "fingers": "net force of each touching MuJoCo body",
}
MUJOCO_CHANNELS = ("geoms", "contacts", "grasp", "fingers")
#: How a run starts: at the rest shape, or at each body's relaxed static equilibrium.
STARTS = ("rest", "equilibrium")
#: Summary keys a measure may not take.
RESERVED = (
    "scene",
    "name",
    "status",
    "reason",
    "steps",
    "sim_time",
    "duration",
    "dt",
    "integrator",
    "wall_s",
    "pipeline",
    "measures",
    "energy",
    "recording",
    "warnings",
    "bodies",
    "contacts",
)
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True, kw_only=True)
class SolverSpec:
    """integrator: a softmj.core.integrators name; dt, duration [s]; alpha [1/s]; substeps:
    MuJoCo steps per soft step, a cross-check of dt / the model's timestep (None: not
    checked, dt alone decides; the model's timestep is never changed); rotations: how the
    implicit integrators take a corotational body's rotations (`Implicit`); start: "rest"
    (the rest shape) or "equilibrium" (each body's relaxed static balance under its loads,
    gravity and supports at t = 0, `softmj.core.statics`)."""

    integrator: str = "implicit"
    dt: float
    duration: float
    alpha: float = DEFAULT_ALPHA
    substeps: int | None = None
    rotations: str = "lagged"
    start: str = "rest"


@dataclass(frozen=True, kw_only=True)
class EffectsSpec:
    """Effect switches; `branches` maps each branch kind to on/off."""

    inertia: bool = True
    gravity: bool = False
    energy: bool = False
    branches: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(BRANCH_KINDS, True))
    contact: bool = True
    friction: bool = True
    grasp: bool = True


@dataclass(frozen=True, kw_only=True)
class MeasureSpec:
    """A scalar of the summary: `reduce` of displacement component `component` of `nodes`
    of `body` [m], times `scale`, at time `at` [s] (None: the end of the run)."""

    name: str
    body: str
    nodes: np.ndarray
    component: int
    reduce: str
    scale: float
    at: float | None


@dataclass(frozen=True, kw_only=True)
class LoggingSpec:
    """channels: names from CHANNELS; every: log each N steps; path: default .rrd file
    (written relative to the scene file's folder, resolved here), None if the scene names
    none; stress_range [Pa] of the colormap, None for automatic."""

    channels: tuple[str, ...]
    every: int = 10
    path: Path | None = None
    stress_range: tuple[float, float] | None = None


@dataclass(frozen=True, kw_only=True)
class SceneSpec:
    """A validated scene. `source` is the file (for messages); `scenario` the plain-data
    phases (list of dicts) or None."""

    name: str
    description: str
    source: str
    solver: SolverSpec
    effects: EffectsSpec
    gravity: np.ndarray
    bodies: tuple[BodySpec, ...]
    measures: tuple[MeasureSpec, ...]
    logging: LoggingSpec
    mujoco: MujocoSpec | None = None
    scenario: list[dict] | None = None

    def body(self, name: str) -> BodySpec:
        for body in self.bodies:
            if body.name == name:
                return body
        raise SceneError(f"{self.source}: no body {name!r}; bodies: {self.body_names()}")

    def body_names(self) -> list[str]:
        return [b.name for b in self.bodies]

    def with_overrides(self, duration: float | None = None, dt: float | None = None) -> SceneSpec:
        """The scene with a different run length or step [s] (command-line overrides)."""
        changes = {}
        for key, value in (("duration", duration), ("dt", dt)):
            if value is None:
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise scene_error(self.source, f"solver.{key}", f"must be > 0, got {value!r}")
            changes[key] = float(value)
        return replace(self, solver=replace(self.solver, **changes)) if changes else self


# -- reading ----------------------------------------------------------------------------------


def load_scene(path: str | Path, settings: Sequence[str] = ()) -> SceneSpec:
    """Read and validate a scene file, with `settings` ("KEY=VALUE", the command line's
    --set, softmj.scene.settings) applied to its data first. Raises SceneError naming the
    file and the key, and the setting when one was involved."""
    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise SceneError(f"{source}: scene file not found")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as bad:
        raise SceneError(f"{source}: not valid TOML: {bad}") from None
    except UnicodeDecodeError as bad:
        raise SceneError(f"{source}: not a UTF-8 text file: {bad}") from None
    parsed = [parse_setting(text, source) for text in settings]
    data = apply_settings(data, parsed, source)
    shortened = any(s.key == "solver.duration" or s.key.startswith("scenario") for s in parsed)
    try:
        return parse_scene(data, source, path.parent, measure_times=not shortened)
    except SceneError as bad:
        if not parsed:
            raise
        raise SceneError(f"{bad} ({_settings_involved(str(bad), parsed)})") from None


def _settings_involved(message: str, settings: list[Setting]) -> str:
    """Which --set settings a validation message is about (its key), else all of them."""
    named = [
        s for s in settings if re.search(rf"(^|\s){re.escape(s.key)}(?![A-Za-z0-9_])", message)
    ]
    if named:
        return "from --set " + ", ".join(s.text for s in named)
    return "the scene as changed by --set " + ", ".join(s.text for s in settings)


def parse_scene(data: dict, source: str, base: Path, *, measure_times: bool = True) -> SceneSpec:
    """Validate parsed TOML `data`; relative paths in it (mesh files, mujoco.model,
    logging.path) are taken relative to folder `base`, the scene file's. `measure_times`:
    refuse a measure timed after the run's end (off when --set shortened the run on purpose;
    such a measure then has no value)."""
    top = Table(data, "", source)
    name = top.get("name", string, Path(source).stem)
    description = top.get("description", string, "")
    scenario = read_scenario(top)
    solver = _read_solver(top.table("solver", required=True), scenario)
    effects = _read_effects(top.table("effects"))
    world = top.table("world")
    gravity = np.array([0.0, 0.0, -9.81])
    if world is not None:
        gravity = np.array(world.get("gravity", array(number, length=3), gravity.tolist()))
        world.finish()
    bodies = tuple(read_body(t, base) for t in top.tables("bodies", min_length=1))
    _unique(top, "bodies", [b.name for b in bodies])
    by_name = {b.name: b for b in bodies}
    measures = tuple(_read_measure(t, by_name) for t in top.tables("measures"))
    _unique(top, "measures", [m.name for m in measures])
    if measure_times:
        _check_measure_times(measures, solver.duration, source)
    mujoco = read_mujoco(top.table("mujoco"), by_name, base)
    if world is not None and mujoco is not None:
        raise top.error("world", "a scene with [mujoco] takes gravity from the MuJoCo model")
    grasps = any("grasp" in phase for phase in scenario or ())
    logging = _read_logging(
        top.table("logging"), effects, mujoco is not None, grasps, bool(measures), base
    )
    top.finish()
    spec = SceneSpec(
        name=name,
        description=description,
        source=source,
        solver=solver,
        effects=effects,
        gravity=gravity,
        bodies=bodies,
        measures=measures,
        logging=logging,
        mujoco=mujoco,
        scenario=scenario,
    )
    _cross_checks(spec, top)
    return spec


def _unique(top: Table, key: str, names: list[str]) -> None:
    for index, name in enumerate(names):
        if names.index(name) != index:
            raise top.error(f"{key}[{index}].name", f"{name!r} is used twice")


def _read_solver(table: Table, scenario: list[dict] | None) -> SolverSpec:
    integrator = table.get("integrator", one_of(*INTEGRATORS), "implicit")
    dt = table.get("dt", positive)
    duration = table.get("duration", positive, None)
    if duration is None:
        if scenario is None:
            raise table.error("duration", "is required (or a [[scenario]] whose length it is)")
        duration = float(sum(phase["duration"] for phase in scenario))
    if duration < dt:
        raise table.error("duration", f"must be at least one step (dt = {dt}), got {duration}")
    alpha = table.get("alpha", positive, DEFAULT_ALPHA)
    substeps = table.get("substeps", bounded(integer, 1), None)
    rotations = table.get("rotations", one_of(*ROTATIONS), "lagged")
    if "rotations" in table and integrator not in IMPLICIT_THETAS:
        raise table.error("rotations", f"is for the implicit integrators, not {integrator!r}")
    if rotations == ENERGY_MOMENTUM and integrator != "trapezoid":
        raise table.error("rotations", f"{rotations!r} is the trapezoid's, not {integrator!r}'s")
    start = table.get("start", one_of(*STARTS), "rest")
    table.finish()
    return SolverSpec(
        integrator=integrator,
        dt=dt,
        duration=duration,
        alpha=alpha,
        substeps=substeps,
        rotations=rotations,
        start=start,
    )


def _read_effects(table: Table | None) -> EffectsSpec:
    if table is None:
        return EffectsSpec()
    values = {
        key: table.get(key, boolean, default)
        for key, default in (
            ("inertia", True),
            ("gravity", False),
            ("energy", False),
            ("contact", True),
            ("friction", True),
            ("grasp", True),
        )
    }
    branches = {kind: table.get(kind, boolean, True) for kind in BRANCH_KINDS}
    table.finish()
    return EffectsSpec(branches=branches, **values)


def _read_measure(table: Table, bodies: dict[str, BodySpec]) -> MeasureSpec:
    def measure_name(value: object) -> str:
        text = string(value)
        if not _NAME.match(text):
            raise Invalid(f"must be letters, digits and '_' (not first a digit), got {text!r}")
        if text in RESERVED:
            raise Invalid(f"{text!r} is a summary key; reserved: {list(RESERVED)}")
        return text

    name = table.get("name", measure_name)
    body_name = table.get("body", one_of(*bodies))
    body = bodies[body_name]
    nodes = read_nodes(table, "nodes", body.mesh)
    axis = table.get("component", component(body.dim))
    reduce = table.get("reduce", one_of("mean", "min", "max"), "mean")
    scale = table.get("scale", number, 1.0)
    at = table.get("at", bounded(number, 0.0), None)
    table.finish()
    return MeasureSpec(
        name=name,
        body=body_name,
        nodes=nodes,
        component=axis,
        reduce=reduce,
        scale=scale,
        at=at,
    )


def _check_measure_times(measures: Sequence[MeasureSpec], duration: float, source: str) -> None:
    """A measure taken at a time `at` the run never reaches would never get a value."""
    for index, measure in enumerate(measures):
        if measure.at is not None and measure.at > duration:
            raise scene_error(
                source,
                f"measures[{index}].at",
                f"t = {measure.at:g} s is after the run's end (solver.duration = {duration:g} s)",
            )


def _read_logging(
    table: Table | None,
    effects: EffectsSpec,
    coupled: bool,
    grasps: bool,
    measures: bool,
    base: Path,
) -> LoggingSpec:
    defaults = ["mesh", "deformation", "constraints"] + (["measures"] if measures else [])
    if effects.energy:
        defaults.append("energy")
    if coupled:
        defaults += ["geoms", "fingers"]
        if effects.contact:
            defaults.append("contacts")
        if effects.grasp and grasps:
            defaults.append("grasp")
    if table is None:
        return LoggingSpec(channels=tuple(defaults))
    channels = table.get("channels", array(one_of(*CHANNELS)), defaults)
    if len(set(channels)) != len(channels):
        raise table.error("channels", "lists a channel twice")
    channels = [c for c in CHANNELS if c in channels]  # canonical order: meshes first
    for channel in channels:
        if channel == "measures" and not measures:
            raise table.error("channels", "channel 'measures' needs [[measures]]")
        if channel == "energy" and not effects.energy:
            raise table.error("channels", "channel 'energy' needs effects.energy = true")
        if channel in MUJOCO_CHANNELS and not coupled:
            raise table.error("channels", f"channel {channel!r} needs a [mujoco] model")
        if channel == "contacts" and not effects.contact:
            raise table.error("channels", "channel 'contacts' needs effects.contact = true")
        if channel == "grasp" and not effects.grasp:
            raise table.error("channels", "channel 'grasp' needs effects.grasp = true")
        if channel in ("contacts", "grasp") and "mesh" not in channels:
            raise table.error(
                "channels", f"channel {channel!r} is drawn on the soft meshes: add 'mesh'"
            )
    every = table.get("every", bounded(integer, 1), 10)
    path = table.get("path", string, None)
    stress_range = table.get("stress_range", array(bounded(number, 0.0), length=2), None)
    if stress_range is not None and stress_range[1] <= stress_range[0]:
        raise table.error("stress_range", f"needs low < high, got {stress_range}")
    table.finish()
    return LoggingSpec(
        channels=tuple(channels),
        every=every,
        path=None if path is None else (base / path).resolve(),
        stress_range=None if stress_range is None else (stress_range[0], stress_range[1]),
    )


def _cross_checks(spec: SceneSpec, top: Table) -> None:
    """Rules that span tables: what the integrators and the co-simulation can do."""
    enabled = spec.effects.branches
    for body in spec.bodies:
        for region, material in sorted(body.materials.items()):
            kinds = sorted({branch_kind(b) for b in material.branches})
            if not any(enabled[kind] for kind in kinds):
                raise top.error(
                    "effects",
                    f"switching off {kinds} leaves region {region} of {body.key} "
                    f"({material.name}) with no rheology branch",
                )
        if spec.effects.gravity and spec.mujoco is None:
            if not np.any(body.placement.gravity(spec.gravity)):
                raise top.error(
                    "effects.gravity",
                    f"world gravity has no component in the plane of body {body.name!r}",
                )
    integrator = spec.solver.integrator
    if spec.effects.energy and integrator not in COUPLED_INTEGRATORS:
        raise top.error(
            "effects.energy",
            f"the energy account is exact for the implicit integrators only, not {integrator!r}",
        )
    if spec.mujoco is not None and spec.solver.start != "rest":
        raise top.error(
            "solver.start",
            f"{spec.solver.start!r} is for scenes without [mujoco] (contact is not part of the "
            "static solve)",
        )
    if spec.mujoco is None:
        if spec.scenario is not None:
            raise top.error("scenario", "scenario phases drive a MuJoCo model: add [mujoco]")
        if spec.solver.substeps is not None:
            raise top.error("solver.substeps", "substeps are MuJoCo steps: add [mujoco]")
        return
    if integrator not in COUPLED_INTEGRATORS:
        raise top.error(
            "solver.integrator",
            f"the co-simulation needs one of {list(COUPLED_INTEGRATORS)}, got {integrator!r}",
        )
