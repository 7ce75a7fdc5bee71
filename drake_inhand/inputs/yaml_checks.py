"""The checks every YAML file a user writes (a scenario, a setup, a joint map) passes before
it is loaded: :func:`read_yaml`. A regular file of at most :data:`MAX_YAML_BYTES`, UTF-8
without NUL bytes, one YAML document whose top level is a mapping, no duplicate key in any
mapping (PyYAML keeps the last one silently), no ``!!python/...`` tag (never executed: every
loader here is a SafeLoader, but the tag is refused by name), no key that YAML reads as
something other than a name (``on:`` is a bool), at most :data:`MAX_YAML_DEPTH` levels of
nesting and :data:`MAX_YAML_NODES` nodes with aliases expanded. Each failure is one line of
the caller's error type naming the file and the line.

PyYAML only, no Drake and no model: it sits in the bottom layer (``inputs``) because
``model`` (scenarios and setups, through ``model.typed_yaml``) and ``logs`` (joint maps)
both read such files and neither may import the other.
"""

from __future__ import annotations

from pathlib import Path

import yaml

# The largest YAML file read (bytes). A scenario or a setup is a few KB (the shipped ones are
# under 4 KB) and a joint map under 1 KB. Drake's typed loader is pure Python, about 7 s per
# MiB here (twice that to locate a bad field), so this bounds a load to a few seconds, and a
# 100 MB file fails at once.
MAX_YAML_BYTES = 256 * 1024
# The deepest nesting of mappings and lists. The schemas nest at most 6 levels (a scenario's
# estimator settings); the Python loader recurses once per level, up to Python's limit.
MAX_YAML_DEPTH = 32
# The most nodes a document may have with its aliases expanded, which is what the typed
# loader walks. A file without aliases within MAX_YAML_BYTES has fewer (a node takes at least
# 2 bytes); aliases of aliases grow exponentially (a "billion laughs"), stopped here.
MAX_YAML_NODES = 200_000

# libyaml's composer, ~20x faster than the pure-Python one, when PyYAML was built with it.
_COMPOSER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_TAG_PREFIX = "tag:yaml.org,2002:"
STRING_KEYS = (f"{_TAG_PREFIX}str",)
"""Key tags of a schema's mappings: names only."""
STRING_OR_INDEX_KEYS = (f"{_TAG_PREFIX}str", f"{_TAG_PREFIX}int")
"""Key tags of a map from log joints (names, or column indices 0, 1, …)."""
# What a key YAML reads as other than a name is, for the error.
_KINDS = {f"{_TAG_PREFIX}{tag}": kind for tag, kind in (
    ("int", "an integer"), ("float", "a number"), ("bool", "a boolean"), ("null", "null"),
    ("timestamp", "a date"), ("binary", "binary data"))}
# The longest message of a library's quoted in an error (pybind's type errors list every
# overload).
MAX_QUOTED_CHARS = 300


def one_line(text: str, limit: int = MAX_QUOTED_CHARS) -> str:
    """``text`` on one line, its whitespace collapsed, cut at ``limit`` characters."""
    words = " ".join(str(text).split())
    return words if len(words) <= limit else words[:limit - 1] + "…"


def read_yaml(path: Path, error_type: type[Exception], key_tags=STRING_KEYS,
              describe: str = "") -> str:
    """The text of the YAML file ``path``, checked as the module docstring says.

    ``key_tags`` are the YAML tags a mapping key may resolve to (names by default);
    ``describe`` (e.g. ``"not a joint map"``) goes between the file and the detail of every
    error. Raises ``error_type`` with one line naming the file and, where known, the line.
    """
    path = Path(path)
    lead = f"{path}: {describe}: " if describe else f"{path}: "

    def fail(detail: str):
        raise error_type(lead + detail)

    if path.is_dir():
        fail("is a directory, not a YAML file")
    if not path.exists():
        fail("file not found")
    if not path.is_file():
        fail("is not a regular file")
    data, problem = _read_bytes(path)
    if problem:
        fail(problem)
    if len(data) > MAX_YAML_BYTES:
        fail(f"is over {MAX_YAML_BYTES} bytes; a YAML file here is at most that (a scenario "
             f"or setup is a few KB)")
    nul = data.find(b"\0")
    if nul >= 0:
        fail(f"line {_line_of(data, nul)}: contains a NUL byte; a YAML file is text")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        fail(f"line {_line_of(data, error.start)}: byte {error.start} "
             f"(0x{data[error.start]:02x}) is not UTF-8; save the file as UTF-8")
    try:
        root = yaml.compose(text, Loader=_COMPOSER)
    except yaml.YAMLError as error:
        fail(_syntax_error(error, text))
    except RecursionError:
        fail(f"nests deeper than {MAX_YAML_DEPTH} levels")
    if root is None:
        fail("is empty; expected a mapping of fields")
    if not isinstance(root, yaml.MappingNode):
        kind = "a list" if isinstance(root, yaml.SequenceNode) else f"the value {root.value!r}"
        fail(f"line {root.start_mark.line + 1}: the top level is {one_line(kind, 60)}; "
             f"expected a mapping of fields")
    _check_nodes(root, fail, key_tags)
    return text


