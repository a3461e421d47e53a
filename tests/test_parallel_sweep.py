"""The tolerance sweep run serially, on two worker processes (joblib) and on a Dask
LocalCluster on loopback: the same figures, sample for sample, in the same order; and the
current requirement's verdicts on the sweep's figures."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import load_controller, load_plant
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR, PLATFORM_FILE
from hilrt.tools.design import parallel
from hilrt.tools.design.margins import (
    Requirements,
    Robustness,
    _sample_figures,
    compute_margins,
    failures,
    monte_carlo_samples,
    parse_tolerances,
)
from hilrt.tools.design.parallel import Runner, check_jobs
from hilrt.tools.design.platform import parse_platform

DATA = load_yaml_mapping(PLATFORM_FILE)
PLATFORM = parse_platform(DATA, str(PLATFORM_FILE))
C5 = load_controller(CONTROLLERS_DIR / "hinf_5khz.yaml")


@pytest.fixture(scope="module")
def sweep():
    """(function of one sample, six seeded samples) of the shipped tolerance set."""
    tol = dataclasses.replace(parse_tolerances(DATA, "p"), samples=6)
    fn = functools.partial(_sample_figures, PLATFORM, C5, (5.0, 100.0), 0.0)
    return fn, monte_carlo_samples(tol)


@pytest.fixture(scope="module")
def serial(sweep):
    fn, samples = sweep
    return Runner(jobs=1).map(fn, samples, "test")


def test_two_processes_give_the_serial_figures(sweep, serial):
    fn, samples = sweep
    assert Runner(jobs=2).map(fn, samples, "test") == serial
    assert len(serial) == 6 and all(np.isfinite(x).all() for x in serial)


def test_a_dask_local_cluster_on_loopback_gives_the_serial_figures(sweep, serial):
    distributed = pytest.importorskip("dask.distributed")
    fn, samples = sweep
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        got = Runner(dask_address=cluster.scheduler_address).map(fn, samples, "test")
    assert got == serial


def test_progress_lines_without_a_terminal(sweep, capsys):
    fn, samples = sweep
    Runner(jobs=1, progress=True).map(fn, samples[:3], "tolerance sweep")
    lines = capsys.readouterr().out.splitlines()
    assert lines and lines[-1].startswith("tolerance sweep: 3/3 samples")
    assert all("s left" in ln for ln in lines)


def test_bad_jobs_and_an_absent_scheduler_name_the_option(monkeypatch):
    with pytest.raises(InputError, match="--jobs"):
        check_jobs(0)
    pytest.importorskip("dask.distributed")
    monkeypatch.setattr(parallel, "DASK_CONNECT_S", 1.0)
    with pytest.raises(InputError, match="--dask"):
        Runner(dask_address="tcp://127.0.0.1:9").map(abs, [1, 2], "test")


def test_current_requirements_judge_the_sweep():
    """Nominal above its declared fraction of the limit, and p95 above the limit, each fail
    with their own line; within them, neither does."""
    m = compute_margins(
        load_plant(PLANTS_DIR / "stewart_undamped.yaml"),
        C5,
        band_hz=(5.0, 100.0),
        requirements=Requirements(),
    )
    r = Requirements(peak_current_nominal_fraction=0.9, peak_current_p95_fraction=1.0)
    limit = m.current_limit_a
    rb = Robustness(328, 200, 1.0, 20.0, 20.0, 20.0, 1.0, 0.99 * limit, 1.2 * limit)
    ok = dataclasses.replace(m, peak_current_a=0.89 * limit, robustness=rb)
    assert not [f for f in failures(ok, r) if "current" in f]
    high = dataclasses.replace(
        m,
        peak_current_a=0.91 * limit,
        robustness=dataclasses.replace(rb, peak_current_p95_a=1.01 * limit),
    )
    missed = [f for f in failures(high, r) if "current" in f]
    assert len(missed) == 2
    assert any("nominal" in f for f in missed) and any("p95" in f and "max" in f for f in missed)


@pytest.mark.slow
def test_check_with_two_jobs_prints_the_serial_table():
    """`hilrt check` (the whole tolerance sweep) with --jobs 2 and --jobs 1: the same table."""
    import subprocess
    import sys

    ctrl = str(CONTROLLERS_DIR / "hinf_5khz.yaml")

    def table(jobs: int) -> list[str]:
        out = subprocess.run(
            [sys.executable, "-m", "hilrt.tools.cli.main", "check", ctrl, "--jobs", str(jobs)],
            capture_output=True,
            text=True,
            check=False,
        )
        assert out.returncode in (0, 1), out.stderr
        skip = ("done in", "tolerance sweep:")
        return [ln for ln in out.stdout.splitlines() if not ln.startswith(skip)]

    serial = table(1)
    assert any("peak leg current p95" in ln for ln in serial)
    assert table(2) == serial
