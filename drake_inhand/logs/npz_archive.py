"""Reading ``.npz`` archives without unpickling, with errors that name the file and the key.

An ``.npz`` file is a zip of ``.npy`` arrays. :func:`open_npz` checks that a file is one
(and not a single ``.npy`` array or some other file) and opens it with
``numpy.load(allow_pickle=False)``, so an object array is refused rather than unpickled; the
``read_*`` functions read one key and check its dtype and shape. Every failure is a
``ValueError`` (``FileNotFoundError`` for a missing file) whose message starts with the file.
"""

from __future__ import annotations

import os
import zipfile
import zlib

import numpy as np

# What numpy.load and zipfile raise on a damaged archive or member.
_CORRUPT_ARCHIVE_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError)


def open_npz(path, what: str) -> np.lib.npyio.NpzFile:
    """Opens the ``.npz`` archive at ``path``; ``what`` names its kind in the messages.

    Returns
    -------
    The open archive (a context manager; close it after reading).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the file cannot be read, is a single ``.npy`` array, is not a zip archive, or is
        a corrupt or truncated one.
    """
    where = os.fspath(path)
    if not os.path.exists(where):
        raise FileNotFoundError(f"{where}: {what} file does not exist")
    try:
        with open(where, "rb") as file:
            magic = file.read(6)
    except OSError as error:
        raise ValueError(f"{where}: cannot be read as a {what}: {error}") from error
    if magic.startswith(b"\x93NUMPY"):
        raise ValueError(f"{where}: is a single .npy array, not an .npz {what} archive")
    if not magic.startswith(b"PK\x03\x04"):
        raise ValueError(
            f"{where}: not an .npz {what}: not a zip archive (file starts with {magic!r})"
        )
    try:
        return np.load(where, allow_pickle=False)
    except (*_CORRUPT_ARCHIVE_ERRORS, ValueError) as error:
        raise ValueError(
            f"{where}: not a readable .npz {what} (corrupt or truncated zip archive): {error}"
        ) from error


def read_raw(archive, key, where):
    """The array under ``key``, of any dtype but object."""
    try:
        return archive[key]
    except ValueError as error:
        if "allow_pickle" in str(error):
            raise ValueError(
                f"{where}: key '{key}' holds a pickled object array; refusing to unpickle it "
                "(only numeric, bool and unicode arrays are read)"
            ) from error
        raise ValueError(f"{where}: key '{key}' cannot be read: {error}") from error
    except _CORRUPT_ARCHIVE_ERRORS as error:
        raise ValueError(
            f"{where}: key '{key}' cannot be read (corrupt or truncated file): {error}"
        ) from error


def read_float_array(archive, key, where):
    """The floating-point array under ``key``, of any shape."""
    array = read_raw(archive, key, where)
    if array.dtype.kind != "f":
        raise ValueError(f"{where}: key '{key}' has dtype {array.dtype}; expected float64")
    return array


def read_string(archive, key, where):
    """The unicode string of shape () under ``key``, as a str."""
    array = read_raw(archive, key, where)
    if array.dtype.kind != "U" or array.shape != ():
        raise ValueError(
            f"{where}: key '{key}' has dtype {array.dtype} and shape {array.shape}; expected "
            "a unicode string of shape ()"
        )
    return str(array[()])


def read_string_list(archive, key, where):
    """The 1-D unicode array under ``key``, as a list of str."""
    array = read_raw(archive, key, where)
    if array.dtype.kind != "U" or array.ndim != 1:
        raise ValueError(
            f"{where}: key '{key}' has dtype {array.dtype} and shape {array.shape}; expected "
            "a 1-D unicode array of names"
        )
    return [str(value) for value in array]


def read_integer(archive, key, where):
    """The integer of shape () under ``key``, as an int."""
    array = read_raw(archive, key, where)
    if array.dtype.kind not in "iu" or array.shape != ():
        raise ValueError(
            f"{where}: key '{key}' has dtype {array.dtype} and shape {array.shape}; expected "
            "an integer of shape ()"
        )
    return int(array[()])


def string_array(names):
    """``names`` as a 1-D unicode array (never an object array, also when empty)."""
    # An empty list gives dtype <U1, still a unicode array.
    return np.array(list(names), dtype=str)
