"""Helpers for driving a real headless Chromium (Debian's `chromium` package) with Playwright against a viser page.

Not a test module: tests import it (`from browser import open_browser, open_page, ...`). We never run
`playwright install`; the browser is the system one, passed as `executable_path` (.ci/run installs it).

What viser 1.1.1's client renders, and what the helpers below rely on:
- the scene is a three.js canvas, `canvas[data-engine^="three.js"]`; the control panel header shows the
  websocket state, and while connected it holds the `svg.tabler-icon-cloud-check` icon. Until then every GUI
  input sits under a `pointer-events: none` gate, so "connected" is the signal that the GUI is usable.
- `gui.add_button(label)` is a Mantine `<button id=UUID>` whose text is the label, with a real `disabled`
  attribute when disabled: `get_by_role("button", name=label, exact=True)`.
- labelled inputs (dropdown, number, slider, text, ...) are a row with `<label for=UUID>label</label>` (the label
  text may contain `<wbr>` after `_-/.`, which does not change its text) beside the Mantine input:
  * dropdown: a searchable Mantine Select, `<input id=UUID role=combobox aria-controls=LISTBOX_ID>` once open;
    the options are `role=option` children of `[id=LISTBOX_ID][role=listbox]`, rendered in a portal;
  * number: a Mantine NumberInput, `<input id=UUID type=text inputmode=decimal>`; typed decimals are limited to
    the handle's `precision` (derived from `step`; `initial_value=1.0` gives step 1 and precision 0, so "2.5"
    would become "2"), which `set_number` detects and reports;
  * slider: the UUID is on the Mantine Slider root `<div>`, and the companion NumberInput (no id) sits beside it.
- `gui.add_uplot` renders `<div class="uplot">` with a 2D `<canvas>`.
- the client sends every GUI message through ONE 50 ms throttled sender that keeps only the latest pending
  message, so two updates to different widgets within 50 ms can drop the first: each helper that changes a value
  waits `_SETTLE_S` afterwards.
- with software WebGL (SwiftShader: no GPU here) the client shows a notification `#webgl-software-rendering`;
  `open_page` closes it so that screenshots show the page itself.
"""

from __future__ import annotations

import math
import os
import re
import shlex
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from playwright.sync_api import Browser, Locator, Page, expect, sync_playwright
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
# the browser runs below the vehicle and the service (see _niced); QUADSTATION_BROWSER_NICE overrides (benchmarks)
BROWSER_NICE = int(os.environ.get("QUADSTATION_BROWSER_NICE", "15"))
VIEWPORT = {"width": 1400, "height": 900}

# viser's client throttles GUI messages at 50 ms (see the module docstring); wait a bit longer after each change.
_SETTLE_S = 0.12

SCENE_CANVAS = 'canvas[data-engine^="three.js"]'
CONNECTED_ICON = "svg.tabler-icon-cloud-check"
WEBGL_SOFTWARE_NOTICE = "#webgl-software-rendering"
UPLOT_CANVAS = ".uplot canvas"


def _niced(path: str) -> str:
    """A wrapper that starts the browser at nice BROWSER_NICE. Without a GPU, Chromium renders WebGL in software
    and took 1.25 of this machine's 2 cores at nice -8 (it raises its own threads' priority as root); the simulated
    vehicle and the offboard loop then lost their timing and hpc-erlsm flew 4.5 m off at the torque level
    (docs/web.md, "Speed"). The tests put the browser below them, as an operator's separate machine would."""
    d = Path(tempfile.gettempdir()) / "quadstation-browser"
    d.mkdir(exist_ok=True)
    wrapper = d / "chromium-niced"
    # as root Chromium raises its own threads to nice -8 (CAP_SYS_NICE): take that capability away first
    drop = "setpriv --bounding-set -sys_nice " if os.geteuid() == 0 and shutil.which("setpriv") else ""
    # with autogroup scheduling (Linux's default for desktops and this machine), nice only ranks threads within
    # one session; sessions share the CPU equally whatever their nice. The browser therefore gets a session of
    # its own (setsid; it is not a group leader, so no fork) and that session's autogroup is niced too
    # (/proc/self/autogroup, sched(7)); without it, the niced browser still took its full share from the sim.
    setsid = "setsid " if shutil.which("setsid") else ""
    autogroup = f"echo {BROWSER_NICE} > /proc/self/autogroup 2>/dev/null; "
    inner = f'{autogroup}exec {drop}nice -n {BROWSER_NICE} {shlex.quote(path)} "$@"'
    wrapper.write_text(f'#!/bin/sh\nexec {setsid}sh -c {shlex.quote(inner)} chromium "$@"\n')
    wrapper.chmod(0o755)
    return str(wrapper)


