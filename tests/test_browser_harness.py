"""The headless-Chromium harness (tests/browser.py) against a small live viser page: buttons, dropdown, number,
slider and a uPlot chart, checked on both sides (what the browser shows and what the server receives)."""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot
from browser import (
    button,
    button_enabled,
    canvas_data_url,
    click_button,
    dropdown_value,
    open_browser,
    open_page,
    screenshot,
    select_dropdown,
    set_number,
    set_slider,
    uplot_canvases,
    wait_until,
)
from playwright.sync_api import expect

from sim_bridge.process import free_port


def _curves(freq: float, n: int = 200) -> tuple[np.ndarray, ...]:
    t = np.linspace(0.0, 2.0, n)
    return t, np.sin(2 * np.pi * freq * t), 0.5 * np.cos(2 * np.pi * freq * t)


def test_harness_drives_viser_page(tmp_path):
    port = free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        gui = server.gui
        events: list[tuple[str, object]] = []
        arm = gui.add_button("Arm")
        land = gui.add_button("Land", disabled=True)
        controller = gui.add_dropdown("Controller", ("erlsm", "hpc-erlsm", "ntsta"), initial_value="erlsm")
        # step=0.1: with initial_value=1.0 alone viser picks step 1 and precision 0, and the input would turn a
        # typed "2.5" into "2" (set_number reports that as a ValueError).
        freq = gui.add_number("Sine frequency (Hz)", initial_value=1.0, step=0.1)
        gain = gui.add_slider("Gain", min=0.0, max=2.0, step=0.05, initial_value=1.0)
        plot = gui.add_uplot(
            data=_curves(1.0),
            series=(
                viser.uplot.Series(label="t"),
                viser.uplot.Series(label="roll", stroke="red", width=2),
                viser.uplot.Series(label="pitch", stroke="blue", width=2),
            ),
            scales={"x": viser.uplot.Scale(time=False, auto=True), "y": viser.uplot.Scale(range=(-1.2, 1.2))},
            aspect=2.0,
        )
        arm.on_click(lambda _: events.append(("Arm", True)))
        land.on_click(lambda _: events.append(("Land", True)))
        controller.on_update(lambda ev: events.append(("Controller", ev.target.value)))
        freq.on_update(lambda ev: events.append(("Sine frequency (Hz)", ev.target.value)))
        gain.on_update(lambda ev: events.append(("Gain", ev.target.value)))

        with open_browser() as browser:
            page = open_page(browser, f"http://127.0.0.1:{port}/")

            click_button(page, "Arm")
            wait_until(lambda: ("Arm", True) in events, 5, "the server's Arm on_click")

            assert not button_enabled(page, "Land")
            land.disabled = False
            expect(button(page, "Land")).to_be_enabled(timeout=5_000)
            assert button_enabled(page, "Land")
            click_button(page, "Land")
            wait_until(lambda: ("Land", True) in events, 5, "the server's Land on_click")

            select_dropdown(page, "Controller", "ntsta")
            wait_until(lambda: controller.value == "ntsta", 5, "controller.value == 'ntsta'")
            assert ("Controller", "ntsta") in events
            assert dropdown_value(page, "Controller") == "ntsta"

            set_number(page, "Sine frequency (Hz)", 2.5)
            wait_until(lambda: freq.value == 2.5, 5, "freq.value == 2.5")
            assert ("Sine frequency (Hz)", 2.5) in events

            set_slider(page, "Gain", 1.35)
            wait_until(lambda: abs(gain.value - 1.35) < 1e-9, 5, "gain.value == 1.35")

            canvases = uplot_canvases(page)
            expect(canvases.first).to_be_visible(timeout=5_000)
            assert canvases.count() >= 1
            before = canvas_data_url(canvases.first)
            plot.data = _curves(freq.value)
            wait_until(lambda: canvas_data_url(canvases.first) != before, 5, "the uPlot canvas to redraw")

            shot = screenshot(page, tmp_path / "harness.png")
            assert shot.exists() and shot.stat().st_size > 10_000
    finally:
        server.stop()
