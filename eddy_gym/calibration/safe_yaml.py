"""A YAML loader for untrusted calibration files.

``yaml.safe_load`` never runs code, but it still trusts the shape of a document:

* anchors and aliases (``&a`` / ``*a``) let a few hundred bytes stand for a tree of
  billions of nodes ("billion laughs"); the parser shares the nodes, but anything
  that walks the result (``str()``, validation, printing) expands them;
* an anchor may refer to itself, making a cyclic list that ``str()`` never finishes;
* a mapping may repeat a key, and the last value silently wins;
* YAML 1.1 reads ``75e-3`` as the string ``"75e-3"`` (its floats need a dot).

:func:`load_untrusted_yaml` reads at most :data:`MAX_FILE_BYTES`, decodes UTF-8 strictly,
parses with the C loader (``yaml.CSafeLoader``) when PyYAML was built with it, refuses
duplicate keys, cycles, nesting deeper than :data:`MAX_DEPTH` and aliases that add more
than :data:`MAX_ALIAS_NODES` nodes, and reads ``75e-3`` as a float. Every refusal is a
:class:`UntrustedYamlError` (a ``ValueError``) whose message names the file.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, SequenceNode

__all__ = [
    "MAX_ALIAS_NODES",
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "MAX_INT_DIGITS",
    "GuardedLoader",
    "UntrustedYamlError",
    "load_untrusted_yaml",
    "make_guarded_loader",
    "parse_untrusted_yaml",
    "read_capped_text",
]

MAX_FILE_BYTES = 16 * 1024 * 1024
"""Largest calibration file read (bytes, 16 MiB); the real ones are 3-22 kB."""
MAX_ALIAS_NODES = 10_000
"""Most nodes that aliases may add when the document is expanded into a tree."""
MAX_DEPTH = 64
"""Deepest nesting of lists and mappings (the mpem format needs 5)."""
MAX_INT_DIGITS = 1000
"""Longest integer literal converted (characters); longer ones are refused before ``int()``."""

_BASE_LOADER: type = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MERGE_TAG = "tag:yaml.org,2002:merge"
# YAML 1.1 floats need a dot; also accept the exponent form people write anyway (75e-3, 1E6).
_EXPONENT_FLOAT = re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$")


class UntrustedYamlError(ValueError):
    """A calibration file refused before or while parsing; the message names the file."""


class _Refusal(yaml.YAMLError):
    """Raised inside the loader; turned into :class:`UntrustedYamlError` with the file name."""


def make_guarded_loader(base: type) -> type:
    """A subclass of ``base`` (``yaml.CSafeLoader`` or ``yaml.SafeLoader``) with the checks above."""

    class Guarded(base):
        def get_single_node(self) -> Node | None:
            """Compose the document, then check its node graph before anything is constructed."""
            node = super().get_single_node()
            if node is not None:
                check_node_graph(node)
            return node

        def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
            """A mapping whose explicit keys are all different (merge keys ``<<`` excepted)."""
            _refuse_duplicate_keys(self, node)
            return super().construct_mapping(node, deep=deep)

        def construct_guarded_int(self, node: Node) -> int:
            """An integer literal of at most :data:`MAX_INT_DIGITS` characters."""
            if len(node.value) > MAX_INT_DIGITS:
                line = node.start_mark.line + 1
                raise _Refusal(f"integer of {len(node.value)} digits (line {line}); at most {MAX_INT_DIGITS} allowed")
            return super().construct_yaml_int(node)

    Guarded.__name__ = Guarded.__qualname__ = f"Guarded{base.__name__}"
    Guarded.add_constructor("tag:yaml.org,2002:int", Guarded.construct_guarded_int)
    Guarded.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT, list("-+0123456789"))
    return Guarded


def _refuse_duplicate_keys(loader: Any, node: MappingNode) -> None:
    """Raise if two explicit keys of ``node`` are equal (YAML says keys are unique; PyYAML keeps the last)."""
    seen: set[Any] = set()
    for key_node, _ in node.value:
        if key_node.tag == _MERGE_TAG:
            continue
        key = loader.construct_object(key_node, deep=True)
        try:
            duplicate = key in seen
            seen.add(key)
        except TypeError:  # unhashable: the base class refuses it with its own message
            continue
        if duplicate:
            line = key_node.start_mark.line + 1
            raise _Refusal(f"{key!r:.60}: duplicate mapping key (line {line}); each key may appear only once")


GuardedLoader: type = make_guarded_loader(_BASE_LOADER)
"""The loader used: guarded ``CSafeLoader`` when PyYAML has its C extension, else guarded ``SafeLoader``."""
PureGuardedLoader: type = make_guarded_loader(yaml.SafeLoader)
"""The same checks over the pure-Python ``SafeLoader`` (the fallback; tested directly)."""


def _children(node: Node) -> list[Node]:
    if isinstance(node, SequenceNode):
        return list(node.value)
    if isinstance(node, MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def _expanded_sizes(root: Node) -> dict[int, tuple[int, int]]:
    """Per node id: (nodes in its subtree with aliases expanded, nesting depth), iteratively.

    Sizes saturate just above the alias bound, so a bomb costs no big integers.
    :raises _Refusal: on a cycle (an anchor used inside itself)
    """
    cap = MAX_ALIAS_NODES * 4 + 1
    done: dict[int, tuple[int, int]] = {}
    on_path: set[int] = set()
    stack: list[tuple[Node, bool]] = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        key = id(node)
        if children_done:
            sub = [done[id(c)] for c in _children(node)]
            size = min(cap, 1 + sum(s for s, _ in sub))
            depth = 1 + max((d for _, d in sub), default=0)
            done[key] = (size, depth)
            on_path.discard(key)
            continue
        if key in done:
            continue
        if key in on_path:
            line = node.start_mark.line + 1
            raise _Refusal(f"an anchor is used inside itself (line {line}); cyclic documents are not allowed")
        on_path.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in _children(node) if id(c) not in done)
    return done


def check_node_graph(root: Node) -> None:
    """Refuse cycles, nesting deeper than :data:`MAX_DEPTH` and alias expansion past the bound.

    :raises _Refusal: naming the top-level key whose value is at fault, where there is one
    """
    sizes = _expanded_sizes(root)
    size, depth = sizes[id(root)]
    if depth > MAX_DEPTH:
        raise _Refusal(f"{_worst_key(root, sizes, 1)}nested {depth} levels deep; at most {MAX_DEPTH} allowed")
    if size - len(sizes) > MAX_ALIAS_NODES:
        raise _Refusal(
            f"{_worst_key(root, sizes, 0)}YAML aliases expand to more than {MAX_ALIAS_NODES} extra nodes; "
            f"at most {MAX_ALIAS_NODES} allowed (write the values out instead of aliasing them)"
        )


def _worst_key(root: Node, sizes: dict[int, tuple[int, int]], index: int) -> str:
    """``"key: "`` for the top-level key whose value has the largest size (index 0) or depth (1)."""
    if not isinstance(root, MappingNode) or not root.value:
        return ""
    key_node, _ = max(root.value, key=lambda kv: sizes[id(kv[1])][index])
    return f"{key_node.value[:60]}: " if isinstance(key_node.value, str) else ""


def parse_untrusted_yaml(text: str, origin: str, loader: type | None = None) -> Any:
    """Parse YAML text with :data:`GuardedLoader` (or ``loader``, one made by :func:`make_guarded_loader`).

    :param origin: name used in error messages (usually the file path)
    :raises UntrustedYamlError: for invalid YAML or a refused document, naming ``origin``
    """
    try:
        return yaml.load(text, Loader=loader or GuardedLoader)  # a SafeLoader subclass
    except _Refusal as exc:
        raise UntrustedYamlError(f"{origin}: {exc}") from None
    except yaml.YAMLError as exc:
        raise UntrustedYamlError(f"{origin}: not valid YAML: {_one_line(exc)}") from None
    except RecursionError:  # the pure-Python composer recurses per nesting level
        raise UntrustedYamlError(f"{origin}: not valid YAML: nested too deeply; at most {MAX_DEPTH} levels") from None
    except (ValueError, OverflowError, TypeError) as exc:  # e.g. a timestamp 2020-13-45, base64 in !!binary
        raise UntrustedYamlError(f"{origin}: not valid YAML: {exc}") from None


def _one_line(exc: yaml.YAMLError) -> str:
    """PyYAML's multi-line message (problem, ``in "<unicode string>", line L, column C``) as one line."""
    lines = [line.strip() for line in str(exc).replace('"<unicode string>"', "the file").splitlines()]
    return "; ".join(line for line in lines if line)


def read_capped_text(path: Path) -> str:
    """The file's text, refusing files over :data:`MAX_FILE_BYTES` and text that is not UTF-8.

    :raises OSError: if the file cannot be opened or read (FileNotFoundError, IsADirectoryError, ...)
    :raises UntrustedYamlError: if it is too large or not UTF-8, naming the file
    """
    with path.open("rb") as fh:
        data = fh.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise UntrustedYamlError(
            f"{path}: file is larger than {MAX_FILE_BYTES} bytes (16 MiB), the limit for a calibration"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UntrustedYamlError(f"{path}: not UTF-8 text: byte {exc.start}: {exc.reason}") from None


def load_untrusted_yaml(path: str | Path) -> Any:
    """Read and parse one YAML file that may be hostile (see the module docstring).

    :raises OSError: if the file cannot be read
    :raises UntrustedYamlError: naming the file, for anything refused
    """
    path = Path(path)
    return parse_untrusted_yaml(read_capped_text(path), str(path))
