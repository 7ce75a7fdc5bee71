"""Read STL meshes and write Wavefront OBJ, with numpy only.

Meshcat draws .obj, .gltf and .dae but not .stl, and the Allegro hand ships STL visuals, so
the model generator (:mod:`drake_inhand.model.model_files`) converts them once with these functions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Binary STL: 80-byte header, uint32 triangle count, then 50 bytes per triangle.
_BINARY_HEADER_BYTES = 84
_BINARY_TRIANGLE_BYTES = 50
_BINARY_TRIANGLE = np.dtype(
    [("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")]
)


def read_stl(path: str | Path, *, decimals: int = 9) -> tuple[np.ndarray, np.ndarray]:
    """Reads a binary or ASCII STL file into an indexed triangle mesh.

    STL stores every triangle with its own three corners; corners that agree after rounding
    to ``decimals`` decimal places are merged into one vertex. Triangles that collapse
    (two corners merged) are dropped.

    Parameters
    ----------
    path : path of the .stl file.
    decimals : rounding used to decide that two corners are the same vertex.

    Returns
    -------
    vertices : numpy.array(N, 3) float64, in the file's units.
    faces : numpy.array(F, 3) int64, 0-based indices into ``vertices``, in file order and
        with the file's winding.

    Raises
    ------
    ValueError
        If the file is truncated or corrupt; the message names the file.
    """
    path = Path(path)
    data = path.read_bytes()
    corners = _binary_corners(path, data)
    if corners is None:
        corners = _ascii_corners(path, data)
    if not np.all(np.isfinite(corners)):
        raise ValueError(f"{path}: STL has non-finite (NaN or inf) vertex coordinates")
    return _index_corners(corners, decimals)


def write_obj(
    path: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray | None = None,
) -> None:
    """Writes a triangle mesh as Wavefront OBJ (``v`` and 1-based ``f`` lines).

    Parameters
    ----------
    path : path of the .obj file to write.
    vertices : numpy.array(N, 3) vertex positions.
    faces : numpy.array(F, 3) 0-based vertex indices.
    normals : optional numpy.array(N, 3) per-vertex normals, written as ``vn`` lines and
        referenced as ``f a//a``. Without them viewers shade each face flat, which suits
        CAD meshes with sharp edges.
    """
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"{path}: vertices must have shape (N, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{path}: faces must have shape (F, 3), got {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(
            f"{path}: face indices must lie in [0, {len(vertices) - 1}], "
            f"got [{faces.min()}, {faces.max()}]"
        )
    lines = ["# written by drake_inhand.model.mesh_convert"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    one_based = faces + 1
    if normals is None:
        lines += [f"f {a} {b} {c}" for a, b, c in one_based]
    else:
        normals = np.asarray(normals, dtype=float)
        if normals.shape != vertices.shape:
            raise ValueError(
                f"{path}: normals must have the vertices' shape {vertices.shape}, "
                f"got {normals.shape}"
            )
        lines += [f"vn {x:.6g} {y:.6g} {z:.6g}" for x, y, z in normals]
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in one_based]
    Path(path).write_text("\n".join(lines) + "\n")


def _binary_corners(path: Path, data: bytes) -> np.ndarray | None:
    """Returns (3F, 3) triangle corners of a binary STL, or None if the data is ASCII."""
    if len(data) >= _BINARY_HEADER_BYTES:
        count = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
        expected = _BINARY_HEADER_BYTES + _BINARY_TRIANGLE_BYTES * count
        if len(data) == expected:
            triangles = np.frombuffer(
                data, dtype=_BINARY_TRIANGLE, count=count, offset=_BINARY_HEADER_BYTES
            )
            return triangles["vertices"].reshape(-1, 3).astype(float)
    # Binary headers may also start with "solid", but a text file never has the exact
    # binary size (its bytes 80-83 read as a count of at least 0x20202020 triangles).
    if data.lstrip()[:5].lower() == b"solid":
        return None
    if len(data) < _BINARY_HEADER_BYTES:
        raise ValueError(
            f"{path}: truncated binary STL: {len(data)} bytes, the header alone takes "
            f"{_BINARY_HEADER_BYTES}"
        )
    raise ValueError(
        f"{path}: truncated or corrupt binary STL: the header announces {count} triangles, "
        f"i.e. {_BINARY_HEADER_BYTES} + {_BINARY_TRIANGLE_BYTES}*{count} = {expected} bytes, "
        f"but the file has {len(data)} bytes"
    )


def _ascii_corners(path: Path, data: bytes) -> np.ndarray:
    """Returns (3F, 3) triangle corners of an ASCII STL."""
    tokens = data.lower().split()
    if b"endsolid" not in tokens:
        raise ValueError(f"{path}: truncated ASCII STL: no 'endsolid' line")
    num_facets = tokens.count(b"facet")
    vertex_at = [i for i, token in enumerate(tokens) if token == b"vertex"]
    if len(vertex_at) != 3 * num_facets:
        raise ValueError(
            f"{path}: corrupt ASCII STL: {num_facets} facets need {3 * num_facets} "
            f"'vertex' lines, found {len(vertex_at)}"
        )
    try:
        corners = [[float(tokens[i + k]) for k in (1, 2, 3)] for i in vertex_at]
    except (ValueError, IndexError) as error:
        raise ValueError(f"{path}: corrupt ASCII STL: bad vertex coordinates ({error})") from None
    return np.array(corners, dtype=float).reshape(-1, 3)


def _index_corners(corners: np.ndarray, decimals: int) -> tuple[np.ndarray, np.ndarray]:
    """Merges equal corners into vertices; returns (vertices, faces)."""
    if len(corners) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    # + 0.0 turns -0.0 into 0.0 so the two do not become separate vertices.
    rounded = np.round(corners, decimals) + 0.0
    vertices, inverse = np.unique(rounded, axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3).astype(np.int64)
    collapsed = (
        (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    )
    return vertices, faces[~collapsed]
