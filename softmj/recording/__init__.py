"""Recording of runs: the `Recorder` protocol, a no-op backend and a rerun backend.

`RerunRecorder` is imported on first use, so `import softmj.recording` does not load rerun.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from softmj.recording.base import GeomShape, NullRecorder, Recorder, RecordingError

if TYPE_CHECKING:
    from softmj.recording.rerun_backend import RerunRecorder

__all__ = ["GeomShape", "NullRecorder", "Recorder", "RecordingError", "RerunRecorder"]


def __getattr__(name: str) -> Any:
    if name == "RerunRecorder":
        from softmj.recording.rerun_backend import RerunRecorder

        return RerunRecorder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
