"""Web viewer of the halfsat ground station (localhost only).

``server.py`` serves ``index.html`` / ``app.js``, the plotly.js bundle shipped
inside the ``plotly`` Python package (no internet needed at run time), a
Server-Sent-Events stream of :class:`ground.view_state.ViewState` JSON, and a small
JSON API for signed commands, parameter changes and tlog replay control.
"""
