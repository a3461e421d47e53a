"""Every file format and data layout hilrt reads or writes, versioned and validated on load.

``channels`` (signal names and units), ``yamlio`` (safe YAML in, atomic files out), ``ssfile``
(hilrt.plant/1, hilrt.controller/1), ``runconfig`` (hilrt.run/1), ``excitation`` (the
excitation section of a run config and its closed-form laws), ``logschema`` (the MCAP log's
records and schemas) and ``logread`` (its fast reader). Everything above rt — the drivers and
the tools — reads and writes files only through these modules.
"""
