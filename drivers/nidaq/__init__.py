"""NI-DAQmx DAQ driver (``driver: {name: nidaq}``); nidaqmx is imported only in configure().

See docs/nidaq-driver.md.
"""

from hilrt.drivers.nidaq.driver import NidaqDriver

__all__ = ["NidaqDriver"]
