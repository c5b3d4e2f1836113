"""Faulty links (issue 14, item 6; offboard/faulty_links.py, docs/faulty-links.md): the circle at the torque and
attitude levels over a link that loses, delays, reorders or cuts datagrams, in virtual time. The offboard-loss
failsafes (the service's stale state, the vehicle's COM_OF_LOSS_T) fire for an outage beyond their 1 s bound
and only then; and a recording of a lossy flight holds every period the service flew and every frame the link
delivered."""

from __future__ import annotations

import json
import time
from collections import Counter

import numpy as np
import pytest

from gcs.telemetry.recorder import McapRecorder, read_messages
from gcs.telemetry.session import open_session
from gcs.tlog import read_tlog
from offboard.faulty_links import CASES, fly_faulty, should_fail_safe
from sim_bridge.process import free_port


def _offboard_loss(r) -> tuple[list, int]:
    """The service's stale-state failsafes and the vehicle's offboard-loss ones."""
    return ([m for m in r.service_failsafes if "state stale" in m],
            sum(n for cause, n in r.vehicle_failsafes.items() if cause.startswith("offboard setpoints lost")))


# every case at the torque level; at the attitude level the ones that differ there or test the bound (the rest fly
# the same there: benchmarks/experiments/faulty_links.py prints all of them)
FLIGHTS = [(c, "torque") for c in CASES] + [(c, "attitude") for c in
                                            ("loss 10%", "delay 20 ms ± 5 ms", "outage 0.5 s", "outage 2 s")]


@pytest.mark.parametrize(("case", "level"), FLIGHTS)
def test_the_offboard_loss_failsafes_fire_for_an_outage_beyond_their_bound_and_only_then(case, level):
    r = fly_faulty(case, level=level)
    service, vehicle = _offboard_loss(r)
    assert r.crashes == 0
    if should_fail_safe(case):
        assert len(service) == 1 and vehicle == 1, (r.service_failsafes, r.vehicle_failsafes)
        assert not r.completed and r.vehicle_mode == "LOITER"       # the vehicle holds where the link went
        assert r.counts["outage_lost"] > 0
        assert r.max_mm < 50.0                                       # and it had flown the circle until then
        return
    assert service == [] and vehicle == 0, (r.service_failsafes, r.vehicle_failsafes)
    if (case, level) == ("delay 20 ms ± 5 ms", "attitude"):
        # hpc-erlsm's compensator at the attitude level does not survive a delayed link: the circle leaves its
        # path and the off-path watchdog (not an offboard-loss one) fails safe. erlsm flies the same link at
        # 2 mm (docs/faulty-links.md). Asserted as it is, so a fix shows up here
        assert any("off the path" in m for m in r.service_failsafes), r.service_failsafes
        return
    assert r.completed, r.reason
    assert r.vehicle_mode == "OFFBOARD" and r.service_failsafes == []
    bound = 150.0 if case.startswith("delay") else 10.0             # mm: a 20 ms link costs the torque level
    assert r.max_mm < bound, (r.rms_mm, r.max_mm)
    if "link_loss" in CASES[case]:
        assert r.counts["link_lost"] > 0


def test_a_recording_over_a_lossy_link_holds_every_period_flown_and_every_frame_delivered(tmp_path):
    """10 % loss both ways, the service publishing to a real zenoh session with the recorder on it: the MCAP has a
    state sample for each of the service's periods (none lost when the flight ends either), and the .tlog beside
    it has exactly the vehicle's frames the link delivered to the service."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session("peer", listen=endpoint)
    path = tmp_path / "lossy.mcap"
    try:
        rec = McapRecorder(session, path)
        r = fly_faulty("loss 10%", level="torque", telemetry=True, zenoh_connect=endpoint, name="v1")
        time.sleep(1.0)                          # the last puts cross the loopback
        rec.close()
    finally:
        session.close()
    assert r.completed and r.counts["link_lost"] > 300, r.counts
    assert rec.dropped == 0 and r.flight.service.publisher.dropped == 0
    stamps = [json.loads(d)["t"] for topic, _, _, _, d in read_messages(path) if topic == "quad/v1/state"]
    flown = np.round(np.asarray(r.flight.log.t), 6)
    missing = np.setdiff1d(flown, np.round(stamps, 6))
    assert len(missing) == 0, f"{len(missing)} periods flown but not recorded: {missing[:8]} .. {missing[-8:]}"
    assert len(stamps) == len(flown) == r.periods                   # and none twice
    frames = Counter(m.get_srcSystem() for _, m in read_tlog(tmp_path / "lossy-v1.tlog"))
    assert frames[1] == r.delivered > 5000, (frames, r.delivered)
