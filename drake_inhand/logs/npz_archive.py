"""Reading ``.npz`` archives without unpickling, with errors that name the file and the key.

An ``.npz`` file is a zip of ``.npy`` arrays. :func:`open_npz` checks that a file is one
(and not a single ``.npy`` array or some other file) and opens it with
``numpy.load(allow_pickle=False)``, so an object array is refused rather than unpickled; the
``read_*`` functions read one key and check its dtype and shape. Every failure is a
``ValueError`` (``FileNotFoundError`` for a missing file) whose message starts with the file.

Before any array is read, :func:`open_npz` checks what the archive *declares*: the
uncompressed size of each member in the zip directory and the shape and dtype in each
``.npy`` header (a few hundred bytes inflated per member). A zip bomb, whose members expand
to far more than the file holds, is refused there, in constant memory: see
:data:`MAX_UNCOMPRESSED_BYTES`, :data:`MAX_COMPRESSION_RATIO` and
:data:`RATIO_FREE_BYTES`. Each header's shape and dtype must account for exactly the
member's declared size, so that a header cannot make numpy allocate more than the limits
allow.
"""

from __future__ import annotations

import collections
import math
import os
import zipfile
import zlib

import numpy as np
from numpy.lib import format as npy_format

# What numpy.load and zipfile raise on a damaged archive or member.
_CORRUPT_ARCHIVE_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError)

MAX_UNCOMPRESSED_BYTES = 4 * 2**30
"""Largest total uncompressed size (bytes) of an archive's members: 4 GiB.

Ten minutes at 1 kHz of a 16-joint hand is ~250 MB of float64 (q, v, τ and the true pose),
so this allows logs of a few hours; loading, checking and replaying a log takes a small
multiple of its size in memory, which a larger declared size would put out of reach of an
ordinary machine (a 33 MB zip bomb declares 32 GB)."""

MAX_COMPRESSION_RATIO = 20.0
"""Largest ratio of the archive's declared uncompressed size to its size on disk, above
:data:`RATIO_FREE_BYTES`. Measurements (float64 with sensor noise) and strictly increasing
stamps compress a few times at most (the shipped sample log 1.45:1, the golden traces
4.3:1); deflate's limit is ~1032:1, which only constant data reaches, and which is what a
zip bomb is made of."""

RATIO_FREE_BYTES = 256 * 2**20
"""Declared uncompressed total (bytes) up to which any compression ratio is accepted:
256 MiB. A small log of constant data (a hand at rest, no noise; all-False contact
flags) may compress by more than :data:`MAX_COMPRESSION_RATIO` and costs little memory."""

MAX_MEMBERS = 1000
"""Most members an archive may have: a native log has at most 14 keys; each member's header
is inflated and checked, so their number bounds the time that takes."""

# Longest .npy header read (bytes): numpy's own default for numpy.load.
_MAX_HEADER_BYTES = 10_000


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
        archive = np.load(where, allow_pickle=False)
    except (*_CORRUPT_ARCHIVE_ERRORS, ValueError) as error:
        raise ValueError(
            f"{where}: not a readable .npz {what} (corrupt or truncated zip archive): {error}"
        ) from error
    try:
        check_declared_sizes(archive.zip, where, os.path.getsize(where))
    except BaseException:
        archive.close()
        raise
    return archive


