"""Open a python-can bus from the run config's ``bus:`` mapping (python-can's own keys)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hilrt.rt.errors import InputError
from hilrt.rt.validate import number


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


def budget_bitrate_bps(
    driver: Mapping[str, Any], kwargs: Mapping[str, Any], source: str | None
) -> float:
    """The bit rate the bus timing is computed for: ``driver.budget_bitrate`` when given
    (interfaces such as ``virtual`` take no bitrate), else ``driver.bus.bitrate``; bit/s."""
    bitrate = driver.get("budget_bitrate", kwargs.get("bitrate"))
    if bitrate is None:
        raise InputError(source, "driver.bus.bitrate", "needed (bit/s) to check the bus budget")
    return number(bitrate, source, "driver.bus.bitrate", lo=0.0, lo_open=True)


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
