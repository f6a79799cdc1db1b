"""YAML in and out: a hardened loader and the dumper whose text it reads back the same.

The loader refuses duplicate keys, alias bombs and recursive aliases, and the YAML 1.1 forms that
YAML 1.2 reads otherwise, each in one line naming the file and line.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from psu_opt.exceptions import InputError
from psu_opt.io.reading import MAX_YAML_BYTES, read_text


#: An alias may add at most this many nodes to a document, all aliases together. A config a person
#: writes adds a few dozen; a "billion laughs" file adds 10**9 (and every repr or walk of the value
#: would then never return).
MAX_YAML_ALIAS_NODES = 100_000
#: The YAML 1.2 booleans; YAML 1.1 also reads yes/no/on/off (in three cases) as booleans.
_YAML_BOOLEANS = ("true", "True", "TRUE", "false", "False", "FALSE")


class _Refusal(yaml.YAMLError):
    """A well-formed YAML document that psu-opt refuses: the problem and where (``problem_mark``)."""

    def __init__(self, problem: str, mark):
        super().__init__(problem)
        self.problem, self.problem_mark = problem, mark


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate keys, aliases that expand past
    :data:`MAX_YAML_ALIAS_NODES` nodes or into themselves, and the YAML 1.1 forms that YAML 1.2 reads
    otherwise (octal ``0240``, base-60 ``2:40``, ``1_60``, ``0x1F``, ``0b101``, booleans ``yes``/``no``/
    ``on``/``off``); it reads 1.6e2 as a number (YAML 1.2)."""

    def compose_document(self):
        self._expanded_size: dict[int, int] = {}  # id(node) -> nodes once every alias is expanded
        self._open_anchors: set[str] = set()  # anchors of the collections being composed
        self._alias_nodes = 0
        return super().compose_document()

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            target = self.anchors.get(event.anchor)
            if target is not None:  # an undefined alias is the composer's own error
                if event.anchor in self._open_anchors:
                    raise _Refusal(f"alias *{event.anchor} refers to the node that contains it (a recursive "
                                   "YAML structure, which no psu-opt file has)", event.start_mark)
                self._alias_nodes += self._expanded_size[id(target)]
                if self._alias_nodes > MAX_YAML_ALIAS_NODES:
                    raise _Refusal(f"alias *{event.anchor} expands the document past {MAX_YAML_ALIAS_NODES:,} "
                                   "nodes (a YAML alias bomb?); write the values out instead", event.start_mark)
            return super().compose_node(parent, index)
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            self._open_anchors.add(anchor)
        node = super().compose_node(parent, index)
        self._open_anchors.discard(anchor)
        if isinstance(node, yaml.MappingNode):
            size = 1 + sum(self._expanded_size[id(k)] + self._expanded_size[id(v)] for k, v in node.value)
        elif isinstance(node, yaml.SequenceNode):
            size = 1 + sum(self._expanded_size[id(v)] for v in node.value)
        else:
            size = 1
        self._expanded_size[id(node)] = size
        return node

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise _Refusal("'<<' merge keys are YAML 1.1 only and psu-opt does not read them; write the keys out",
                               key_node.start_mark)
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, (str, int, float, bool)) and key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key) if isinstance(key, (str, int, float, bool)) else None
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_bool(self, node):
        text = node.value
        if text in _YAML_BOOLEANS:
            return text.lower() == "true"
        meaning = str(text.lower() in ("yes", "on")).lower()
        raise _Refusal(f"'{text}' is read as the boolean {meaning} by YAML 1.1 and as text by YAML 1.2; "
                       f"write {meaning} for the boolean, or quote it ('{text}') for text", node.start_mark)

    def construct_yaml_int(self, node):
        text = node.value
        if re.fullmatch(r"[-+]?(?:0|[1-9][0-9]*)", text):
            digits = len(text.lstrip("+-"))
            if digits > 4000:  # int() refuses past 4300 digits; the readers say why a long one is wrong
                raise _Refusal(f"an integer of {digits} digits is beyond any value psu-opt reads", node.start_mark)
            return int(text)
        raise _Refusal(_yaml11_number(text), node.start_mark)

    def construct_yaml_float(self, node):
        text = node.value
        if "_" in text or ":" in text or re.match(r"[-+]?0[0-9]+(?:[eE]|$)", text):
            raise _Refusal(_yaml11_number(text), node.start_mark)
        return super().construct_yaml_float(node)


_Loader.add_constructor("tag:yaml.org,2002:bool", _Loader.construct_yaml_bool)
_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)
_Loader.add_constructor("tag:yaml.org,2002:float", _Loader.construct_yaml_float)
# YAML 1.1 wants a dot in a float ("1.6e2" stays a string); YAML 1.2 and users do not.
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$"), list("-+0123456789."))


