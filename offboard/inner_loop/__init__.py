"""The autopilot's own attitude and rate loops as the offboard service models, inverts and identifies them
(docs/inner-loop.md): model.py (InnerLoopModel from PX4 / ArduPilot / sim parameters), inversion.py (the setpoint
for a torque, and the torque for a setpoint), identify.py (the loops identified in flight), hover.py (the hover
thrust estimated in flight)."""
