"""halfsat ground segment: MAVLink ground station and telemetry viewer.

Import rule: ``ground`` shares only the link definitions with ``flight`` (the
``flight.link.mavlink`` dialect and mode names, ``flight.link.signing``, the link URL
parser of ``flight.link.telemetry_link``) and the argument types of
``flight.app.cli_types``; it never imports ``hil`` or the estimator.

May import: stdlib, third-party, flight.link, flight.app.cli_types, ground.
"""
