"""YAML reading with errors that name the file, and atomic file writes."""

from __future__ import annotations

import contextlib
import math
import os
import re
import stat
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import yaml

from hilrt.rt.errors import InputError

MAX_INPUT_BYTES = 16 << 20
"""The largest input file (run config, controller, plant, platform, DBC) any loader reads:
16 MiB, far above any real one (a 100-state controller is about 0.3 MB)."""


def read_input_text(path: str | os.PathLike[str], max_bytes: int | None = None) -> str:
    """The UTF-8 text of an input file, at most ``max_bytes`` (default MAX_INPUT_BYTES);
    InputError when it is missing, unreadable, too large, binary (a NUL byte) or not UTF-8."""
    path = Path(path)
    max_bytes = MAX_INPUT_BYTES if max_bytes is None else max_bytes
    try:
        # non-blocking: opening a FIFO must not wait for a writer
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise InputError(_shown(path), None, "file not found") from None
    except OSError as exc:
        raise InputError(_shown(path), None, f"cannot read: {exc.strerror}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        what = "a folder" if stat.S_ISDIR(mode) else "a pipe, socket or device"
        raise InputError(_shown(path), None, f"is {what}, not a regular file")
    with open(fd, "rb") as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise InputError(path, None, f"cannot read: {exc.strerror}") from None
    if len(data) > max_bytes:
        raise InputError(path, None, f"file larger than {max_bytes >> 20} MiB: refused")
    return decode_input(data, path)


SHOWN_PATH_CHARS = 200
"""Longest path an error message shows whole; a longer one is shortened in the middle."""


def _shown(path: str | os.PathLike[str]) -> str:
    """``path`` for a one-line message: at most about :data:`SHOWN_PATH_CHARS` characters."""
    text = str(path)
    if len(text) <= SHOWN_PATH_CHARS:
        return text
    half = SHOWN_PATH_CHARS // 2
    return f"{text[:half]}...({len(text)} characters)...{text[-half:]}"


def decode_input(data: bytes, source: str | os.PathLike[str] | None) -> str:
    """``data`` as UTF-8 text; InputError naming the first bad byte otherwise."""
    if b"\0" in data:
        raise InputError(source, None, f"binary file (NUL byte at offset {data.index(0)})")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            source, None, f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
        ) from None


_BaseLoader = yaml.CSafeLoader if yaml.__with_libyaml__ else yaml.SafeLoader
"""libyaml's parser where PyYAML has it: a 4 MB controller file composes in seconds, not
minutes; the construction (numbers, keys) is the same Python either way."""


class _NoAliasLoader(_BaseLoader):
    """A safe loader that refuses aliases (``*name``, also in ``<<: *name``): an alias
    bomb (a billion laughs) cannot expand, and no value is shared between two places; and
    refuses duplicate keys."""

    def resolve(self, kind, value, implicit):
        """The tag of a node; a plain decimal number in one regex match (the tag the full
        resolver chain gives it), anything else through that chain."""
        if kind is yaml.ScalarNode and implicit[0]:
            m = _DECIMAL.match(value)
            if m is not None:
                return _FLOAT_TAG if m.group(1) else _INT_TAG
        return super().resolve(kind, value, implicit)

    def get_single_data(self):
        node = self.get_single_node()
        if node is None:
            return None
        _refuse_shared_nodes(node)
        return self.construct_document(node)

    def construct_mapping(self, node, deep=False):
        """A mapping whose keys are all different: a duplicate key (which PyYAML would let
        the last one win) is refused with both lines."""
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode):
                    continue  # a complex key: construct_mapping refuses an unhashable one
                key = self.construct_object(key_node)
                try:
                    first = seen.setdefault(key, key_node.start_mark)
                except TypeError:
                    continue
                if first is not key_node.start_mark:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"duplicate key {key!r} (first at line {first.line + 1})",
                        key_node.start_mark,
                    )
        return super().construct_mapping(node, deep=deep)

    def construct_sequence(self, node, deep=False):
        """A list; one of plain numbers (a matrix row) is converted in one pass, with the
        same values as one scalar at a time."""
        values = node.value
        try:
            return [_plain_number(child) for child in values]
        except ValueError:
            return super().construct_sequence(node, deep=deep)

    def construct_yaml_int(self, node):
        """An integer; one too long for Python's int-from-text limit (or for any field)
        becomes a :class:`HugeInteger`, which every number check refuses naming its field."""
        text = str(node.value)
        digits = sum(c.isalnum() for c in text)
        if digits > HUGE_INTEGER_DIGITS:
            return HugeInteger(digits)
        return super().construct_yaml_int(node)


