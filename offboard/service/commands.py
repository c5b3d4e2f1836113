"""The service's zenoh command handlers: quad/<vehicle>/cmd/<name> -> an OffboardService action -> cmd.reply.

Each handler starts its action and returns promptly (the CommandServer runs them one at a time); the reply's
`ok` is false with the vehicle's or the service's reason when the action is refused. Arming is one attempt
here (the CLI retries until the vehicle is ready; an operator clicks again).
"""

from __future__ import annotations

from gcs.telemetry.schemas import CommandReply
from offboard.service.config import ConfigError, remote_mission


def _reply(result: tuple[bool, str], **data) -> CommandReply:
    ok, message = result
    return CommandReply(ok=bool(ok), message=message, data=data)


def command_handlers(svc) -> dict:
    def arm(req):
        return _reply(svc.arm(timeout=0.0))

    def disarm(req):
        return _reply(svc.disarm(force=req.force))

    def takeoff(req):
        return _reply(svc.takeoff(req.altitude))

    def land(req):
        return _reply(svc.land())

    def return_home(req):
        return _reply(svc.return_home())

    def mission(req):
        if req.action == "abort":
            return _reply(svc.abort_mission())
        if req.action == "pause":
            return _reply(svc.pause_mission())
        if req.action == "resume":
            return _reply(svc.resume_mission())
        try:
            name = remote_mission(req.name, svc.config.mission_dir)
        except ConfigError as exc:
            return _reply((False, str(exc)))
        return _reply(svc.start_mission(name))

    def controller(req):
        return _reply(svc.set_controller(req.name), controller=svc.controller_name)

    def perturbation(req):
        if req.action == "clear":
            return _reply(svc.set_perturbation(req.name, clear=True))
        return _reply(svc.set_perturbation(req.name, dict(req.params)))

    return {"arm": arm, "disarm": disarm, "takeoff": takeoff, "land": land, "return": return_home,
            "mission": mission,
            "controller": controller, "perturbation": perturbation}
