"""report.html beside report.md, and the Markdown tables both are made from.

Three reports are generated once for the module, each small: ``validate --report`` and
``calibrate --report`` on the README's simulated data, and ``run`` of a study whose one part is
the paper's Table 6 data with a single parameter set (the study and the part's tables, figures
renamed by the study). The browser test opens report.html in headless Chromium (Debian's
``chromium``; skipped without it, except under CI, which installs it).
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import yaml

from psu_opt.cli import main
from psu_opt.experiments.html_report import report_html
from psu_opt.experiments.report import Report, markdown_table
from tests.conftest import PAPER_CONFIG, ROOT

#: What a user does not have: the project's own working files.
STALE = ("INTERFACES.md", "PAPER_NOTES", "shared/")


# ---- reading the Markdown and the HTML back ----------------------------------------------------

_DELIMITER = re.compile(r"\|(\s*:?-{3,}:?\s*\|)+")


def _cells(line: str) -> list[str]:
    """The cells of one table line, split at the unescaped ``|`` as GFM does."""
    s = line.strip()
    assert s.startswith("|") and s.endswith("|") and not s.endswith("\\|"), line
    return [c.strip() for c in re.split(r"(?<!\\)\|", s[1:-1])]


def markdown_tables(text: str) -> list[dict]:
    """Every table of ``text``: its header cells, its rows' cells, the delimiter's column count.

    Also checks what makes a table a table in every renderer: a blank line (or the start) before
    the header, and one after the last row, and no line starting with ``|`` outside a table."""
    lines = text.split("\n")
    tables, used = [], set()
    for i, line in enumerate(lines):
        if not _DELIMITER.fullmatch(line.strip()):
            continue
        assert i >= 1 and (i == 1 or not lines[i - 2].strip()), f"no blank line before the table at line {i}"
        j = i + 1
        while j < len(lines) and lines[j].strip():
            j += 1
        tables.append({"line": i, "header": _cells(lines[i - 1]), "columns": line.strip().count("|") - 1,
                       "rows": [_cells(r) for r in lines[i + 1:j]]})
        used.update(range(i - 1, j))
    stray = [n for n, line in enumerate(lines) if line.lstrip().startswith("|") and n not in used]
    assert not stray, f"table-like lines outside a table: {[lines[n] for n in stray]}"
    return tables


class _Tables(HTMLParser):
    """The <table>s of a page: per table, the header cells' text and each body row's cell count;
    and every <img> src."""

    def __init__(self):
        super().__init__()
        self.tables, self.images, self._cell = [], [], None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append({"header": [], "rows": []})
        elif tag == "tr" and self.tables:
            self.tables[-1]["rows"].append(0)
        elif tag in ("th", "td"):
            self._cell = [tag, ""]
        elif tag == "img":
            self.images.append(dict(attrs)["src"])

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1] += data

    def handle_endtag(self, tag):
        if tag in ("th", "td") and self._cell is not None:
            t = self.tables[-1]
            if self._cell[0] == "th":
                t["header"].append(self._cell[1].strip())
            else:
                t["rows"][-1] += 1
            self._cell = None


def html_tables(page: str) -> _Tables:
    p = _Tables()
    p.feed(page)
    for t in p.tables:
        t["rows"] = [n for n in t["rows"] if n]  # the header row counts no <td>
    return p


def _plain(cell: str) -> str:
    """A Markdown header cell as the browser shows it (the reports' headers use only code spans)."""
    return cell.replace("\\|", "|").replace("`", "")


# ---- the reports -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def reports(tmp_path_factory) -> dict[str, Path]:
    """{name: report directory} for a validate, a calibrate and a study report."""
    tmp = tmp_path_factory.mktemp("reports")
    data = tmp / "data.csv"
    assert main(["simulate", str(PAPER_CONFIG), str(ROOT / "experiments" / "poses_54.csv"), "--errors",
                 str(ROOT / "experiments" / "table5_errors.yaml"), "--out", str(data), "--seed", "1", "-q"]) == 0
    out = {"validate": tmp / "validate", "calibrate": tmp / "calibrate", "study": tmp / "study"}
    # The nominal model against data with errors: a large Δψ and a warning, no fit needed.
    assert main(["validate", str(PAPER_CONFIG), str(data), "--report", str(out["validate"]), "-q"]) == 0
    assert main(["calibrate", str(PAPER_CONFIG), str(data), "--out", str(tmp / "model.yaml"),
                 "--report", str(out["calibrate"]), "-q"]) == 0
    part = tmp / "table6.yaml"
    part.write_text(yaml.safe_dump({"kind": "paper_data", "title": "The paper's Table 6, one parameter set",
                                    "config": str(ROOT / "configs" / "paper_3psu_s_table6.yaml"), "seed": 0,
                                    "options": {"data": str(ROOT / "experiments" / "paper_table6.csv"),
                                                "compare": [["frame_a", "frame_b", "frame_g"]]}}))
    study = tmp / "study.yaml"
    study.write_text(yaml.safe_dump({"kind": "study", "config": str(PAPER_CONFIG),
                                     "options": {"parts": [str(part)]}}))
    assert main(["run", str(study), "--out", str(out["study"]), "-q"]) == 0
    return out


def _texts(folder: Path) -> tuple[str, str]:
    return (folder / "report.md").read_text(encoding="utf-8"), (folder / "report.html").read_text(encoding="utf-8")


REPORTS = ("validate", "calibrate", "study")


# ---- Markdown tables ---------------------------------------------------------------------------

def test_a_pipe_in_any_cell_is_escaped_and_keeps_the_columns():
    text = markdown_table(["", "max |Δψ|", "`a|b`"], [["x | y", 1.5, "two\nlines"], ["|", float("nan"), "`p|q`"]])
    (table,) = markdown_tables(text)
    assert table["header"] == ["", "max \\|Δψ\\|", "`a\\|b`"] and table["columns"] == 3
    assert [len(r) for r in table["rows"]] == [3, 3]
    assert table["rows"][0] == ["x \\| y", "1.5", "two lines"]


def test_the_html_of_a_table_shows_the_pipes_as_written(tmp_path):
    page = report_html(markdown_table(["", "max |Δψ|", "`a|b`"], [["x | y", 1.5, "`p|q`"]]), tmp_path, "t")
    (table,) = html_tables(page).tables
    assert table["header"] == ["", "max |Δψ|", "a|b"] and table["rows"] == [3]
    assert "<td>x | y</td>" in page and "<code>p|q</code>" in page


@pytest.mark.parametrize("name", REPORTS)
def test_every_table_row_has_as_many_cells_as_its_header(reports, name):
    md, _ = _texts(reports[name])
    tables = markdown_tables(md)
    assert tables, name
    for t in tables:
        where = f"{name} report, table at line {t['line']}: {t['header']}"
        assert t["columns"] == len(t["header"]), where
        assert all(len(r) == len(t["header"]) for r in t["rows"]), where
    if name in ("validate", "study"):  # the Table 7 form heads its columns max |Δψ| ...
        assert any(c.startswith("max \\|Δψ") and c.endswith("\\|") for t in tables for c in t["header"]), name


# ---- report.html -------------------------------------------------------------------------------

@pytest.mark.parametrize("name", REPORTS)
def test_every_markdown_table_is_an_html_table_with_its_header_and_rows(reports, name):
    md, page = _texts(reports[name])
    tables, parsed = markdown_tables(md), html_tables(page).tables
    assert len(parsed) == len(tables) == md.count("\n|---")
    for t, h in zip(tables, parsed):
        assert h["header"] == [_plain(c) for c in t["header"]], name
        assert h["rows"] == [len(t["header"])] * len(t["rows"]), name


@pytest.mark.parametrize("name", REPORTS)
def test_report_html_embeds_every_figure_and_loads_nothing(reports, name):
    folder = reports[name]
    md, page = _texts(folder)
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    srcs = html_tables(page).images
    assert figures and len(srcs) == len(figures)
    for fig, src in zip(figures, srcs):
        head, _, payload = src.partition(",")
        assert head == "data:image/png;base64" and base64.b64decode(payload) == (folder / fig).read_bytes(), fig
    assert not re.search(r"<(script|link|iframe|object)\b|\b(src|href)=\"(https?:|//)|url\(", page, flags=re.I)
    assert "default-src 'none'" in page and '<meta charset="utf-8">' in page
    # The characters of the report survive: every one in report.md is in report.html.
    for ch in "Δψθφσ²χ±×≥°√µ†":
        assert (ch in md) <= (ch in page), ch
    assert "σ" in page


@pytest.mark.parametrize("name", REPORTS)
def test_no_report_names_files_a_user_does_not_have(reports, name):
    for f in ("report.md", "report.html", "results.json", "config.yaml"):
        text = (reports[name] / f).read_text(encoding="utf-8")
        assert not [s for s in STALE if s in text], (name, f)


def test_raw_html_in_the_text_is_shown_as_text(tmp_path):
    page = report_html("# a <b>\n\nfile `x<y>.csv` and <img src=\"x.png\"> & <script>alert(1)</script>\n",
                       tmp_path, "title <i>")
    assert "<img" not in page and "<script" not in page and "<b>" not in page
    assert "&lt;script&gt;" in page and "<title>title &lt;i&gt;</title>" in page


@pytest.mark.parametrize("src", ["missing.png", "https://example.org/x.png", "../x.png", "/etc/x.png", "x.txt"])
def test_a_figure_that_is_not_a_file_beside_the_report_is_refused(tmp_path, src):
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(ValueError, match="not a figure file beside it"):
        report_html(f"![c]({src})\n", tmp_path, "t")


def test_report_md_and_report_html_are_written_together_or_not_at_all(tmp_path):
    report = Report(title="t")
    report.text("![a figure that was never drawn](nothing.png)")
    with pytest.raises(ValueError):
        report.write(tmp_path / "out", {"summary": "s"}, "")
    assert not (tmp_path / "out").exists() and not list(tmp_path.iterdir())
    report = Report(title="t")
    report.text(markdown_table(["max |Δψ|"], [[1.0]]))
    report.write(tmp_path / "out", {"summary": "s"}, "")
    assert sorted(p.name for p in (tmp_path / "out").glob("report.*")) == ["report.html", "report.md"]


# ---- in a browser ------------------------------------------------------------------------------

#: Writes what the page loaded into the DOM once it has loaded; --dump-dom then prints it.
CHECK_SCRIPT = """<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var blocks = Array.prototype.slice.call(document.querySelectorAll("p, li"));
  var out = {images: imgs.length,
             loaded: imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length,
             tables: document.querySelectorAll("table").length,
             text_tables: blocks.filter(function (p) { var t = p.textContent.trim();
                                                       return t.indexOf("|---") >= 0 || t.charAt(0) === "|"; }).length};
  var pre = document.createElement("pre");
  pre.id = "psu-check";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"""


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed; .ci/run installs Debian's chromium package")
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    return exe


def _browse(exe: str, page: Path, profile: Path, *args: str) -> str:
    """Chromium headless on the file ``page``, with no network (every host name fails to resolve)."""
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
           "--disable-background-networking", "--disable-component-update", "--disable-extensions",
           "--disable-sync", "--hide-scrollbars", "--host-resolver-rules=MAP * ~NOTFOUND",
           f"--user-data-dir={profile}", *args, page.as_uri()]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout


