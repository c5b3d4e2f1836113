"""The MAVLink dialect quadstation speaks on the wire: pymavlink's `development` dialect (pymavlink 2.4.50).

development.xml includes common.xml and adds the standard modes messages that PX4 1.15 sends and answers,
AVAILABLE_MODES (435), CURRENT_MODE (436) and AVAILABLE_MODES_MONITOR (437), and MAV_CMD_DO_SET_STANDARD_MODE
(262); with `common` those frames cannot be decoded (no CRC extra) and are dropped as unknown ids. Every common
message has the same id, fields and CRC extra in both (tests/test_standard_modes.py checks this), so a peer that
speaks only common (MAVProxy, MAVSDK, QGroundControl) reads our frames as before and sees 435-437 as ids it does
not know. The parsers of the ground link (gcs.link) and of the simulated vehicle's links (sim_bridge.mavlink.link)
use this module; code that only builds or reads common messages may keep importing `common`.

Standard mode numbers: pymavlink 2.4.50 (and PX4 1.15, lib/modes/standard_modes.hpp) number MAV_STANDARD_MODE
POSITION_HOLD 1, ORBIT 2, CRUISE 3, ALTITUDE_HOLD 4, SAFE_RECOVERY 5, MISSION 6, LAND 7, TAKEOFF 8. The standard
moved on since: common.xml now has RETURN_HOME 5 and SAFE_RECOVERY 6, MISSION 7, LAND 8, TAKEOFF 9, and newer PX4
follows it. The numbers on the wire differ from 5 up while the message definitions (and CRCs) do not, so nothing
on the link tells the two apart (docs/gcs.md, "Standard modes").
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import development as dialect  # noqa: E402

NAME = "development"
STANDARD_MODES_MESSAGES = (
    dialect.MAVLINK_MSG_ID_AVAILABLE_MODES,
    dialect.MAVLINK_MSG_ID_CURRENT_MODE,
    dialect.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR,
)