_DECIMAL = re.compile(
    r"[-+]?(?:(?:0|[1-9][0-9]*)|((?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
    r"|[0-9]+[eE][-+]?[0-9]+))\Z"
)
"""A decimal integer (no leading zero: YAML 1.1 reads 012 as octal) or a float with a
dot or an exponent; group 1 is set for a float."""
_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"


def _plain_number(node: yaml.Node) -> float | int:
    """The number of a scalar node written as Python writes one (``1.5e-3``, ``-12``);
    ValueError for anything else (another tag, ``.inf``, ``0x1f``, octal ``012``, ``1:30``,
    a long integer), which the full constructor handles."""
    if type(node) is not yaml.ScalarNode:
        raise ValueError
    text = node.value
    if node.tag == _FLOAT_TAG:
        return float(text)
    if node.tag == _INT_TAG and len(text) <= 20:
        digits = text.lstrip("+-")
        if digits == "0" or not digits.startswith("0"):
            return int(text)
    raise ValueError


_ALIAS_PROBLEM = "aliases are not allowed"
_ALIAS = re.compile(r"(?<![^\s\[{,:])\*[^\s,\[\]{}]+")
"""An alias in YAML text (``*name`` after a space, a bracket, a comma or a colon)."""


def _refuse_shared_nodes(root: yaml.Node) -> None:
    """ComposerError at the first node reached twice: an alias (both parsers compose
    ``*name`` as the anchored node itself). Checked before anything is constructed."""
    seen: set[int] = set()
    stack = [root]
    while stack:
        node = stack.pop()
        if id(node) in seen:
            raise yaml.composer.ComposerError(None, None, _ALIAS_PROBLEM, node.start_mark)
        seen.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
        elif isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                stack.append(key)
                stack.append(value)


class HugeInteger(float):
    """An integer literal of more than :data:`HUGE_INTEGER_DIGITS` digits, read as +inf (so
    no check takes it for a finite number) and shown as ``an integer of N digits``."""

    def __new__(cls, digits: int) -> HugeInteger:
        obj = super().__new__(cls, math.inf)
        obj.digits = digits
        return obj

    def __repr__(self) -> str:
        return f"an integer of {self.digits} digits"

    __str__ = __repr__


HUGE_INTEGER_DIGITS = 400
"""Integer literals longer than this (beyond any float, far beyond any field) are not
converted (Python refuses text of more than 4300 digits)."""

_NoAliasLoader.add_constructor("tag:yaml.org,2002:int", _NoAliasLoader.construct_yaml_int)


# YAML 1.1 (PyYAML) resolves 4.8e4 or 1e-3 (no dot, or no exponent sign) as strings;
# YAML 1.2 and every person writing a config read them as numbers. One resolver here, so
# every loader agrees (the pattern is YAML 1.2's core-schema float).
_NoAliasLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$"),
    list("-+0123456789."),
)


def parse_yaml(text: str, source: str | os.PathLike[str] | None) -> Any:
    """One YAML document (safe types, no aliases); InputError with the line otherwise."""
    try:
        return yaml.load(text, Loader=_NoAliasLoader)  # a safe loader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        problem = getattr(exc, "problem", None) or "malformed YAML"
        if problem == _ALIAS_PROBLEM:  # name the first alias and its line
            alias = _ALIAS.search(text)
            if alias is not None:
                where = f"line {text.count(chr(10), 0, alias.start()) + 1}"
                problem = f"aliases are not allowed ({alias.group()})"
        raise InputError(source, where, f"malformed YAML: {problem}") from None
    except (ValueError, OverflowError, RecursionError) as exc:  # e.g. a bad timestamp
        raise InputError(source, None, f"malformed YAML: {exc}") from None


def load_yaml_document(path: str | os.PathLike[str]) -> tuple[dict[str, Any], str]:
    """``(mapping, text)`` of a YAML file whose top level must be a mapping (see
    :func:`read_input_text`, :func:`parse_yaml`); InputError otherwise."""
    text = read_input_text(path)
    data = parse_yaml(text, path)
    if not isinstance(data, Mapping):
        raise InputError(path, None, "expected a YAML mapping at the top level")
    return dict(data), text


def load_yaml_mapping(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load a YAML file whose top level must be a mapping; InputError otherwise."""
    return load_yaml_document(path)[0]


def _new_file_mode(path: Path) -> int:
    """The permission bits for a new ``path``: those of the file there, else 0666 & ~umask."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        pass
    mask = os.umask(0o077)  # read it (the only way), then put it back
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary file beside ``path`` to write; fsynced and renamed onto ``path`` when the
    block succeeds, removed when it raises — so ``path`` is never half-written. The file
    gets the mode of the file it replaces, else ``0666`` less the umask (as ``open`` gives)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _new_file_mode(path))
    finally:
        os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Atomic write of UTF-8 text (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"))
