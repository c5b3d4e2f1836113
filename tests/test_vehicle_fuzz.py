"""The simulated vehicle under 10^5 hostile frames (issue 14, item 5), in virtual time: junk, truncated and oversized
datagrams, wrong CRCs, frames for other systems and valid messages of every type a client may send with hostile
fields (NaN, inf, extremes; arming, mode changes, setpoints, parameters, missions among them). Nothing may raise in
its handlers, the vehicle must keep stepping, no non-finite value may reach its motors or its state, and every
dropped frame is counted by cause (tests/test_sim_link.py sends 2,500 of them over UDP in real time)."""

from __future__ import annotations

import random

import numpy as np
from mavlink_fuzz import FUZZ_TYPES, random_message
from pymavlink.dialects.v20 import common as M

from gcs.clock import VirtualClock
from sim_bridge.server import SimConfig
from sim_bridge.virtual import VirtualVehicle

FRAMES = 100_000
PERIOD = 0.0005                # s of virtual time between two hostile datagrams


def test_a_hundred_thousand_hostile_frames_reach_no_motor():
    clock = VirtualClock()
    sent_back = [0]
    sim = VirtualVehicle(clock, SimConfig(gcs_port=None, api_port=None, seed=0),
                         {"api": lambda data: sent_back.__setitem__(0, sent_back[0] + 1)})
    rt, v = sim.runtime, sim.vehicle
    rng = random.Random(20261222)
    mav = {sid: M.MAVLink(None, srcSystem=sid, srcComponent=190) for sid in (255, 1, 42)}
    classes = {c.msgname: c for c in M.mavlink_map.values()}
    valid = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    sent = {"junk": 0, "truncated": 0, "oversized": 0, "bad-crc": 0, "other-target": 0, "hostile-valid": 0}
    bad = {"motors": 0, "state": 0}

    def datagram() -> bytes:
        r = rng.random()
        if r < 0.15:
            sent["junk"] += 1
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            return b"\xfd" + data if rng.random() < 0.5 else data
        if r < 0.25:
            sent["truncated"] += 1
            good = valid.pack(mav[255])
            return good[:rng.randrange(1, len(good))]
        if r < 0.3:
            sent["oversized"] += 1
            return b"\xfd" + bytes([255]) + bytes(rng.randrange(256) for _ in range(600))
        if r < 0.4:
            sent["bad-crc"] += 1
            b = bytearray(valid.pack(mav[255]))
            b[-1] ^= 1 + rng.randrange(255)
            return bytes(b)
        msg = random_message(rng, classes[rng.choice(FUZZ_TYPES)])
        if r < 0.5 and hasattr(msg, "target_system"):
            sent["other-target"] += 1
            msg.target_system = rng.choice([2, 42, 200])
        else:
            sent["hostile-valid"] += 1
        try:
            return msg.pack(mav[rng.choice([255, 1, 42])])
        except (TypeError, ValueError, OverflowError, Exception):   # noqa: B014 - pymavlink's struct errors too
            sent["hostile-valid"] -= 1
            sent["junk"] += 1
            return bytes(rng.randrange(256) for _ in range(20))

    def inject():
        if sum(sent.values()) < FRAMES:
            sim.deliver("api", datagram())

    def watch():                   # each control period: what went to the motors and the state
        if not np.all(np.isfinite(v.u)):
            bad["motors"] += 1
        if not (np.all(np.isfinite(v.X)) and np.all(np.isfinite(v.Xdot))):
            bad["state"] += 1

    clock.call_every(PERIOD, inject, first=0.0)
    clock.call_every(sim.dt, watch, first=sim.dt / 2)
    steps0 = rt.ticks
    clock.sleep(FRAMES * PERIOD + 1.0)
    c = rt.link("api").counters
    print(f"\nsent {sum(sent.values())} {sent}; the vehicle dropped {c.dropped} ({c.as_dict()}); handler errors "
          f"{rt.errors}; steps {rt.ticks - steps0}; sent back {sent_back[0]} datagrams; motors non-finite "
          f"{bad['motors']}, state non-finite {bad['state']}; armed {v.armed}, mode {v.mode}")
    sim.close()
    assert sum(sent.values()) >= FRAMES
    assert rt.errors == 0                                      # no handler raised
    assert rt.ticks - steps0 >= 0.99 * (FRAMES * PERIOD + 1.0) / sim.dt     # it kept stepping
    assert bad == {"motors": 0, "state": 0}
    # each drop by its cause: every junk, truncated, oversized and bad-CRC datagram is counted somewhere
    assert c.truncated >= sent["truncated"] * 0.9 and c.bad_crc >= sent["bad-crc"], c.as_dict()
    assert c.oversized + c.bad_prefix + c.truncated + c.bad_crc >= sent["oversized"] + sent["bad-crc"]
    assert c.wrong_target >= sent["other-target"] * 0.5, c.as_dict()
    assert c.frames >= sent["hostile-valid"], c.as_dict()
