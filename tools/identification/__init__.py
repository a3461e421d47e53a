"""Rig identification: FRFs from logs, fits, identified platform files."""
