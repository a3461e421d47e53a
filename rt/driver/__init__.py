"""The DAQ driver interface and the registry that finds drivers by name."""
