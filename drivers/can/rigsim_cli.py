"""Serve the simulated rig on a CAN bus: the far end of the CAN driver, for bench tests.

``python -m hilrt.drivers.can.rigsim_cli RUN_CONFIG [--rate-hz 1000] [--bus-channel vcan0]``
(see :mod:`hilrt.drivers.can.rigsim` and docs/can-driver.md).
"""

from __future__ import annotations

import argparse
import sys

from hilrt.drivers.can.rigsim import rig_from_run_config
from hilrt.rt.errors import InputError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m hilrt.drivers.can.rigsim_cli", description=__doc__.splitlines()[0]
    )
    parser.add_argument("run_config")
    parser.add_argument("--rate-hz", type=float, help="loop rate (default: from the run config)")
    parser.add_argument("--bus-channel", help="override driver.bus.channel")
    parser.add_argument("--bus-interface", help="override driver.bus.interface")
    args = parser.parse_args(argv)
    overrides = {}
    if args.bus_channel:
        overrides["channel"] = args.bus_channel
    if args.bus_interface:
        overrides["interface"] = args.bus_interface
    try:
        rig = rig_from_run_config(
            args.run_config,
            period_s=None if args.rate_hz is None else 1.0 / args.rate_hz,
            bus_overrides=overrides,
        )
    except InputError as exc:
        print(f"rigsim: error: {exc}", file=sys.stderr)
        return 2
    print(f"rigsim: serving {rig.bus.channel_info} ({rig.layout.path})", file=sys.stderr)
    try:
        rig.serve()
    except KeyboardInterrupt:
        pass
    finally:
        rig.close()
        print(f"rigsim: {rig.counters}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
