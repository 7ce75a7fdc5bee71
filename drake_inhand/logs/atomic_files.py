"""Output files: checked before a run, written whole or not at all.

A command that writes several files (a log, a summary, a plot, ...) checks all of their
paths with :func:`check_output_paths` before it starts its run, so that a path it cannot
write fails in a second rather than after the run, and so that no output overwrites an
input or another output; the check creates nothing. Each file is then written with
:func:`atomic_output`: to a temporary file beside it, renamed over the target once complete
(``os.replace``), so an existing file is only ever replaced whole, and the temporary is
removed on any exception, ``SystemExit`` and ``KeyboardInterrupt`` included. A symbolic link
is written through (its target is replaced, with that file's permissions); a character
device or a named pipe (``/dev/stdout``, a FIFO) is written in place.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import stat
from collections.abc import Iterator, Mapping
from pathlib import Path

# Temporaries are hidden files in the target's folder, named after it, so that a user who
# sees one knows where it came from: ".run.npz.1234.1a2b3c4d.tmp" beside "run.npz".
_TEMPORARY_SUFFIX = ".tmp"
# Linux's folders of a process's open descriptors (/proc/<pid>/fd, and per thread
# /proc/<pid>/task/<tid>/fd), where /dev/stdout and /dev/fd/N lead.
_DESCRIPTOR_FOLDER = re.compile(r"/proc/[^/]+(/task/[^/]+)?/fd")
# Links followed looking for a descriptor: Linux's own limit (MAXSYMLINKS), past which
# opening the path fails with ELOOP anyway.
_MAX_LINK_HOPS = 40


def temporary_path(path: Path, suffix: str = "") -> Path:
    """A fresh name for a temporary beside ``path``: hidden, unique to this process and call,
    ending in ``suffix`` (for writers that choose a format by the suffix) and ``.tmp``."""
    token = secrets.token_hex(4)
    return path.with_name(f".{path.name}.{os.getpid()}.{token}{suffix}{_TEMPORARY_SUFFIX}")


def is_stream(path) -> bool:
    """Whether ``path`` is written in place rather than through a temporary: it is, or links
    to, a character device or a named pipe (a terminal, ``/dev/null``, a FIFO), or it names an
    open descriptor (:func:`names_a_descriptor`: ``/dev/stdout``), which a rename would not
    reach."""
    return _is_device_or_pipe(path) or names_a_descriptor(path)


def _is_device_or_pipe(path) -> bool:
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):  # missing, a dangling link or a loop, a NUL in the name
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def names_a_descriptor(path) -> bool:
    """Whether ``path`` leads, through symbolic links, to one of the process's open
    descriptors (``/dev/stdout`` → ``/proc/self/fd/1``, ``/dev/fd/3``), whatever that
    descriptor is open on: a pipe, a terminal, or a file the shell opened (``> out.csv``)."""
    current = os.path.abspath(path)
    for _ in range(_MAX_LINK_HOPS):
        folder = os.path.realpath(os.path.dirname(current))
        if _DESCRIPTOR_FOLDER.fullmatch(folder):
            return True
        try:
            current = os.path.join(folder, os.readlink(current))
        except (OSError, ValueError):  # not a link (or missing): the chain ends here
            return False
    return False


def output_target(path) -> Path:
    """The file that writing ``path`` replaces: ``path`` itself, or for a symbolic link the
    file it points to (``Path.resolve``; it may not exist yet).

    Raises
    ------
    OSError
        ``ELOOP`` for a symbolic link that leads back to itself.
    """
    path = Path(path)
    if not path.is_symlink():
        return path
    try:
        return path.resolve()
    except RuntimeError as error:  # Python < 3.13 reports a loop of links this way
        raise OSError(errno.ELOOP, os.strerror(errno.ELOOP), os.fspath(path)) from error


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

    A symbolic link at ``path`` is written through: the temporary goes beside the file it
    points to (:func:`output_target`), which it replaces; the link stays. An existing file's
    permission bits are given to the temporary before the rename (a 0600 file stays 0600); a
    new file gets 0o666 less the umask. The target's folder is created if missing.
    ``suffix`` (e.g. ``".png"``) goes at the end of the temporary's name before ``.tmp``. The
    temporary is created empty before it is yielded; the writer may truncate or replace it.
    On any exception (``SystemExit`` from a signal handler included) the temporary is
    removed, the target is left as it was, and the exception propagates.

    A character device, a named pipe or an open descriptor (:func:`is_stream`:
    ``/dev/stdout``, a FIFO) cannot be renamed over: ``path`` itself is yielded, to be
    written in place (a partial write stays partial), and nothing is flushed, renamed or
    removed.
    """
    path = Path(path)
    if is_stream(path):
        yield path
        return
    target = output_target(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_path(target, suffix)
    try:
        _create_exclusively(temporary)
        yield temporary
        with contextlib.suppress(FileNotFoundError):  # a new file keeps the umask's mode
            os.chmod(temporary, stat.S_IMODE(os.stat(target).st_mode))
        with open(temporary, "rb") as written:
            os.fsync(written.fileno())
        os.replace(temporary, target)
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
    """Checks, before a run, that every output can be written and destroys nothing; creates
    nothing (the folders of an output are created when it is written).

    ``outputs`` maps a name for the user (the option, ``"--log"``) to a path or None (not
    asked for); ``inputs`` maps names to the files or folders the run reads. For each
    output, in this order (the first failure raises):

    - it is not an existing folder, nor an existing file other than a regular one, a
      character device or a named pipe (a socket or a block device); a symbolic link is
      judged by the file it points to (:func:`output_target`), and a loop of links fails;
      an open descriptor (``/dev/stdout``) must be a pipe, a terminal or a device, since
      stdout redirected to a file can be neither replaced nor written without truncating
      it;
    - it is not the same file as another output, nor as an input, by resolved path
      (``Path.resolve``: symbolic links and ``..`` followed) or, where both exist, by
      ``os.path.samefile`` (hard links); nor a path inside a folder that is an input (a
      ROS 2 bag is a folder of files the run reads);

    then, for a character device or a pipe, that it is writable (``os.access``); for a file,
    that the nearest existing folder on its (link-resolved) path is a folder and that a
    temporary file can be created in it and removed, which proves the output can be
    written there, its missing folders included (``/proc``, a read-only mount, a full quota
    fail here; ``os.access`` would not show them to root).

    Raises
    ------
    ValueError
        Naming the output and its path and what is wrong; OSError details included.
    """
    wanted = {name: Path(path) for name, path in outputs.items() if path is not None}
    readable = {name: Path(path) for name, path in inputs.items() if path is not None}
    targets = {name: _checked_target(name, path) for name, path in wanted.items()}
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
            if input_path.is_dir() and _resolved(targets[name]).is_relative_to(
                    _resolved(input_path)):
                raise ValueError(f"{name} {wanted[name]}: is inside the {input_name} "
                                 f"{input_path}, a folder this run reads; expected a path "
                                 f"outside the inputs")
    for name, path in wanted.items():
        if is_stream(path):
            if not os.access(path, os.W_OK):
                raise ValueError(f"{name} {path}: a device or a pipe this user cannot write; "
                                 f"expected a writable output")
        else:
            _check_writable(name, path, targets[name])


def _checked_target(name: str, path: Path) -> Path:
    """The file writing ``path`` replaces (:func:`output_target`; ``path`` itself when it is
    written in place), after the checks on what is there: not a folder, nothing but a
    regular file, a character device or a pipe, and a descriptor only on a device or a
    pipe."""
    if path.is_dir():
        raise ValueError(f"{name} {path}: is a folder; expected the path of a file to write")
    if _is_device_or_pipe(path):
        return path
    if names_a_descriptor(path):  # /dev/stdout > out.csv: opening it would truncate out.csv
        raise ValueError(f"{name} {path}: names an open descriptor that is not a pipe, a "
                         f"terminal or a device (stdout redirected to a file?); expected a "
                         f"pipe (| cat > FILE) or the file's own path")
    try:
        target = output_target(path)
    except OSError as error:
        raise ValueError(f"{name} {path}: {error.strerror or error}; expected the path of a "
                         f"file to write") from error
    if path.exists() and not path.is_file():
        raise ValueError(f"{name} {path}: exists and is not a regular file, a character "
                         f"device or a pipe (a socket or a block device); expected the path "
                         f"of a file to write")
    return target


def _resolved(path: Path) -> Path:
    """``path`` with links and ``..`` followed; a loop of links (an input the run will
    refuse anyway) compares by its absolute path."""
    try:
        return path.resolve()
    except (OSError, RuntimeError):
        return path.absolute()


def _same_file(first: Path, second: Path) -> bool:
    if _resolved(first) == _resolved(second):
        return True
    try:
        return os.path.samefile(first, second)
    except OSError:  # one of them does not exist (yet)
        return False


def _check_writable(name: str, path: Path, target: Path) -> None:
    """Probes the nearest existing folder on ``target``'s path with a temporary file, which
    is removed; the missing folders below it are left to :func:`atomic_output`."""
    folder = target.parent
    ancestor = next((parent for parent in target.parents if os.path.lexists(parent)), None)
    if ancestor is None or not ancestor.is_dir():
        raise ValueError(f"{name} {path}: cannot create its folder {folder}: "
                         f"{ancestor or 'its first folder'} is not a folder")
    probe = temporary_path(ancestor / target.name)
    try:
        _create_exclusively(probe)
    except OSError as error:
        raise ValueError(f"{name} {path}: cannot write in {ancestor}: "
                         f"{error.strerror or error}") from error
    _remove_quietly(probe)
