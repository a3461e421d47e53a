"""YAML reading with errors that name the file, and atomic file writes."""

from __future__ import annotations

import contextlib
import os
import re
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
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, None, "is a folder, not a file") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot read: {exc.strerror}") from None
    if len(data) > max_bytes:
        raise InputError(path, None, f"file larger than {max_bytes >> 20} MiB: refused")
    return decode_input(data, path)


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


class _NoAliasLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses aliases (``*name``, also in ``<<: *name``): an alias
    bomb (a billion laughs) cannot expand, and no value is shared between two places."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"aliases are not allowed (*{event.anchor})", event.start_mark
            )
        return super().compose_node(parent, index)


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
        return yaml.load(text, Loader=_NoAliasLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        problem = getattr(exc, "problem", None) or "malformed YAML"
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


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary file beside ``path`` to write; fsynced and renamed onto ``path`` when the
    block succeeds, removed when it raises — so ``path`` is never half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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
