"""Open an HTML report in headless Chromium and check it the way a reader would see it.

Uses Playwright's Python driver with the system Chromium (Debian's ``chromium``):
no browser download. Every request other than the report file itself is recorded
and blocked, so a report that reaches for the network is caught.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from tests.helpers import CHROMIUM

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


@contextlib.contextmanager
def _offline_page(html: Path):
    """``html`` loaded in headless Chromium at 1,400 x 900, every other request recorded and blocked:
    yields (page, requests, console errors)."""
    from playwright.sync_api import sync_playwright

    page_url = html.resolve().as_uri()
    requests: list[str] = []
    errors: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})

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
            yield page, requests, errors
        finally:
            browser.close()


def inspect_report(html: Path, screenshot: Path) -> dict:
    """Load ``html``; return image/SVG render status, page and window widths, wrapped intervals, blocked
    requests and console errors."""
    with _offline_page(html) as (page, requests, errors):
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
        widths = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
        # an interval "x ± h" is one line: its cell is no taller than a plain number's
        wrapped = page.evaluate(
            "Array.from(document.querySelectorAll('td span.nw')).filter(s => s.getClientRects().length > 1).length")
        page.screenshot(path=str(screenshot), full_page=True)
    return {"images": images, "svgs": svgs, "requests": requests, "errors": errors, "title": title,
            "scroll_width": widths[0], "width": widths[1], "wrapped_intervals": wrapped}


def inspect_dvc_plots(html: Path, screenshot: Path) -> dict:
    """Load the page of ``dvc plots show``, the network blocked; per chart (each ``vegaEmbed`` target):
    whether it drew (a canvas or SVG of some size), with requests and errors."""
    with _offline_page(html) as (page, requests, errors):
        page.wait_for_timeout(1500)  # vegaEmbed renders asynchronously
        charts = page.evaluate(
            "Array.from(document.querySelectorAll('body > div[id]')).map(d => {"
            " const c = d.querySelector('canvas'), s = d.querySelector('svg.marks');"
            " const r = (c || s || d).getBoundingClientRect();"
            " return {id: d.id, drawn: !!(c || s), w: r.width, h: r.height}; })"
        )
        page.screenshot(path=str(screenshot), full_page=True)
    return {"charts": charts, "requests": requests, "errors": errors}
