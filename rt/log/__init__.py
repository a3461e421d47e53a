"""Logging a run: the loop hands records over shared memory to a logger process.

``config`` (:class:`LogConfig`), ``handle`` (:class:`LogHandle`, the loop process's side:
starts the logger, owns the rings), ``ring`` (the shared-memory SPSC ring), ``process``
(the logger process: draining, rotation, disk guard, systemd, console), ``mcapfile`` (one
MCAP file: encoding and chunking only) and ``stats`` (one value per stats interval and its
sinks). The file format is docs/log-format.md.
"""
