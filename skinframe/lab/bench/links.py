"""``skinframe bench links``: the CPU a board's receive path costs, per transport.

An emulated port (a pseudo-terminal) carries ``rate`` thermocouple reports a second to a
reader in a process of its own, whose CPU time over the run is the figure:

- ``serial``: the ``serial`` device reading the line protocol (``TC`` lines);
- ``slcan``: the ``can`` device with ``interface: slcan`` (skinframe's block reader);
- ``slcan (python-can)``: python-can's own ``slcan`` bus, received in the same loop the ``can``
  device runs (it reads one byte per call).

Run ``python -m skinframe.lab.bench.links read KIND PORT SECONDS`` for one reader alone.

Then, per transport, the time from a port coming back (a pulled-out adapter plugged back
in after ``AWAY_S``) to the first report the host's device takes from it, with the default
reconnect options (the device retries with backoff, so the figure is at most
``reconnect_max_s`` plus the board's next report).
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from skinframe.lab.emulator.pty_port import PtyPort

from .layouts import one_patch
from .sim import machine

KINDS = ("serial", "slcan", "slcan (python-can)")


def report_line(kind: str, k: int) -> bytes:
    """The ``k``-th thermocouple report on the wire of ``kind``."""
    channel, value = k % 16, 25.0 + (k % 100) / 100
    if kind == "serial":
        from skinframe_plugins.serial import lines as wire
        return wire.frame(wire.channel_line(wire.Channel(channel, 0, value)))
    import can

    from skinframe_plugins.can.slcan import LineCodec
    raw = int(round(value * 10000))
    data = bytes([channel, 0]) + raw.to_bytes(4, "little", signed=True) + (k & 0xFFFF).to_bytes(2, "little")
    return LineCodec.encode(can.Message(arbitration_id=0x201, data=data, is_extended_id=False))


def read(kind: str, port: str, seconds: float) -> dict[str, Any]:
    """Receive for ``seconds`` as the host would; the process's CPU time meanwhile."""
    from skinframe.config import parse_layout
    from skinframe.plugin import DeviceContext
    start_cpu = time.process_time()
    if kind == "slcan (python-can)":
        import can
        bus = can.Bus(interface="slcan", channel=port, bitrate=500000, sleep_after_open=0)
        frames, deadline = 0, time.monotonic() + seconds
        start_cpu = time.process_time()
        while time.monotonic() < deadline:
            try:
                if bus.recv(timeout=0.05) is not None:
                    frames += 1
            except Exception:  # what python-can's parser raises on a bad line: counted as nothing here
                pass
        cpu = time.process_time() - start_cpu
        bus.shutdown()
        return {"cpu_s": cpu, "frames": frames}
    if kind == "serial":
        from skinframe_plugins.serial.device import SerialDevice as Device
        device_text = "{kind: serial, port: '" + port + "', exclusive: false, connect_timeout_s: 0}"
    else:
        from skinframe_plugins.can.device import CanDevice as Device
        device_text = "{kind: can, interface: slcan, channel: '" + port + "', node: 1, connect_timeout_s: 0}"
    layout = parse_layout(one_patch("bench-links", device_text))
    device = Device(DeviceContext("board1", layout.devices["board1"].kind, layout.devices["board1"].options,
                                  layout, now=time.monotonic))
    device.open()
    start_cpu = time.process_time()
    time.sleep(seconds)
    cpu = time.process_time() - start_cpu
    device.close()
    return {"cpu_s": cpu}


