"""The ``jsonl`` sink: every event as one JSON object per line, appended to a file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

from skinframe import hookimpl
from skinframe.events.wire import event_to_dict
from skinframe.plugin.interfaces import Sink, SinkContext
from skinframe.plugin.registry import KindRegistry
from skinframe.plugin.schema import Field

SCHEMA = {
    "path": Field(str, doc="file to append events to"),
    "flush_every": Field(int, 1, min=1, max=100000, doc="flush after this many events"),
}


class JsonlSink(Sink):
    """Appends events to a JSON-lines file (one object per line, ``type`` first)."""

    def __init__(self, context: SinkContext) -> None:
        super().__init__(context)
        self.path = Path(context.options["path"])
        self._file: IO[str] | None = None
        self._pending = 0

    def handle(self, event: Any) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("a", encoding="utf-8")
        self._file.write(json.dumps(event_to_dict(event), separators=(",", ":")) + "\n")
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
