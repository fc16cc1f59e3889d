"""Build the offline slide decks and the static course website from one execution of each lecture.

Usage (from the repository root; ``./course slides OUT`` and ``./course site OUT`` run this)::

    .venv/bin/python lectures/build_site.py OUT [--fast] [--only slides|site] [NAME ...]

Each lecture (``lectures/NN_name.md``) is executed once on the ``butterfly-edu`` kernel
(``export_slides.executed_notebook``); the executed notebook gives both

- ``OUT/NN_name.slides.html``: a reveal.js deck (``export_slides.export_deck``) in which every
  subslide taller than the 960x700 frame scrolls inside the frame instead of being clipped, and
  the answers of the "predict, then check" questions (``<details>`` blocks) are speaker notes
  (press ``s`` in the deck), so the audience predicts before it sees the answer;
- ``OUT/NN_name.html``: a page of the course website (nbconvert's JupyterLab HTML template) with
  navigation (previous, contents, next, the deck), and ``OUT/index.html``, the contents.

reveal.js, MathJax 2, require.js and jQuery are copied into ``OUT/_static/`` from pinned npm
packages (``export_slides.WEB_PACKAGES``, installed once by npm); no page loads anything from the
network. Widgets need a kernel: in the decks and the site each widget's output is replaced by a
line saying so (the live version is JupyterLab, with RISE for live slides).

Why not Jupyter Book 2 / MyST (``mystmd``): its HTML theme (``book-theme``) is downloaded from
GitHub at build time, which an offline or registry-only machine cannot do.

Exit code 0 on success; a one-line error (exit code 1) naming the lecture when one fails.
"""
from __future__ import annotations

import argparse
import copy
import html
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from export_slides import (HIDDEN_INPUT_TAGS, ExportError, copy_assets, executed_notebook, lecture_sources,  # noqa: E402  (a sibling script)
                           export_deck, web_assets)

#: The reveal.js frame (nbconvert's default width and height, in CSS pixels of the slide).
FRAME_HEIGHT = 700
#: A cell that calls ``checks(...)`` verifies the text (hidden like a ``verification`` cell, even untagged).
VERIFICATION_CALL = re.compile(r"^checks\(", re.M)
WIDGET_MIME = "application/vnd.jupyter.widget-view+json"
WIDGET_NOTE = ("<p class=\"offline-widget\"><em>Interactive widget: it runs in JupyterLab "
               "(<code>./course lab</code>, or live slides with RISE), not in this offline copy.</em></p>")
DETAILS = re.compile(r"<details>\s*<summary>(?P<summary>.*?)</summary>(?P<body>.*?)</details>", re.S)

#: Tall subslides scroll inside the frame (reveal.js would clip them); leaf sections only, since a
#: vertical stack's own section holds its subslides.
DECK_CSS = f"""<style id="butterfly-edu-fit">
.reveal .slides > section:not(.stack), .reveal .slides > section.stack > section {{
  max-height: {FRAME_HEIGHT}px; overflow-y: auto; overflow-x: hidden; }}
</style>
"""
SITE_CSS = """<style id="butterfly-edu-site">
nav.course-nav { display: flex; gap: 1.5em; padding: 0.6em 1em; border-bottom: 1px solid #ccc;
  font-family: sans-serif; font-size: 14px; background: #f7f7f7; position: sticky; top: 0; z-index: 10; }
nav.course-nav a { text-decoration: none; }
</style>
"""


def offline_outputs(notebook):
    """Replace widget outputs (which need a kernel) by a note, and drop the saved widget state.

    Without this nbconvert loads the widget renderer from unpkg.com, and the widgets it draws
    could not react anyway. Returns the number of widget outputs replaced.

    Examples
    --------
    >>> import nbformat
    >>> nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("w")])
    >>> nb.cells[0].outputs = [nbformat.v4.new_output("display_data", {WIDGET_MIME: {}, "text/plain": "w"})]
    >>> offline_outputs(nb)
    1
    >>> "text/html" in nb.cells[0].outputs[0].data
    True
    """
    import nbformat

    replaced = 0
    notebook.metadata.pop("widgets", None)
    for cell in notebook.cells:
        if cell.cell_type != "code":
            continue
        outputs = []
        for output in cell.get("outputs", []):
            if WIDGET_MIME in output.get("data", {}):
                replaced += 1
                output = nbformat.v4.new_output("display_data", {"text/html": WIDGET_NOTE, "text/plain": "widget"})
            outputs.append(output)
        cell.outputs = outputs
    return replaced


