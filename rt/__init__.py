"""hilrt.rt."""
