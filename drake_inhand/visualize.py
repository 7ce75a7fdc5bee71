"""Meshcat: a localhost server, the scene's visualizer, and offline HTML recordings."""

from __future__ import annotations

from pathlib import Path

from pydrake.geometry import (
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)


def start_meshcat() -> Meshcat:
    """A Meshcat server bound to 127.0.0.1 only (Drake's default '*' listens everywhere)."""
    return Meshcat(MeshcatParams(host="127.0.0.1"))


def add_meshcat_visualizer(builder, scene_graph, meshcat: Meshcat) -> MeshcatVisualizer:
    """Draws the illustration geometry (the OBJ visuals) of every model in the scene."""
    params = MeshcatVisualizerParams(role=Role.kIllustration, prefix="scene")
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


def write_recording(meshcat: Meshcat, visualizer: MeshcatVisualizer, path: Path) -> Path:
    """Publishes the recorded animation and writes Meshcat's self-contained HTML page."""
    visualizer.StopRecording()
    visualizer.PublishRecording()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path