def answers_as_notes(notebook):
    """Move each ``<details>`` answer of a markdown cell into a speaker-notes cell right after it.

    The deck's audience sees the question; the presenter's notes window (``s``) shows the answer.
    Returns the number of notes made.

    Examples
    --------
    >>> import nbformat
    >>> nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(
    ...     "Predict: sign?\\n\\n<details><summary>Answer</summary>\\n\\nPositive.\\n\\n</details>\\n")])
    >>> answers_as_notes(nb), [c.metadata.get("slideshow", {}).get("slide_type") for c in nb.cells]
    (1, [None, 'notes'])
    >>> nb.cells[1].source
    '**Answer.** Positive.'
    """
    import nbformat

    cells, made = [], 0
    for cell in notebook.cells:
        cells.append(cell)
        if cell.cell_type != "markdown" or "<details>" not in cell.source:
            continue
        answers = [(m.group("summary").strip(), m.group("body").strip()) for m in DETAILS.finditer(cell.source)]
        if not answers:
            continue
        cell.source = DETAILS.sub("", cell.source).rstrip()
        for summary, body in answers:
            note = nbformat.v4.new_markdown_cell(f"**{summary}.** {body}")
            note.metadata["slideshow"] = {"slide_type": "notes"}
            cells.append(note)
            made += 1
    notebook.cells = cells
    return made


def fit_deck(path):
    """Add the stylesheet that makes tall subslides scroll inside the frame to a written deck."""
    text = path.read_text(encoding="utf-8")
    path.write_text(text.replace("</head>", DECK_CSS + "</head>", 1), encoding="utf-8")


def lecture_title(notebook, fallback):
    """The first markdown heading of the notebook (its ``# ...`` line), else ``fallback``."""
    for cell in notebook.cells:
        if cell.cell_type == "markdown":
            for line in cell.source.splitlines():
                if line.startswith("# "):
                    return line[2:].strip()
    return fallback


def export_page(notebook, target, navigation, title):
    """Write one page of the course website (JupyterLab HTML template, local MathJax)."""
    from nbconvert import HTMLExporter
    from traitlets.config import Config

    config = Config()
    config.TagRemovePreprocessor.enabled = True
    config.TagRemovePreprocessor.remove_input_tags = {"remove_input"}
    config.HTMLExporter.mathjax_url = "_static/mathjax/MathJax.js?config=TeX-AMS_CHTML-full,Safe"
    config.HTMLExporter.require_js_url = "_static/requirejs/require.js"
    config.HTMLExporter.jquery_url = "_static/jquery/jquery.min.js"
    exporter = HTMLExporter(config=config)
    exporter.mermaid_js_url = "data:text/javascript,export default {initialize() {}};"
    body, _ = exporter.from_notebook_node(notebook, resources={"metadata": {"name": title}})
    body = body.replace("</head>", SITE_CSS + "</head>", 1)
    body = re.sub(r"(<body[^>]*>)", lambda m: m.group(1) + navigation, body, count=1)
    target.write_text(body, encoding="utf-8")
    return target


def navigation_bar(names, index):
    """The links at the top of a site page: previous, contents, next, and this lecture's deck."""
    links = []
    if index > 0:
        links.append(f'<a rel="prev" href="{names[index - 1]}.html">&larr; {names[index - 1]}</a>')
    links.append('<a href="index.html">Contents</a>')
    if index + 1 < len(names):
        links.append(f'<a rel="next" href="{names[index + 1]}.html">{names[index + 1]} &rarr;</a>')
    links.append(f'<a href="{names[index]}.slides.html">Slides</a>')
    return '<nav class="course-nav">' + "".join(links) + "</nav>"


