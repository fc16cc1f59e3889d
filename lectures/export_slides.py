"""Export the lectures as reveal.js decks that work offline, from executed notebooks.

Usage (from the repository root)::

    .venv/bin/python lectures/export_slides.py OUT [--fast] [NAME ...]

Each lecture (``lectures/NN_name.md``) is executed on the ``butterfly-edu`` kernel (``--fast``:
``BUTTERFLY_EDU_FAST=1``), then exported by nbconvert's reveal.js template with every URL
pointing into ``OUT/_static/``: reveal.js, MathJax and require.js are copied there from npm
packages (``reveal.js``, ``mathjax`` 2, ``requirejs``, ``jquery``, installed once into ``.course-work/web``
with ``npm install``; set ``BUTTERFLY_EDU_WEB`` to use another folder). No page loads anything
from the network. Code inputs of cells tagged ``hide-input`` or ``verification`` are hidden;
their outputs stay.

Exit code 0 on success; a one-line error (and exit code 1) when a lecture fails or npm is missing.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: The npm packages the offline decks need, pinned (nbconvert's template is written for reveal.js 4).
WEB_PACKAGES = ("reveal.js@4.6.1", "mathjax@2.7.9", "requirejs@2.3.7", "jquery@3.7.1")
#: The parts of MathJax 2 the decks use (the whole package is 73 MB).
MATHJAX_PARTS = ("MathJax.js", "config", "extensions", "jax/input/TeX", "jax/output/CommonHTML", "jax/element",
                 "localization/en", "fonts/HTML-CSS/TeX/woff")
HIDDEN_INPUT_TAGS = {"hide-input", "verification"}
KERNEL = "butterfly-edu"


class ExportError(Exception):
    """A deck that cannot be made (the message names what and where)."""


def web_assets(folder=None):
    """The folder holding ``node_modules`` with the pinned packages, installing them if missing."""
    folder = Path(folder or os.environ.get("BUTTERFLY_EDU_WEB") or ROOT / ".course-work" / "web")
    modules = folder / "node_modules"
    if all((modules / name.rsplit("@", 1)[0]).is_dir() for name in WEB_PACKAGES):
        return modules
    npm = shutil.which("npm")
    if npm is None:
        raise ExportError("npm is not installed: it is needed once to fetch reveal.js and MathJax (apt-get install npm)")
    folder.mkdir(parents=True, exist_ok=True)
    result = subprocess.run([npm, "install", "--prefix", str(folder), "--no-audit", "--no-fund", "--loglevel=error",
                             *WEB_PACKAGES], capture_output=True, text=True, timeout=600)
    if result.returncode != 0:
        raise ExportError(f"npm install {' '.join(WEB_PACKAGES)} failed: {result.stderr.strip()[-300:]}")
    return modules


def copy_assets(modules, static):
    """Copy reveal.js, the used parts of MathJax and require.js into ``static``."""
    static.mkdir(parents=True, exist_ok=True)
    shutil.copytree(modules / "reveal.js" / "dist", static / "reveal.js" / "dist", dirs_exist_ok=True)
    shutil.copytree(modules / "reveal.js" / "plugin", static / "reveal.js" / "plugin", dirs_exist_ok=True)
    for part in MATHJAX_PARTS:
        source = modules / "mathjax" / part
        target = static / "mathjax" / part
        if source.is_dir():
            shutil.copytree(source, target, dirs_exist_ok=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    (static / "requirejs").mkdir(exist_ok=True)
    shutil.copy2(modules / "requirejs" / "require.js", static / "requirejs" / "require.js")
    (static / "jquery").mkdir(exist_ok=True)
    shutil.copy2(modules / "jquery" / "dist" / "jquery.min.js", static / "jquery" / "jquery.min.js")


#: Seconds a lecture cell may take: each takes seconds in fast mode, the slowest full-size ones about a minute.
CELL_TIMEOUT = {True: 120, False: 300}


def executed_notebook(name, fast):
    """The lecture ``name`` (``NN_name.md``) read by jupytext and executed, outputs kept."""
    import jupytext
    from nbclient import NotebookClient

    from nbclient.exceptions import CellTimeoutError

    environment = {"BUTTERFLY_EDU_FAST": "1" if fast else "0",
                   "MPLBACKEND": "module://matplotlib_inline.backend_inline"}
    saved = {key: os.environ.get(key) for key in environment}
    os.environ.update(environment)
    try:
        # A lecture cell takes seconds; now and then a reply from the kernel never arrives and the client
        # would wait out the whole cell timeout (seen: 600 s, both sides idle). So a shorter limit, and
        # one retry in a fresh kernel.
        for attempt in (1, 2):
            notebook = jupytext.read(HERE / name, fmt="md:myst")
            try:
                NotebookClient(notebook, timeout=CELL_TIMEOUT[bool(fast)], kernel_name=KERNEL, allow_errors=False,
                               resources={"metadata": {"path": str(HERE)}}).execute(cwd=str(HERE))
                break
            except CellTimeoutError:
                if attempt == 2:
                    raise
                print(f"{name}: a cell got no reply within {CELL_TIMEOUT[bool(fast)]} s; executing again in a fresh kernel",
                      file=sys.stderr)
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return notebook


def export_deck(notebook, target):
    """Write one offline reveal.js deck (``target``, an .html file next to ``_static/``)."""
    from nbconvert import SlidesExporter
    from traitlets.config import Config

    for cell in notebook.cells:
        if cell.cell_type == "code" and HIDDEN_INPUT_TAGS & set(cell.metadata.get("tags", [])):
            cell.metadata.setdefault("transient", {})
            cell.metadata["tags"] = sorted(set(cell.metadata["tags"]) | {"remove_input"})
    config = Config()
    config.TagRemovePreprocessor.enabled = True
    config.TagRemovePreprocessor.remove_input_tags = {"remove_input"}
    config.SlidesExporter.reveal_url_prefix = "_static/reveal.js"
    config.SlidesExporter.reveal_scroll = False
    config.SlidesExporter.reveal_theme = "white"        # its fonts ship with reveal.js (others load Google Fonts)
    config.HTMLExporter.mathjax_url = "_static/mathjax/MathJax.js?config=TeX-AMS_CHTML-full,Safe"
    config.HTMLExporter.require_js_url = "_static/requirejs/require.js"
    config.HTMLExporter.jquery_url = "_static/jquery/jquery.min.js"
    exporter = SlidesExporter(config=config)
    # The template imports mermaid (for diagrams, which the lectures do not have): a no-op module
    # inline, since Chromium refuses ES modules from file:// (not a configurable trait in nbconvert 7).
    exporter.mermaid_js_url = "data:text/javascript,export default {initialize() {}};"
    body, _ = exporter.from_notebook_node(notebook)
    target.write_text(body, encoding="utf-8")
    return target


def lecture_sources(names):
    """The lecture sources ``NN_name.md`` that ``names`` ask for (all when empty); ExportError for an unknown one."""
    available = sorted(p.name for p in HERE.glob("[0-9][0-9]_*.md"))
    wanted = [n if n.endswith(".md") else n + ".md" for n in names] or available
    unknown = [n for n in wanted if n not in available]
    if unknown:
        raise ExportError(f"no lecture {unknown[0]} in {HERE} (have: {', '.join(available)})")
    return wanted


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", help="output folder (made if missing)")
    parser.add_argument("names", nargs="*", help="lectures to export, e.g. 01_overview (default: all)")
    parser.add_argument("--fast", action="store_true", help="execute with BUTTERFLY_EDU_FAST=1 (smaller grids)")
    args = parser.parse_intermixed_args(argv)
    out = Path(args.out)
    try:
        wanted = lecture_sources(args.names)
        copy_assets(web_assets(), out / "_static")
        for name in wanted:
            try:
                notebook = executed_notebook(name, args.fast)
            except Exception as exc:  # a failing cell: name the lecture, keep one line
                raise ExportError(f"{name}: execution failed: {type(exc).__name__}: "
                                  f"{str(exc).strip().splitlines()[-1] if str(exc).strip() else ''}") from None
            deck = export_deck(notebook, out / name.replace(".md", ".slides.html"))
            print(f"wrote {deck}")
    except (ExportError, OSError) as exc:
        print(f"export_slides: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
