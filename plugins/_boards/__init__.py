"""What the ``can`` and ``serial`` device kinds share: the board's latest reports kept for
a tick that never blocks, the pacing of commands and heartbeats, and link problems
counted and reported without flooding the event bus."""
