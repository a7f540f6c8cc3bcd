"""The tiny DAG's report: opened from file:// in headless Chromium with the network cut, every section is
there, every image loads, no console error, no empty figure cell; a full-page screenshot is written beside
it. Rebuilt, its figures are the same bytes (only the page's run facts differ) under the same key."""
import hashlib
import shutil

import pytest

from schemas.report import INDEX, SECTIONS
from stages.report import UPSTREAM
from tests.e2e.dag import artifact, graspline, store_copy

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
REBUILT = ("report",)   # rebuilt here (test_reproducible.py checks that every stage is rebuilt somewhere)


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install -y chromium)")
def test_the_tiny_report_reads_whole_in_a_browser_without_network(store):
    from playwright.sync_api import sync_playwright

    page_path = artifact(store, "report") / INDEX
    screenshot = page_path.parent.parent / f"{page_path.parent.name}-screenshot.png"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1366, "height": 800})   # a laptop's screen
        errors, requests = [], []
        page.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.on("request", lambda request: requests.append(request.url))
        page.route("http*://**", lambda route: route.abort())
        page.goto(page_path.as_uri())
        page.wait_for_load_state("load")
        sections = page.eval_on_selector_all("section", "nodes => nodes.map(n => n.id)")
        broken = page.eval_on_selector_all("img", "imgs => imgs.filter(i => !i.complete || i.naturalWidth === 0)"
                                                  ".map(i => i.getAttribute('src'))")
        images = page.eval_on_selector_all("img", "imgs => imgs.length")
        empty = page.eval_on_selector_all("td", "cells => cells.filter(c => !c.innerText.trim()).length")
        toc = page.eval_on_selector_all("nav a", "links => links.map(a => a.getAttribute('href'))")
        width = page.evaluate("document.documentElement.scrollWidth")
        page.screenshot(path=screenshot, full_page=True)
        browser.close()
    assert sections == list(SECTIONS)
    assert toc == [f"#{s}" for s in SECTIONS]
    assert images > 20 and broken == []
    assert errors == [] and not [u for u in requests if not u.startswith("file://")]
    assert empty == 0
    assert width <= 1366, "the page scrolls sideways on a laptop screen"
    assert screenshot.stat().st_size > 0


def test_graspline_path_names_the_page_and_a_rebuild_keeps_key_and_figures(store, tmp_path):
    folder = artifact(store, "report")
    assert graspline("path", "report", store=store).stdout.strip() == str((folder / INDEX).resolve())
    again = store_copy(store, tmp_path / "store", UPSTREAM)
    graspline("run", "report", store=again)
    rebuilt = artifact(again, "report")
    assert rebuilt.name == folder.name
    before, after = file_hashes(folder), file_hashes(rebuilt)
    assert {p for p in before if p.startswith("figures/")} and before.keys() == after.keys()
    assert {p for p in before if before[p] != after[p]} <= {INDEX, "stage.log", "manifest.json"}


def file_hashes(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}
