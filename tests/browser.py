"""Headless Chromium for the page tests and benchmarks/bench_view.py (selenium, Debian's chromium).

Networking is off: the browser's proxy is a closed local port, host names resolve nowhere, and the
DevTools network emulation is offline, so a page that needed anything beyond its own file would
show it as a failed request and a console error.
"""

import shutil
import time

#: where Debian's chromium and chromium-driver put their programs
CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
CHROMEDRIVER = ("chromedriver",)


def missing():
    """Why no browser test can run here (None when one can)."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    if not any(shutil.which(b) for b in CHROMIUM):
        return "no Chromium on this machine (Debian: apt-get install chromium chromium-driver)"
    if not any(shutil.which(d) for d in CHROMEDRIVER):
        return "no chromedriver on this machine (Debian: apt-get install chromium-driver)"
    return None


def start(width=1280, height=800):
    """A headless Chromium with networking disabled and the console logged."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which(next(b for b in CHROMIUM if shutil.which(b)))
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        f"--window-size={width},{height}",
        "--proxy-server=http://127.0.0.1:9",
        "--proxy-bypass-list=<-loopback>",
        "--host-resolver-rules=MAP * ~NOTFOUND",
        "--enable-unsafe-swiftshader",
        "--use-angle=swiftshader",
        "--allow-file-access-from-files",
        "--disable-background-networking",
        "--no-first-run",
    ):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    service = Service(executable_path=shutil.which(CHROMEDRIVER[0]))
    driver = webdriver.Chrome(service=service, options=opts)
    driver.execute_cdp_cmd("Network.enable", {})
    driver.execute_cdp_cmd(
        "Network.emulateNetworkConditions",
        {"offline": True, "latency": 0, "downloadThroughput": 0, "uploadThroughput": 0},
    )
    return driver


def open_page(driver, path, timeout=60.0):
    """Load a page from file:// and wait until it says it is ready; returns its ready time (ms)."""
    import pathlib

    driver.get(pathlib.Path(path).resolve().as_uri())
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready = driver.execute_script("return window.sakeReady || null")
        if ready is not None:
            return float(ready)
        time.sleep(0.05)
    raise TimeoutError(f"the page {path} did not get ready in {timeout} s")


def console_errors(driver):
    """The console's error messages so far."""
    return [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]


def remote_requests(driver):
    """Resources the page asked for beyond file:// and data: URLs."""
    return driver.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)"
        ".filter(u => !u.startsWith('file:') && !u.startsWith('data:') && !u.startsWith('blob:'))"
    )


def screenshot(driver, element=None):
    """An RGB screenshot (h, w, 3) of the window or of one element."""
    import io

    import imageio.v3 as iio

    png = element.screenshot_as_png if element is not None else driver.get_screenshot_as_png()
    return iio.imread(io.BytesIO(png))[:, :, :3]


def move_to(driver, element, px, py, click=False):
    """Move the mouse to pixel (px, py) of an element (from its top left corner), and click there."""
    from selenium.webdriver.common.action_chains import ActionChains

    w, h = driver.execute_script("const r = arguments[0].getBoundingClientRect(); return [r.width, r.height]", element)
    chain = ActionChains(driver).move_to_element_with_offset(element, int(px - w / 2), int(py - h / 2))
    (chain.click() if click else chain).perform()


def drawn_pixels(driver, count):
    """(count, 2) pixel positions of a 2-D page's drawn points inside its plot element."""
    import numpy as np

    return np.array(
        driver.execute_script(f"return Array.from({{length: {int(count)}}}, (_, i) => window.sake.pixelOf(i))")
    )


def isolated_row(pixels):
    """The drawn row farthest (in pixels) from every other point."""
    import numpy as np
    from scipy.spatial import cKDTree

    d, _ = cKDTree(pixels).query(pixels, 2)
    return int(np.argmax(d[:, 1]))


def hover_and_click(driver, row, pixel, click=True, tries=20):
    """Hover a drawn row of a 2-D page until its panel shows it, then click it; returns the panel's text."""
    plot = driver.find_element("id", "sake-plot")
    for _ in range(tries):  # plotly answers the mouse on its next frame
        move_to(driver, plot, *pixel)
        time.sleep(0.2)
        if driver.find_element("id", "sake-hover-text").get_attribute("data-row") == str(row):
            break
    text = driver.find_element("id", "sake-hover-text").text
    if click:
        move_to(driver, plot, *pixel, click=True)
        driver.execute_async_script("window.sake.loaded.then(arguments[arguments.length - 1])")
        time.sleep(0.3)
    return text
