"""Who may command from the web page (issue 14, item 3; docs/web.md, 'Who may command'): with an operator password,
every page starts read-only and the server takes a page's command only after that page gave the password. Two
real headless Chromium pages on a real viser server, a vehicle on a real zenoh session whose command queryable
records what reaches it."""

from __future__ import annotations

import threading
import time

import pytest
from browser import button, click_button, open_browser, open_page, set_text, wait_until

from gcs.telemetry.bus import CommandServer, TelemetryPublisher
from gcs.telemetry.schemas import StatusMsg
from gcs.telemetry.session import open_session
from sim_bridge.process import free_port
from web.server import GroundStation

PASSWORD = "the operator's password"


def test_binding_beyond_loopback_with_commands_needs_an_operator_password():
    with pytest.raises(ValueError, match="operator credential"):
        GroundStation(host="0.0.0.0", port=free_port(), zenoh_connect=None, allow_remote=True)


def _type_password(page, text: str) -> None:
    set_text(page, "Operator password", text)
    time.sleep(0.3)                                     # the value reaches the server before the click


@pytest.mark.realtime          # two software-rendered Chromium pages: on a machine busy with the rest of the suite
def test_a_page_commands_only_after_the_operator_password():      # their first render took over 30 s
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = open_session("peer", listen=endpoint)
    reached: list[str] = []
    server = CommandServer(vehicle, "w1", {"arm": lambda req: reached.append("arm") or True})
    pub = TelemetryPublisher(vehicle, "w1")
    gs = GroundStation(port=free_port(), zenoh_connect=endpoint, operator_password=PASSWORD)
    stop = threading.Event()

    def heartbeat():                                    # the vehicle's status, as a service publishes it
        t = 0.0
        while not stop.wait(0.1):
            t += 0.1
            pub.publish("status", StatusMsg(t=t, link="ok", armed=False, mode="HOLD", autopilot="sim"))

    beat = threading.Thread(target=heartbeat, daemon=True)
    beat.start()
    try:
        wait_until(lambda: "w1" in gs.fleet.names(), 10, "the vehicle heard by the page's server")
        with open_browser() as browser:
            intruder = open_page(browser, gs.url)
            operator = open_page(browser, gs.url)
            for page in (intruder, operator):
                wait_until(lambda p=page: button(p, "Arm").is_enabled(), 20, "the Arm button enabled")
                wait_until(lambda p=page: button(p, "Unlock commands").count() == 1, 20, "the unlock button")
            click_button(intruder, "Arm")                            # locked: refused by the server
            _type_password(intruder, "a guess")
            click_button(intruder, "Unlock commands")
            click_button(intruder, "Arm")
            time.sleep(0.5)
            assert reached == [], gs.commands
            _type_password(operator, PASSWORD)
            click_button(operator, "Unlock commands")
            click_button(operator, "Arm")
            wait_until(lambda: reached == ["arm"], 10, "the operator's arm reached the vehicle")
            click_button(intruder, "Arm")                            # the other page is still locked
            time.sleep(0.5)
    finally:
        stop.set()
        beat.join(2.0)
        gs.stop()
        server.close()
        vehicle.close()
    assert reached == ["arm"]
    refusals = [msg for name, _req, ok, msg in gs.commands if not ok]
    assert len(refusals) == 3 and all("locked" in m for m in refusals), list(gs.commands)
    assert gs.unlock_failures == 1 and len(gs.operators) <= 1
