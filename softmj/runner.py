"""Run a built scene: step it, feed the enabled logging channels, report progress, summarize.

    spec = load_scene("examples/scenes/hirai_push.toml")
    summary = run(spec, rrd="push.rrd", json_path="push.json")

A run that is interrupted (KeyboardInterrupt) or fails (DivergenceError or any other softmj
error while stepping) still closes its recording, which rerun can then open, and returns a
summary with "status": "failed" and the reason; a finished run has "status": "ok".
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

import numpy as np

from softmj.errors import SoftMJError
from softmj.recording.base import NullRecorder, Recorder
from softmj.scene import channels as ch
from softmj.scene.build import Scene, build
from softmj.scene.effects import Energy, Log, assemble
from softmj.scene.spec import MeasureSpec, SceneSpec


class Measure:
    """A summary scalar of a running scene (see `MeasureSpec`)."""

    def __init__(self, spec: MeasureSpec, dim: int) -> None:
        self.spec = spec
        self.dofs = spec.nodes * dim + spec.component
        self.result: float | None = None
        self._reduce = {"mean": np.mean, "min": np.min, "max": np.max}[spec.reduce]

    def value(self, scene: Scene) -> float:
        u = scene.state(self.spec.body).u
        return float(self._reduce(u[self.dofs])) * self.spec.scale

    def observe(self, scene: Scene) -> None:
        """Take the value if now is the measure's time `at` (within half a step)."""
        if self.spec.at is not None and abs(scene.time - self.spec.at) < 0.5 * scene.dt:
            self.result = self.value(scene)


def make_channels(scene: Scene, measures: list[Measure]) -> list:
    """The observers of the pipeline's Log effects, in pipeline order."""
    out: list = []
    for effect in scene.pipeline.of(Log):
        name = effect.channel
        if name == "mesh":
            out.append(ch.MeshChannel(scene.spec.logging.stress_range))
        elif name == "deformation":
            out.append(ch.ScalarChannel(ch.deformation))
        elif name == "constraints":
            out.append(ch.ScalarChannel(ch.constraints))
        elif name == "energy":
            out.append(ch.ScalarChannel(ch.energy))
        elif name == "measures":
            out.append(ch.ScalarChannel(ch.measures_channel(measures)))
        elif name == "geoms":
            out.append(ch.GeomsChannel())
        elif name == "contacts":
            out.append(ch.ContactsChannel())
        elif name == "grasp":
            out.append(ch.GraspChannel())
        elif name == "fingers":
            out.append(ch.ScalarChannel(ch.fingers))
        else:  # pragma: no cover - CHANNELS and this list move together
            raise SoftMJError(f"no observer for logging channel {name!r}")
    return out


class Progress:
    """A plain-text progress bar on a stream (stderr): redrawn in place on a terminal, a line
    per tenth otherwise."""

    WIDTH = 30

    def __init__(self, total: int, stream: IO[str] | None = None, interval: float = 0.2) -> None:
        self.total, self.stream = max(int(total), 1), stream or sys.stderr
        self.interval = interval
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_draw, self._last_tenth, self._start = 0.0, -1, time.perf_counter()

    def update(self, done: int, sim_time: float) -> None:
        now = time.perf_counter()
        fraction = min(done / self.total, 1.0)
        if self.tty:
            if now - self._last_draw < self.interval and done < self.total:
                return
            self._last_draw = now
            self.stream.write("\r" + self._text(done, sim_time, fraction, now))
        else:
            tenth = int(10 * fraction)
            if tenth == self._last_tenth:
                return
            self._last_tenth = tenth
            self.stream.write(self._text(done, sim_time, fraction, now) + "\n")
        self.stream.flush()

    def _text(self, done: int, sim_time: float, fraction: float, now: float) -> str:
        filled = int(self.WIDTH * fraction)
        wall = now - self._start
        return (
            f"[{'#' * filled}{'.' * (self.WIDTH - filled)}] {100 * fraction:3.0f}%  "
            f"step {done}/{self.total}  t = {sim_time:.3f} s  wall {wall:.1f} s"
        )

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _finite(value: float | None) -> float | None:
    return value if value is None or math.isfinite(value) else None


