"""The run session: ``hilrt run`` from its command line to its helper processes."""
