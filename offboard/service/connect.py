"""Getting to a vehicle: which autopilot it is, the setpoint level and adapter it is flown with, and the streams
the loop reads (OffboardService.start calls these in order; docs/offboard-service.md, "Start").

    info = identify(svc)             # HEARTBEAT heard: autopilot kind (the built-in sim by its SIM_* parameters)
    svc.adapter = make_adapter(svc)  # the level's adapter, from the vehicle's parameters
    request_streams(svc)             # ATTITUDE + LOCAL_POSITION_NED at the loop rate (lockstep: ODOMETRY)
"""

from __future__ import annotations

from gcs.commands import CommandClient, CommandError, CommandTimeout
from gcs.link import M as mavlink2
from gcs.modes import autopilot_for
from gcs.params import ParamClient, ParamError
from offboard.inner_loop.model import InnerLoopError, InnerLoopModel
from offboard.service.adapters import (
    AdapterConfigError,
    ArduPilotAttitudeAdapter,
    ArduPilotInvertedAttitudeAdapter,
    ArduPilotRateAdapter,
    PositionAdapter,
    PX4AttitudeAdapter,
    PX4InvertedAttitudeAdapter,
    RateAdapter,
    TorqueAdapter,
)
from offboard.service.config import ConfigError, ServiceError

SIM_PARAMS = ("SIM_THR_MAX_N", "SIM_TQ_MAX_X", "SIM_TQ_MAX_Y", "SIM_TQ_MAX_Z")
SIM_PROBE_RETRIES = 4        # PARAM_REQUEST_READs after the first one: a real PX4 costs 2.5 s at connect
_AXES = ("ROLL", "PITCH", "YAW")
PX4_LOOP_PARAMS = tuple(f"MC_{a}_P" for a in _AXES) + tuple(f"MC_{a}RATE_{k}" for a in _AXES
                                                            for k in ("P", "I", "FF", "K", "MAX")) + (
    "MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")
SIM_LOOP_PARAMS = tuple(n for n in PX4_LOOP_PARAMS if not n.endswith("_K")) + ("SIM_MOT_TC",)
ARDUPILOT_LOOP_PARAMS = tuple(f"ATC_ANG_{a}_P" for a in ("RLL", "PIT", "YAW")) + tuple(
    f"ATC_RAT_{a}_{k}" for a in ("RLL", "PIT", "YAW") for k in ("P", "I", "IMAX", "FF")) + tuple(
    f"ATC_RATE_{a}_MAX" for a in ("R", "P", "Y"))
UNUSED_STREAMS = (mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                  mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink2.MAVLINK_MSG_ID_ALTITUDE)


def identify(svc):
    """Wait for the vehicle's HEARTBEAT; set svc.sysid, .mav, .paramc, .autopilot (the built-in sim is a PX4
    that has the SIM_* limit parameters, read into svc.params). ServiceError if nobody answers."""
    cfg = svc.config
    info = svc.link.wait_vehicle(cfg.sysid, timeout=cfg.vehicle_timeout)
    if info is None:
        raise ServiceError(f"no vehicle heard on {cfg.connect} within {cfg.vehicle_timeout:g} s (is the vehicle "
                           "or `quadstation sim` running and sending to this address?)")
    svc.sysid, svc.compid = info.sysid, info.compid
    svc.link_ok = True
    svc.assembler.system = svc.sysid
    svc.mav = CommandClient(svc.link, svc.sysid, svc.compid)
    svc.paramc = ParamClient(svc.link, svc.sysid, svc.compid)
    is_sim = False
    if info.is_px4:
        # PX4 does not answer a parameter it lacks, so silence is its "no": ask often enough that a lossy link
        # (10 % each way loses a round trip in five) is not taken for a real PX4; then the rest must come
        try:
            svc.params[SIM_PARAMS[0]] = svc.paramc.get(SIM_PARAMS[0], timeout=0.5, retries=SIM_PROBE_RETRIES)
            is_sim = True
        except ParamError:
            is_sim = False
        if is_sim:
            try:
                svc.params.update({n: svc.paramc.get(n, timeout=0.5, retries=SIM_PROBE_RETRIES)
                                   for n in SIM_PARAMS[1:]})
            except ParamError as exc:
                raise ServiceError(f"the simulated vehicle did not give its limits ({exc}): the link loses too "
                                   "much to fly") from None
    try:
        svc.autopilot = autopilot_for(info.autopilot, is_sim=is_sim)
    except ValueError as exc:
        raise ServiceError(str(exc)) from None
    return info


