"""Driving and setting up a lab: the live-protocol client, working sets."""
