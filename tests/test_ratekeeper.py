"""hilrt.rt.core.ratekeeper: deadline, skip and stop arithmetic (exact, on a virtual clock),
and the same logic on real sleeps with a deliberately slow body. No speed claims."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from hilrt.rt.core.ratekeeper import RateKeeper, VirtualClock
from hilrt.rt.core.realtime import monotonic_ns

P = 1_000_000  # 1 ms


def virtual_keeper(**kw) -> tuple[RateKeeper, VirtualClock]:
    clock = VirtualClock(10 * P)
    keeper = RateKeeper(P, clock=clock, sleep_until=clock.sleep_until, **kw)
    keeper.start()
    return keeper, clock


def test_deadlines_are_absolute_multiples_of_the_period():
    keeper, clock = virtual_keeper()
    t0 = keeper.t0_ns
    for k in range(1, 6):
        clock.now_ns += 300_000  # a 0.3-period body
        assert keeper.wait() == 0
        assert keeper.deadline_ns == t0 + k * P == clock.now_ns
    assert keeper.cycles == 5 and keeper.overruns == 0 and keeper.tick == 5
    assert keeper.min_slack_ns == 700_000


def test_a_two_and_a_half_period_body_skips_two_deadlines():
    keeper, clock = virtual_keeper()
    t0 = keeper.t0_ns
    keeper.wait()  # deadline 1
    clock.now_ns += 2 * P + P // 2  # body runs past deadlines 2 and 3
    keeper.wait()
    assert keeper.last_missed == 2
    assert keeper.deadline_ns == t0 + 4 * P and keeper.tick == 4
    assert keeper.overruns == 2 and keeper.overrun_cycles == 1
    assert keeper.consecutive_overruns == 2
    assert keeper.worst_lateness_ns == P + P // 2  # entered 1.5 P after deadline 2
    keeper.wait()  # on time again
    assert keeper.consecutive_overruns == 0 and keeper.max_consecutive_overruns == 2
    assert keeper.deadline_ns == t0 + 5 * P


def test_exactly_on_the_deadline_is_not_an_overrun():
    keeper, clock = virtual_keeper()
    keeper.wait()
    clock.now_ns += P  # entered exactly at the next deadline
    keeper.wait()
    assert keeper.overruns == 0 and keeper.last_slack_ns == 0


def test_stop_policy_trips_after_n_consecutive_missed_deadlines():
    keeper, clock = virtual_keeper(policy="stop", stop_after=3)
    keeper.wait()
    for _ in range(2):
        clock.now_ns += P + P // 2  # each misses one deadline
        keeper.wait()
    assert keeper.consecutive_overruns == 2 and not keeper.must_stop
    keeper.wait()  # on time: the run of misses ends
    assert keeper.consecutive_overruns == 0
    for _ in range(2):
        clock.now_ns += P + P // 2
        keeper.wait()
    assert not keeper.must_stop
    clock.now_ns += P + P // 2
    keeper.wait()
    assert keeper.must_stop and keeper.consecutive_overruns == 3


def test_one_long_stall_counts_every_missed_deadline_for_stop():
    keeper, clock = virtual_keeper(policy="stop", stop_after=5)
    keeper.wait()
    clock.now_ns += 6 * P  # one 6-period stall misses 5 deadlines
    keeper.wait()
    assert keeper.last_missed == 5 and keeper.must_stop


def test_skip_policy_never_stops():
    keeper, clock = virtual_keeper()
    keeper.wait()
    clock.now_ns += 1000 * P
    keeper.wait()
    assert keeper.overruns == 999 and not keeper.must_stop


def test_grace_period_counts_separately_and_does_not_stop():
    keeper, clock = virtual_keeper(policy="stop", stop_after=1, grace_cycles=3)
    for _ in range(3):
        clock.now_ns += 2 * P + 1  # misses 2 each
        keeper.wait()
    assert keeper.grace_overruns == 6 and keeper.overruns == 0
    assert not keeper.must_stop and not keeper.in_grace
    assert keeper.worst_latency_ns == 0
    clock.now_ns += 2 * P + 1
    keeper.wait()
    assert keeper.overruns == 2 and keeper.must_stop and keeper.grace_overruns == 6


def test_overruns_are_taken_per_interval_exactly_and_the_policy_still_trips():
    """Crafted late entries (a fake clock): each interval's count and worst lateness come out
    exact at the one call between intervals, and the stop policy counts per wait as before."""
    keeper, clock = virtual_keeper(policy="stop", stop_after=5, grace_cycles=1)
    clock.now_ns += 3 * P + 1  # in grace: misses 3, never reported
    keeper.wait()
    assert keeper.take_overruns() == (0, 0)
    lateness = [P // 2, 2 * P + 7, 0, P + 3]  # entered this long past each deadline
    missed = [1, 3, 0, 2]
    for late in lateness:
        clock.now_ns = keeper.deadline_ns + P + late  # the body ran to 1 + late/P periods
        keeper.wait()
    assert keeper.overruns == sum(missed) == 6 and keeper.overrun_cycles == 3
    assert not keeper.must_stop  # the on-time wait ended the run of misses (4, then 2)
    assert keeper.take_overruns() == (6, 2 * P + 7)
    assert keeper.take_overruns() == (0, 0)  # nothing since
    clock.now_ns = keeper.deadline_ns + P + 4 * P + 1  # one stall: 5 more missed
    keeper.wait()
    assert keeper.must_stop and keeper.consecutive_overruns == 2 + 5
    assert keeper.take_overruns() == (5, 4 * P + 1)
    assert keeper.overruns == 11 and keeper.worst_lateness_ns == 4 * P + 1
    keeper.start()  # a new schedule starts a new first interval
    assert keeper.take_overruns() == (0, 0)


def test_grace_in_seconds_is_rounded_up_to_cycles():
    assert RateKeeper(200_000, grace_s=0.0011).grace_cycles == 6
    assert RateKeeper(200_000, grace_cycles=10, grace_s=0.001).grace_cycles == 10


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError):
        RateKeeper(0)
    with pytest.raises(ValueError):
        RateKeeper(P, policy="catchup")
    with pytest.raises(ValueError):
        RateKeeper(P, policy="stop")
    with pytest.raises(ValueError):
        RateKeeper(P, grace_cycles=-1)


def test_free_running_advances_deadlines_without_sleeping():
    period = 1_000_000_000  # 1 s: fifty real sleeps would take 50 s
    keeper = RateKeeper(period, free_running=True, record=8)
    keeper.start(t0_ns=5)
    wall = time.monotonic()
    latencies = [keeper.wait() for _ in range(50)]
    assert time.monotonic() - wall < 10
    assert latencies == [0] * 50
    assert keeper.tick == 50 and keeper.deadline_ns == 5 + 50 * period
    assert keeper.overruns == 0 and keeper.cycles == 50


def test_latency_ring_buffer_keeps_the_last_values_in_order():
    clock = VirtualClock(0)
    overshoot = iter(range(0, 10_000, 1000))

    def late_sleep(deadline_ns: int) -> None:  # wakes 0, 1, 2, ... us late
        clock.now_ns = deadline_ns + next(overshoot)

    keeper = RateKeeper(P, record=4, clock=clock, sleep_until=late_sleep)
    keeper.start()
    returned = [keeper.wait() for _ in range(10)]
    assert returned == list(range(0, 10_000, 1000))
    assert list(keeper.recorded_latencies_ns()) == returned[-4:]
    assert keeper.worst_latency_ns == 9000 and keeper.overruns == 0


def test_real_sleeps_record_latency_and_keep_the_schedule():
    period = 2_000_000
    keeper = RateKeeper(period, record=100)
    keeper.start()
    returned = []
    wakes = []
    for _ in range(20):
        returned.append(keeper.wait())
        wakes.append(monotonic_ns())
    rec = keeper.recorded_latencies_ns()
    assert list(rec) == returned
    assert min(returned) >= 0  # an absolute sleep never wakes before its deadline
    assert keeper.cycles == 20
    assert (keeper.deadline_ns - keeper.t0_ns) % period == 0
    assert keeper.tick == 20 + keeper.overruns  # every skipped deadline counted
    # Each wake is after the deadline it reports.
    assert wakes[-1] >= keeper.deadline_ns + returned[-1]
    assert keeper.worst_latency_ns == max(returned)


def test_real_slow_body_is_counted_and_skipped_to_the_next_future_deadline():
    period = 50_000_000  # 50 ms: the skip logic, not the machine's jitter, is tested
    keeper = RateKeeper(period)
    keeper.start()
    keeper.wait()
    woke_ns = monotonic_ns()
    time.sleep(0.12)  # a 2.4-period body: at least deadlines 2 and 3 pass
    before = monotonic_ns()
    keeper.wait()
    after = monotonic_ns()
    deadline = keeper.deadline_ns
    assert keeper.last_missed >= 2 and keeper.overruns == keeper.last_missed
    assert keeper.overrun_cycles == 1
    assert (deadline - keeper.t0_ns) % period == 0
    assert deadline >= before  # a deadline not yet passed ...
    assert deadline - period <= after  # ... the first one: the one before had passed
    assert keeper.worst_lateness_ns >= woke_ns + 120_000_000 - (keeper.t0_ns + 2 * period)
    assert keeper.last_slack_ns < 0


def test_wait_allocates_nothing_lasting():
    keeper = RateKeeper(1000, free_running=True, record=1000)
    wait = keeper.wait
    for _ in range(100):
        wait()
    before = sys.getallocatedblocks()
    for _ in range(20_000):
        wait()
    assert sys.getallocatedblocks() - before < 20
    assert keeper.cycles == 20_100


def test_stats_reports_the_counters():
    keeper, clock = virtual_keeper(policy="stop", stop_after=2)
    keeper.wait()
    clock.now_ns += 3 * P
    keeper.wait()
    s = keeper.stats()
    assert s["overruns"] == 2 and s["must_stop"] is True and s["cycles"] == 2
    assert s["tick"] == 4 and s["policy"] == "stop"
    assert isinstance(keeper.latencies_ns, np.ndarray)


def test_a_sleeper_that_reads_its_wake_up_time_sets_the_latency_and_the_body_start():
    """A sleep that returns the wake-up time it read (the compiled sleep) is taken as is:
    the latency is that time minus the deadline, and ``woke_ns`` (where the loop's body
    starts) is it; the keeper's own clock, read later, does not count."""
    clock = VirtualClock(0)

    def sleep_reading_its_wake_up(deadline: int) -> int:
        clock.now_ns = deadline + 5_000  # the clock read after the return: later still
        return deadline + 1_200

    keeper = RateKeeper(P, record=4, clock=clock, sleep_until=sleep_reading_its_wake_up)
    keeper.start(0)
    for k in range(1, 4):
        assert keeper.wait() == 1_200
        assert keeper.woke_ns == k * P + 1_200
    assert keeper.worst_latency_ns == 1_200
    assert list(keeper.latencies_ns[:3]) == [1_200] * 3
