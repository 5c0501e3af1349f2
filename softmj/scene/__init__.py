"""Scene files: a TOML description of soft bodies, a MuJoCo model, effects, a scenario and
logging, validated on load (`load_scene`), assembled into an effects pipeline (`assemble`) and
built into a runnable `Scene` (`build`). A scene file is plain data; it never executes code.
"""

from softmj.scene.build import Scene, build
from softmj.scene.effects import Pipeline, assemble
from softmj.scene.spec import CHANNELS, SceneSpec, load_scene, parse_scene

__all__ = [
    "CHANNELS",
    "Pipeline",
    "Scene",
    "SceneSpec",
    "assemble",
    "build",
    "load_scene",
    "parse_scene",
]
