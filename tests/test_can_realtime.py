"""A real-time `hilrt run` over CAN (not a free run): every tick whose sensor frames miss the
deadline is a counted sensor-fault tick at 0 A, at the rig too.

The rig (a thread of this process, the virtual bus being in-process only) answers two
chosen SYNCs 1.5 periods late; the loaded machine may make it late on other ticks as well.
What is asserted is counts, never rates: the chosen ticks are faults, each fault tick is
logged, counted and commanded 0 A with the amplifiers disabled, and the run completes.
"""

from __future__ import annotations

import numpy as np
from can_support import SlowRig, can_run_config, controller_k_m, new_channel, stewart_rig
from loop_support import read_mcap

from hilrt.rt.core.loop import FAULT_SENSOR
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.run.session import execute

RATE_HZ = 1000
N = 1000
SLOW = {300, 700}


def test_every_missed_frame_is_a_counted_zero_amp_tick(tmp_path):
    channel = new_channel()
    rig = stewart_rig(
        SlowRig, channel, RATE_HZ, controller_k_m(), slow_ticks=SLOW, delay_s=1.5 / RATE_HZ
    )
    cfg, log = can_run_config(
        tmp_path,
        channel,
        loop={"rate_hz": RATE_HZ, "duration_s": N / RATE_HZ},
        realtime={"priority": None, "lock_memory": False},  # the test process
        # latch: a rig starved by the load for sensor_loss_s still completes the run
        supervisor={"start": "armed", "ramp_s": 0.05, "on_fault": "latch"},
        driver={"interlock_timeout_s": 10.0},  # the interlock is not under test here
    )
    rig.start_thread()
    try:
        result = execute(load_run_config(cfg), False)
    finally:
        rig.close()
    t = read_mcap(log)["ticks"]
    run = t["tick"] < N
    fault, cur, tick = t["fault_code"][run], t["current_cmd_a"][run], t["tick"][run]
    assert result.ticks == N and np.array_equal(tick, np.arange(N))
    legs_valid = (t["valid_mask"][run].astype(np.int64) & 0x3F) == 0x3F
    bad = fault != 0
    assert np.array_equal(bad, ~legs_valid)  # a leg frame missing <=> a fault tick
    assert np.all(fault[bad] == FAULT_SENSOR)
    assert bad[sorted(SLOW)].all()  # the rig's late answers
    assert result.sensor_fault_ticks == int(np.count_nonzero(bad))
    assert result.driver_fault_ticks == 0
    assert not cur[bad].any()  # 0 A on every fault tick
    assert np.abs(cur[~bad]).max() > 0.0
    # what the amplifier got for a fault tick: 0 A, disabled
    got = rig.commands_by_tick()
    for k in np.flatnonzero(bad):
        if int(k) in got:
            c, en = got[int(k)]
            assert not en.any() and not c.any(), k
    assert any(int(k) in got for k in SLOW)