def write_index(out, entries, with_site, with_slides):
    """Write ``OUT/index.html``: the lectures, each with its page and its deck."""
    rows = []
    for name, title in entries:
        links = []
        if with_site:
            links.append(f'<a href="{name}.html">read</a>')
        if with_slides:
            links.append(f'<a href="{name}.slides.html">slides</a>')
        rows.append(f"<li><strong>{html.escape(name[:2])}</strong> {html.escape(title)} &middot; "
                    + " &middot; ".join(links) + "</li>")
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<title>Butterfly robot: lectures</title>"
            "<style>body{font-family:sans-serif;max-width:48em;margin:2em auto;line-height:1.6}</style></head>\n"
            "<body><h1>Motion control of the butterfly robot: lectures</h1>\n"
            "<p>The executed lectures, readable offline. The live notebooks: <code>./course lab</code>.</p>\n"
            "<ol class=\"lectures\">\n" + "\n".join(rows) + "\n</ol></body></html>\n")
    (out / "index.html").write_text(page, encoding="utf-8")


def build(out, names, fast=False, slides=True, site=True, report=print):
    """Execute each lecture once and write its deck and/or site page into ``out``.

    Parameters
    ----------
    out : Path
        Output folder (made if missing); ``_static/`` is copied into it.
    names : list of str
        Lecture file names (``NN_name.md``).
    fast : bool
        Execute with ``BUTTERFLY_EDU_FAST=1``.
    slides, site : bool
        What to write.
    report : callable
        Called with one line per written file.

    Returns
    -------
    dict
        Per lecture: ``{"widgets": replaced widget outputs, "notes": speaker notes}``.

    Examples
    --------
    >>> build(Path("/tmp/site"), ["01_overview.md"], fast=True)    # doctest: +SKIP
    """
    out.mkdir(parents=True, exist_ok=True)
    copy_assets(web_assets(), out / "_static")
    stems = [name[:-3] for name in names]
    entries, counts = [], {}
    for index, name in enumerate(names):
        try:
            notebook = executed_notebook(name, fast)
        except Exception as exc:  # a failing cell: name the lecture, keep one line
            lines = str(exc).strip().splitlines()
            raise ExportError(f"{name}: execution failed: {type(exc).__name__}: {lines[-1] if lines else ''}") from None
        widgets = offline_outputs(notebook)
        for cell in notebook.cells:   # verification cells: outputs only, in the decks and on the site
            if cell.cell_type == "code" and (HIDDEN_INPUT_TAGS & set(cell.metadata.get("tags", []))
                                             or VERIFICATION_CALL.search(cell.source)):
                cell.metadata["tags"] = sorted(set(cell.metadata.get("tags", [])) | {"remove_input"})
        title = lecture_title(notebook, stems[index])
        entries.append((stems[index], title))
        notes = 0
        if site:
            page = export_page(copy.deepcopy(notebook), out / f"{stems[index]}.html", navigation_bar(stems, index), title)
            report(f"wrote {page}")
        if slides:
            notes = answers_as_notes(notebook)
            deck = export_deck(notebook, out / f"{stems[index]}.slides.html")
            fit_deck(deck)
            report(f"wrote {deck}")
        counts[stems[index]] = {"widgets": widgets, "notes": notes}
    write_index(out, entries, site, slides)
    report(f"wrote {out / 'index.html'}")
    return counts


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", help="output folder (made if missing)")
    parser.add_argument("names", nargs="*", help="lectures, e.g. 01_overview (default: all)")
    parser.add_argument("--fast", action="store_true", help="execute with BUTTERFLY_EDU_FAST=1 (smaller grids)")
    parser.add_argument("--only", choices=("slides", "site"), help="write only the decks or only the site")
    args = parser.parse_intermixed_args(argv)
    try:
        build(Path(args.out), lecture_sources(args.names), fast=args.fast, slides=args.only in (None, "slides"),
              site=args.only in (None, "site"))
    except (ExportError, OSError) as exc:
        print(f"build_site: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
