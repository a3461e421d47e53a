"""CAN DAQ driver (python-can + DBC via cantools) and its rig simulator.

``driver: {name: can, bus: {...python-can keys...}, dbc: path}``; see docs/can-driver.md.
"""

from hilrt.drivers.can.driver import CanDriver

__all__ = ["CanDriver"]
