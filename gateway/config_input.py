"""Reading the config file: strict YAML and a section reader that names every key it rejects.

Why separate from the schema (gateway/config.py): this is the mechanism (duplicate keys refused,
every error one line with the file and the dotted key, unknown keys refused); config.py says what the
keys are and what they mean.

Input is bounded before and while it is parsed, because the file is read again on every SIGHUP and
a hostile or broken file must cost milliseconds, not the watchdog: at most MAX_CONFIG_BYTES, nesting
at most MAX_DEPTH levels (PyYAML's composer recurses: 5,000 levels were a RecursionError traceback),
at most MAX_NODES values counting every alias expansion (an alias bomb of 9^8 leaves builds few
objects but anything that walks them, an error message included, walks 43 million). And no error
message formats a whole value: `shown()` cuts it at MAX_SHOWN_CHARS (a formatted alias bomb was a
312 MB journal line).
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any

import yaml

from .errors import UserError

# A complete config is about 3 KB (config/vehicle-socketcan.yaml); 64 KiB is twenty times that. The
# slowest files at the caps (64 KiB of blank lines; MAX_NODES small values) parse in about 0.2-0.3 s
# on a loaded 2-core machine (`python tests/bench/bench_config_input.py`), against 1 s allowed.
MAX_CONFIG_BYTES = 64 * 1024
# The schema nests 4 levels (roles.<role>.message); 32 is any sane hand-written YAML.
MAX_DEPTH = 32
# Values (scalars, lists, mappings), alias expansions included. A config has about 150; PyYAML
# composes about 20,000 values a second here, so 5,000 bound a parse at about a quarter second.
MAX_NODES = 5_000
# Longest rendering of a value inside an error message.
MAX_SHOWN_CHARS = 80


def shown(value: Any) -> str:
    """repr(value) cut to MAX_SHOWN_CHARS (with "…"): error messages never format a whole value.

    Containers are rendered from at most a few items, so a huge (or alias-expanded) value costs
    nothing to show.
    """
    if isinstance(value, dict):
        items = list(value.items())[:8]
        text = "{" + ", ".join(f"{shown(k)}: {shown(v)}" for k, v in items) + (", …}" if len(value) > 8 else "}")
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(shown(v) for v in value[:8]) + (", …]" if len(value) > 8 else "]")
    elif isinstance(value, str):
        text = repr(value[:MAX_SHOWN_CHARS + 1])
    else:
        text = repr(value)
    return text if len(text) <= MAX_SHOWN_CHARS else text[:MAX_SHOWN_CHARS] + "…"


class StrictLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys (PyYAML silently keeps the last one) and bounds the
    document's depth and its size after alias expansion while composing it."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0                       # values so far, alias expansions included
        self._expanded: dict[int, int] = {}   # id(node) -> values in it, aliases expanded

    def _count(self, n: int, mark: Any) -> None:
        self._nodes += n
        if self._nodes > MAX_NODES:
            raise yaml.composer.ComposerError(None, None, f"more than {MAX_NODES} values (aliases expand to "
                                              f"more than the limit, or the file is too long)", mark)

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            node = self.anchors.get(event.anchor)
            if node is not None:
                self._count(self._expanded.get(id(node), 1), event.start_mark)
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                                  event.start_mark)
            before = self._nodes
            self._count(1, event.start_mark)
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        self._expanded[id(node)] = self._nodes - before
        return node


def _construct_mapping(loader: StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    mapping: dict = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in mapping:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {shown(key)}", key_node.start_mark)
        mapping[key] = loader.construct_object(value_node, deep=deep)
    return mapping


StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def read_yaml(path: Path) -> Any:
    """The file's YAML document, or one-line `UserError` naming the file (and line for a syntax error)."""
    try:
        with path.open("rb") as stream:
            raw = stream.read(MAX_CONFIG_BYTES + 1)   # never more: the file may be /dev/zero
        text = raw.decode("utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: cannot read: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read config ({str(exc)[:200]})") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise UserError(f"{path}: larger than {MAX_CONFIG_BYTES} bytes; not a gateway config")
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = (getattr(exc, "problem", None) or str(exc).splitlines()[0])[:200]
        raise UserError(f"{where}: not valid YAML ({problem})") from None


class Section:
    """A mapping being read: knows its dotted name, remembers what was read, rejects the rest."""

    def __init__(self, file: Path, dotted: str, data: Any):
        self.file = file
        self.dotted = dotted
        if not isinstance(data, dict):
            raise UserError(f"{file}: {dotted or 'top level'}: expected a mapping, got {kind(data)}")
        self.data = data
        self.seen: set[str] = set()
        self.asked: dict[str, None] = {}   # every key the reader knows, in its order, for the error

    def key(self, name: str) -> str:
        return f"{self.dotted}.{name}" if self.dotted else name

    def error(self, name: str, message: str) -> UserError:
        return UserError(f"{self.file}: {self.key(name)}: {message}")

    def has(self, name: str) -> bool:
        self.asked[name] = None
        return name in self.data

    def raw(self, name: str) -> Any:
        self.asked[name] = None
        self.seen.add(name)
        if name not in self.data:
            # `kpp:` for `kp:` is a typo of a known key, not a missing one: name what was written
            strays = [str(k) for k in self.data if k not in self.seen and k not in self.asked]
            close = difflib.get_close_matches(name, strays, n=1, cutoff=0.6)
            if close:
                raise UserError(f"{self.file}: {self.key(close[0][:MAX_SHOWN_CHARS])}: unknown key "
                                f"(did you mean {name}?)")
            raise UserError(f"{self.file}: {self.key(name)}: required key missing")
        return self.data[name]

    def section(self, name: str) -> Section:
        return Section(self.file, self.key(name), self.raw(name))

    def number(self, name: str, *, low: float | None = None, high: float | None = None,
               low_open: bool = False) -> float:
        value = self.raw(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"expected a number, got {kind(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite, got {value}")
        if low is not None and (value <= low if low_open else value < low):
            raise self.error(name, f"must be {'>' if low_open else '>='} {low:g}, got {value:g}")
        if high is not None and value > high:
            raise self.error(name, f"must be <= {high:g}, got {value:g}")
        return value

    def boolean(self, name: str) -> bool:
        value = self.raw(name)
        if not isinstance(value, bool):
            raise self.error(name, f"expected true or false, got {kind(value)}")
        return value

    def string(self, name: str) -> str:
        value = self.raw(name)
        if not isinstance(value, str) or not value:
            raise self.error(name, f"expected a non-empty string, got {kind(value)}")
        return value

    def string_list(self, name: str) -> tuple[str, ...]:
        value = self.raw(name)
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise self.error(name, f"expected a list of strings, got {kind(value)}")
        return tuple(value)

    def finish(self, allowed_extra: frozenset[str] = frozenset()) -> None:
        """Every key must have been read (or be an allowed extra): unknown keys are errors."""
        for name in self.data:
            if name not in self.seen and name not in allowed_extra:
                known = f" (known: {', '.join(self.asked)})" if self.asked else ""
                raise UserError(f"{self.file}: {self.key(str(name)[:MAX_SHOWN_CHARS])}: unknown key{known}")


def kind(value: Any) -> str:
    """What a wrong value is, for an error message: its type and (shortened) value."""
    if value is None:
        return "null"
    if isinstance(value, (dict, list)):
        return type(value).__name__
    return f"{type(value).__name__} {shown(value)}"