@contextmanager
def open_browser() -> Iterator[Browser]:
    """Start Playwright and launch the system headless Chromium; close both on exit."""
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        raise RuntimeError(
            f"Chromium is not installed: no executable {CHROMIUM!r} (and no `chromium` on PATH). "
            "Install Debian's package: `apt-get install -y chromium` (.ci/run does this in CI)."
        )
    p = sync_playwright().start()
    try:
        browser = p.chromium.launch(executable_path=_niced(CHROMIUM), args=CHROMIUM_ARGS, headless=True,
                                    timeout=60_000)
        try:
            yield browser
        finally:
            browser.close()
    finally:
        p.stop()


def open_page(browser: Browser, url: str, *, timeout_s: float = 30, dismiss_webgl_notice: bool = True,
              page: Page | None = None) -> Page:
    """New 1400x900 page at `url` (or `page`, made by the caller to listen before it loads), returned once viser's
    app has rendered and its websocket is connected."""
    page = page if page is not None else browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(timeout_s * 1000)
    try:
        page.goto(url, wait_until="load", timeout=timeout_s * 1000)
        deadline = time.monotonic() + timeout_s
        for selector in (SCENE_CANVAS, CONNECTED_ICON):
            remaining_ms = max(1.0, (deadline - time.monotonic()) * 1000)
            page.locator(selector).first.wait_for(state="attached", timeout=remaining_ms)
        if dismiss_webgl_notice:
            _dismiss_webgl_notice(page)
    except Exception:
        page.close()
        raise
    return page


def _dismiss_webgl_notice(page: Page) -> None:
    # The client shows the notice from a mount effect, so by the time the websocket is connected it is there if it
    # will ever be (a machine with a GPU has none).
    notice = page.locator(WEBGL_SOFTWARE_NOTICE)
    if notice.count() == 0:
        return
    try:
        notice.locator(".mantine-Notification-closeButton").click(timeout=5_000)
        notice.wait_for(state="detached", timeout=5_000)
    except PlaywrightTimeoutError:
        # a busy page (software WebGL on a loaded 2-core machine) may not settle the click in time: it is only a
        # notice, so take it out of the DOM instead (without waiting: it may have closed meanwhile)
        page.evaluate("sel => document.querySelectorAll(sel).forEach(el => el.remove())", WEBGL_SOFTWARE_NOTICE)


def button(page: Page, label: str) -> Locator:
    """The viser GUI button whose visible label is exactly `label`."""
    return page.get_by_role("button", name=label, exact=True)


def button_enabled(page: Page, label: str) -> bool:
    """Whether the button labelled `label` is enabled right now (it must exist)."""
    return button(page, label).is_enabled(timeout=10_000)


def click_button(page: Page, label: str, timeout_s: float = 10) -> None:
    """Click the viser GUI button labelled `label`, first waiting (up to `timeout_s`) until it is enabled."""
    loc = button(page, label)
    expect(loc).to_be_enabled(timeout=timeout_s * 1000)
    loc.click(timeout=timeout_s * 1000)
    time.sleep(_SETTLE_S)


def input_id(page: Page, label: str, timeout_s: float = 10) -> str:
    """The UUID of the labelled viser input (the `for` of its `<label>`), waiting for it to render."""
    loc = page.locator("label[for]").filter(has_text=re.compile(rf"^\s*{re.escape(label)}\s*$"))
    loc.wait_for(state="attached", timeout=timeout_s * 1000)
    for_id = loc.get_attribute("for")
    if not for_id:
        raise RuntimeError(f"viser input label {label!r} has no `for` attribute")
    return for_id


def _by_id(page: Page, element_id: str, tag: str = "", css: str = "") -> Locator:
    return page.locator(f'{tag}[id="{element_id}"]{css}')


