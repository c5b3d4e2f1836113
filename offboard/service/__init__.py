"""The offboard control service (docs/offboard-service.md, docs/architecture.md): OffboardService composes the
pure ControlPeriod (period.py) with a clock (clocks.py), the link and the state it assembles (state.py), the
start-up (connect.py), the actions (actions.py), the telemetry and commands (publisher.py, commands.py) and the
mission flow (flight.py). The setpoint adapters, the watchdogs, the flight plans and the liftoff detector it flies
with are modules of their own here too."""

from offboard.service.config import AIRBORNE_HEIGHT, LEVELS, ConfigError, ServiceConfig, ServiceError, load_mission
from offboard.service.period import ControlPeriod, Measurement, PeriodLog
from offboard.service.service import OffboardService

__all__ = ["AIRBORNE_HEIGHT", "LEVELS", "ConfigError", "ControlPeriod", "Measurement", "OffboardService", "PeriodLog",
           "ServiceConfig", "ServiceError", "load_mission"]
