"""Every (state, event) cell of docs/supervisor.md against the running Supervisor.

The expected cells are parsed from the documentation (not from the module's table): each
state is reached through real requests and ticks, each event is produced the way the loop
produces it (a request, the interlock input of ``step``, consecutive bad or saturated
ticks, the end of a window or ramp), and the observed next state and record are compared
with the cell.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hilrt.rt.core import supervisor as sv

DOC = Path(__file__).resolve().parents[1] / "docs" / "supervisor.md"
PERIOD_NS = 1_000_000  # 1 ms: the windows below are whole ticks
CAL_TICKS, RAMP_TICKS, STOP_TICKS, LOSS_TICKS, SAT_TICKS = 5, 20, 20, 3, 4


def doc_table() -> dict[tuple[str, str], str]:
    """{(state, event): cell} from the marked table of docs/supervisor.md."""
    text = DOC.read_text("utf-8")
    block = text.split("<!-- supervisor-table", 1)[1].split("\n\n", 1)[0]
    rows = [r for r in block.splitlines() if r.startswith("|")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    assert header[0] == "event \\ state"
    cells = {}
    for row in rows[2:]:
        parts = [c.strip() for c in row.strip("|").split("|")]
        for state, cell in zip(header[1:], parts[1:], strict=True):
            cells[(state, parts[0])] = cell
    return cells


CELLS = doc_table()


class Harness:
    """A supervisor, a tick counter and the records it emitted."""

    def __init__(self, verdict: bool = True):
        self.records: list[sv.Record] = []
        self.verdict = verdict
        self.starts = 0
        self.sup = sv.Supervisor(
            PERIOD_NS,
            ramp_s=RAMP_TICKS * 1e-3,
            stop_ramp_s=STOP_TICKS * 1e-3,
            calibrate_s=CAL_TICKS * 1e-3,
            sensor_loss_s=LOSS_TICKS * 1e-3,
            saturation_s=SAT_TICKS * 1e-3,
            calibration_check=lambda: (self.verdict, 0.0),
            on_start=self._started,
            notify=self._note,
        )
        self.k = 0
        self.closed = True

    def _started(self):
        self.starts += 1

    def _note(self, k, code, value):
        self.records.append(sv.Record(k, *sv.unpack(code), value))

    def tick(self, fault: int = 0, sat: int = 0) -> float:
        s = self.sup.step(self.k, self.closed, fault, sat)
        self.k += 1
        return s

    def request(self, ev: int) -> int:
        return self.sup.event(self.k, ev)

    @property
    def state(self) -> str:
        return sv.STATE_NAMES[self.sup.state]


def reach(state: str) -> Harness:
    """A harness in ``state``, reached the way a run reaches it."""
    h = Harness()
    if state == "DISARMED":
        h.tick()
    elif state == "CALIBRATING":
        h.request(sv.ARM)
        h.tick()
    elif state == "ARMING":
        h.request(sv.ARM)
        for _ in range(CAL_TICKS + 1):
            h.tick()
    elif state == "ACTIVE":
        h.request(sv.ARM)
        for _ in range(CAL_TICKS + RAMP_TICKS):
            h.tick()
    elif state == "STOPPING":
        h = reach("ACTIVE")
        h.request(sv.DISARM)
        h.tick()
    elif state == "FAULT":
        h = reach("ACTIVE")
        h.sup.event(h.k, sv.OVERRUNS)
        h.tick()
    assert h.state == state, f"could not reach {state}, got {h.state}"
    h.records.clear()
    return h


def produce(h: Harness, event: str) -> None:
    """Make ``event`` happen in ``h`` through the input the loop uses for it."""
    ev = sv.EVENT_NAMES.index(event)
    st = h.state
    if ev in sv.REQUESTS:
        h.request(ev)  # applied between ticks; observed before the next one
    elif ev == sv.INTERLOCK_OPEN:
        h.closed = False
        h.tick()
    elif ev == sv.INTERLOCK_CLOSED and st in ("DISARMED", "FAULT"):
        h.closed = False
        h.tick()
        h.records.clear()
        h.closed = True
        h.tick()
    elif ev in (sv.CALIBRATION_OK, sv.CALIBRATION_BAD) and st == "CALIBRATING":
        h.verdict = ev == sv.CALIBRATION_OK
        for _ in range(CAL_TICKS):
            h.tick()
    elif ev == sv.RAMP_DONE and st == "ARMING":
        for _ in range(RAMP_TICKS):
            h.tick()
    elif ev == sv.STOP_DONE and st == "STOPPING":
        for _ in range(STOP_TICKS):
            h.tick()
    elif ev == sv.SENSOR_LOSS:
        for _ in range(LOSS_TICKS):
            h.tick(fault=1)
    elif ev == sv.SATURATION_HELD:
        for _ in range(SAT_TICKS):
            h.tick(sat=0b100)
    else:
        # cannot be produced by an input in this state (or is detected by the loop and
        # handed in as is): hand it in directly
        h.sup.event(h.k, ev, 1.0)
        h.tick()


@pytest.mark.parametrize("state,event", sorted(CELLS))
def test_cell(state, event):
    cell = CELLS[(state, event)]
    h = reach(state)
    produce(h, event)
    ev = sv.EVENT_NAMES.index(event)
    mine = [r for r in h.records if r.event == ev]
    if cell in sv.STATE_NAMES:
        assert mine and mine[0].outcome == sv.TRANSITION
        assert sv.STATE_NAMES[mine[0].old] == state
        assert sv.STATE_NAMES[mine[0].new] == cell
        assert h.state == cell
    else:
        assert h.state == state
        want = {"=": sv.NOTED, "!": sv.REFUSED}.get(cell)
        if want is None:
            assert mine == []
        else:
            assert len(mine) == 1 and mine[0].outcome == want


def test_doc_table_covers_every_state_and_event():
    assert {s for s, _ in CELLS} == set(sv.STATE_NAMES)
    assert {e for _, e in CELLS} == set(sv.EVENT_NAMES)
    assert len(CELLS) == sv.N_STATES * sv.N_EVENTS
    allowed = set(sv.STATE_NAMES) | {"=", "!", "-"}
    assert set(CELLS.values()) <= allowed


def test_module_table_is_the_documented_one():
    for s, state in enumerate(sv.STATE_NAMES):
        for e, event in enumerate(sv.EVENT_NAMES):
            assert sv.TABLE[s][e] == CELLS[(state, event)], (state, event)


def test_docs_name_every_state_and_event_in_their_own_tables():
    text = DOC.read_text("utf-8")
    for name in (*sv.STATE_NAMES, *sv.EVENT_NAMES):
        assert re.search(rf"^\| `{name}` \|", text, re.M), name
