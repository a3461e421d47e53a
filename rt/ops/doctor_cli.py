"""``hilrt doctor`` (real-time readiness) and ``hilrt install-service`` (the systemd unit).

doctor: a table of checks with what to fix; exit 0 when ready, 1 when something
should be fixed, 2 for bad input (``--driver-config``). install-service: see
:mod:`hilrt.rt.ops.service`.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    doc = subparsers.add_parser(
        "doctor",
        help="check real-time readiness and say what to fix",
        description="Check kernel, limits, capabilities, CPUs and wake-up latency; "
        "exit 0 when ready, 1 when something should be fixed.",
    )
    doc.add_argument(
        "--config",
        default=None,
        help="a run config: its loop rate, realtime.priority and realtime.cpus are the defaults",
    )
    doc.add_argument("--period-us", type=float, default=None, help="loop period (default 200)")
    doc.add_argument("--priority", type=int, default=None, help="SCHED_FIFO priority (default 80)")
    doc.add_argument("--cpu", type=int, default=None, help="the loop's CPU (default: the last)")
    doc.add_argument(
        "--seconds",
        type=float,
        default=3.0,
        help="latency measurement per tool (default 3; 0 skips it)",
    )
    doc.add_argument(
        "--driver", default=None, help="also run this DAQ driver's self-test (default: none)"
    )
    doc.add_argument(
        "--driver-config",
        default=None,
        help="the driver's YAML mapping, or a run config (its driver: section is used; "
        "default: the driver's defaults)",
    )
    doc.set_defaults(func=_doctor)

    inst = subparsers.add_parser(
        "install-service",
        help="install the systemd unit, the hilrt user and the run config",
        description="Write /etc/systemd/system/hilrt.service (ExecStart = this venv's hilrt), "
        "create the system user, copy the run config to /etc/hilrt/run.yaml.",
    )
    inst.add_argument(
        "--config",
        default=None,
        help="run config to copy to /etc/hilrt/run.yaml (default: keep the one installed; "
        "refused when there is none)",
    )
    inst.add_argument("--root", default="/", help="install under this root (staging; default /)")
    inst.add_argument("--user", default="hilrt", help="service user (default hilrt)")
    inst.add_argument("--hilrt", default=None, help="hilrt executable (default: this venv's)")
    inst.add_argument(
        "--force", action="store_true", help="replace a different run.yaml; allow --user root"
    )
    inst.add_argument("--dry-run", action="store_true", help="print what would be done")
    inst.set_defaults(func=_install)


def _doctor(args: argparse.Namespace) -> int:
    from hilrt.rt.ops.doctor import doctor

    return doctor(
        config=args.config,
        period_us=args.period_us,
        priority=args.priority,
        cpu=args.cpu,
        seconds=args.seconds,
        driver=args.driver,
        driver_config=args.driver_config,
    )


def _install(args: argparse.Namespace) -> int:
    from hilrt.rt.ops.service import install_service

    plan = install_service(
        root=args.root,
        run_config=args.config,
        hilrt_path=args.hilrt,
        user=args.user,
        dry_run=args.dry_run,
        force=args.force,
    )
    for action in plan.actions:
        print(f"would {action}" if args.dry_run else f"{action}: done")
    for note in plan.notes:
        print(note)
    for warning in plan.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    print(f"next: {plan.next_step}")
    return 0
