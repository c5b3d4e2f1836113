"""Hostile MAVLink for the fuzz tests (tests/test_sim_link.py over UDP, tests/test_vehicle_fuzz.py in virtual
time): random field values (NaN, inf, extremes) for any message class, and the message types and commands a
client can send the vehicle."""

from __future__ import annotations

import math
import random

from pymavlink.dialects.v20 import common as M

NAN = math.nan


def random_value(rng: random.Random, ftype: str):
    if ftype in ("float", "double"):
        return rng.choice([NAN, math.inf, -math.inf, 0.0, 1.0, -1.0, 1e9, -1e9, rng.uniform(-2, 2),
                           rng.uniform(-1e4, 1e4)])
    if ftype == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, 16)))
    bits = int("".join(ch for ch in ftype if ch.isdigit()) or 8)
    if ftype.startswith("u"):
        return rng.choice([0, 1, (1 << bits) - 1, rng.randrange(0, 1 << bits)])
    return rng.choice([0, -1, (1 << (bits - 1)) - 1, -(1 << (bits - 1)), rng.randrange(-(1 << (bits - 1)),
                                                                                     1 << (bits - 1))])


def random_message(rng: random.Random, cls):
    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if ftype == "char":
            args.append(random_value(rng, ftype)[: n or 16])
        elif n:
            args.append([random_value(rng, ftype) for _ in range(n)])
        else:
            args.append(random_value(rng, ftype))
    msg = cls(*args)
    for field in ("target_system", "target"):
        if hasattr(msg, field):
            setattr(msg, field, 1 if rng.random() < 0.9 else rng.randrange(0, 256))
    if hasattr(msg, "target_component"):
        msg.target_component = rng.choice([0, 1, 1, 1, rng.randrange(0, 256)])
    if cls.msgname in ("COMMAND_LONG", "COMMAND_INT") and rng.random() < 0.8:
        msg.command = rng.choice(KNOWN_COMMANDS)         # the implemented ones, with hostile parameters
    return msg


KNOWN_COMMANDS = (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
                  M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_MISSION_START, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                  M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_DO_REPOSITION,
                  M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_DO_FLIGHTTERMINATION,
                  M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)


FUZZ_TYPES = ("COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
              "SET_POSITION_TARGET_GLOBAL_INT", "SET_ACTUATOR_CONTROL_TARGET", "MANUAL_CONTROL", "SET_MODE",
              "PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "MISSION_COUNT", "MISSION_ITEM_INT",
              "MISSION_REQUEST_INT", "MISSION_SET_CURRENT", "MISSION_CLEAR_ALL", "MISSION_ACK", "TIMESYNC", "PING",
              "HEARTBEAT")