def _check_in_browser(exe: str, page_html: str, tmp: Path) -> dict:
    """The page, alone in an empty folder, with the check script (and the CSP letting it run)."""
    tmp.mkdir()
    page = tmp / "check.html"
    page.write_text(page_html.replace("default-src 'none';", "default-src 'none'; script-src 'unsafe-inline';")
                    .replace("</body>", CHECK_SCRIPT + "</body>"), encoding="utf-8")
    dom = _browse(exe, page, tmp / "profile", "--dump-dom")
    found = re.search(r'<pre id="psu-check">(.*?)</pre>', dom, flags=re.S)
    assert found, dom[-2000:]
    return json.loads(html.unescape(found.group(1)))


def test_the_browser_check_sees_a_broken_page(tmp_path):
    """The check can fail: a figure that is a file reference, a table left as text."""
    exe = _chromium()
    broken = ('<!DOCTYPE html><html><head><meta charset="utf-8"><meta http-equiv="Content-Security-Policy" '
              "content=\"default-src 'none';\"></head><body><p>| a | b |\n|---|---|</p>"
              '<img src="figure.png"></body></html>')
    assert _check_in_browser(exe, broken, tmp_path / "b") == {"images": 1, "loaded": 0, "tables": 0,
                                                              "text_tables": 1}


def test_report_html_in_headless_chromium(reports, tmp_path):
    """Every image loads, every table is a table, and the page does not render blank: the study's
    report (tables with max |Δψ| in their header, the part's figures renamed by the study)."""
    exe = _chromium()
    name = "study"
    md, page_html = _texts(reports[name])
    seen = _check_in_browser(exe, page_html, tmp_path / "check")
    n_figures, n_tables = len(re.findall(r"!\[[^\]]*\]\(", md)), len(markdown_tables(md))
    assert seen == {"images": n_figures, "loaded": n_figures, "tables": n_tables, "text_tables": 0}
    # The report itself, unchanged, alone in a folder: a screenshot with content in it.
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(reports[name] / "report.html", alone / "report.html")
    shot = tmp_path / "shot.png"
    _browse(exe, alone / "report.html", tmp_path / "profile", f"--screenshot={shot}", "--window-size=1200,1600")
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3).astype(np.uint32)
    assert len(np.unique(pixels[:, 0] << 16 | pixels[:, 1] << 8 | pixels[:, 2])) > 64  # distinct colours
    assert np.mean(np.any(pixels < 200, axis=1)) > 0.02  # more than 2 % of the page is not near white
