"""The ``jsonl`` sink: every event as one JSON object per line, appended to a file."""

from __future__ import annotations

from typing import IO, Any

from skinframe import hookimpl
from skinframe.events.wire import event_line
from skinframe.plugin.interfaces import Sink, SinkContext
from skinframe.plugin.registry import KindRegistry
from skinframe.plugin.schema import Field

SCHEMA = {
    "path": Field(str, doc="file to append events to"),
    "flush_every": Field(int, 1, min=1, max=100000, doc="flush after this many events"),
}


class JsonlSink(Sink):
    """Appends events to a JSON-lines file (one object per line, ``kind`` first). The path is
    relative to the layout file's folder; the file is opened when the sink is built, so a path
    that cannot be written is an error before the run starts."""

    def __init__(self, context: SinkContext) -> None:
        super().__init__(context)
        self.path = context.path()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[str] | None = self.path.open("a", encoding="utf-8")
        except OSError as exc:
            raise OSError(f"cannot append events to {self.path}: {exc.strerror or exc}") from None
        self._pending = 0

    def handle(self, event: Any) -> None:
        if self._file is None:
            return  # closed
        self._file.write(event_line(event).decode())
        self._pending += 1
        if self._pending >= self.context.options["flush_every"]:
            self.flush()

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()
            self._pending = 0

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


@hookimpl
def skinframe_register_kinds(registry: KindRegistry) -> None:
    registry.add_sink("jsonl", JsonlSink, SCHEMA)
