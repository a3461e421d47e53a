"""Find DAQ drivers by name: a built-in table merged with the ``hilrt.drivers`` entry points.

As python-can finds its interfaces: the built-in drivers are a plain table of
``name -> "module:Class"`` strings, so they are found even when the installed package
metadata is stale (an editable install whose entry points predate a new driver). A lab
adds its own driver by installing a package that declares, in its pyproject.toml::

    [project.entry-points."hilrt.drivers"]
    mydaq = "mypackage.mydaq:MyDaqDriver"

A built-in name wins over an entry point of the same name. The driver's module (and its
vendor library) is imported only when that driver is asked for.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from hilrt.rt.driver.interface import DaqDriver
from hilrt.rt.errors import InputError

GROUP = "hilrt.drivers"
BUILTIN_DRIVERS = {
    "sim": "hilrt.drivers.sim:SimDriver",
    "can": "hilrt.drivers.can:CanDriver",
    "nidaq": "hilrt.drivers.nidaq:NidaqDriver",
}
"""The drivers shipped with hilrt (module path, class name)."""


def _targets() -> dict[str, str]:
    """name -> "module:Class" for every known driver (entry points, then built-ins)."""
    found = {ep.name: ep.value for ep in entry_points(group=GROUP)}
    return {**found, **BUILTIN_DRIVERS}


def available_drivers() -> list[str]:
    """Names of all known drivers."""
    return sorted(_targets())


def driver_class(
    name: str, source: str | None = None, field: str = "driver.name"
) -> type[DaqDriver]:
    """The driver class registered as ``name``; InputError naming ``field`` if unknown
    or not loadable."""
    target = _targets().get(name) if isinstance(name, str) else None
    if target is None:
        known = ", ".join(available_drivers())
        raise InputError(source, field, f"unknown driver {name!r} (available: {known})")
    module, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise InputError(source, field, f"driver {name!r} cannot be loaded: {exc}") from None
    if not (isinstance(cls, type) and issubclass(cls, DaqDriver)):
        raise InputError(source, field, f"{target} is not a DaqDriver class")
    return cls
