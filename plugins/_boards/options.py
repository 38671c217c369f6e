"""The options every board link has (``can`` and ``serial`` alike): how often it sends, how
long a write may take, how it reconnects, how long open waits for the board."""

from __future__ import annotations

from skinframe.plugin.schema import Field, Schema

LINK_OPTIONS: Schema = {
    "command_period_s": Field(float, 0.1, min=0.01, max=0.4, doc="resend an unchanged command this often"),
    "heartbeat_period_s": Field(float, 0.1, min=0.01, max=0.4, doc="heartbeat period (the board times out "
                                                                     "after 0.5 s)"),
    "write_timeout_s": Field(float, 0.25, min=0.001, max=10,
                             doc="what the link has not taken this long is a failed write (a slower write that "
                                 "completes is only counted as late)"),
    "reconnect_min_s": Field(float, 0.1, min=0.01, max=10, doc="first wait before reopening a lost link"),
    "reconnect_max_s": Field(float, 2.0, min=0.01, max=60, doc="longest wait between reopen attempts"),
    "connect_timeout_s": Field(float, 2.0, min=0, max=60, doc="open waits this long for the board's first "
                                                              "status (0: do not wait)"),
}
