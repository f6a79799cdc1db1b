"""Rewrite a few entries of a YAML file in place, keeping every other character as it was.

``psu-opt register`` writes the fitted registration into the user's config. Dumping the whole
document again would lose its comments and reflow its lists, and a round-trip YAML library reads
YAML 1.2 where psu-opt's loader reads 1.1. So the entries are spliced into the text instead, at the
character positions the loader's own composer gives for each node (``yaml.compose``: start and
end marks). Only the replaced values' text changes (with what lies between their items: comments
inside a replaced value go); new entries and mappings are inserted as lines with the indentation
of their siblings. The line ending (``\\n`` or ``\\r\\n``), a byte-order mark and a missing final
newline are kept.

After splicing, the new text is read again and must be the old document with just those entries
set; anything else (an anchor on a replaced value that an alias elsewhere uses, say) is an
:class:`~psu_opt.exceptions.InputError` and nothing is written.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

import yaml

from psu_opt.exceptions import InputError
from psu_opt.io import dump_yaml, plain_data

_STEP = 2  # indentation step of a new block where the document shows none


def scalar_text(value: Any) -> str:
    """A number, boolean, None or text as the YAML dumper writes it; a float round-trips exactly
    (``repr``, with ``.0`` before an exponent so that a YAML 1.1 reader takes it as a float)."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return dump_yaml(value).split("\n...")[0].rstrip("\n")  # quoted where psu-opt's loader would misread it
    if isinstance(value, int):
        return str(value)
    text = repr(float(value)).lower()
    if text in ("nan", "inf", "-inf"):
        return {"nan": ".nan", "inf": ".inf", "-inf": "-.inf"}[text]
    if "." not in text and "e" in text:
        text = text.replace("e", ".0e", 1)
    return text


def flow_text(value: Any) -> str:
    """``value`` (lists, mappings, scalars) in YAML flow style on one line."""
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{scalar_text(k)}: {flow_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(flow_text(v) for v in value) + "]"
    return scalar_text(value)


def _block_entry(key: Any, value: Any, col: int, step: int, nl: str) -> str:
    """``key: value`` as block lines at column ``col``: a mapping nested, a list of lists as one
    flow row per line, anything else in flow style on the key's line."""
    pad = " " * col
    if isinstance(value, Mapping) and value:
        return f"{pad}{scalar_text(key)}:{nl}" + "".join(_block_entry(k, v, col + step, step, nl)
                                                         for k, v in value.items())
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, (list, tuple)) for v in value):
        return f"{pad}{scalar_text(key)}:{nl}" + "".join(f"{pad}{' ' * step}- {flow_text(v)}{nl}" for v in value)
    return f"{pad}{scalar_text(key)}: {flow_text(value)}{nl}"


class _Text:
    """The document's text with helpers on character positions."""

    def __init__(self, text: str):
        self.text = text
        first = text.find("\n")
        self.nl = "\r\n" if first > 0 and text[first - 1] == "\r" else "\n"

    def line_start(self, index: int) -> int:
        return self.text.rfind("\n", 0, index) + 1

    def after_line(self, index: int) -> int:
        """The position just past the end (line break included) of the line holding ``index``."""
        end = self.text.find("\n", index)
        return len(self.text) if end < 0 else end + 1

    def column(self, index: int) -> int:
        start = self.line_start(index)
        return index - start - (1 if self.text.startswith("\ufeff") and start == 0 else 0)


def _content_end(node: yaml.Node) -> int:
    """The position just past a node's last character of content (a block collection's end mark
    lies at the next token, past any comments; its last descendant's does not)."""
    if isinstance(node, yaml.ScalarNode) or node.flow_style or not node.value:
        return node.end_mark.index
    last = node.value[-1]
    return _content_end(last[1] if isinstance(node, yaml.MappingNode) else last)


def _is_null(node: yaml.Node) -> bool:
    return isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null"


