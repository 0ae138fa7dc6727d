"""halfsat ground segment: MAVLink ground station and telemetry viewer.

Modules, by concern:

* ``station``: :class:`~ground.station.Station`, the live station on one connection
  (receive, authenticate the downlink, log, number records, signed commanding).
* ``ports``: its transports (UDP socket, pymavlink serial) and the ``--connect`` check.
* ``commands``: the station's MAVLink identity and the named COMMAND_LONGs it sends.
* ``records``: store and forward, ground half (:class:`~ground.records.RecordTracker`:
  record numbers, missing ranges, backlog merge).
* ``tlog``: the ``.tlog`` writer and readers.
* ``view_state``: :class:`~ground.view_state.ViewState`, what the viewer shows (panels,
  latched alarms, event history, ground track, command log) as JSON.
* ``replay``: :class:`~ground.replay.Replay`, a tlog played into a view state.
* ``modes``: HEARTBEAT mode names for pymavlink's mavutil (and MAVProxy).
* ``viewer``: the web viewer (HTTP server, page, SSE stream); ``__main__``: the CLI.

Import rule: ``ground`` shares only the link definitions with ``flight`` (the
``flight.link.mavlink`` dialect and mode names, ``flight.link.signing``, the link URL
parser of ``flight.link.telemetry_link``) and the argument types of
``flight.app.cli_types``; it never imports ``hil`` or the estimator.

May import: stdlib, third-party, flight.link, flight.app.cli_types, ground.
"""
