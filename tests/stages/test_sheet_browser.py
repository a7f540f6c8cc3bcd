"""The validation sheet in a real browser: headless Chromium opens it from file://, an annotator marks
items, the page saves the CSV, and the stage's next run ingests it."""
import csv
import shutil

import pytest

from schemas import pseudo_label as layout
from schemas.taxonomy import AFFORDANCES
from tests.stages.toy_ingest import make_toy_ingest, run_stage

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None,
                                reason="Debian's chromium is not installed (apt-get install -y chromium)")


def test_sheet_marked_in_chromium_saves_verdicts_that_the_stage_applies(tmp_path):
    from playwright.sync_api import sync_playwright

    ingest = make_toy_ingest(tmp_path / "ingest")
    out, _ = run_stage(tmp_path, ingest, tmp_path / "none")
    items = list(csv.DictReader(open(out / layout.SHEET_CSV.format(round=1))))
    assert len(items) >= 3
    wrong_class = next(a for a in AFFORDANCES if a != items[1]["predicted_label"])
    reviews = tmp_path / "reviews"
    reviews.mkdir()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        page = browser.new_page()
        page.route("http*://**", lambda route: route.abort())  # the page must need no network
        page.goto((out / layout.SHEET_HTML.format(round=1)).as_uri())
        assert page.locator("#progress").inner_text() == f"0 / {len(items)} reviewed"
        page.check('input[name="verdict-0"][value="correct"]')
        assert page.is_disabled('select[name="label-1"]')
        page.check('input[name="verdict-1"][value="wrong"]')
        page.select_option('select[name="label-1"]', wrong_class)
        page.check('input[name="verdict-2"][value="unsure"]')
        assert page.locator("#progress").inner_text() == f"3 / {len(items)} reviewed"
        page.click("#save")
        assert "enter your name" in page.locator("#status").inner_text()
        page.fill("#annotator", "Ada")
        with page.expect_download() as download:
            page.click("#save")
        assert download.value.suggested_filename == "round-1.csv"
        download.value.save_as(reviews / "round-1.csv")
        browser.close()
    saved = list(csv.DictReader(open(reviews / "round-1.csv")))
    assert [(r["sample_id"], r["verdict"], r["corrected_label"], r["annotator"]) for r in saved] == [
        (items[0]["sample_id"], "correct", "", "Ada"), (items[1]["sample_id"], "wrong", wrong_class, "Ada"),
        (items[2]["sample_id"], "unsure", "", "Ada")]
    out2, metrics = run_stage(tmp_path, ingest, reviews, name="reviewed")
    labels = layout.read_labels(out2)
    assert labels[items[0]["sample_id"]][1] == "validated"
    assert labels[items[1]["sample_id"]] == (AFFORDANCES.index(wrong_class), "corrected")
    assert labels[items[2]["sample_id"]][1] == "pseudo"
    assert metrics["round1_verdicts_correct"] == metrics["round1_verdicts_wrong"] == 1