def make_adapter(svc):
    """The adapter of the configured level (auto: torque on the built-in sim, attitude on an autopilot); sets
    svc.level. ConfigError for a level this vehicle cannot fly, ServiceError when its parameters cannot be read."""
    cfg, target = svc.config, (svc.sysid, svc.compid)
    level = cfg.level
    kind = svc.autopilot.kind
    if level == "auto":
        level = "torque" if kind == "sim" else "attitude"
    clock = svc.clock.now
    try:
        if level == "torque":
            if kind != "sim":
                raise ConfigError("the torque level needs the built-in simulated vehicle (SIM_TQ_MAX_* "
                                  "parameters); a real autopilot flies --level attitude")
            adapter = TorqueAdapter.from_params(svc.params, target=target, clock=clock)
        elif level in ("attitude", "rate"):
            ardu = kind == "ardupilot"
            inverted = level == "rate" or svc.attitude_law == "inverted"
            if level == "rate":
                cls = ArduPilotRateAdapter if ardu else RateAdapter
            elif inverted:
                cls = ArduPilotInvertedAttitudeAdapter if ardu else PX4InvertedAttitudeAdapter
            else:
                cls = ArduPilotAttitudeAdapter if ardu else PX4AttitudeAdapter
            values = {n: svc.paramc.get(n) for n in cls.required_params()}
            if kind == "ardupilot":
                for n, v in ArduPilotAttitudeAdapter.param_changes(values).items():
                    svc.paramc.set(n, v)
                    values[n] = v
                    svc.event(f"set {n} = {v} (ArduPilot reads SET_ATTITUDE_TARGET thrust as thrust only "
                              "with GUID_OPTIONS bit 3)")
            svc.params.update(values)
            extra = {}
            if inverted and ardu:
                svc.event("ArduPilot shapes its attitude and rate targets (ATC_INPUT_TC, ATC_ACCEL_*_MAX; its rate "
                          "input is integrated into an attitude target), which the inverted P / PI model leaves out: "
                          f"at the {level} level {'with --attitude-law inverted ' if level == 'attitude' else ''}"
                          "on ArduCopter SITL erlsm flew the circle but the compensated stacks (hpc-*, tluc-erlsm) "
                          "left the path within 3 s (docs/inner-loop.md, 'ArduCopter SITL'); --level attitude with "
                          "the desired law (the default there) flies them all", "warning")
            if inverted:
                v = svc.vehicle
                svc.inner_loop = inner_loop_model(svc)
                extra = {"model": svc.inner_loop, "inertia": (v.ix, v.iy, v.iz), "dt": 1.0 / float(cfg.rate)}
            adapter = cls.from_params(svc.params, mass=svc.vehicle.mass, g=svc.vehicle.g, target=target,
                                      clock=clock, **extra)
        else:
            adapter = PositionAdapter(target=target, clock=clock)
    except AdapterConfigError as exc:
        raise ConfigError(f"the vehicle cannot be flown at the {level} level: {exc}") from None
    except ParamError as exc:
        raise ServiceError(f"reading the vehicle's parameters failed: {exc}") from None
    svc.level = level
    return adapter


def _read_params(svc, names) -> dict:
    """The values of ``names`` the vehicle gives. An autopilot does not answer a parameter it lacks, so silence
    is both "no" and a lost datagram: once some answered (the vehicle has this family), the silent ones are
    asked again, SIM_PROBE_RETRIES times more, before they count as missing."""
    values = {}
    for attempt_retries in (1, SIM_PROBE_RETRIES):
        for n in names:
            if n not in values:
                try:
                    values[n] = svc.paramc.get(n, timeout=0.5, retries=attempt_retries)
                except ParamError:
                    pass
        if not values or len(values) == len(names):
            break
    return values


def inner_loop_model(svc) -> InnerLoopModel:
    """The autopilot's attitude and rate loops from its parameters (the sim's MC_* and SIM_MOT_TC, PX4's MC_*,
    ArduPilot's ATC_*), or, when they cannot be read, InnerLoopModel.default with a warning (the identified model
    replaces it in flight: offboard/inner_loop/identify.py)."""
    kind, v = svc.autopilot.kind, svc.vehicle
    names = {"sim": SIM_LOOP_PARAMS, "px4": PX4_LOOP_PARAMS, "ardupilot": ARDUPILOT_LOOP_PARAMS}.get(kind, ())
    values = _read_params(svc, names)
    try:
        if kind == "sim":
            model = InnerLoopModel.from_sim(values, v, lag=float(values.get("SIM_MOT_TC", 0.0)))
        elif kind == "ardupilot":
            model = InnerLoopModel.from_ardupilot(values, v)
        else:
            model = InnerLoopModel.from_px4(values, v)
    except InnerLoopError as exc:
        model = InnerLoopModel.default(v)
        svc.event(f"the autopilot's loop gains could not be read ({exc}): flying {model.origin} until the loops "
                  "are identified in flight", "warning")
    svc.params.update(values)
    return model


