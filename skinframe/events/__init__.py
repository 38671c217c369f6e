"""Events: the bus that numbers and delivers contact and fault events, their JSON-line
wire format (:mod:`skinframe.events.wire`), and the SQLite event store
(:mod:`skinframe.events.store`)."""

from skinframe.records import ContactEvent, Delivered, Event, EventsLost, FaultEvent

from .bus import EventBus, EventFilter, Subscription

__all__ = ["ContactEvent", "FaultEvent", "EventsLost", "Event", "Delivered", "EventBus", "EventFilter", "Subscription"]
