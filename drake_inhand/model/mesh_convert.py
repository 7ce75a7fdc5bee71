"""Convert STL meshes to Wavefront OBJ with trimesh.

Meshcat draws .obj, .gltf and .dae but not .stl, and the Allegro hand ships STL visuals, so
the model generator (:mod:`drake_inhand.model.model_files`) converts them once with
:func:`stl_to_obj`. trimesh parses the STL (binary or ASCII) and writes the OBJ; this module
adds the checks that turn a bad file into an error naming it, and the merge of the
triangles' corners into shared vertices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from trimesh.exchange.obj import export_obj
from trimesh.exchange.stl import HeaderError, load_stl_binary

# Decimal places to which corners are compared when merged into vertices, and to which the
# OBJ's coordinates are written (1 nm for meshes in metres).
DEFAULT_DECIMALS = 9


def read_stl(path: str | Path, *, decimals: int = DEFAULT_DECIMALS) -> trimesh.Trimesh:
    """Reads a binary or ASCII STL file into an indexed triangle mesh.

    STL stores every triangle with its own three corners; corners that agree after rounding
    to ``decimals`` decimal places are merged into one vertex (at the first such corner's
    position). Triangles that collapse (two corners merged) are dropped.

    Parameters
    ----------
    path : path of the .stl file.
    decimals : rounding used to decide that two corners are the same vertex.

    Returns
    -------
    trimesh.Trimesh whose ``vertices`` is numpy.array(N, 3) float64 in the file's units and
    ``faces`` numpy.array(F, 3) int64, 0-based, in file order and with the file's winding.

    Raises
    ------
    ValueError
        If the file is truncated, corrupt, holds no triangles or non-finite coordinates;
        the message names the file.
    """
    path = Path(path)
    _check_binary_or_text(path)
    try:
        mesh = trimesh.load_mesh(path, file_type="stl", process=False)
    except ValueError as error:
        raise ValueError(f"{path}: corrupt ASCII STL: {error}") from None
    if len(mesh.faces) == 0:
        raise ValueError(
            f"{path}: STL holds no triangles (empty, or ASCII cut short before 'endsolid')"
        )
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{path}: STL has non-finite (NaN or inf) vertex coordinates")
    mesh.merge_vertices(digits_vertex=decimals)
    faces = mesh.faces
    mesh.update_faces(np.all(faces != np.roll(faces, 1, axis=1), axis=1))
    mesh.remove_unreferenced_vertices()
    return mesh


def stl_to_obj(
    source: str | Path, target: str | Path, *, decimals: int = DEFAULT_DECIMALS
) -> None:
    """Writes the STL mesh ``source`` (see :func:`read_stl`) as the OBJ file ``target``.

    The OBJ holds ``v`` lines rounded to ``decimals`` decimal places and 1-based ``f``
    lines, without normals, so viewers shade each face flat, which suits CAD meshes with
    sharp edges.
    """
    mesh = read_stl(source, decimals=decimals)
    text = export_obj(
        mesh,
        include_normals=False,
        include_color=False,
        include_texture=False,
        digits=decimals,
        header=f"written by drake_inhand.model.mesh_convert from {Path(source).name}",
    )
    Path(target).write_text(text)


def _check_binary_or_text(path: Path) -> None:
    """Raises if ``path`` is neither a binary STL of consistent size nor text.

    A binary STL's size follows from the triangle count in its header; a file whose size
    disagrees and that does not start with ``solid`` is a damaged binary STL. (Binary
    headers may also start with "solid"; trimesh then tries ASCII and finds no triangles.)
    """
    with path.open("rb") as file:
        try:
            load_stl_binary(file)
        except HeaderError as error:
            file.seek(0)
            if file.read(1024).lstrip()[:5].lower() != b"solid":
                raise ValueError(f"{path}: truncated or corrupt binary STL: {error}") from None
