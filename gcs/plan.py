"""QGroundControl `.plan` files (https://docs.qgroundcontrol.com/master/en/qgc-dev-guide/file_formats/plan.html)
read into mission items.

    {"fileType": "Plan", "version": 1,
     "mission": {"version": 2, "plannedHomePosition": [lat, lon, alt_amsl], "cruiseSpeed": 15, "hoverSpeed": 5,
                 "items": [{"type": "SimpleItem", "command": 22, "frame": 3, "autoContinue": true,
                            "params": [0, 0, 0, null, 47.39, 8.54, 10], "doJumpId": 1}, ...]},
     "geoFence": {...}, "rallyPoints": {...}}

Each SimpleItem becomes one MissionItem: params[0..3] -> param1..4, params[4..5] -> x, y (degE7 for the global
frames, metres * 1e4 for MAV_FRAME_LOCAL_NED, as MISSION_ITEM_INT), params[6] -> z; null is NaN (QGC writes
NaN as null). ComplexItems (survey, corridor scan, structure scan) are refused: QGC expands them itself when it
uploads, and this reader does not. Geofence and rally points are ignored. Every error is a PlanError naming the
file and the item.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from gcs.mission_items import FRAME_LOCAL_NED as LOCAL_NED
from gcs.mission_items import FRAMES, GLOBAL_FRAMES, MissionItem

__all__ = ["Plan", "PlanError", "load_plan", "read_plan"]


class PlanError(ValueError):
    pass


@dataclass(frozen=True)
class Plan:
    items: list[MissionItem]
    home: tuple[float, float, float] | None      # plannedHomePosition (lat deg, lon deg, alt AMSL m)
    cruise_speed: float | None = None
    hover_speed: float | None = None


def _num(v, what: str, fail) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise fail(f"{what} must be a number or null (got {v!r})")
    return float(v)


def read_plan(path: str | Path) -> Plan:
    path = Path(path)
    where = str(path)

    def fail(msg: str) -> PlanError:
        return PlanError(f"{where}: {msg}")

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise fail(f"not JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise fail('not a QGroundControl plan (needs "fileType": "Plan")')
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise fail('no "mission" with an "items" list')
    home = None
    hp = mission.get("plannedHomePosition")
    if hp is not None:
        if not (isinstance(hp, list) and len(hp) == 3):
            raise fail("plannedHomePosition must be [lat, lon, alt]")
        home = tuple(_num(v, "plannedHomePosition", fail) for v in hp)
        lat, lon, _ = home
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise fail(f"plannedHomePosition {list(hp)} is not a latitude and longitude")
    items: list[MissionItem] = []
    for k, raw in enumerate(mission["items"]):
        def ifail(msg: str, k=k, raw=raw) -> PlanError:
            jid = raw.get("doJumpId") if isinstance(raw, dict) else None
            return PlanError(f"{where}: item {k}" + (f" (doJumpId {jid})" if jid is not None else "") + f": {msg}")

        if not isinstance(raw, dict):
            raise ifail("not an object")
        kind = raw.get("type")
        if kind == "ComplexItem":
            raise ifail(f"ComplexItem {raw.get('complexItemType', '?')!r} is not supported (only SimpleItem); "
                        "export the plan after converting it to waypoints")
        if kind != "SimpleItem":
            raise ifail(f"unknown item type {kind!r} (expected SimpleItem)")
        cmd, frame = raw.get("command"), raw.get("frame")
        if isinstance(cmd, bool) or not isinstance(cmd, int) or not 0 <= cmd <= 65535:
            raise ifail(f"command must be an integer MAV_CMD (got {cmd!r})")
        if isinstance(frame, bool) or not isinstance(frame, int) or frame not in FRAMES:
            raise ifail(f"frame {frame!r} is not supported (use 0, 1, 2, 3, 5 or 6)")
        params = raw.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            raise ifail("params must be a list of 7 numbers (null for NaN)")
        p = [_num(v, f"params[{i}]", ifail) for i, v in enumerate(params)]
        if any(math.isinf(v) for v in p):
            raise ifail("params must be finite")
        auto = raw.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise ifail(f"autoContinue must be true or false (got {auto!r})")
        scale = 1e7 if frame in GLOBAL_FRAMES else (1e4 if frame == LOCAL_NED else 1.0)
        xy = []
        for i in (4, 5):
            v = p[i]
            if math.isnan(v):
                xy.append(0)
                continue
            if frame in GLOBAL_FRAMES and not (-90 <= v <= 90 if i == 4 else -180 <= v <= 180):
                raise ifail(f"params[{i}] = {v} is not a {'latitude' if i == 4 else 'longitude'}")
            if abs(v * scale) >= 2**31:
                raise ifail(f"params[{i}] = {v} is out of range")
            xy.append(int(round(v * scale)))
        items.append(MissionItem(len(items), frame, cmd, p[0], p[1], p[2], p[3], xy[0], xy[1], p[6], auto))
    cruise = mission.get("cruiseSpeed")
    hover = mission.get("hoverSpeed")
    return Plan(items, home, float(cruise) if isinstance(cruise, int | float) else None,
                float(hover) if isinstance(hover, int | float) else None)


def load_plan(path: str | Path) -> list[MissionItem]:
    """The mission items of a QGroundControl .plan file (PlanError naming the file and the item)."""
    return read_plan(path).items
