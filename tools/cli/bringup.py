"""``hilrt bringup RUN_CONFIG --out DIR``: argument parsing; the work is
:func:`hilrt.tools.bringup.steps.bringup`."""

from __future__ import annotations

import argparse

from hilrt.rt.paths import PLATFORM_FILE

STEPS = ("readiness", "sensors", "identify", "fit", "design", "arm", "verify")


def _scales(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"a comma-separated list of numbers, got {text!r}"
        ) from None


def _bringup(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hilrt.tools.bringup import arming, ident, verify
    from hilrt.tools.bringup.steps import Options, bringup

    o = Options(
        platform=Path(args.platform),
        ident=ident.Settings(
            current_fraction=args.id_fraction,
            duration_s=args.id_duration,
            base_rms_mps2=args.id_base_rms,
            min_coherence=args.min_coherence,
            min_prior_fit_percent=args.min_prior_fit,
            mode=args.id_mode,
        ),
        arm=arming.Settings(
            scales=args.scales, test_s=args.arm_test_s, tolerance_db=args.arm_tolerance_db
        ),
        verify=verify.Settings(sweep_s=args.sweep_s, tolerance_db=args.tolerance_db),
        full_scale_mps2=args.full_scale,
        jobs=args.jobs,
    )
    return bringup(args.run_config, args.out, o, from_step=args.from_step, yes=args.yes)


def register(sub: argparse._SubParsersAction) -> None:
    from hilrt.tools.bringup import defaults as df

    p = sub.add_parser(
        "bringup",
        help="from an unknown rig to an armed, checked controller (docs/bringup.md)",
        description="Readiness, sensors, open-loop identification, fit, design and check, "
        "careful arming and verification, each step writing its artifacts and a report "
        "section into --out and able to stop the bring-up at 0 A (docs/bringup.md). "
        "Exit 0 armed and verified, 1 a requirement not met, 3 a safety stop, 2 bad input.",
    )
    p.add_argument("run_config", help="the rig's run config (hilrt.run/1)")
    p.add_argument("--out", required=True, help="folder for artifacts, logs and report.md")
    p.add_argument("--from", dest="from_step", choices=STEPS, help="resume at this step")
    p.add_argument("--yes", action="store_true", help="ask nothing (scripts)")
    p.add_argument("--platform", default=str(PLATFORM_FILE), help="prior platform file")
    p.add_argument(
        "--id-fraction",
        type=float,
        default=df.ID_CURRENT_FRACTION,
        help="peak test current of the identification, as a fraction of the limit",
    )
    p.add_argument(
        "--id-mode",
        choices=("open_loop", "closed_loop"),
        default="open_loop",
        help="identification with the controller off, or with the run config's controller on",
    )
    p.add_argument("--id-duration", type=float, default=df.ID_DURATION_S, help="test time, s")
    p.add_argument(
        "--id-base-rms",
        type=float,
        default=df.ID_BASE_RMS_MPS2,
        help="simulated shaker during identification, m/s^2 RMS (0: off)",
    )
    p.add_argument(
        "--min-coherence", type=float, default=df.ID_MIN_COHERENCE, help="median coherence needed"
    )
    p.add_argument(
        "--min-prior-fit",
        type=float,
        default=df.ID_MIN_PRIOR_FIT_PERCENT,
        help="the prior model's fit to the measured FRF needed, percent",
    )
    p.add_argument(
        "--scales", type=_scales, default=df.ARM_SCALES, help="output scales of the arming steps"
    )
    p.add_argument("--arm-test-s", type=float, default=df.ARM_TEST_S, help="test per scale, s")
    p.add_argument(
        "--arm-tolerance-db",
        type=float,
        default=df.ARM_TOLERANCE_DB,
        help="measured vs predicted transmissibility while arming, dB",
    )
    p.add_argument("--sweep-s", type=float, default=df.VERIFY_SWEEP_S, help="verification sweep, s")
    p.add_argument(
        "--tolerance-db",
        type=float,
        default=df.VERIFY_TOLERANCE_DB,
        help="measured vs predicted z reduction, dB",
    )
    p.add_argument(
        "--full-scale",
        type=float,
        default=df.FULL_SCALE_MPS2,
        help="accelerometer full scale, m/s^2",
    )
    p.add_argument(
        "--jobs", type=int, default=None, help="tolerance sweep processes (default: every core)"
    )
    p.set_defaults(func=_bringup)
