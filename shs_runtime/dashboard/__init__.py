"""The live dashboard (`shs-dashboard`): the telemetry record, live from Zenoh or from a recording, in Rerun.

One input abstraction: a stream of `(channel, message)` pairs of `hal.record.schema`. Sources
(`sources.py`: an MCAP recording, a Zenoh subscription) produce it; `DashboardLogger`
(`logger.py`) turns it into Rerun entities whatever the source; `blueprint.py` lays the views
out; `app.py` wires a source, the logger and the Rerun sinks (native viewer, web viewer, .rrd).
The dashboard only reads: it declares no Zenoh publisher and writes nothing to the robot.
"""
