"""The documentation site: it builds with warnings as errors, every internal link resolves, and its
pages open in headless Chromium without console errors.

The build here is the quick one (the gallery's examples are not executed: sphinx-gallery's
``plot_gallery=0``), of a copy of docs/, examples/ and benchmarks/results/ in a temporary folder, so
the repository's own docs/_build and docs/auto_examples are never touched; ``make docs`` builds the
full site with the examples run. The tests skip, saying what is missing, without the docs tools
(``pip install -e ".[docs]"``) or without Chromium.
"""

import html.parser
import importlib.util
import pathlib
import posixpath
import shutil
import subprocess
import sys
import urllib.parse

import pytest

from . import browser

ROOT = pathlib.Path(__file__).resolve().parent.parent
#: the modules `make docs` needs (the `[docs]` extra)
DOCS_TOOLS = (
    "sphinx",
    "pydata_sphinx_theme",
    "numpydoc",
    "sphinx_click",
    "sphinx_gallery",
    "myst_parser",
    "matplotlib",
)
#: what the build reads: the pages, the gallery's scripts, the benchmark results the pages include
SOURCES = ("docs", "examples", "benchmarks/results")
#: URL schemes that leave the site (not checked: the site is read offline, and they are not internal)
EXTERNAL = ("http", "https", "mailto", "ftp", "data", "javascript", "tel")


def _missing_tools():
    missing = [m for m in DOCS_TOOLS if importlib.util.find_spec(m) is None]
    return f"docs tools not installed: {', '.join(missing)} (pip install -e '.[docs]')" if missing else None


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The quick build of the site: (its html folder, the build's output)."""
    reason = _missing_tools()
    if reason:
        pytest.skip(reason)
    tree = tmp_path_factory.mktemp("site")
    for part in SOURCES:
        shutil.copytree(
            ROOT / part,
            tree / part,
            ignore=shutil.ignore_patterns("_build", "auto_examples", "sg_execution_times.rst", "__pycache__"),
        )
    out = tree / "html"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-b",
            "html",
            "-q",
            "-W",
            "--keep-going",
            "-D",
            "plot_gallery=0",
            "-d",
            str(tree / "doctrees"),
            str(tree / "docs"),
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tree,
    )
    assert proc.returncode == 0, f"the site does not build cleanly:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return out, proc.stderr


class _Page(html.parser.HTMLParser):
    """The ids of a page and the (attribute, URL) of every link and resource it names."""

    def __init__(self):
        super().__init__()
        self.ids, self.urls = set(), []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        for key in ("id", "name"):
            if attrs.get(key) and (key == "id" or tag == "a"):
                self.ids.add(attrs[key])
        for key in ("href", "src"):
            if attrs.get(key) is not None:
                self.urls.append((tag, attrs[key]))


def _parse(path):
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def _pages(out):
    """The built pages (not the theme's templates that _static/ carries along)."""
    return sorted(p for p in out.rglob("*.html") if p.relative_to(out).parts[0] != "_static")


def test_the_site_builds_without_warnings_and_has_every_part(site):
    out, stderr = site
    assert "WARNING" not in stderr and "ERROR" not in stderr, stderr[-4000:]
    pages = {p.relative_to(out).as_posix() for p in _pages(out)}
    expected = {
        "index.html",
        "getting-started.html",
        "when-to-use.html",
        "api.html",
        "cli.html",
        "citation.html",
        "guarantees.html",
        "design.html",
        "architecture.html",
        "benchmarks/index.html",
        "guide/index.html",
        "guide/configs.html",
        "guide/stages.html",
        "guide/selfcheck.html",
        "guide/scale.html",
        "guide/noise.html",
        "guide/deform.html",
        "guide/view.html",
        "auto_examples/index.html",
    }
    assert expected <= pages, sorted(expected - pages)
    examples = sorted(p.stem for p in (ROOT / "examples").glob("plot_*.py"))
    assert len(examples) >= 8
    assert {f"auto_examples/{e}.html" for e in examples} <= pages
    # the references are generated, not empty: the estimator's parameters and every command
    api = (out / "api.html").read_text(encoding="utf-8")
    assert 'id="sakecli.SAKE"' in api and "n_geodesic_neighbors" in api and 'id="sakecli.deform"' in api
    cli = (out / "cli.html").read_text(encoding="utf-8")
    for command in ("run", "graph", "solve", "transform", "dimension", "deform", "inspect", "plot", "view"):
        assert f'id="sake-{command}"' in cli, command


def test_every_internal_link_resolves(site):
    out, _ = site
    parsed = {p: _parse(p) for p in _pages(out)}
    broken = []
    for page, info in parsed.items():
        for tag, url in info.urls:
            parts = urllib.parse.urlsplit(url)
            if parts.scheme in EXTERNAL or parts.netloc or (not parts.path and not parts.fragment):
                continue
            target = page if not parts.path else (page.parent / urllib.parse.unquote(parts.path))
            target = pathlib.Path(posixpath.normpath(target.as_posix()))
            if target.is_dir():
                target = target / "index.html"
            if not target.is_file():
                broken.append(f"{page.relative_to(out)}: <{tag}> {url} (no file)")
                continue
            if parts.fragment and target.suffix == ".html":
                ids = parsed[target].ids if target in parsed else _parse(target).ids
                if urllib.parse.unquote(parts.fragment) not in ids:
                    broken.append(f"{page.relative_to(out)}: <{tag}> {url} (no anchor)")
    checked = sum(len(i.urls) for i in parsed.values())
    assert checked > 1000, f"only {checked} links found: is the parser reading the pages?"
    assert not broken, f"{len(broken)} broken internal links:\n" + "\n".join(broken[:40])


def test_pages_open_in_headless_chromium_without_console_errors(site):
    reason = browser.missing()
    if reason:
        pytest.skip(reason)
    out, _ = site
    # every page of the top level and every section's index, and the first page of each section
    # (the pages of a section share their layout; opening all of them would take minutes)
    pages, sections = [], set()
    for page in _pages(out):
        parts = page.relative_to(out).parts
        if len(parts) == 1 or page.name == "index.html" or parts[0] not in sections:
            pages.append(page)
            sections.add(parts[0])
    driver = browser.start()
    try:
        problems = []
        for page in pages:
            driver.get(page.resolve().as_uri())
            driver.execute_script("return document.readyState")
            errors = browser.console_errors(driver)
            remote = browser.remote_requests(driver)
            if errors or remote:
                problems.append(f"{page.relative_to(out)}: console errors {errors}, remote requests {remote}")
            if not driver.find_elements("css selector", "main h1"):
                problems.append(f"{page.relative_to(out)}: no article heading rendered")
    finally:
        driver.quit()
    assert not problems, "\n".join(problems[:20])
