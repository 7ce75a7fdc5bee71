"""Meshcat: a localhost server, the scene's visualizer, and offline HTML recordings."""

from __future__ import annotations

import dataclasses as dc
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.math import RigidTransform

from drake_inhand.logs.atomic_files import write_text_atomically

CAMERA_ZOOM = 2.2


@dc.dataclass(frozen=True)
class Camera:
    """Where a Meshcat camera looks from: the palm frame P in W, and the camera's position
    and target in P (m)."""

    X_WP: RigidTransform = dc.field(default_factory=RigidTransform)
    position_P: tuple = (0.32, 0.12, 0.16)
    target_P: tuple = (0.04, 0.0, 0.0)


def start_meshcat() -> Meshcat:
    """A Meshcat server bound to 127.0.0.1 only (Drake's default '*' listens everywhere)."""
    return Meshcat(MeshcatParams(host="127.0.0.1"))


def add_meshcat_visualizer(builder, scene_graph, meshcat: Meshcat) -> MeshcatVisualizer:
    """Draws the illustration geometry (the OBJ visuals) of every model in the scene."""
    params = MeshcatVisualizerParams(role=Role.kIllustration, prefix="scene")
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


def write_recording(meshcat: Meshcat, visualizer: MeshcatVisualizer, path: Path) -> Path:
    """Publishes the recorded animation and writes Meshcat's self-contained HTML page to
    ``path``, atomically (the folder created if missing); returns ``path``."""
    visualizer.StopRecording()
    visualizer.PublishRecording()
    return write_text_atomically(path, meshcat.StaticHtml())


def frame_camera(meshcat: Meshcat, camera: Camera) -> None:
    """Looks at the grasp from ``camera``."""
    X_WP, p_PC, p_PT = camera.X_WP, camera.position_P, camera.target_P
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    # One plain colour: the default gradient turns into a slanted horizon with a tilted camera.
    for name in ("top_color", "bottom_color"):
        meshcat.SetProperty("/Background", name, [0.95, 0.95, 0.97])
    p_WC = X_WP @ np.asarray(p_PC, dtype=float)
    meshcat.SetCameraPose(p_WC, X_WP @ np.asarray(p_PT, dtype=float))
    # A narrower view than Meshcat's 75° fills the page with the hand.
    meshcat.SetProperty("/Cameras/default/rotated/<object>", "zoom", CAMERA_ZOOM)