def execute(
    scene: Scene,
    recorder: Recorder | None = None,
    *,
    progress: Progress | None = None,
    observe: Callable[[Scene], None] | None = None,
    recording: str | None = None,
) -> dict:
    """Step `scene` to its duration and return the summary (see the module docstring).

    Args:
        scene: a built scene.
        recorder: where the logging channels go; NullRecorder (and no channel) if None.
        progress: a progress bar to update, or None.
        observe: called with the scene after every step (tests use it to interrupt a run).
        recording: the recording's path, for the summary.
    """
    rec = recorder if recorder is not None else NullRecorder()
    measures = [Measure(m, scene.spec.body(m.body).dim) for m in scene.spec.measures]
    channels = make_channels(scene, measures) if recorder is not None else []
    every = scene.spec.logging.every
    n_steps = scene.n_steps()
    status, reason = "ok", None
    logged = -1
    start = time.perf_counter()
    try:
        try:
            if channels:
                rec.set_time(scene.step_index, scene.time)
                for channel in channels:
                    channel.start(scene, rec)
                logged = scene.step_index
            for measure in measures:
                measure.observe(scene)
            for done in range(1, n_steps + 1):
                scene.step()
                for measure in measures:
                    measure.observe(scene)
                if channels and scene.step_index % every == 0:
                    rec.set_time(scene.step_index, scene.time)
                    for channel in channels:
                        channel.log(scene, rec)
                    logged = scene.step_index
                if observe is not None:
                    observe(scene)
                if progress is not None:
                    progress.update(done, scene.time)
        except KeyboardInterrupt:
            status = "failed"
            reason = f"interrupted (KeyboardInterrupt) at step {scene.step_index}"
        except SoftMJError as bad:
            status, reason = "failed", f"{type(bad).__name__}: {bad}"
        if channels and logged != scene.step_index:
            rec.set_time(scene.step_index, scene.time)  # the last state reached
            for channel in channels:
                channel.log(scene, rec)
        if status == "ok":
            for measure in measures:
                if measure.spec.at is None:
                    measure.result = measure.value(scene)
    finally:
        wall = time.perf_counter() - start
        if progress is not None:
            progress.close()
        rec.close()
    return summarize(scene, status, reason, wall, measures, recording)


def summarize(
    scene: Scene,
    status: str,
    reason: str | None,
    wall: float,
    measures: list[Measure],
    recording: str | None,
) -> dict:
    spec = scene.spec
    values = {m.spec.name: _finite(m.result) for m in measures}
    summary: dict = {
        "scene": spec.source,
        "name": spec.name,
        "status": status,
        "reason": reason,
        "steps": scene.step_index,
        "sim_time": scene.time,
        "duration": spec.solver.duration,
        "dt": spec.solver.dt,
        "integrator": spec.solver.integrator,
        "wall_s": wall,
        "pipeline": scene.pipeline.lines(),
        "measures": values,
        "recording": recording,
        "bodies": {
            name: {
                "dim": rt.body.dim,
                "nodes": rt.body.mesh.n_nodes,
                "cells": rt.body.mesh.n_cells,
                "max_displacement": _finite(
                    float(np.abs(rt.sim.state.u).max()) if rt.sim.state.u.size else 0.0
                ),
            }
            for name, rt in scene.bodies.items()
        },
    }
    if scene.pipeline.has(Energy):
        summary["energy"] = {
            name: {k: _finite(v) for k, v in rt.sim.account.totals().items()}
            for name, rt in scene.bodies.items()
            if rt.sim.account is not None
        }
    summary.update(values)
    return summary


def run(
    spec: SceneSpec,
    rrd: str | Path | None = None,
    json_path: str | Path | None = None,
    *,
    progress: bool = True,
    stream: IO[str] | None = None,
    observe: Callable[[Scene], None] | None = None,
) -> dict:
    """Assemble, build and run a scene; record to `rrd` (or the scene's logging.path) and
    write the summary to `json_path` if given. Returns the summary."""
    path = rrd if rrd is not None else spec.logging.path
    pipeline = assemble(spec, record=path is not None)
    scene = build(spec, pipeline)
    recorder = None
    if path is not None:
        from softmj.recording import RerunRecorder

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        recorder = RerunRecorder(path, application_id=application_id(spec.name))
    bar = Progress(scene.n_steps(), stream) if progress else None
    summary = execute(
        scene,
        recorder,
        progress=bar,
        observe=observe,
        recording=None if path is None else str(path),
    )
    if json_path is not None:
        write_summary(summary, json_path)
    return summary


def application_id(name: str) -> str:
    """A rerun application id for a scene (letters, digits, '_' and '-' only)."""
    return "softmj-" + re.sub(r"[^A-Za-z0-9_-]", "_", name)


def write_summary(summary: dict, path: str | Path) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
