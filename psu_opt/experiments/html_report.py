"""report.html: a report's Markdown as one self-contained page that opens in any browser.

The page is made by Python-Markdown (with its ``tables`` extension) from the same text as
report.md. It loads nothing: the figures are embedded as ``data:`` URIs, the style sheet is inline,
there is no script, and a Content-Security-Policy says so to the browser. Raw HTML in the text
(a file name with ``<`` in it, say) is shown as text, not interpreted.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path, PurePosixPath
from xml.etree import ElementTree

import markdown
from markdown.extensions import Extension
from markdown.treeprocessors import Treeprocessor

#: What a figure may be, by suffix.
IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".gif": "image/gif",
               ".svg": "image/svg+xml"}

#: The page fetches nothing, runs nothing: images only from data: URIs, style only inline.
CONTENT_SECURITY_POLICY = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", "Noto Sans", sans-serif;
       max-width: 64rem; margin: 2rem auto; padding: 0 1rem; line-height: 1.5; color: #1b1b1b;
       background: #fff; }
h1, h2, h3, h4 { line-height: 1.25; }
h1 { border-bottom: 2px solid #ddd; padding-bottom: .3rem; }
h2 { border-bottom: 1px solid #e5e5e5; padding-bottom: .2rem; margin-top: 2.2rem; }
table { border-collapse: collapse; margin: 1rem 0; font-size: .9rem; font-variant-numeric: tabular-nums;
        display: block; overflow-x: auto; max-width: 100%; }
th, td { border: 1px solid #c8c8c8; padding: .25rem .6rem; text-align: left; vertical-align: top; }
th { background: #eef1f4; }
tbody tr:nth-child(even) { background: #f8f9fa; }
img { display: block; max-width: 100%; height: auto; margin: 1rem auto .3rem; }
code { font-family: ui-monospace, "DejaVu Sans Mono", monospace; font-size: .9em; background: #f3f3f3;
       padding: 0 .2rem; border-radius: 3px; }
""".strip()


def figure_data_uri(folder: Path, src: str) -> str:
    """The figure ``src`` (a file name relative to ``folder``) as a ``data:`` URI."""
    rel = PurePosixPath(src)
    mime = IMAGE_TYPES.get(rel.suffix.lower())
    path = Path(folder, *rel.parts)
    if mime is None or rel.is_absolute() or ":" in src or ".." in rel.parts or not path.is_file():
        raise ValueError(f"{folder}: the report shows {src!r}, which is not a figure file beside it")
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


class _Embed(Treeprocessor):
    """After the inline patterns: each <img> gets its file as a data: URI; in table cells, the
    ``\\|`` of a code span is ``|`` (GFM takes the table's escape off before the cell's inline
    parsing, Python-Markdown keeps it inside backticks)."""

    def __init__(self, md, folder: Path):
        super().__init__(md)
        self.folder = folder

    def run(self, root: ElementTree.Element) -> None:
        for img in root.iter("img"):
            img.set("src", figure_data_uri(self.folder, img.get("src", "")))
        for tag in ("th", "td"):
            for cell in root.iter(tag):
                for code in cell.iter("code"):
                    if code.text:
                        code.text = code.text.replace("\\|", "|")


class _SelfContained(Extension):
    def __init__(self, folder: Path):
        super().__init__()
        self.folder = folder

    def extendMarkdown(self, md) -> None:  # noqa: N802 (Python-Markdown's name)
        # Raw HTML is text: the report quotes file names and values the user chose.
        md.preprocessors.deregister("html_block")
        md.inlinePatterns.deregister("html")
        md.treeprocessors.register(_Embed(md, self.folder), "psu_opt_embed", 5)  # after "inline" (20)


def report_html(text: str, folder: str | Path, title: str) -> str:
    """The page for the Markdown ``text`` whose figures are files in ``folder``."""
    body = markdown.Markdown(extensions=["tables", _SelfContained(Path(folder))]).convert(text)
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta http-equiv="Content-Security-Policy" content="{CONTENT_SECURITY_POLICY}">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{html.escape(title)}</title>\n<style>\n{STYLE}\n</style>\n</head>\n<body>\n{body}\n"
            "</body>\n</html>\n")
