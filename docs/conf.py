"""Sphinx configuration of the sakecli documentation (built offline by `make docs`)."""

import os
import re
import sys
import warnings

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import sakecli  # noqa: E402

project = "sakecli"
author = "the sakecli authors"
copyright = "sakecli authors, MIT licence"
version = release = sakecli.__version__

extensions = [
    "sphinx.ext.autodoc",
    "numpydoc",
    "sphinx_click",
    "sphinx_gallery.gen_gallery",
    "myst_parser",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = [
    "_build",
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "auto_examples/*.zip",
    "auto_examples/*.md5",
    "auto_examples/*.codeobj.json",
    "sg_execution_times.rst",
]
myst_heading_anchors = 3
# no math extension: MathJax would be fetched from the network, and the site is read offline
myst_enable_extensions = ["colon_fence"]

# the reference is built from the docstrings as they are: no class member tables numpydoc would
# have to resolve, no links to other projects' inventories (the build is offline)
numpydoc_show_class_members = False
numpydoc_validation_checks = set()
numpydoc_xref_param_type = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"
autodoc_default_options = {"members": False}

html_theme = "pydata_sphinx_theme"
html_title = f"sakecli {release}"
html_static_path = []
# a fresh browser has no stored light/dark choice: without a default the theme logs a console error
html_context = {"default_mode": "auto"}
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "header_links_before_dropdown": 5,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": [],
}
html_show_sourcelink = False
html_copy_source = False

# the gallery: every examples/plot_*.py runs at build time (``-D plot_gallery=0`` skips running them)
sphinx_gallery_conf = {
    "examples_dirs": os.path.join(ROOT, "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"plot_",
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "show_memory": False,
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "min_reported_time": 1,
    "write_computation_times": False,
}

os.environ.setdefault("MPLBACKEND", "Agg")
# a warning printed by an example goes into its page, not the build log
warnings.filterwarnings("ignore", category=UserWarning, message="Matplotlib is currently using agg")


# The docstrings are written for ``help()`` as much as for this site: ``|x|`` is an absolute value
# and a table is a Markdown pipe table. Before numpydoc reads them, a pipe table becomes a
# list-table and a bare ``|`` is escaped (reStructuredText would read ``|x|`` as a substitution).
_LITERAL = re.compile(r"(``.*?``)")
_TRAILING_UNDERSCORE = re.compile(r"(?<=\()(\w+)_(?=[,)])")  # shape (n_features_in_,): not a link


def _cells(line):
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


def _escape_bars(line):
    parts = _LITERAL.split(line)
    return "".join(
        p if p.startswith("``") else _TRAILING_UNDERSCORE.sub(r"\1\\_", p.replace("|", r"\|")) for p in parts
    )


def _pipe_table(rows, indent):
    out = [f"{indent}.. list-table::", f"{indent}   :header-rows: 1", ""]
    for row in rows:
        for j, cell in enumerate(row):
            out.append(f"{indent}   {'*' if j == 0 else ' '} - {_escape_bars(cell)}")
    return out + [""]


def _docstring_for_rst(app, what, name, obj, options, lines):
    out, i = [], 0
    while i < len(lines):
        line = lines[i]
        is_table = (
            line.lstrip().startswith("|") and i + 1 < len(lines) and re.fullmatch(r"\s*\|[\s:|-]+\|\s*", lines[i + 1])
        )
        if is_table:
            indent = line[: len(line) - len(line.lstrip())]
            rows = [_cells(line)]
            i += 2
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                rows.append(_cells(lines[i]))
                i += 1
            if out and out[-1].strip():
                out.append("")
            out.extend(_pipe_table(rows, indent))
            continue
        out.append(_escape_bars(line))
        i += 1
    lines[:] = out


def setup(app):
    app.connect("autodoc-process-docstring", _docstring_for_rst, priority=100)
