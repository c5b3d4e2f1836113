"""Mission files beyond JSON / TOML: YAML waypoint files and QGroundControl .plan files, through mission_reference
(gcs.plan_mission: the ground layer reads .plan files; the core registry refuses them, saying where they go)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs.mission_items import MissionItem, to_local
from gcs.plan import PlanError
from gcs.plan_mission import EARTH_RADIUS, mission_reference, plan_to_ned
from offboard.references.registry import PlanFileError, make_reference
from offboard.references.waypoints import MISSION_DIR, PEAK_SPEED_FACTOR, WaypointError, WaypointPath

SQUARE_YAML = """\
name: square
description: The bundled square.json in YAML.
frame: NED
start: [0.0, 0.0, 0.0]
speed: 0.5
blend: stop
closed: true
hold: 1.0
tail: 2.0
waypoints:
  - {name: corner 1, pos: [0.0, 0.0, -1.0], yaw: 0.0, duration: 4.0, hold: 2.0}
  - name: corner 2
    pos: [1.0, 0.0, -1.0]
  - {name: corner 3, pos: [1.0, 1.0, -1.0]}
  - {name: corner 4, pos: [0.0, 1.0, -1.0]}
"""


def _samples(ref, times):
    out = []
    for t in times:
        s = ref.sample(t)
        out.append(np.concatenate([s.pos, s.vel, s.acc, [s.yaw, s.yaw_rate, s.yaw_acc]]))
    return np.array(out)


def test_yaml_square_equals_the_json_square(tmp_path):
    for suffix in (".yaml", ".yml"):
        f = tmp_path / f"square{suffix}"
        f.write_text(SQUARE_YAML)
        y, j = mission_reference(f), mission_reference(MISSION_DIR / "square.json")
        assert isinstance(y, WaypointPath) and y.name == j.name == "square"
        assert y.duration == j.duration == pytest.approx(28.0)
        np.testing.assert_array_equal(y.knot_times, j.knot_times)
        times = np.linspace(-1.0, j.duration + 1.0, 1201)
        np.testing.assert_array_equal(_samples(y, times), _samples(j, times))
    assert mission_reference(tmp_path / "square.yaml", speed=0.25).speed == 0.25      # overrides as for JSON


@pytest.mark.parametrize(("text", "match"), [
    ("waypoints: [[0, 0, -1]\n", r"bad\.yaml: not valid YAML: .* at line \d+, column \d+"),
    ("\tspeed: 1\n", r"bad\.yaml: not valid YAML: found character '\\t'"),
    ("- [0, 0, -1]\n- [1, 0, -1]\n", r"bad\.yaml: the top level must be a YAML mapping .*\(got a list\)"),
    ("", r"bad\.yaml: the top level must be a YAML mapping .*\(got an empty document\)"),
    ("waypoints:\n  - {pos: [0, 0, x]}\n", r"bad\.yaml: waypoints\[0\]\.pos must be three finite numbers"),
    ("speed: 1\nwaypoint: []\n", r"bad\.yaml: unknown field\(s\) \['waypoint'\]"),
])
def test_bad_yaml_files_are_clear_errors(tmp_path, text, match):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(WaypointError, match=match):
        mission_reference(str(f))


# --- QGroundControl .plan -------------------------------------------------------------------------------------

HOME = (47.3977419, 8.5455938, 488.0)
DLAT = math.degrees(2.0 / EARTH_RADIUS)                                         # 2 m north
DLON = math.degrees(2.0 / (EARTH_RADIUS * math.cos(math.radians(HOME[0]))))    # 2 m east


def _item(n, command, params, frame=3):
    return {"type": "SimpleItem", "command": command, "frame": frame, "params": params, "autoContinue": True,
            "doJumpId": n}


def _write_plan(path, items, home=HOME, hover=5, cruise=15):
    mission = {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": cruise, "hoverSpeed": hover,
               "items": items}
    if home is not None:
        mission["plannedHomePosition"] = list(home)
    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl", "mission": mission,
           "geoFence": {"version": 2, "circles": [], "polygons": []},
           "rallyPoints": {"version": 2, "points": []}}
    path.write_text(json.dumps(doc))
    return path


def _hop_items(alt=2.5):
    lat, lon = HOME[0], HOME[1]
    return [
        _item(1, 22, [0, 0, 0, None, lat, lon, alt]),                          # takeoff to alt above home
        _item(2, 16, [1.0, 0, 0, None, lat + DLAT, lon, alt]),                 # 2 m north, hold 1 s
        _item(3, 178, [1, 1.0, -1, 0, 0, 0, 0], frame=2),                      # DO_CHANGE_SPEED 1 m/s
        _item(4, 16, [0, 0, 0, None, lat + DLAT, lon + DLON, alt]),            # 2 m north, 2 m east
        _item(5, 21, [0, 0, 0, None, lat + DLAT, lon + DLON, 0]),              # land there
    ]


def test_plan_mission_flies_through_its_points_from_rest_to_the_ground(tmp_path):
    f = _write_plan(tmp_path / "hop.plan", _hop_items())
    ref = mission_reference(f)
    assert isinstance(ref, WaypointPath) and ref.name == "hop"
    assert ref.home == HOME
    expected = np.array([[0, 0, 0], [0, 0, -2.5], [2, 0, -2.5], [2, 2, -2.5], [2, 2, 0]], float)
    np.testing.assert_allclose(ref.knots, expected, atol=0.01)                 # degE7 rounding: < 6 mm
    assert ref.knot_items == [None, 0, 1, 3, 4]
    for p, t in zip(expected, ref.knot_times, strict=True):                    # the path is there at those times
        np.testing.assert_allclose(ref.sample(t).pos, p, atol=0.01)
    # timing: hoverSpeed 5 m/s until the DO_CHANGE_SPEED, 1 m/s after it; 1 s hold at the first waypoint
    lengths = np.linalg.norm(np.diff(ref.knots, axis=0), axis=1)
    np.testing.assert_allclose(ref.leg_durations, PEAK_SPEED_FACTOR * lengths / np.array([5, 5, 1, 1]))
    assert ref.knot_times[3] - ref.knot_times[2] == pytest.approx(1.0 + ref.leg_durations[2])
    # starts at rest at home on the ground, ends at rest on the ground
    s0 = ref.sample(0.0)
    np.testing.assert_array_equal(ref.start, np.zeros(3))
    np.testing.assert_array_equal(s0.pos, np.zeros(3))
    assert not np.any(s0.vel) and not np.any(s0.acc)
    for t in (ref.knot_times[-1], ref.duration, ref.duration + 100.0):
        s = ref.sample(t)
        np.testing.assert_allclose(s.pos, expected[-1], atol=0.01)
        assert s.pos[2] == 0.0 and not np.any(s.vel) and not np.any(s.acc)
    # finite, bounded: the rest-to-rest quintic peaks at 1.875 L/T in speed and 10/sqrt(3) L/T^2 in acceleration
    data = _samples(ref, np.arange(-1.0, ref.duration + 1.0, 0.005))
    assert np.all(np.isfinite(data))
    speed = np.linalg.norm(data[:, 3:6], axis=1)
    acc = np.linalg.norm(data[:, 6:9], axis=1)
    assert speed.max() <= 5.0 * (1 + 1e-9) and speed.max() > 4.9
    assert acc.max() <= np.max(10 / math.sqrt(3) * lengths / ref.leg_durations**2) * (1 + 1e-9)
    assert np.all(data[:, 2] <= 1e-12)                                          # never below the ground
    # the DO item is reported, not dropped silently
    assert any(n.startswith("item 2 (DO_CHANGE_SPEED): ") and "1 m/s" in n for n in ref.notes), ref.notes
    # a speed argument replaces the plan's default speed (the DO_CHANGE_SPEED still applies after it)
    slow = mission_reference(f, speed=0.5, tail=0.0)
    np.testing.assert_allclose(slow.leg_durations, PEAK_SPEED_FACTOR * lengths / np.array([0.5, 0.5, 1, 1]))
    assert slow.duration == pytest.approx(slow.knot_times[-1])


def test_plan_frames_amsl_equals_relative_and_other_frames_are_refused(tmp_path):
    rel = mission_reference(_write_plan(tmp_path / "rel.plan", _hop_items()))
    items = _hop_items()
    for it in items:
        if it["frame"] == 3 and it["command"] != 21:
            it["frame"] = 0                                                     # MAV_FRAME_GLOBAL: AMSL altitude
            it["params"][6] += HOME[2]
    amsl = mission_reference(_write_plan(tmp_path / "amsl.plan", items))
    np.testing.assert_allclose(amsl.knots, rel.knots, atol=1e-9)
    with pytest.raises(WaypointError, match=r"item 0 \(NAV_TAKEOFF\): the altitude is AMSL"):
        mission_reference(_write_plan(tmp_path / "nohome.plan", items, home=None))
    items = _hop_items()
    items[3]["frame"] = 1                                                       # MAV_FRAME_LOCAL_NED
    with pytest.raises(WaypointError, match=r"hop\.plan: item 3 \(NAV_WAYPOINT\): frame MAV_FRAME_LOCAL_NED \(1\) "
                                            r"is not supported") as err:
        mission_reference(_write_plan(tmp_path / "hop.plan", items))
    assert isinstance(err.value, PlanError)


def test_plan_return_to_launch_skipped_items_and_refusals(tmp_path):
    lat, lon = HOME[0], HOME[1]
    items = [
        _item(1, 22, [0, 0, 0, None, lat, lon, 3.0]),                             # takeoff (becomes home)
        _item(2, 206, [0, 0, 0, 0, 0, 0, 0], frame=2),                            # DO_SET_CAM_TRIGG_DIST
        _item(3, 16, [0, 0, 0, 90.0, lat + DLAT, lon, 3.0]),                      # 2 m north, yaw east
        _item(4, 20, [0, 0, 0, 0, 0, 0, 0], frame=2),                             # RTL
    ]
    ref = mission_reference(_write_plan(tmp_path / "rtl.plan", items, home=None, hover=None, cruise=None))
    np.testing.assert_allclose(ref.knots, [[0, 0, 0], [0, 0, -3], [2, 0, -3], [0, 0, -3], [0, 0, 0]], atol=0.01)
    assert ref.speed == 0.5                                                     # no speed in the plan: the default
    assert ref.sample(ref.knot_times[2]).yaw == pytest.approx(math.pi / 2)
    assert any(n.startswith("item 1 (DO_SET_CAM_TRIGG_DIST): skipped") for n in ref.notes), ref.notes
    assert any(n.startswith("no plannedHomePosition: home is item 0's") for n in ref.notes), ref.notes
    end = ref.sample(ref.duration)
    assert end.pos == pytest.approx([0, 0, 0]) and not np.any(end.vel)

    far = [_item(1, 22, [0, 0, 0, None, lat, lon, 2.0]), _item(2, 16, [0, 0, 0, None, lat + 0.1, lon, 2.0])]
    with pytest.raises(WaypointError, match=r"item 1 \(NAV_WAYPOINT\): is 11\.1 km from home"):
        mission_reference(_write_plan(tmp_path / "far.plan", far))
    unlim = [_item(1, 22, [0, 0, 0, None, lat, lon, 2.0]), _item(2, 17, [0, 0, 0, None, lat, lon, 2.0])]
    with pytest.raises(WaypointError, match=r"item 1 \(NAV_LOITER_UNLIM\): this NAV command is not supported"):
        mission_reference(_write_plan(tmp_path / "unlim.plan", unlim))
    with pytest.raises(WaypointError, match=r"'start'\] cannot be set for a \.plan mission"):
        mission_reference(_write_plan(tmp_path / "ok.plan", _hop_items()), start=[0, 0, 0])
    with pytest.raises(WaypointError, match=r"nothing\.plan: cannot read"):
        mission_reference(tmp_path / "nothing.plan")


def test_flat_earth_projection_scale():
    n, e = plan_to_ned(60.001, 10.001, 60.0, 10.0)
    assert n == pytest.approx(6371000.0 * math.radians(0.001))                 # PX4's sphere, the sim's
    assert e == pytest.approx(6371000.0 * math.radians(0.001) * 0.5)
    assert plan_to_ned(0.0, -179.9995, 0.0, 179.9995)[1] == pytest.approx(6371000.0 * math.radians(0.001))


def test_a_plan_item_lands_where_the_vehicle_puts_it():
    """The .plan flown offboard and the same item uploaded to the built-in vehicle: the same point, to the bit."""
    home = (47.397742, 8.545594, 488.0)
    for lat, lon in [(47.3978, 8.5457), (47.39, 8.55), (47.4501, 8.4123)]:
        item = MissionItem(seq=0, frame=6, command=16, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=5.0)
        n, e, _ = to_local(item, *home)
        assert plan_to_ned(item.x * 1e-7, item.y * 1e-7, home[0], home[1]) == (n, e)


def test_the_core_registry_refuses_a_plan_and_says_where_it_goes(tmp_path):
    f = _write_plan(tmp_path / "hop.plan", _hop_items())
    with pytest.raises(PlanFileError, match="gcs.plan_mission"):
        make_reference(f)
    assert mission_reference(f).duration > 0
