"""Browser helpers for the dashboard tests: Debian's Chromium driven by Playwright (RECIPES.md).

Playwright's own browser download is never used: the system ``/usr/bin/chromium`` runs headless with
software WebGL (SwiftShader). Everything here waits for conditions with deadlines.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def have_browser() -> str:
    """Empty string when the browser tests can run, else why not."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright; no 'playwright install' needed)"
    if not Path(CHROMIUM).exists():
        return "no chromium (apt-get install -y chromium)"
    return ""


def launch(pw: Any, profile_dir: Path, width: int = 1280, height: int = 800) -> Any:
    """A persistent Chromium context (one browser = one profile dir) from a running ``sync_playwright()``."""
    return pw.chromium.launch_persistent_context(
        str(profile_dir), executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
        viewport={"width": width, "height": height})


@contextlib.contextmanager
def browser_context(profile_dir: Path, width: int = 1280, height: int = 800) -> Iterator[tuple[Any, Any]]:
    """``(playwright, context)``: Playwright running and one Chromium context, closed on exit."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = launch(pw, profile_dir, width, height)
        try:
            yield pw, ctx
        finally:
            ctx.close()


def open_dashboard(page: Any, url: str, timeout_s: float = 60.0) -> float:
    """Load the dashboard and wait until its panel (the E-STOP button) is shown; returns the seconds taken."""
    t0 = time.monotonic()
    page.goto(url, wait_until="domcontentloaded", timeout=timeout_s * 1000)
    page.get_by_role("button", name="E-STOP", exact=True).wait_for(state="visible", timeout=timeout_s * 1000)
    page.locator("canvas").first.wait_for(state="visible", timeout=timeout_s * 1000)
    return time.monotonic() - t0


def canvas_pixel_std(page: Any) -> float:
    """Standard deviation of the grey levels of a screenshot of the 3-D canvas (0: blank)."""
    import numpy as np
    from PIL import Image

    png = page.locator("canvas").first.screenshot(timeout=30_000)
    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    return float(img.std())


def click_button(page: Any, name: str, timeout_s: float = 30.0) -> None:
    """Click an enabled button by its label. Two software-rendered WebGL pages on two cores can starve
    Playwright's stability check (animation frames), so after a short normal attempt the click is forced."""
    button = page.get_by_role("button", name=name, exact=True).first
    button.wait_for(state="visible", timeout=timeout_s * 1000)
    try:
        button.click(timeout=3000)
    except Exception:
        if button.is_disabled():
            raise
        button.click(force=True, timeout=timeout_s * 1000)


def open_tab(page: Any, name: str, timeout_s: float = 30.0) -> None:
    """Select a tab of the GUI panel and wait until it is the selected one. As in :func:`click_button`, a
    page busy rendering on two cores can hold a normal click past its deadline (a CI run waited 10 s at
    "performing click action"), so after a short attempt the click is forced."""
    tab = page.get_by_role("tab", name=name).first
    try:
        tab.click(timeout=5000)
    except Exception:
        tab.click(force=True, timeout=timeout_s * 1000)
    page.get_by_role("tab", name=name, selected=True).first.wait_for(state="visible", timeout=timeout_s * 1000)


def panel_text(page: Any) -> str:
    return str(page.evaluate("document.body.innerText"))


def gui_input(page: Any, label: str) -> Any:
    """The input next to a viser GUI label (viser's text inputs are not linked to their label element)."""
    return page.locator(f'xpath=//label[normalize-space(text())="{label}"]'
                        '/ancestor::div[contains(@class, "mantine-Flex-root")][1]//input[not(@type="hidden")]').first
