"""Output files: checked before a run, written whole or not at all.

A command that writes several files (a log, a summary, a plot, ...) checks all of their
paths with :func:`check_output_paths` before it starts its run, so that a path it cannot
write fails in a second rather than after the run, and so that no output overwrites an
input or another output. Each file is then written with :func:`atomic_output`: to a
temporary file beside it, renamed over the target once complete (``os.replace``), so an
existing file is only ever replaced whole, and the temporary is removed on any exception,
``SystemExit`` and ``KeyboardInterrupt`` included.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator, Mapping
from pathlib import Path

# Temporaries are hidden files in the target's folder, named after it, so that a user who
# sees one knows where it came from: ".run.npz.1234.1a2b3c4d.tmp" beside "run.npz".
_TEMPORARY_SUFFIX = ".tmp"


def temporary_path(path: Path, suffix: str = "") -> Path:
    """A fresh name for a temporary beside ``path``: hidden, unique to this process and call,
    ending in ``suffix`` (for writers that choose a format by the suffix) and ``.tmp``."""
    token = secrets.token_hex(4)
    return path.with_name(f".{path.name}.{os.getpid()}.{token}{suffix}{_TEMPORARY_SUFFIX}")


def _create_exclusively(path: Path) -> None:
    """Creates ``path`` empty, failing if anything exists there; mode 0o666 less the umask,
    the mode of any file the user creates (``tempfile.mkstemp`` would make it 0o600)."""
    os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))


def _remove_quietly(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.remove(path)


@contextlib.contextmanager
def atomic_output(path, suffix: str = "") -> Iterator[Path]:
    """Yields a temporary path beside ``path`` to write; on a normal exit the temporary is
    flushed to disk and renamed over ``path``, replacing any file there whole.

    The parent folder is created if missing. ``suffix`` (e.g. ``".png"``) goes at the end of
    the temporary's name before ``.tmp``. The temporary is created empty before it is
    yielded; the writer may truncate or replace it. On any exception (``SystemExit`` from a
    signal handler included) the temporary is removed, ``path`` is left as it was, and the
    exception propagates. The file gets the mode of a newly created file (0o666 less the
    umask), not that of the file it replaces; a symbolic link at ``path`` is replaced by the
    file, not written through.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_path(path, suffix)
    try:
        _create_exclusively(temporary)
        yield temporary
        with open(temporary, "rb") as written:
            os.fsync(written.fileno())
        os.replace(temporary, path)
    finally:
        _remove_quietly(temporary)


def write_text_atomically(path, text: str) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` through :func:`atomic_output`; returns ``path``."""
    path = Path(path)
    with atomic_output(path) as temporary:
        temporary.write_text(text, encoding="utf-8")
    return path


def check_output_paths(outputs: Mapping[str, Path | None],
                       inputs: Mapping[str, Path | None]) -> None:
    """Checks, before a run, that every output can be written and destroys nothing.

    ``outputs`` maps a name for the user (the option, ``"--log"``) to a path or None (not
    asked for); ``inputs`` maps names to the files or folders the run reads. For each
    output, in this order (a failure raises before anything is created):

    - it is not an existing folder, nor an existing file other than a regular one (a device
      or a pipe cannot be replaced by a rename);
    - it is not the same file as another output, nor as an input, by resolved path
      (``Path.resolve``: symbolic links and ``..`` followed) or, where both exist, by
      ``os.path.samefile`` (hard links);

    then its folder is created if missing and a temporary file is created in it and
    removed, which proves the folder writable (``/proc``, a read-only mount, a full quota
    fail here).

    Raises
    ------
    ValueError
        Naming the output and its path and what is wrong; OSError details included.
    """
    wanted = {name: Path(path) for name, path in outputs.items() if path is not None}
    readable = {name: Path(path) for name, path in inputs.items() if path is not None}
    for name, path in wanted.items():
        if path.is_dir():
            raise ValueError(f"{name} {path}: is a folder; expected the path of a file to write")
        if path.exists() and not path.is_file():
            raise ValueError(f"{name} {path}: exists and is not a regular file (a device or a "
                             f"pipe); expected the path of a file to write")
    names = list(wanted)
    for index, name in enumerate(names):
        for other in names[index + 1:]:
            if _same_file(wanted[name], wanted[other]):
                raise ValueError(f"{name} and {other} are the same file ({wanted[name]}); "
                                 f"expected a different path for each output")
        for input_name, input_path in readable.items():
            if _same_file(wanted[name], input_path):
                raise ValueError(f"{name} {wanted[name]}: is the {input_name} this run reads; "
                                 f"expected a path that is not an input")
    for name, path in wanted.items():
        _check_writable(name, path)


def _same_file(first: Path, second: Path) -> bool:
    if first.resolve() == second.resolve():
        return True
    try:
        return os.path.samefile(first, second)
    except OSError:  # one of them does not exist (yet)
        return False


def _check_writable(name: str, path: Path) -> None:
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"{name} {path}: cannot create its folder {folder}: "
                         f"{error.strerror or error}") from error
    probe = temporary_path(path)
    try:
        _create_exclusively(probe)
    except OSError as error:
        raise ValueError(f"{name} {path}: cannot write in {folder}: "
                         f"{error.strerror or error}") from error
    _remove_quietly(probe)
