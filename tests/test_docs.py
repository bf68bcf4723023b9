"""The documentation site: ``mkdocs build --strict`` with every tutorial executed (a warning, a
broken link or a tutorial cell that raises fails it), then the built site opened in headless
Chromium: every page loads with no console error, no failed request and no broken image, the
tutorials' figures render, and search finds a page.  Screenshots of the home page and of one
tutorial are kept in ``out/test-artefacts/`` (``RIMLESS_ARTEFACTS`` to put them elsewhere)."""

from __future__ import annotations

import functools
import http.server
import os
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = sorted((ROOT / "docs" / "tutorials").glob("*.md"))
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=1200, env=env)
    assert r.returncode == 0, (r.stdout[-3000:] + "\n" + r.stderr[-6000:])
    return out


def test_the_site_builds_strict_with_every_tutorial_executed(site):
    assert len(TUTORIALS) >= 5
    for src in TUTORIALS:
        page = (site / "tutorials" / src.stem / "index.html").read_text()
        # executed: the code's output and at least one figure, extracted beside the page
        figures = re.findall(rf'<img[^>]+src="\.\./{re.escape(src.stem)}_files/[^"]+\.png"', page)
        assert figures, f"{src.name}: no figure in the executed page"
        for name in re.findall(rf'src="\.\./({re.escape(src.stem)}_files/[^"]+)"', page):
            assert (site / "tutorials" / name).stat().st_size > 1000, name
        assert (site / "tutorials" / f"{src.stem}.ipynb").is_file()
    # generated references: every command of the CLI, the API from the docstrings
    cli = (site / "reference" / "cli" / "index.html").read_text()
    for command in ("walk", "sweep", "reproduce", "gait", "optimal-gait", "export-c", "serve"):
        assert f"rimless {command}" in cli, command
    api = (site / "reference" / "api" / "sim" / "index.html").read_text()
    assert "rimless.sim.simulate" in api and "Trajectory" in api


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):  # keep the test's output clean
        pass


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        msg = "no chromium on PATH (make setup installs Debian's chromium)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def test_every_page_loads_in_headless_chromium(site):
    playwright = pytest.importorskip("playwright.sync_api")
    executable = _chromium()
    artefacts = Path(os.environ.get("RIMLESS_ARTEFACTS", ROOT / "out" / "test-artefacts"))
    artefacts.mkdir(parents=True, exist_ok=True)
    server = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(_Quiet, directory=str(site)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}/"
    pages = sorted(p.relative_to(site).parent.as_posix() + "/"
                   for p in site.rglob("index.html") if "assets" not in p.parts)
    pages = [("" if p == "./" else p) for p in pages]
    assert len(pages) > 20
    problems: list[str] = []
    try:
        with playwright.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=executable, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            current = {"url": ""}
            page.on("console", lambda m: problems.append(f"{current['url']}: console: {m.text}")
                    if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(f"{current['url']}: error: {e}"))
            # a request cut off by the next navigation (ERR_ABORTED) is not a failure
            page.on("requestfailed", lambda r: problems.append(
                f"{current['url']}: request failed: {r.url} ({r.failure})")
                if "ERR_ABORTED" not in (r.failure or "") else None)
            for rel in pages:
                current["url"] = rel or "/"
                response = page.goto(base + rel, wait_until="load")
                if response is None or response.status != 200:
                    problems.append(f"{rel}: HTTP {response and response.status}")
                    continue
                broken = page.eval_on_selector_all(
                    "img", "els => els.filter(e => !(e.complete && e.naturalWidth > 0))"
                           ".map(e => e.getAttribute('src'))")
                problems += [f"{rel}: broken image {src}" for src in broken]
                if rel == "":
                    page.screenshot(path=str(artefacts / "site-home.png"))
                if rel == "tutorials/01-walk/":
                    figure = page.locator("img[src*='01-walk_files']").first
                    figure.scroll_into_view_if_needed()
                    page.screenshot(path=str(artefacts / "site-tutorial-walk.png"))
            # search: the index loads in a web worker and finds the tutorial by a word in it
            page.goto(base, wait_until="load")
            page.locator("label.md-search__icon, .md-search__input").first.click()
            page.locator("input.md-search__input").fill("Floquet")
            page.wait_for_selector(".md-search-result__item", timeout=15000)
            hits = page.locator(".md-search-result__item").count()
            assert hits > 0
            browser.close()
    finally:
        server.shutdown()
    assert not problems, "\n".join(problems[:40])
    assert (artefacts / "site-home.png").stat().st_size > 10_000
    assert (artefacts / "site-tutorial-walk.png").stat().st_size > 10_000
