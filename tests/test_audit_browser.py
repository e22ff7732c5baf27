"""End to end in a real headless browser (Debian's chromium driven by Playwright): judge three
clips by click and by keyboard, reload, restart the server, then check the report against them.

Set TERRAINFORGE_AUDIT_SCREENSHOT=docs/audit-page.png to refresh the README's screenshot."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from terrainforge.audit import run
from terrainforge.audit.report import build_report
from terrainforge.audit.sampling import CATEGORY_LABELS, SampleParams, draw_sample, load_sample, save_sample
from terrainforge.audit.server import AuditServer
from terrainforge.audit.verdicts import VerdictStore
from test_audit_render import rendered_examples

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]

playwright = pytest.importorskip("playwright.sync_api", reason="Playwright's Python package is not installed "
                                 "(pip install -e '.[test]')")
pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no browser at {CHROMIUM}: "
                                "apt-get install -y chromium chromium-driver")


@pytest.fixture
def audit_folder(tmp_path):
    """An audit of the three example clips, with the previews the render test made (or makes)."""
    folder, records, failures, _ = rendered_examples()
    assert not failures
    sample = draw_sample(records, SampleParams(size=3, seed=0), "examples.parquet", "c" * 64)
    audit = tmp_path / "audit"
    save_sample(audit, sample)
    by_id = {r.clip_id: i for i, r in enumerate(records)}
    for clip in sample.clips:  # previews were rendered in record order; the sample has its own
        shutil.copytree(folder / "previews" / f"{by_id[clip.clip_id]:04d}", audit / "previews" / f"{clip.index:04d}")
    return audit


def test_judge_three_clips_in_the_browser_and_keep_them(audit_folder, tmp_path):
    expect = playwright.expect
    server = AuditServer(audit_folder, port=0).start()
    port = server.httpd.server_address[1]
    try:
        with playwright.sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS,
                viewport={"width": 1400, "height": 880})
            page = context.new_page()
            page.goto(server.url)
            expect(page.locator("#progress-text")).to_have_text("judged 0 / 3")
            expect(page.locator("#position")).to_have_text("clip 1 of 3")
            expect(page.locator("#previews img").first).to_be_visible()
            assert page.evaluate("document.querySelector('#previews img').naturalWidth") > 0  # image loaded

            page.click("#btn-correct")                             # clip 1: correct, by click
            expect(page.locator("#progress-text")).to_have_text("judged 1 / 3")
            expect(page.locator("#position")).to_have_text("clip 2 of 3")
            page.keyboard.press("x")                               # no failure mode yet: refused
            expect(page.locator("#status")).to_contain_text("choose a failure mode")
            page.keyboard.press("2")                               # clip 2: misplaced support, by keyboard
            page.keyboard.press("n")
            page.keyboard.type("box 1 half a tread too far")
            page.keyboard.press("Escape")
            page.keyboard.press("x")
            expect(page.locator("#progress-text")).to_have_text("judged 2 / 3")
            page.click("label[for=mode-spurious_support]")         # clip 3: spurious support, by click
            page.click("#btn-incorrect")
            expect(page.locator("#progress-text")).to_have_text("judged 3 / 3")
            expect(page.locator("#status")).to_contain_text("all 3 judged")
            expect(page.locator("#current-verdict")).to_have_text("judged: incorrect (Spurious support)")
            page.keyboard.press("ArrowLeft")                       # back shows the stored verdict
            expect(page.locator("#position")).to_have_text("clip 2 of 3")
            expect(page.locator("#current-verdict")).to_have_text("judged: incorrect (Misplaced support)")

            page.reload()
            expect(page.locator("#progress-text")).to_have_text("judged 3 / 3")
            page.keyboard.press("s")
            expect(page.locator("#note")).to_have_value("box 1 half a tread too far")
            page.keyboard.press("b")
            for _ in range(3):  # the picture shows the stairs clip: most key frames, most boxes
                if page.locator("#category").inner_text() == "Stairs / steps":
                    break
                page.keyboard.press("s")
            shot = os.environ.get("TERRAINFORGE_AUDIT_SCREENSHOT") or str(tmp_path / "audit-page.png")
            page.wait_for_function("[...document.images].every((im) => im.complete && im.naturalWidth > 0)")
            page.screenshot(path=shot, full_page=True)

            server.stop()
            server = AuditServer(audit_folder, port=port).start()  # restarted: same folder, same address
            page.reload()
            expect(page.locator("#progress-text")).to_have_text("judged 3 / 3")
            expect(page.locator("#current-verdict")).to_have_text("judged: correct")
            expect(page.locator("#position")).to_have_text("clip 1 of 3")
            context.close()
    finally:
        server.stop()

    sample = load_sample(audit_folder)
    verdicts = VerdictStore(audit_folder, [c.clip_id for c in sample.clips]).load()
    assert [(v["correct"], v["failure_mode"]) for _, v in sorted(verdicts.items())] == \
        [(True, None), (False, "misplaced_support"), (False, "spurious_support")]
    assert verdicts[1]["note"] == "box 1 half a tread too far"
    assert run.report(str(audit_folder), quiet=True) == 0
    rows = {r.category: r for r in build_report(sample, verdicts)}
    assert (rows["Overall"].judged, rows["Overall"].correct, rows["Overall"].dominant_failure) == \
        (3, 1, "Misplaced support")  # tie of one each: the earlier mode in the list
    csv_rows = (audit_folder / "report.csv").read_text().splitlines()
    assert csv_rows[-1].startswith("Overall,3,3,1,33.33,")
    for clip, correct in zip(sample.clips, (1, 0, 0)):  # each category row counts its own clip
        row = next(r for r in build_report(sample, verdicts) if r.category == CATEGORY_LABELS[clip.category])
        assert (row.sampled, row.judged, row.correct) == (1, 1, correct)
