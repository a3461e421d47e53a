"""The loop process core: the tick, its controller, supervisor, pacing and kernel."""
