"""The simulated plant driver (the default): replays a hilrt.plant/1 file."""

from hilrt.drivers.sim.driver import SimDriver

__all__ = ["SimDriver"]