class _Splice:
    def __init__(self, text: str, source: str):
        self.t = _Text(text)
        self.source = source
        self.edits: list[tuple[int, int, str]] = []

    def where(self, node: yaml.Node) -> str:
        return f"{self.source}:{self.t.text.count(chr(10), 0, node.start_mark.index) + 1}"

    def key_column(self, mapping: yaml.MappingNode) -> int:
        return self.t.column(mapping.value[0][0].start_mark.index)

    def insert_entries(self, mapping: yaml.MappingNode | None, entries: dict, col: int, step: int) -> None:
        """Add ``entries`` (keys the mapping lacks) to a mapping (None: the empty document)."""
        t = self.t
        if mapping is not None and mapping.flow_style:
            body = ", ".join(f"{scalar_text(k)}: {flow_text(v)}" for k, v in entries.items())
            if mapping.value:
                self.edits.append((_content_end(mapping.value[-1][1]),) * 2 + (", " + body,))
            else:
                at = mapping.end_mark.index - 1  # the closing brace
                self.edits.append((at, at, body))
            return
        lines = "".join(_block_entry(k, v, col, step, t.nl) for k, v in entries.items())
        if mapping is None or not mapping.value:
            at = len(t.text)
        else:
            at = t.after_line(max(_content_end(mapping.value[-1][1]) - 1, 0))
        if at == len(t.text) and t.text and not t.text.endswith("\n"):
            lines = t.nl + lines[: -len(t.nl)]  # the file had no final line break, nor will it
        self.edits.append((at, at, lines))

    def replace_value(self, key: yaml.Node, node: yaml.Node, value: Any, step: int) -> None:
        t = self.t
        path = key.value
        if node.start_mark.index < key.end_mark.index:
            raise InputError(f"{self.where(key)}: {path}: an alias; register writes the value in place, so write "
                             "the value out there (nothing was written)")
        if _is_null(node) and node.start_mark.index == node.end_mark.index:  # `key:` with nothing after it
            if isinstance(value, Mapping):
                col = t.column(key.start_mark.index) + step
                lines = "".join(_block_entry(k, v, col, step, t.nl) for k, v in value.items())
                at = t.after_line(key.end_mark.index)
                if at == len(t.text) and not t.text.endswith("\n"):
                    lines = t.nl + lines[: -len(t.nl)]
                self.edits.append((at, at, lines))
            else:
                self.edits.append((node.start_mark.index, node.end_mark.index, " " + flow_text(value)))
            return
        if isinstance(node, yaml.ScalarNode) or node.flow_style:
            start, end = node.start_mark.index, node.end_mark.index
            text = flow_text(value)
            if (isinstance(node, yaml.SequenceNode) and "\n" in t.text[start:end] and isinstance(value, (list, tuple))
                    and len(value) > 1):  # a value laid out one item per line stays so
                text = "[" + ("," + t.nl + " " * (t.column(start) + 1)).join(flow_text(v) for v in value) + "]"
            self.edits.append((start, end, text))
            return
        if not isinstance(node, yaml.SequenceNode) or not isinstance(value, (list, tuple)):
            raise InputError(f"{self.where(node)}: {path}: expected a list to replace")
        col = t.column(node.start_mark.index)
        pad = " " * col
        inner_block = (isinstance(node.value[0], yaml.SequenceNode) and not node.value[0].flow_style)
        lines = []
        for item in value:
            if inner_block and isinstance(item, (list, tuple)) and item:
                lines.append(f"{pad}- - {flow_text(item[0])}{t.nl}"
                             + "".join(f"{pad}  - {flow_text(v)}{t.nl}" for v in item[1:]))
            else:
                lines.append(f"{pad}- {flow_text(item)}{t.nl}")
        start = t.line_start(node.start_mark.index)
        end = t.after_line(_content_end(node) - 1)
        text = "".join(lines)
        if end == len(t.text) and not t.text.endswith("\n"):
            text = text[: -len(t.nl)]
        self.edits.append((start, end, text))

    def apply(self) -> str:
        out = self.t.text
        for start, end, text in sorted(self.edits, key=lambda e: e[0], reverse=True):
            out = out[:start] + text + out[end:]
        return out


def _find(mapping: yaml.MappingNode, key: str):
    for k, v in mapping.value:
        if isinstance(k, yaml.ScalarNode) and k.value == key and k.tag == "tag:yaml.org,2002:str":
            return k, v
    return None


def _expected(doc: Any, path: tuple[str, ...], entries: dict) -> Any:
    out = copy.deepcopy(doc) if doc is not None else {}
    here = out
    for key in path:
        if not isinstance(here.get(key), dict):
            here[key] = {}
        here = here[key]
    here.update(copy.deepcopy(entries))
    return out


def set_entries(text: str, path: tuple[str, ...], entries: Mapping[str, Any], source: str = "<text>") -> str:
    """``text`` with the mapping at ``path`` (keys from the top) holding ``entries``: each entry's
    value replaced where the key is, added after the mapping's last entry where it is not; missing
    mappings along ``path`` are created under their parent, indented as its other entries are.
    Every other character of ``text`` stays as it was."""
    entries = plain_data(dict(entries))
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        before = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{source}: malformed YAML ({exc})") from None
    s = _Splice(text, source)
    if root is not None and not isinstance(root, yaml.MappingNode):
        raise InputError(f"{source}: expected a mapping at the top of the file")
    node, col, step, parent_col = root, 0, None, None
    for depth, key in enumerate(path):
        if node is not None and node.value:
            col = s.key_column(node)
            if parent_col is not None and col > parent_col and step is None:
                step = col - parent_col
        found = _find(node, key) if node is not None else None
        if found is None:
            nested: Any = entries
            for k in reversed(path[depth + 1:]):
                nested = {k: nested}
            s.insert_entries(node, {key: nested}, col, step or _STEP)
            return _checked(s, before, path, entries, source)
        key_node, value = found
        if _is_null(value):
            nested = entries
            for k in reversed(path[depth + 1:]):
                nested = {k: nested}
            s.replace_value(key_node, value, nested, step or _STEP)
            return _checked(s, before, path, entries, source)
        if not isinstance(value, yaml.MappingNode):
            raise InputError(f"{s.where(value)}: {'.'.join(path[:depth + 1])}: expected a mapping")
        parent_col, node = col, value
    col = s.key_column(node) if node.value else col + (step or _STEP)
    if node.value and parent_col is not None and step is None and col > parent_col:
        step = col - parent_col
    missing = {}
    for key, new in entries.items():
        found = _find(node, key)
        if found is None:
            missing[key] = new
        else:
            s.replace_value(found[0], found[1], new, step or _STEP)
    if missing:
        s.insert_entries(node, missing, col, step or _STEP)
    return _checked(s, before, path, entries, source)


def _checked(s: _Splice, before: Any, path: tuple[str, ...], entries: dict, source: str) -> str:
    out = s.apply()
    try:
        after = yaml.safe_load(out)
    except yaml.YAMLError as exc:
        after = exc
    if after != _expected(before, path, entries):
        raise InputError(f"{source}: cannot write {'.'.join(path)} in place (an anchor or alias on it?); write its "
                         "values out in the file; nothing was written")
    return out
