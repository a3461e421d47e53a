"""The operations side: readiness checks, latency measurement, the systemd service."""