def _yaml11_value(text: str) -> int | float | None:
    """What YAML 1.1 makes of a plain number ``text`` (as PyYAML reads it), or None."""
    body = text.lstrip("+-").replace("_", "")
    sign = -1 if text.startswith("-") else 1
    try:
        if ":" in body:
            value = 0.0 if "." in body else 0
            for part in body.split(":"):
                value = 60 * value + (float(part) if "." in part else int(part))
            return sign * value
        if body[:2] in ("0x", "0X", "0b", "0B"):
            return sign * int(body[2:], 16 if body[1] in "xX" else 2)
        if body[:1] == "0" and len(body) > 1 and body.isdigit():
            return sign * int(body, 8)
        return sign * (float(body) if "." in body or "e" in body.lower() else int(body))
    except ValueError:
        return None


def _yaml11_number(text: str) -> str:
    """Why a plain scalar that YAML 1.1 reads as a number is refused: what YAML 1.1 and YAML 1.2 make
    of it, and what to write instead."""
    shown = text if len(text) <= 40 else text[:40] + "..."
    body = text.lstrip("+-")
    value = _yaml11_value(text)
    as_11 = "" if value is None else f", {value:g}" if isinstance(value, float) else f", {value}"
    write = "" if value is None else f"write {value:g}, or " if isinstance(value, float) else f"write {value}, or "
    if body[:2] in ("0x", "0X"):
        return f"'{shown}' is a hexadecimal integer{as_11}; {write}quote it for text (psu-opt reads decimal numbers)"
    if "_" in body:
        return (f"'{shown}' is read as {text.replace('_', '')} by YAML 1.1, which drops underscores, and as text "
                f"by YAML 1.2; {write}quote it for text")
    if ":" in body:
        return (f"'{shown}' is a YAML 1.1 base-60 number{as_11}, and text in YAML 1.2; {write}quote it ('{shown}') "
                "for text")
    if body[:2] in ("0b", "0B"):
        return f"'{shown}' is a YAML 1.1 binary integer{as_11}, and text in YAML 1.2; {write}quote it for text"
    if body[:1] == "0" and body.isdigit() and set(body) <= set("01234567"):
        decimal = int(text, 10)
        return (f"'{shown}' is a YAML 1.1 octal integer{as_11}, and YAML 1.2 reads it as {decimal}; write {decimal} "
                f"(or {value}) without the leading zero, or quote it for text")
    decimal = f"as {int(text, 10)}; write {int(text, 10)}" if body.isdigit() else "as a number; write the number"
    return (f"'{shown}' has a leading zero: YAML 1.1 reads it as text and YAML 1.2 {decimal} without the "
            "leading zero, or quote it for text")


#: Nesting deeper than this is no config a person wrote.
MAX_YAML_DEPTH = 100


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file safely; a missing, malformed, duplicate-keyed or absurdly nested file is an
    :class:`InputError`."""
    p = Path(path)
    text = read_text(p, MAX_YAML_BYTES)
    depth = max((len(m) for m in re.findall(r"[\[{]+", text)), default=0)
    if depth > MAX_YAML_DEPTH:
        raise InputError(f"{p}: nested more than {MAX_YAML_DEPTH} levels deep")
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except _Refusal as exc:
        raise InputError(f"{p}:{exc.problem_mark.line + 1}: {exc.problem}") from None
    except yaml.reader.ReaderError as exc:  # a NUL or other control character: it has no mark, only a position
        line = text.count("\n", 0, exc.position) + 1
        char = exc.character
        code = ord(char) if isinstance(char, str) else char
        raise InputError(f"{p}:{line}: a character YAML does not allow ({char!r}, code {code}); remove it") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "malformed YAML"
        raise InputError(f"{p}: malformed YAML{where}: {problem}") from None
    except RecursionError:
        raise InputError(f"{p}: nested too deeply to be a psu-opt file") from None


class _Dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):
    """``yaml.SafeDumper`` that quotes every text :func:`load_yaml` would read as something else
    ("1.6e2", "08"), so that what psu-opt writes it reads back the same.

    It emits through libyaml where PyYAML has it (5x faster on a model file's covariance; the
    representer and resolver, which decide what is written, are the same Python classes); only
    where long quoted strings fold differs from the pure-Python emitter."""


_Dumper.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$"), list("-+0123456789."))


def dump_yaml(data: Any) -> str:
    """YAML text of plain data (keys in their order) that :func:`load_yaml` reads back the same."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=False)
