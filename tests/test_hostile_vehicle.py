"""A hostile "vehicle" at the service's link (issue 14, item 5): while hpc-erlsm flies the circle in virtual time,
a second source on the same link sends 10^5 frames that are malformed, truncated, oversized, of a wrong CRC,
from other system ids, with NaN / inf / 1e30 fields, with timestamps going back, and HEARTBEATs of another
autopilot under the vehicle's own id. The service must not crash or hang, no non-finite setpoint may reach the
vehicle, the circle must still be flown, and every refusal must be counted by its cause."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.service import ServiceConfig
from offboard.service.flight import fly_mission
from offboard.virtual import VirtualWorld

FRAMES = 100_000
DURATION = 10.0                # s of the circle
PERIOD = 0.001                 # s of virtual time between two hostile datagrams
KINDS = ("garbage", "truncated", "oversized", "bad-crc", "other-system", "lies", "old-timestamp",
         "foreign-heartbeat")


class Hostile:
    """The frames, seeded; .sent counts them by kind."""

    def __init__(self, world: VirtualWorld, seed: int = 7):
        self.world = world
        self.rng = np.random.default_rng(seed)
        self.sent = dict.fromkeys(KINDS, 0)
        self.mav = {sid: M.MAVLink(None, srcSystem=sid, srcComponent=1) for sid in (1, 2, 77, 255)}

    def frames(self) -> int:
        return sum(self.sent.values())

    def _state(self, sid: int, *, old: bool = False, lie: float | None = None) -> bytes:
        """An ATTITUDE or LOCAL_POSITION_NED of system sid: at a random time, or (old) 20-900 ms before the newest
        one the service took, or with one field a lie."""
        r = self.rng
        vals = list(r.normal(0.0, 0.5, 6))
        if lie is not None:
            vals[int(r.integers(6))] = lie
        attitude = r.random() < 0.5
        ms = int(r.integers(0, 2**31))
        if old:
            ms = max(0, self._newest_ms("attitude" if attitude else "position") - int(r.integers(20, 900)))
        if attitude:
            return M.MAVLink_attitude_message(ms, *vals).pack(self.mav[sid])
        return M.MAVLink_local_position_ned_message(ms, *vals).pack(self.mav[sid])

    def _newest_ms(self, source: str) -> int:
        svc = self.world.services[0] if self.world.services else None
        sample = svc.assembler.sources.get(source) if svc is not None else None
        return int(round(sample.vehicle_time * 1e3)) if sample is not None else 0

    def datagram(self) -> bytes:
        r = self.rng
        kind = KINDS[int(r.integers(len(KINDS)))]
        n = 1
        if kind == "garbage":
            data = r.bytes(int(r.integers(1, 300)))
        elif kind == "truncated":
            good = self._state(1)
            data = good[:int(r.integers(1, len(good)))]
        elif kind == "oversized":
            n = 40                                       # 40 frames' worth of junk in one 10 kB datagram
            data = b"".join(b"\xfd" + r.bytes(250) for _ in range(n))
        elif kind == "bad-crc":
            good = bytearray(self._state(1))
            good[-1 - int(r.integers(2))] ^= 1 + int(r.integers(255))
            data = bytes(good)
        elif kind == "other-system":
            data = self._state(int(r.choice([2, 77, 255])))
        elif kind == "lies":
            data = self._state(1, lie=float(r.choice([math.nan, math.inf, -math.inf, 1e30, -1e30])))
        elif kind == "old-timestamp":
            data = self._state(1, old=True)
        else:                                            # ArduPilot's HEARTBEAT under the sim's own id, disarmed
            data = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                               M.MAV_STATE_STANDBY, 3).pack(self.mav[1])
        self.sent[kind] += n
        return data


def test_a_hostile_source_on_the_link_does_not_reach_a_setpoint():
    world = VirtualWorld(seed=0)
    hostile = Hostile(world)
    running = [True]

    def inject():                    # from the service's first state on (before it, no one reads them)
        svc = world.services[0] if world.services else None
        if running[0] and svc is not None and svc.assembler.ready() and hostile.frames() < FRAMES:
            world.service_link.deliver(hostile.datagram())

    try:
        svc = world.service(ServiceConfig(controller="hpc-erlsm", keep_log=True, telemetry=False))
        world.clock.call_every(PERIOD, inject, first=0.0)
        result = fly_mission(svc, "circle", duration=DURATION, say=lambda m: None)
        running[0] = False
    finally:
        world.close()
    counters = svc.link.counters
    refused = svc.assembler.refused
    print(f"\nsent {hostile.frames()} hostile frames {hostile.sent}; link: {counters.rx_bad} bad, "
          f"{counters.rx_truncated} truncated, {counters.rx_unknown} unknown ids, {counters.rx_messages} messages, "
          f"by system {counters.by_system}; "
          f"assembler refused {refused}; heartbeats refused {svc.link.heartbeats_refused}; {result.reason}, RMS x "
          f"{result.rms[3] * 1e3:.2f} y {result.rms[4] * 1e3:.2f} z {result.rms[5] * 1e3:.2f} mm")
    assert hostile.frames() >= FRAMES, hostile.sent
    assert result.completed, (result.reason, list(svc.events)[-10:])
    assert np.all(np.isfinite(result.rms)) and np.all(result.rms[3:6] < 0.005), result.rms
    assert world.vehicle.offboard.rejected == 0                      # no setpoint the vehicle had to refuse
    # no measurement of the real vehicle lost to the junk: each datagram is parsed afresh (gcs.link `datagrams`);
    # with one stream parser across datagrams 36 % of HIGHRES_IMU was swallowed and 913 periods went without
    assert svc.repeats == 0 and counters.by_type["HIGHRES_IMU"] >= 0.99 * svc.ticks, (svc.repeats, svc.ticks)
    assert not any("failsafe" in m for _t, _lvl, m in svc.events), list(svc.events)[-10:]
    # each refusal counted by its cause
    assert counters.rx_truncated >= hostile.sent["truncated"], counters.as_dict()
    assert counters.rx_unknown > 0, counters.as_dict()             # junk that parsed as frames of unknown ids
    assert counters.rx_bad >= hostile.sent["garbage"] // 2 + hostile.sent["bad-crc"], counters.as_dict()
    assert refused["non-finite"] + refused["out of bounds"] == hostile.sent["lies"], refused
    assert refused["out of order"] == hostile.sent["old-timestamp"], refused
    # other systems' frames heard as theirs, none taken for the vehicle's state; a handful more is junk whose 16-bit
    # CRC matched by chance (1 in 65536 of ~10^5 junk frames: MAVLink's limit, which signing closes)
    others = sum(n for sid, n in counters.by_system.items() if sid != 1)
    assert hostile.sent["other-system"] <= others <= hostile.sent["other-system"] + 10, counters.by_system
    assert svc.assembler.other_system == 0
    assert svc.link.heartbeats_refused == hostile.sent["foreign-heartbeat"]
    assert svc.autopilot.kind == "sim" and svc.info.autopilot == M.MAV_AUTOPILOT_PX4, svc.info   # still the sim
    assert counters.callback_errors == 0, counters.as_dict()