def run_one(kind: str, rate: int, seconds: float) -> dict[str, Any]:
    """Feed ``rate`` reports a second for ``seconds`` to a reader process of ``kind``."""
    with tempfile.TemporaryDirectory() as folder:
        pty = PtyPort(Path(folder) / "port")
        reader = subprocess.Popen([sys.executable, "-m", "skinframe.lab.bench.links", "read", kind,
                                   str(pty.link), str(seconds)], stdout=subprocess.PIPE, text=True)
        stop = threading.Event()
        sent = 0

        def feed() -> None:
            nonlocal sent
            period, batch = 0.01, max(1, rate // 100)  # bursts every 10 ms, as reports come in
            next_t = time.monotonic()
            while not stop.is_set():
                pty.write(b"".join(report_line(kind, sent + i) for i in range(batch)))
                sent += batch
                next_t += period
                stop.wait(max(0.0, next_t - time.monotonic()))

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()  # the reader counts its CPU from when its port is open: start-up is not its receive path
        out, _ = reader.communicate(timeout=seconds + 60)
        stop.set()
        feeder.join(1.0)
        pty.unplug()
    result = json.loads(out.strip().splitlines()[-1])
    result.update(kind=kind, rate=rate, seconds=seconds)
    return result


AWAY_S = (1.0, 2.0, 3.0)


def reconnect_times(kind: str, away_s: tuple[float, ...] = AWAY_S) -> list[float]:
    """For each of ``away_s``: unplug the port of an emulated board (``kind`` ``serial`` or
    ``slcan``) for that long, plug it back in, and time until the device has a fresh report."""
    quiet = [logging.getLogger(name) for name in ("skinframe.serial", "skinframe.can")]
    levels = [logger.level for logger in quiet]
    for logger in quiet:  # the losses and reopenings are the point here, not news
        logger.setLevel(logging.CRITICAL)
    try:
        times = _reconnect_times(kind, away_s)
    finally:
        for logger, level in zip(quiet, levels):
            logger.setLevel(level)
    return times


def _reconnect_times(kind: str, away_s: tuple[float, ...]) -> list[float]:
    from skinframe.config import parse_layout
    from skinframe.lab.emulator import emulate_serial, emulate_slcan
    from skinframe.plugin import DeviceContext
    from skinframe_plugins.can.device import CanDevice
    from skinframe_plugins.serial.device import SerialDevice
    times = []
    with tempfile.TemporaryDirectory() as folder:
        link = Path(folder) / "port"
        if kind == "serial":
            text = "{kind: serial, port: '" + str(link) + "', exclusive: false}"
        else:
            text = "{kind: can, interface: slcan, channel: '" + str(link) + "', node: 1}"
        layout = parse_layout(one_patch("bench-links", text))
        board: Any = (emulate_serial if kind == "serial" else emulate_slcan)(layout, "board1", link=link,
                                                                             options={"seed": 3})
        port = board if kind == "serial" else board.bus  # what unplugs: the serial port, the adapter
        make = SerialDevice if kind == "serial" else CanDevice
        device = make(DeviceContext("board1", kind, layout.devices["board1"].options, layout, now=time.monotonic))
        try:
            device.open()
            for away in away_s:
                before = device.reconnects
                port.unplug()
                time.sleep(away)
                port.replug()
                back = time.monotonic()
                while not (device.reconnects > before and device.status().stamp > back):
                    if time.monotonic() - back > 30:
                        raise RuntimeError(f"{kind}: no report within 30 s of the port coming back")
                    time.sleep(0.005)
                times.append(device.status().stamp - back)
        finally:
            device.close()
            board.stop()
    return times


def run(quick: bool = False) -> int:
    """Print each transport's receive CPU per 1000 reports a second, and its reconnect time."""
    rate, seconds = 1000, 3.0 if quick else 10.0
    print(f"receive path CPU at {rate} reports/s for {seconds:g} s ({machine()}):")
    figures = {}
    for kind in KINDS:
        r = run_one(kind, rate, seconds)
        share = r["cpu_s"] / r["seconds"]
        figures[kind] = share
        print(f"  {kind:20s} {share * 100:5.1f} % of a core ({r['cpu_s']:.2f} s CPU over {r['seconds']:g} s)")
    base = figures["serial"]
    for kind in KINDS[1:]:
        print(f"  {kind}: {figures[kind] / base:.1f}x serial's")
    away = AWAY_S[:1] if quick else AWAY_S
    print(f"reconnect: from the port coming back (after {', '.join(f'{a:g}' for a in away)} s away) to the "
          "device's first report, default reconnect options:")
    for kind in ("serial", "slcan"):
        took = reconnect_times(kind, away)
        print(f"  {kind:20s} " + ", ".join(f"{t:.2f} s" for t in took))
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "read":
        print(json.dumps(read(sys.argv[2], sys.argv[3], float(sys.argv[4]))))
    else:
        sys.exit(run(quick="--quick" in sys.argv))
