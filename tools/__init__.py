"""hilrt.tools."""