def check_declared_sizes(zip_file: zipfile.ZipFile, where: str, file_bytes: int) -> None:
    """Checks what the archive's members declare, before any of their data is read.

    ``file_bytes`` is the archive's size on disk. Every member must be a ``.npy`` array
    named once, whose header (shape, dtype) accounts for exactly the member's declared
    uncompressed size; the members' total must stay within :data:`MAX_UNCOMPRESSED_BYTES`
    and, above :data:`RATIO_FREE_BYTES`, within :data:`MAX_COMPRESSION_RATIO` times
    ``file_bytes``. Only the headers are inflated (at most a few KiB per member).

    Raises
    ------
    ValueError
        Naming ``where`` and the key (the largest member for a limit on the total).
    """
    members = zip_file.infolist()
    if len(members) > MAX_MEMBERS:
        raise ValueError(f"{where}: the archive has {len(members)} members; more than "
                         f"{MAX_MEMBERS} is refused unread")
    counts = collections.Counter(member.filename for member in members)
    for member in members:
        key = member.filename.removesuffix(".npy")
        if not member.filename.endswith(".npy"):
            raise ValueError(f"{where}: member {member.filename!r} is not an .npy array (an "
                             f".npz archive holds only KEY.npy members)")
        if counts[member.filename] > 1:
            raise ValueError(f"{where}: key '{key}' appears {counts[member.filename]} times in "
                             f"the archive; each key must appear once")
    total = sum(member.file_size for member in members)
    ratio = total / max(file_bytes, 1)
    too_large = total > MAX_UNCOMPRESSED_BYTES
    if too_large or (total > RATIO_FREE_BYTES and ratio > MAX_COMPRESSION_RATIO):
        largest = max(members, key=lambda member: member.file_size)
        declared = (f"{where}: the archive ({_size(file_bytes)} on disk) declares "
                    f"{_size(total)} of arrays uncompressed (key "
                    f"'{largest.filename.removesuffix('.npy')}': {_size(largest.file_size)})")
        if too_large:
            raise ValueError(f"{declared}; more than {_size(MAX_UNCOMPRESSED_BYTES)} is "
                             f"refused unread")
        raise ValueError(f"{declared}, a compression ratio of {ratio:.0f}:1; above "
                         f"{_size(RATIO_FREE_BYTES)}, more than {MAX_COMPRESSION_RATIO:.0f}:1 "
                         f"is refused unread as a zip bomb")
    for member in members:
        _check_header(zip_file, member, where)


def _check_header(zip_file: zipfile.ZipFile, member: zipfile.ZipInfo, where: str) -> None:
    """The member's .npy header accounts for exactly its declared uncompressed size."""
    key = member.filename.removesuffix(".npy")
    try:
        with zip_file.open(member) as stream:
            version = npy_format.read_magic(stream)
            if version == (1, 0):
                shape, _, dtype = npy_format.read_array_header_1_0(stream, _MAX_HEADER_BYTES)
            elif version == (2, 0):
                shape, _, dtype = npy_format.read_array_header_2_0(stream, _MAX_HEADER_BYTES)
            else:
                raise ValueError(f".npy format version {version[0]}.{version[1]}; "
                                 f"expected 1.0 or 2.0")
            header_bytes = stream.tell()
    except _CORRUPT_ARCHIVE_ERRORS as error:
        raise ValueError(
            f"{where}: key '{key}' cannot be read (corrupt or truncated file): {error}"
        ) from error
    except ValueError as error:
        reason = " ".join(str(error).split())  # numpy's message may span lines
        raise ValueError(f"{where}: key '{key}' has no valid .npy header: {reason}") from error
    if dtype.hasobject:
        raise ValueError(
            f"{where}: key '{key}' holds a pickled object array; refusing to unpickle it "
            "(only numeric, bool and unicode arrays are read)"
        )
    array_bytes = math.prod(shape) * dtype.itemsize
    if header_bytes + array_bytes != member.file_size:
        raise ValueError(
            f"{where}: key '{key}' declares shape {shape} of {dtype} ({array_bytes:,} bytes) "
            f"but its member holds {member.file_size - header_bytes:,} bytes of data; "
            f"refused unread (a damaged or forged header)"
        )


def _size(num_bytes: int) -> str:
    """``num_bytes`` for a message: '512 B', '2.4 MiB', '32.0 GiB'."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if num_bytes >= scale:
            return f"{num_bytes / scale:.1f} {unit}"
    return f"{num_bytes} B"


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
