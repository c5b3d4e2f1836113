"""The MAVLink microservices of the simulated vehicle, one module per microservice, each a self-contained
server that the vehicle's link plugs in: `params` (the parameter protocol over `sim_bridge.settings`) and
`mission` (the mission protocol, mission items and the local/global conversion). Every server takes received
pymavlink messages through `handle(msg) -> bool` (False: not addressed to it or not its message), drives its
timeouts and rate-limited streams through `poll(now)`, and hands each reply to a `send(msg)` callback as a
pymavlink MAVLink_message for the vehicle's link to encode and transmit, so they behave like PX4's.
"""
