"""Open a python-can bus from the run config's ``bus:`` mapping (python-can's own keys)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hilrt.rt.errors import InputError


def bus_kwargs(bus: Any, source: str | None, field: str = "driver.bus") -> dict[str, Any]:
    """Check the ``bus:`` mapping: it needs ``interface``; every key goes to ``can.Bus``."""
    if not isinstance(bus, Mapping):
        raise InputError(source, field, "must be a mapping of python-can Bus arguments")
    kwargs = {str(k): v for k, v in bus.items()}
    if not isinstance(kwargs.get("interface"), str) or not kwargs["interface"]:
        raise InputError(
            source, f"{field}.interface", "needed (socketcan, pcan, kvaser, vector, virtual, ...)"
        )
    return kwargs


def open_bus(kwargs: Mapping[str, Any], source: str | None, field: str = "driver.bus"):
    """``can.Bus(**kwargs)``; any failure (unknown interface, missing vendor library, no
    such device) becomes one InputError line. The vendor library is imported by
    python-can only here, for the configured interface."""
    import can

    try:
        return can.Bus(**kwargs)
    except Exception as exc:  # python-can raises many types (CanInitializationError, OSError...)
        what = f"{kwargs.get('interface')} channel {kwargs.get('channel')!r}"
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise InputError(source, field, f"cannot open {what}: {text}") from None
