"""Find DAQ drivers by name through the ``hilrt.drivers`` entry-point group.

As python-can finds its interfaces: a lab adds a driver by installing a package
that declares, in its pyproject.toml::

    [project.entry-points."hilrt.drivers"]
    mydaq = "mypackage.mydaq:MyDaqDriver"

The driver's module (and its vendor library) is imported only when configured.
"""

from __future__ import annotations

from importlib.metadata import entry_points

from hilrt.rt.driver import DaqDriver
from hilrt.rt.errors import InputError

GROUP = "hilrt.drivers"


def available_drivers() -> list[str]:
    """Names of all installed drivers."""
    return sorted({ep.name for ep in entry_points(group=GROUP)})


def driver_class(
    name: str, source: str | None = None, field: str = "driver.name"
) -> type[DaqDriver]:
    """The driver class registered as ``name``; InputError naming ``field`` if unknown."""
    matches = [ep for ep in entry_points(group=GROUP) if ep.name == name]
    if not matches:
        known = ", ".join(available_drivers()) or "none installed"
        raise InputError(source, field, f"unknown driver {name!r} (available: {known})")
    try:
        cls = matches[0].load()
    except ImportError as exc:
        raise InputError(source, field, f"driver {name!r} cannot be loaded: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, DaqDriver)):
        raise InputError(source, field, f"entry point {name!r} is not a DaqDriver class")
    return cls
