"""Headless Chromium through Selenium: what the page's tests, its open-time benchmark and its
screenshots drive (Debian's `chromium` and `chromium-driver`; Selenium is in the `test` extra).

    with chromium() as browser:          # BrowserMissing when chromium, its driver or Selenium is absent
        browser.get(file_url(path))
        colours = distinct_colours(browser, browser.find_element(By.TAG_NAME, "canvas"))

WebGL runs on SwiftShader (software), so a Meshcat recording draws without a GPU.
"""
from __future__ import annotations

import io
import shutil
from contextlib import contextmanager
from pathlib import Path

ARGS = ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", "--hide-scrollbars", "--mute-audio")
INSTALL = "apt-get install -y chromium chromium-driver (and pip install selenium: the test extra)"


class BrowserMissing(RuntimeError):
    """Chromium, chromedriver or Selenium is not installed; the message says which."""


def find() -> tuple[str, str]:
    """(chromium, chromedriver) paths; BrowserMissing naming what is absent."""
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if binary is None or driver is None:
        raise BrowserMissing(f"no {'chromium' if binary is None else 'chromedriver'} on PATH ({INSTALL})")
    try:
        import selenium  # noqa: F401
    except ImportError:
        raise BrowserMissing(f"selenium is not installed ({INSTALL})") from None
    return binary, driver


@contextmanager
def chromium(width: int = 1280, height: int = 900):
    """A headless Chromium (Selenium WebDriver) with a `width` x `height` window, quit on exit."""
    binary, driver = find()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for arg in ARGS + (f"--window-size={width},{height}",):
        options.add_argument(arg)
    browser = webdriver.Chrome(service=Service(driver), options=options)
    try:
        yield browser
    finally:
        browser.quit()


def file_url(path: str | Path, fragment: str = "") -> str:
    return Path(path).resolve().as_uri() + (f"#{fragment}" if fragment else "")


def screenshot(browser, element=None):
    """The window (or `element`'s box within it) as a PIL RGB image."""
    from PIL import Image
    image = Image.open(io.BytesIO(browser.get_screenshot_as_png())).convert("RGB")
    if element is None:
        return image
    ratio = browser.execute_script("return window.devicePixelRatio") or 1
    box = browser.execute_script("const r = arguments[0].getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]",
                                 element)
    return image.crop(tuple(int(round(v * ratio)) for v in box))


def distinct_colours(browser, element, saturation: int = 30) -> int:
    """How many distinct colours `element`'s box shows on a screenshot, greys left out (a pixel counts
    when its channels differ by more than `saturation`): a blank canvas, or Meshcat's grey backdrop
    without the scene, shows none."""
    data = screenshot(browser, element).tobytes()
    pixels = {data[i:i + 3] for i in range(0, len(data), 3)}
    return sum(max(p) - min(p) > saturation for p in pixels)
