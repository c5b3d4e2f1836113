"""References by name: make_reference("circle"), make_reference("missions/square.json", speed=0.3).

    make_reference(name_or_file, **kw) -> Reference
    available_references() -> list of names

Names (keyword arguments go to the class's constructor):
  hover     offboard.references.base.Hover                   climb by a quintic, then hold
  circle    offboard.references.circle.Circle                the Ch. 3 circle
  figure8   offboard.references.figure_eight.FigureEight      (imported when asked for)
  ch6       offboard.references.ch6.Ch6Trajectory             the Ch. 6 trajectory (imported when asked for)
  leader    offboard.references.leader.FollowerReference      Ch. 5 leader-follower (imported when asked for)
A path ending in .json, .toml, .yaml or .yml is a waypoint mission (offboard.references.waypoints.
load_waypoints, format in docs/waypoints.md). A QGroundControl .plan is a MAVLink mission and is read by the
ground layer (gcs.plan_mission.mission_reference, which takes everything make_reference takes as well): this
core module imports no MAVLink layer, and refuses a .plan saying where it goes. The stem of a mission shipped
in offboard/references/missions (e.g. "square") names that file. Keyword arguments go to the loader (speed=,
blend=, tail=, name=, ...). The lazily imported modules are optional: asking for one that is missing raises
UnknownReference saying which module is missing.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from offboard.references.base import Hover, Reference
from offboard.references.circle import Circle
from offboard.references.waypoints import bundled_missions, load_waypoints

WAYPOINT_SUFFIXES = (".json", ".toml", ".yaml", ".yml")
PLAN_SUFFIXES = (".plan",)

# name -> (module, class); the first two are imported above, the others when asked for
REFERENCES: dict[str, tuple[str, str]] = {
    "hover": ("offboard.references.base", "Hover"),
    "circle": ("offboard.references.circle", "Circle"),
    "figure8": ("offboard.references.figure_eight", "FigureEight"),
    "ch6": ("offboard.references.ch6", "Ch6Trajectory"),
    "leader": ("offboard.references.leader", "FollowerReference"),
}
_EAGER = {"hover": Hover, "circle": Circle}


class UnknownReference(ValueError):
    """A reference name that is not registered, or whose module is missing."""


def available_references(*, include_missions: bool = True) -> list[str]:
    """Every registered name (lazily imported ones included, whether or not their module exists yet),
    then the shipped missions by stem."""
    names = list(REFERENCES)
    if include_missions:
        names += [m for m in bundled_missions() if m not in REFERENCES]
    return names


def reference_class(name: str) -> type[Reference]:
    """The class behind a registered name, importing its module if needed."""
    if name in _EAGER:
        return _EAGER[name]
    if name not in REFERENCES:
        raise UnknownReference(_unknown_message(name))
    module, cls = REFERENCES[name]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module.startswith(exc.name):
            raise UnknownReference(
                f"reference {name!r} needs module {module} ({cls}), which is not installed in this tree"
            ) from None
        raise
    try:
        return getattr(mod, cls)
    except AttributeError:
        raise UnknownReference(f"reference {name!r}: module {module} has no class {cls}") from None


def looks_like_file(text: str) -> bool:
    """A path, not a name: registered names have no suffix and no directory (a path with another suffix gets
    the loader's clear 'waypoint files are .json, .toml, .yaml or .yml' error rather than 'unknown
    reference')."""
    return bool(Path(text).suffix) or "/" in text or "\\" in text


class PlanFileError(UnknownReference):
    """A QGroundControl .plan given to the core registry: gcs.plan_mission reads it."""


def load_mission_file(path: str | Path, **kw) -> Reference:
    """A waypoint file (load_waypoints refuses suffixes other than .json / .toml / .yaml / .yml with a clear
    WaypointError); a .plan raises PlanFileError."""
    if Path(path).suffix.lower() in PLAN_SUFFIXES:
        raise PlanFileError(f"{path}: a QGroundControl .plan is a MAVLink mission, read by "
                            "gcs.plan_mission.mission_reference (the quadstation commands take it)")
    return load_waypoints(path, **kw)


def make_reference(name_or_file: str | Path, **kw) -> Reference:
    """Build a reference by registered name, shipped mission stem, or waypoint file path (.json / .toml /
    .yaml / .yml)."""
    text = str(name_or_file)
    if isinstance(name_or_file, Path) or looks_like_file(text):
        return load_mission_file(text, **kw)
    if text in REFERENCES:
        return reference_class(text)(**kw)
    missions = bundled_missions()
    if text in missions:
        return load_mission_file(missions[text], **kw)
    raise UnknownReference(_unknown_message(text))


def _unknown_message(text: str) -> str:
    return (f"unknown reference {text!r}; known: {', '.join(available_references())}, or a mission file "
            f"ending in {' / '.join(WAYPOINT_SUFFIXES + PLAN_SUFFIXES)}")