def _read_bytes(path: Path) -> tuple[bytes, str]:
    """Up to MAX_YAML_BYTES + 1 bytes of ``path``, or why they cannot be read."""
    try:
        size = path.stat().st_size
        if size > MAX_YAML_BYTES:
            return b"", (f"is {size} bytes; a YAML file here is at most {MAX_YAML_BYTES} "
                         f"bytes (a scenario or setup is a few KB)")
        with path.open("rb") as file:
            return file.read(MAX_YAML_BYTES + 1), ""
    except OSError as error:
        return b"", f"cannot be read: {error.strerror or error}"


def _line_of(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def _syntax_error(error: yaml.YAMLError, text: str) -> str:
    """One line for a PyYAML error: line and column, the problem, its context."""
    mark = getattr(error, "problem_mark", None)
    if mark is None and hasattr(error, "position"):  # a ReaderError: a character index
        line = text[:error.position].count("\n") + 1
        code = f" (character #x{error.character:04x})" if isinstance(error.character, int) \
            else ""
        return f"line {line}: {one_line(error.reason)}{code}"
    if mark is None:
        return f"not valid YAML: {one_line(error)}"
    problem = one_line(error.problem or "")
    lines = text.splitlines()
    if mark.line < len(lines):
        indent = lines[mark.line][:len(lines[mark.line]) - len(lines[mark.line].lstrip())]
        if "\t" in indent:
            problem = f"a tab in the indentation ({problem}); YAML indents with spaces only"
    where = f"line {mark.line + 1}, column {mark.column + 1}"
    context_mark = getattr(error, "context_mark", None)
    if error.context and context_mark is not None:
        problem += f" ({one_line(error.context)} at line {context_mark.line + 1})"
    return f"{where}: not valid YAML: {problem}"


def _check_nodes(root: yaml.Node, fail, key_tags) -> None:
    """Walks the composed document once per distinct node (aliases share nodes) and calls
    ``fail`` with a one-line detail on the first node the module docstring refuses."""
    sizes: dict[int, int] = {}  # id(node) -> nodes under it, aliases expanded
    open_nodes: set[int] = set()

    def at(node) -> str:
        return f"line {node.start_mark.line + 1}, column {node.start_mark.column + 1}"

    def visit(node: yaml.Node, depth: int) -> int:
        if id(node) in sizes:
            return sizes[id(node)]
        if id(node) in open_nodes:
            fail(f"{at(node)}: an alias refers to a node that contains it")
        if depth > MAX_YAML_DEPTH:
            fail(f"{at(node)}: nests deeper than {MAX_YAML_DEPTH} levels")
        if node.tag.startswith(f"{_TAG_PREFIX}python/"):
            fail(f"{at(node)}: the tag !!{node.tag[len(_TAG_PREFIX):]} is not allowed (a file "
                 f"here holds data, never Python objects)")
        open_nodes.add(id(node))
        size = 1
        if isinstance(node, yaml.MappingNode):
            first_line: dict[tuple[str, str], int] = {}
            for key, value in node.value:
                if key.tag == f"{_TAG_PREFIX}merge":  # '<<: *defaults' merges a mapping
                    size += visit(value, depth + 1)
                    continue
                if not isinstance(key, yaml.ScalarNode):
                    fail(f"{at(key)}: a key is a list or mapping; keys are names")
                if key.tag not in key_tags:
                    kind = _KINDS.get(key.tag, key.tag)
                    fail(f"{at(key)}: the key {key.value!r} is read as {kind}; keys are "
                         f"names (quote it: \"{key.value}\")")
                ident = (key.tag, key.value)
                if ident in first_line:
                    fail(f"{at(key)}: duplicate key {key.value!r} (first at line "
                         f"{first_line[ident]}); YAML would keep only the last")
                first_line[ident] = key.start_mark.line + 1
                size += 1 + visit(value, depth + 1)
        elif isinstance(node, yaml.SequenceNode):
            for item in node.value:
                size += visit(item, depth + 1)
        open_nodes.discard(id(node))
        if size > MAX_YAML_NODES:
            fail(f"{at(node)}: holds over {MAX_YAML_NODES} values with its aliases "
                 f"expanded; a file here is far smaller")
        sizes[id(node)] = size
        return size

    visit(root, 0)
