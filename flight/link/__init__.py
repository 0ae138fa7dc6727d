"""The MAVLink link: downlink telemetry, signed uplink, store and forward.

* ``telemetry``       - the telemetry service: scheduling, uplink, commands, params,
  events (re-exports the config and conversion names callers use).
* ``telemetry_config`` - the ``[telemetry]`` schema, the message set and its rate parameters.
* ``downlink_messages`` - each scheduled MAVLink message built from a snapshot.
* ``mavlink_attitude`` - JPL -> MAVLink quaternion, Euler angles and their covariance.
* ``bandwidth``       - packet sizes and the downlink bandwidth estimate.
* ``telemetry_link``  - radio/UDP transports (pyserial imported when a serial link opens).
* ``telemetry_types`` - the navigation snapshot the app hands to telemetry.
* ``signing``         - MAVLink 2 signing, key files, replay protection.
* ``store_forward``   - the on-board record store and backlog replay.
* ``params``          - the parameter table.
* ``mavlink``         - the generated halfsat dialect (``halfsat.xml`` -> ``halfsat.py``,
  tools/gen_dialect.sh) and the HEARTBEAT mode names; standard library only.

The link knows nothing of the estimator: it gets plain snapshots.

May import: stdlib, numpy, serial, flight.config, flight.link. Optional imports:
fastcrc (the generated dialect's CRC, pure Python when absent).
"""
