"""Open an HTML report in headless Chromium and check it the way a reader would see it.

Uses Playwright's Python driver with the system Chromium (Debian's ``chromium``):
no browser download. Every request other than the report file itself is recorded
and blocked, so a report that reaches for the network is caught.
"""

from __future__ import annotations

from pathlib import Path

from tests.helpers import CHROMIUM

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def inspect_report(html: Path, screenshot: Path) -> dict:
    """Load ``html``; return image/SVG render status, blocked requests and console errors."""
    from playwright.sync_api import sync_playwright

    page_url = html.resolve().as_uri()
    requests: list[str] = []
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 900})

            def route(r):
                if r.request.url == page_url:
                    r.continue_()
                else:
                    requests.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(page_url, wait_until="load")
            images = page.evaluate(
                "Array.from(document.images).map(i => ({src: i.src.slice(0, 40), ok: i.complete && i.naturalWidth > 0,"
                " w: i.getBoundingClientRect().width}))"
            )
            svgs = page.evaluate(
                "Array.from(document.querySelectorAll('figure > svg')).map(s => {"
                " const r = s.getBoundingClientRect(); return {w: r.width, h: r.height,"
                " marks: s.querySelectorAll('path, use, rect, text').length}; })"
            )
            title = page.title()
            page.screenshot(path=str(screenshot), full_page=True)
        finally:
            browser.close()
    return {"images": images, "svgs": svgs, "requests": requests, "errors": errors, "title": title}
