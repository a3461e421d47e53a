"""The RateKeeper latency child of ``hilrt doctor``
(:func:`hilrt.rt.ops.latency.ratekeeper_child`): ``python -m hilrt.rt.ops.latency_cli
--period-ns N --cycles N [--priority P] [--cpu C] --out F.npy``."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hilrt.rt.ops.latency_cli")
    p.add_argument("--period-ns", type=int, required=True)
    p.add_argument("--cycles", type=int, required=True)
    p.add_argument("--priority", type=int)
    p.add_argument("--cpu", type=int)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    from hilrt.rt.ops.latency import ratekeeper_child

    return ratekeeper_child(
        args.period_ns, args.cycles, args.out, priority=args.priority, cpu=args.cpu
    )


if __name__ == "__main__":
    sys.exit(main())
