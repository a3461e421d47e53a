"""``hilrt doctor`` (real-time readiness) and ``hilrt install-service`` (the systemd unit).

doctor: a table of checks with what to fix; exit 0 when ready, 1 when something
should be fixed, 2 for bad input (``--driver-config``). install-service: see
:mod:`hilrt.rt.service`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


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
    doc.add_argument("--driver", default=None, help="also run this DAQ driver's self-test")
    doc.add_argument(
        "--driver-config",
        default=None,
        help="the driver's YAML mapping, or a run config (its driver: section is used)",
    )
    doc.set_defaults(func=_doctor)

    inst = subparsers.add_parser(
        "install-service",
        help="install the systemd unit, the hilrt user and the run config",
        description="Write /etc/systemd/system/hilrt.service (ExecStart = this venv's hilrt), "
        "create the system user, copy the run config to /etc/hilrt/run.yaml.",
    )
    inst.add_argument("--config", default=None, help="run config to copy to /etc/hilrt/run.yaml")
    inst.add_argument("--root", default="/", help="install under this root (staging; default /)")
    inst.add_argument("--user", default="hilrt", help="service user (default hilrt)")
    inst.add_argument("--hilrt", default=None, help="hilrt executable (default: this venv's)")
    inst.add_argument("--force", action="store_true", help="replace a different run.yaml")
    inst.add_argument("--dry-run", action="store_true", help="print what would be done")
    inst.set_defaults(func=_install)


def _doctor(args: argparse.Namespace) -> int:
    from hilrt.rt.doctor import (
        driver_checks,
        exit_status,
        format_table,
        latency_checks,
        system_checks,
    )
    from hilrt.rt.errors import InputError

    if args.config is not None:  # the run config's figures, unless given on the command line
        from hilrt.rt.formats.runconfig import load_run_config

        cfg = load_run_config(args.config)
        if args.period_us is None:
            args.period_us = cfg.period_ns / 1e3
        if args.priority is None and cfg.priority is not None:
            args.priority = cfg.priority
        if args.cpu is None and cfg.cpus:
            args.cpu = cfg.cpus[0]
    args.period_us = 200.0 if args.period_us is None else args.period_us
    args.priority = 80 if args.priority is None else args.priority
    if not 1 <= args.priority <= 99:
        raise InputError(None, "--priority", f"must be 1..99, got {args.priority}")
    if args.period_us <= 0:
        raise InputError(None, "--period-us", f"must be > 0, got {args.period_us}")
    ncpu = os.cpu_count() or 1
    if args.cpu is not None and not 0 <= args.cpu < ncpu:
        raise InputError(None, "--cpu", f"no CPU {args.cpu} (this machine has 0..{ncpu - 1})")
    period_ns = round(args.period_us * 1000)
    cpu = args.cpu if args.cpu is not None else ncpu - 1
    driver_cls = config = None
    if args.driver is not None:  # resolve before measuring: bad input fails fast
        from hilrt.rt.driver_registry import driver_class
        from hilrt.rt.formats.yamlio import load_yaml_mapping

        driver_cls = driver_class(args.driver, None, "--driver")
        config = load_yaml_mapping(args.driver_config) if args.driver_config else {}
        section = config.get("driver")
        if isinstance(section, dict):  # a whole run config: use its driver section
            config = {k: v for k, v in section.items() if k != "name"}

    rows = system_checks(args.priority, args.cpu)
    if args.seconds > 0:
        rows += latency_checks(period_ns, args.seconds, args.priority, cpu)
    if driver_cls is not None:
        from hilrt.rt.driver import DriverContext

        src = args.driver_config
        context = DriverContext(
            period_ns=period_ns, source=src, base_dir=Path(src).parent if src else None
        )
        rows += driver_checks(driver_cls, config, context)
    print(format_table(rows))
    status = exit_status(rows)
    print("ready" if status == 0 else "not ready: fix the rows marked FIX")
    return status


def _install(args: argparse.Namespace) -> int:
    from hilrt.rt.service import install_service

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
