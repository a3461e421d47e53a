"""hilrt.drivers."""
