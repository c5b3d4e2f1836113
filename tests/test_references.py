"""References: analytic derivatives against central finite differences for every registered reference,
waypoint paths through their waypoints, the waypoint file formats, and the errors on bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from offboard.references.base import Hover, Reference, quintic
from offboard.references.registry import (
    REFERENCES,
    UnknownReference,
    available_references,
    make_reference,
    reference_class,
)
from offboard.references.waypoints import (
    MISSION_DIR,
    PEAK_SPEED_FACTOR,
    WaypointError,
    WaypointPath,
    bundled_missions,
    load_waypoints,
    waypoints_from_dict,
)
from offboard.types import ReferenceSample

H = 1e-4   # s, finite-difference step


def _build(name: str) -> Reference:
    try:
        return make_reference(name)
    except UnknownReference as exc:
        if name in REFERENCES and "not installed" in str(exc):
            pytest.xfail(f"{name}: {exc}")
        raise


def _check_derivatives(ref: Reference, times, *, skip=(), rtol=1e-5):
    """Analytic vel/acc (and yaw rate/acc) against central differences of pos (and vel), away from `skip`."""
    checked = 0
    for t in times:
        if any(abs(t - s) < 3 * H for s in skip):
            continue
        s0, sm, sp = ref.sample(t), ref.sample(t - H), ref.sample(t + H)
        assert isinstance(s0, ReferenceSample)
        for arr in (s0.pos, s0.vel, s0.acc):
            assert np.shape(arr) == (3,) and np.all(np.isfinite(arr))
        scale_v = 1e-6 + np.max(np.abs(s0.vel))
        scale_a = 1e-6 + np.max(np.abs(s0.acc))
        fd_v = (sp.pos - sm.pos) / (2 * H)
        fd_a = (sp.vel - sm.vel) / (2 * H)
        # O(H^2) truncation: tolerance relative to the signal plus a small absolute floor
        np.testing.assert_allclose(s0.vel, fd_v, rtol=rtol, atol=1e-6 + rtol * scale_v, err_msg=f"vel at t={t}")
        np.testing.assert_allclose(s0.acc, fd_a, rtol=rtol, atol=1e-5 + rtol * scale_a, err_msg=f"acc at t={t}")
        fd_yr = (float(np.asarray(sp.yaw)) - float(np.asarray(sm.yaw))) / (2 * H)
        fd_ya = (float(np.asarray(sp.yaw_rate)) - float(np.asarray(sm.yaw_rate))) / (2 * H)
        assert float(np.asarray(s0.yaw_rate)) == pytest.approx(fd_yr, rel=rtol, abs=1e-6), f"yaw rate at t={t}"
        assert float(np.asarray(s0.yaw_acc)) == pytest.approx(fd_ya, rel=rtol, abs=1e-5), f"yaw acc at t={t}"
        checked += 1
    assert checked > 0.8 * len(times)


def _times(ref: Reference, n: int = 400):
    # an irrational step so the grid does not sit on the pieces' boundaries
    T = float(ref.duration)
    return [H * 2 + (T - 4 * H) * ((k * 0.6180339887) % 1.0) for k in range(n)]


# --- every registered reference ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", available_references())
def test_registered_reference_derivatives_match_finite_differences(name):
    ref = _build(name)
    assert isinstance(ref, Reference)
    assert float(ref.duration) > 0
    assert np.shape(ref.start) == (3,)
    if name in ("hover", "circle", "square"):       # these start where the vehicle starts (leader does not)
        np.testing.assert_allclose(ref.sample(0.0).pos, np.asarray(ref.start, float), atol=1e-9)
    _check_derivatives(ref, _times(ref))


@pytest.mark.parametrize("name", available_references())
def test_registered_reference_is_finite_beyond_its_duration(name):
    ref = _build(name)
    for t in (-1.0, 0.0, float(ref.duration), 2 * float(ref.duration) + 3.0):
        s = ref.sample(t)
        assert all(np.all(np.isfinite(np.asarray(a, float))) for a in (s.pos, s.vel, s.acc, s.yaw, s.yaw_rate))
    assert np.asarray(ref.waypoints()).ndim == 2 and np.asarray(ref.waypoints()).shape[-1] == 3


def test_registry_names_and_errors():
    names = available_references()
    for n in ("hover", "circle", "figure8", "ch6", "leader", "square"):
        assert n in names
    assert isinstance(make_reference("hover"), Hover)
    assert make_reference("circle", radius=1.0).radius == 1.0
    with pytest.raises(UnknownReference, match=r"unknown reference 'spiral'; known: hover, circle, figure8"):
        make_reference("spiral")
    with pytest.raises(WaypointError, match="no such waypoint file"):
        make_reference("missing.json")
    with pytest.raises(UnknownReference):
        reference_class("spiral")
    # .yaml is a waypoint format (offboard/references/waypoints.py): a missing one is a missing file, not a bad suffix
    with pytest.raises(WaypointError, match=r"square\.yaml: no such waypoint file"):
        make_reference(str(MISSION_DIR / "square.yaml"))
    with pytest.raises(WaypointError, match=r"square\.txt: waypoint files are \.json, \.toml, \.yaml or \.yml"):
        make_reference(str(MISSION_DIR / "square.txt"))


def test_registry_missing_lazy_module_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(REFERENCES, "ghost", ("offboard.references.no_such_module", "Ghost"))
    with pytest.raises(UnknownReference, match=r"reference 'ghost' needs module offboard\.references\.no_such_module"):
        make_reference("ghost")
    monkeypatch.setitem(REFERENCES, "ghost2", ("offboard.references.circle", "NoSuchClass"))
    with pytest.raises(UnknownReference, match="has no class NoSuchClass"):
        make_reference("ghost2")


def test_registry_loads_waypoint_files(tmp_path):
    ref = make_reference(str(MISSION_DIR / "square.json"))
    assert isinstance(ref, WaypointPath) and ref.name == "square"
    f = tmp_path / "line.toml"
    f.write_text('speed = 1.0\n[[waypoints]]\npos = [0, 0, -1]\n[[waypoints]]\npos = [2, 0, -1]\n')
    ref = make_reference(f, speed=0.5)          # a Path, with an override
    assert isinstance(ref, WaypointPath) and ref.speed == 0.5
    assert ref.leg_durations[0] == pytest.approx(PEAK_SPEED_FACTOR * 2.0 / 0.5)
    assert make_reference("square").name == "square"


# --- waypoint paths -------------------------------------------------------------------------------------------

SQUARE = [(0, 0, -1), (1, 0, -1), (1, 1, -1), (0, 1, -1)]


@pytest.mark.parametrize("blend", ["stop", "through"])
def test_waypoint_path_passes_through_its_waypoints(blend):
    pts = [(0, 0, -1), (1, 0, -1), (2, 0.2, -1.5), (3, 0.0, -1.0), (3, 2, -1)]
    ref = WaypointPath(pts, blend=blend, speed=0.8, hold=[0.0, 0.0, 0.5, 0.0, 1.0], yaw=[0, None, 1.0, None, -3.0])
    times = ref.knot_times
    for p, t in zip(pts, times, strict=True):
        np.testing.assert_allclose(ref.sample(t).pos, p, atol=1e-12)
        assert np.all(ref.sample(t).acc == pytest.approx(0.0, abs=1e-9))
    assert ref.sample(times[2]).yaw == pytest.approx(1.0)
    assert ref.sample(times[1]).yaw == pytest.approx(0.0)
    # -3.0 reached from 1.0 the short way round: 1.0 + wrap(-4.0) = 1.0 + 2.283 = 3.283
    assert ref.sample(times[-1]).yaw == pytest.approx(1.0 + (-4.0 + 2 * math.pi))
    np.testing.assert_allclose(ref.waypoints(), pts)
    assert ref.duration == pytest.approx(times[-1] + 1.0 + 2.0)
    # holds: the path sits at waypoint 2 for 0.5 s after arriving
    np.testing.assert_allclose(ref.sample(times[2] + 0.25).pos, pts[2], atol=1e-12)
    np.testing.assert_allclose(ref.sample(times[2] + 0.25).vel, 0.0, atol=1e-12)
    _check_derivatives(ref, _times(ref))


def test_stop_blend_is_rest_to_rest_minimum_jerk():
    ref = WaypointPath(SQUARE, speed=0.5)
    np.testing.assert_allclose(ref.leg_durations, PEAK_SPEED_FACTOR * 1.0 / 0.5)     # 3.75 s per 1 m leg
    for t in ref.knot_times:
        np.testing.assert_allclose(ref.sample(t).vel, 0.0, atol=1e-12)
    # the leg equals the rest-to-rest quintic of base.py, and its peak speed is the cruise speed
    t0, t1 = ref.knot_times[0], ref.knot_times[1]
    for t in np.linspace(t0, t1, 17):
        x, dx, ddx = quintic(t, t0, t1, 0.0, 1.0)
        s = ref.sample(t)
        assert (s.pos[0], s.vel[0], s.acc[0]) == pytest.approx((x, dx, ddx), abs=1e-12)
        assert s.pos[1] == pytest.approx(0.0, abs=1e-12)       # on the straight line
    assert ref.sample(0.5 * (t0 + t1)).vel[0] == pytest.approx(0.5, rel=1e-12)


def test_through_blend_keeps_velocity_through_collinear_waypoints():
    pts = [(0, 0, -1), (1, 0, -1), (2, 0, -1), (3, 0, -1)]
    ref = WaypointPath(pts, blend="through", speed=1.0)
    T = ref.leg_durations
    for j in (1, 2):
        v = ref.sample(ref.knot_times[j]).vel
        assert v[0] == pytest.approx(2.0 / (T[j - 1] + T[j]), rel=1e-12)
        assert v[0] > 0
        # continuous velocity and acceleration across the waypoint
        a, b = ref.sample(ref.knot_times[j] - 1e-7), ref.sample(ref.knot_times[j] + 1e-7)
        np.testing.assert_allclose(a.vel, b.vel, atol=1e-6)
        np.testing.assert_allclose(a.acc, b.acc, atol=1e-5)
    np.testing.assert_allclose(ref.sample(ref.knot_times[0]).vel, 0.0)
    np.testing.assert_allclose(ref.sample(ref.knot_times[-1]).vel, 0.0)
    # never goes backwards along x
    xs = [ref.sample(t).pos[0] for t in np.linspace(0, ref.knot_times[-1], 500)]
    assert np.all(np.diff(xs) >= -1e-12)


def test_through_blend_stops_at_square_corners():
    ref = WaypointPath(SQUARE, blend="through", closed=True)
    for t in ref.knot_times:
        np.testing.assert_allclose(ref.sample(t).vel, 0.0, atol=1e-12)


def test_start_closed_and_per_leg_durations():
    ref = WaypointPath(SQUARE, start=(0, 0, 0), closed=True, durations=[4.0, None, 2.0, None, 3.0], speed=0.5)
    np.testing.assert_allclose(ref.leg_durations, [4.0, 3.75, 2.0, 3.75, 3.0])
    np.testing.assert_allclose(ref.start, [0, 0, 0])
    np.testing.assert_allclose(ref.sample(0.0).pos, [0, 0, 0])
    np.testing.assert_allclose(ref.sample(ref.knot_times[-1]).pos, SQUARE[0], atol=1e-12)
    np.testing.assert_allclose(ref.sample(1e6).pos, SQUARE[0])
    assert len(ref.knot_times) == 6


def test_single_waypoint_and_hold_only_paths():
    one = WaypointPath([(1, 2, -3)])
    np.testing.assert_allclose(one.sample(5.0).pos, [1, 2, -3])
    assert one.duration > 0
    held = WaypointPath([(1, 2, -3)], hold=2.0, yaw=0.5)
    assert held.sample(1.0).yaw == pytest.approx(0.5)
    turn = WaypointPath([(0, 0, -1), (0, 0, -1)], yaw=[0.0, 1.5], durations=[3.0])   # a yaw turn in place
    assert turn.sample(1.5).yaw == pytest.approx(0.75)
    _check_derivatives(turn, _times(turn))


@pytest.mark.parametrize("kwargs, match", [
    ({"points": []}, "at least 1 waypoint"),
    ({"points": [(0, 0, math.nan)]}, r"waypoint 0 must be three finite numbers"),
    ({"points": [(0, 0, -1), (math.inf, 0, -1)]}, r"waypoint 1 must be three finite numbers"),
    ({"points": [(0, 0), (1, 1)]}, r"\(k, 3\) array"),
    ({"points": [(0, 0, -1), (0, 0, -1)]}, r"leg 0 \(waypoint 0 -> waypoint 1\) has zero length"),
    ({"points": SQUARE, "durations": [1.0, -2.0, 1.0]}, r"leg 1 .* duration must be > 0 s \(got -2.0\)"),
    ({"points": SQUARE, "durations": [1.0, 1.0]}, r"durations needs one value per leg \(3\), got 2"),
    ({"points": SQUARE, "hold": -1.0}, r"waypoint 0 hold must be >= 0 s"),
    ({"points": SQUARE, "hold": [1.0, 2.0]}, r"hold needs one value per waypoint \(4\), got 2"),
    ({"points": SQUARE, "speed": 0.0}, r"speed must be > 0"),
    ({"points": SQUARE, "speed": None}, r"no duration and no cruise speed"),
    ({"points": SQUARE, "blend": "spline"}, r"blend must be one of"),
    ({"points": SQUARE, "yaw": [0.0, math.nan, 0.0, 0.0]}, r"waypoint 1 yaw must be a finite number"),
    ({"points": SQUARE, "start": (0, 0)}, r"start must be three finite numbers"),
])
def test_waypoint_path_bad_input(kwargs, match):
    pts = kwargs.pop("points")
    with pytest.raises(WaypointError, match=match):
        WaypointPath(pts, **kwargs)


# --- files ------------------------------------------------------------------------------------------------------

def test_bundled_square_mission():
    assert "square" in bundled_missions()
    ref = load_waypoints(MISSION_DIR / "square.json")
    np.testing.assert_allclose(ref.waypoints(), SQUARE)
    np.testing.assert_allclose(ref.start, [0, 0, 0])
    # takeoff leg of 4 s, then 2 s hold at the first corner, then 1 m legs at 0.5 m/s (3.75 s) with 1 s holds
    np.testing.assert_allclose(ref.leg_durations, [4.0, 3.75, 3.75, 3.75, 3.75])
    np.testing.assert_allclose(ref.knot_times, [0.0, 4.0, 9.75, 14.5, 19.25, 24.0])
    assert ref.duration == pytest.approx(24.0 + 2.0 + 2.0)
    for p, t in zip([(0, 0, 0), *SQUARE, SQUARE[0]], ref.knot_times, strict=True):
        np.testing.assert_allclose(ref.sample(t).pos, p, atol=1e-12)
    assert np.all([ref.sample(t).pos[2] >= -1.0 - 1e-12 for t in np.linspace(0, ref.duration, 300)])


def test_json_and_toml_give_the_same_path(tmp_path):
    data = {"name": "zig", "speed": 0.7, "blend": "through", "hold": 0.5, "yaw_deg": 10.0,
            "waypoints": [{"pos": [0, 0, -1]}, [1, 0, -1.5, 0.3], {"pos": [2, 1, -1], "duration": 5.0,
                                                                    "yaw_deg": 90, "hold": 0.0}]}
    fj = tmp_path / "zig.json"
    fj.write_text(json.dumps(data))
    ft = tmp_path / "zig.toml"
    ft.write_text('name = "zig"\nspeed = 0.7\nblend = "through"\nhold = 0.5\nyaw_deg = 10.0\n'
                  '[[waypoints]]\npos = [0, 0, -1]\n'
                  '[[waypoints]]\npos = [1, 0, -1.5]\nyaw = 0.3\n'
                  '[[waypoints]]\npos = [2, 1, -1]\nduration = 5.0\nyaw_deg = 90\nhold = 0.0\n')
    a, b = load_waypoints(fj), load_waypoints(ft)
    assert a.name == b.name == "zig"
    np.testing.assert_allclose(a.leg_durations, b.leg_durations)
    assert a.leg_durations[1] == 5.0
    assert a.sample(0.0).yaw == pytest.approx(math.radians(10.0))
    for t in np.linspace(0, a.duration, 50):
        sa, sb = a.sample(t), b.sample(t)
        np.testing.assert_allclose(sa.pos, sb.pos)
        assert sa.yaw == pytest.approx(sb.yaw)
    assert a.sample(a.knot_times[-1]).yaw == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("text, match", [
    ('{"waypoints": [[0, 0, -1], [1, 0]]}', r"bad\.json: waypoints\[1\] must be \[north, east, down\]"),
    ('{"waypoints": [{"pos": [0, 0, "x"]}]}', r"bad\.json: waypoints\[0\]\.pos must be three finite numbers"),
    ('{"waypoints": [{"position": [0, 0, -1]}]}', r"bad\.json: waypoints\[0\]: unknown field\(s\) \['position'\]"),
    ('{"waypoints": [{"yaw": 1}]}', r"bad\.json: waypoints\[0\]\.pos: missing"),
    ('{"waypoints": []}', r"bad\.json: waypoints: must be a list of at least 1 waypoint"),
    ('{"points": [[0, 0, -1]]}', r"bad\.json: unknown field\(s\) \['points'\]"),
    ('{"waypoints": [[0, 0, -1], {"pos": [1, 0, -1], "duration": -3}]}',
     r"bad\.json: waypoints\[1\]\.duration must be > 0 s \(got -3\.0\)"),
    ('{"waypoints": [[0, 0, -1], {"pos": [0, 0, -1]}]}', r"bad\.json: leg 0 .* has zero length"),
    ('{"waypoints": [[0, 0, -1], {"pos": [1, 0, -1], "hold": -1}]}', r"bad\.json: waypoints\[1\]\.hold must be >= 0"),
    ('{"speed": -1, "waypoints": [[0, 0, -1]]}', r"bad\.json: speed must be > 0"),
    ('{"frame": "ENU", "waypoints": [[0, 0, 1]]}', r"bad\.json: frame: only 'NED'"),
    ('{"closed": "yes", "waypoints": [[0, 0, 1]]}', r"bad\.json: closed must be true or false"),
    ('{"waypoints": [{"pos": [0, 0, -1], "yaw": 1, "yaw_deg": 5}]}', r"bad\.json: waypoints\[0\]: give yaw"),
    ('{"waypoints": [{"pos": [0, 0, -1], "duration": 2}]}', r"bad\.json: waypoints\[0\]\.duration: the first"),
    ('{"waypoints": [[0, 0, -1], [1, 0, NaN]]}', r"bad\.json: waypoints\[1\] must be three finite numbers"),
    ('{"waypoints": [[0, 0, -1]', r"bad\.json: not valid JSON"),
    ('[1, 2, 3]', r"bad\.json: the top level must be a table/object"),
])
def test_bad_json_files_name_the_file_and_field(tmp_path, text, match):
    f = tmp_path / "bad.json"
    f.write_text(text)
    with pytest.raises(WaypointError, match=match):
        load_waypoints(f)


def test_bad_toml_and_unsupported_formats(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[[waypoints]]\npos = [0, 0\n")
    with pytest.raises(WaypointError, match=r"bad\.toml: not valid TOML"):
        load_waypoints(f)
    f.write_text('[[waypoints]]\npos = [0, 0, -1]\nspeed = 2\n')
    with pytest.raises(WaypointError, match=r"bad\.toml: waypoints\[0\]: unknown field\(s\) \['speed'\]"):
        load_waypoints(f)
    y = tmp_path / "mission.yaml"
    y.write_text("waypoints: []\n")
    # YAML is read now: the file gets as far as its content, and an empty list is refused by name
    with pytest.raises(WaypointError, match=r"mission\.yaml: waypoints: must be a list of at least 1 waypoint"):
        load_waypoints(y)
    t = tmp_path / "mission.txt"
    t.write_text("waypoints: []\n")
    with pytest.raises(WaypointError, match=r"mission\.txt: waypoint files are \.json, \.toml, \.yaml or \.yml"):
        load_waypoints(t)
    with pytest.raises(WaypointError, match="no such waypoint file"):
        load_waypoints(tmp_path / "nothing.json")


def test_waypoints_from_dict_origin():
    with pytest.raises(WaypointError, match=r"^<mission>: waypoints: must be a list"):
        waypoints_from_dict({"waypoints": 3}, origin="<mission>")