def select_dropdown(page: Page, label: str, option: str, timeout_s: float = 10, attempts: int = 2) -> None:
    """Choose `option` in the viser dropdown labelled `label` (a searchable Mantine Select). A click that times
    out is tried again from the start, once by default: software-rendered Chromium on a loaded 2-core machine
    once sat on a visible, stable option for the whole 10 s (CI)."""
    timeout_ms = timeout_s * 1000
    combobox = _by_id(page, input_id(page, label, timeout_s), "input", '[role="combobox"]')
    for attempt in range(1, attempts + 1):
        try:
            expect(combobox).to_be_enabled(timeout=timeout_ms)
            if combobox.get_attribute("aria-expanded") != "true":
                combobox.click(timeout=timeout_ms)
            expect(combobox).to_have_attribute("aria-expanded", "true", timeout=timeout_ms)
            listbox_id = combobox.get_attribute("aria-controls")
            if not listbox_id:
                raise RuntimeError(f"dropdown {label!r} opened without an aria-controls listbox")
            _by_id(page, listbox_id).get_by_role("option", name=option, exact=True).click(timeout=timeout_ms)
            expect(combobox).to_have_value(option, timeout=timeout_ms)
            break
        except (PlaywrightTimeoutError, AssertionError):
            if combobox.input_value() == option:
                break                          # the click landed; only its acknowledgement was late
            if attempt == attempts:
                raise
    time.sleep(_SETTLE_S)


def dropdown_value(page: Page, label: str) -> str:
    """The value the viser dropdown labelled `label` shows."""
    return _by_id(page, input_id(page, label), "input", '[role="combobox"]').input_value()


def _type_number(loc: Locator, value: float, what: str, timeout_s: float) -> None:
    timeout_ms = timeout_s * 1000
    expect(loc).to_be_enabled(timeout=timeout_ms)
    text = f"{float(value):.12f}".rstrip("0").rstrip(".")  # plain decimal: the input does not take "1e-07"
    loc.fill(text, timeout=timeout_ms)
    loc.press("Enter", timeout=timeout_ms)
    loc.blur(timeout=timeout_ms)  # Mantine clamps to min/max on blur
    time.sleep(_SETTLE_S)
    shown = loc.input_value(timeout=timeout_ms)
    try:
        ok = math.isclose(float(shown), float(value), rel_tol=1e-9, abs_tol=1e-12)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(
            f"{what} shows {shown!r} after typing {value!r}: out of its min/max, or finer than its precision "
            "(viser derives precision from `step`; pass a finer `step` to add_number/add_slider)"
        )


def set_number(page: Page, label: str, value: float, timeout_s: float = 10) -> None:
    """Type `value` into the viser number input labelled `label` and commit it (Enter, then blur)."""
    loc = _by_id(page, input_id(page, label, timeout_s), "input")
    _type_number(loc, value, f"number input {label!r}", timeout_s)


def set_text(page: Page, label: str, text: str, timeout_s: float = 10) -> None:
    """Type `text` into the viser text input labelled `label` and commit it (Enter). Its `<label for>` names no
    element (viser's TextInput gets Mantine's own id), so the input is the one in the label's row."""
    row_input = page.locator(f'xpath=//label[@for="{input_id(page, label, timeout_s)}"]/ancestor::div[2]//input')
    row_input.fill(text, timeout=timeout_s * 1000)
    row_input.press("Enter", timeout=timeout_s * 1000)
    time.sleep(_SETTLE_S)


def set_slider(page: Page, label: str, value: float, timeout_s: float = 10) -> None:
    """Set the viser slider labelled `label` by typing into its companion number box."""
    slider_id = input_id(page, label, timeout_s)
    loc = page.locator(f'div:has(> [id="{slider_id}"]) input.mantine-NumberInput-input')
    _type_number(loc, value, f"slider {label!r}", timeout_s)


def number_value(page: Page, label: str) -> str:
    """The text the viser number input labelled `label` shows."""
    return _by_id(page, input_id(page, label), "input").input_value()


def uplot_canvases(page: Page) -> Locator:
    """The canvases of every uPlot chart (`gui.add_uplot`) on the page."""
    return page.locator(UPLOT_CANVAS)


def canvas_data_url(canvas: Locator) -> str:
    """A PNG data URL of a 2D canvas' current pixels (to detect that a chart redrew)."""
    return canvas.evaluate("c => c.toDataURL('image/png')")


def wait_until(predicate: Callable[[], object], timeout_s: float = 5, what: str = "condition") -> None:
    """Poll `predicate` (e.g. a server-side value) every 20 ms until truthy; AssertionError after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


def screenshot(page: Page, path: str | os.PathLike[str]) -> Path:
    """Save a PNG screenshot of the viewport to `path` (parents created) and return the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(out), animations="disabled")
    return out