def reports_applied(svc) -> bool:
    """The built-in sim in real time at the torque level reports the input it held each period
    (ACTUATOR_CONTROL_TARGET, the controls of the setpoint it applied; docs/offboard-loop.md)."""
    return (not svc.config.lockstep and svc.autopilot is not None and svc.autopilot.kind == "sim"
            and svc.adapter is not None and svc.adapter.level == "actuator")


def request_streams(svc) -> None:
    """ATTITUDE + LOCAL_POSITION_NED at the loop rate (lockstep: one ODOMETRY per period instead), and the
    50 Hz streams the loop does not read switched off on this link, so neither side packs or parses them."""
    hz = float(svc.config.rate)
    used = ((mavlink2.MAVLINK_MSG_ID_ODOMETRY,) if svc.config.lockstep else
            (mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED))
    if reports_applied(svc) and svc.config.measurement_sync:
        used += (mavlink2.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET,)
    if svc.reads_imu:
        used += (mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,)
    unused = [m for m in (mavlink2.MAVLINK_MSG_ID_ODOMETRY, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                          mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED) if m not in used]
    unused += [m for m in UNUSED_STREAMS if m not in used]
    for mid in used:
        try:
            svc.mav.set_message_interval(mid, hz, timeout=0.5)
        except (CommandError, CommandTimeout) as exc:
            svc.event(f"the vehicle did not take the stream request for message {mid}: {exc}", "warning")
    for mid in unused:
        try:
            svc.mav.long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1, timeout=0.3, retries=0)
        except (CommandError, CommandTimeout):
            pass             # a stream the vehicle keeps sending is parsed and ignored: slower, not wrong


STREAM_NOTE_PERIOD = 5.0     # s between two "still waiting for ..." events
STREAM_REQUEST_PERIOD = 10.0  # s between two requests for the streams while none arrives


def missing_streams(svc) -> list[str]:
    """The state sources the loop has not heard yet ('attitude', 'position')."""
    return [name for name, sample in svc.assembler.sources.items() if sample is None]


def wait_for_streams(svc, timeout: float) -> None:
    """Wait (on the service's clock) until the vehicle has sent both state sources, up to `timeout` s, saying every
    STREAM_NOTE_PERIOD s what is still missing and asking for the streams again every STREAM_REQUEST_PERIOD s.
    ArduPilot sends LOCAL_POSITION_NED only once its EKF has an origin (about 30-45 s after boot); a PX4 without a
    position estimate sends none either. ServiceError naming what never came."""
    clock = svc.clock
    t0 = clock.now()
    next_note, next_request = t0 + STREAM_NOTE_PERIOD, t0 + STREAM_REQUEST_PERIOD
    kinds = {"attitude": "ATTITUDE", "position": "LOCAL_POSITION_NED"}
    while not svc.assembler.ready():
        now = clock.now()
        if now - t0 >= timeout:
            missing = ", ".join(kinds[m] for m in missing_streams(svc))
            raise ServiceError(f"the vehicle sent no {missing} within {timeout:g} s (asked for it at "
                               f"{svc.config.rate:g} Hz); the offboard loop needs ATTITUDE and LOCAL_POSITION_NED "
                               "(or ODOMETRY): has its estimator a position (GPS fix, EKF origin)?")
        if now >= next_note:
            missing = " and ".join(kinds[m] for m in missing_streams(svc))
            why = (" (ArduPilot sends it once its EKF has an origin: a GPS fix and about 30 s after boot)"
                   if svc.autopilot is not None and svc.autopilot.kind == "ardupilot" and "position" in
                   missing_streams(svc) else "")
            svc.event(f"waiting for {missing} from the vehicle ({now - t0:.0f} s){why}", "warning")
            next_note = now + STREAM_NOTE_PERIOD
        if now >= next_request:
            request_streams(svc)
            next_request = now + STREAM_REQUEST_PERIOD
        clock.wait_for(lambda: svc.assembler.ready(), min(1.0, max(0.0, timeout - (now - t0))))
