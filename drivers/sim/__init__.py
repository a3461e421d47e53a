"""The simulated plant driver (the default): replays a hilrt.plant/1 file."""
