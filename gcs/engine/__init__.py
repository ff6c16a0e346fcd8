"""The ground station's engine as the TUI sees it, one module per job.

- `interface`: `UiEngine`, what the UI may ask (every call returns at once; answers
  come back as `gcs.tui.messages` messages), and the disturbance buttons;
- `local`: `LocalEngine`, the engine (gcs.engine.session.GcsSession) on threads of this process;
- `process`: `ProcessEngine`, the same engine in a child process (rendering never holds
  the streamer's GIL), with typed requests and replies on a pipe;
- `slots`: when the engine's own Python work runs (after a setpoint went out) and the
  garbage collector it runs there;
- `stats`: the status bar's snapshot from the session's typed health;
- `flight_table`: a finished flight's metrics, against the setpoints sent (gcs.flights.held_setpoints),
  by protocol.results.flight_metrics: the answer a recording of the flight gives.

Nothing else under gcs.tui imports the session, so only this package changes when it does.
"""
