"""The lab: benchmarks, the fault suite, the soak and the emulated reference board. It sits on top of the framework and the built-in plugins; nothing below it imports it."""
