"""`hilrt bringup`: from an unknown rig to an armed, checked controller (docs/bringup.md)."""
