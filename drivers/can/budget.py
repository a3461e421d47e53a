"""Classic-CAN bus budget: worst-case bits per frame and per control cycle.

Worst-case length of a classic CAN data frame with a standard 11-bit ID and
``n`` data bytes (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", Real-Time Systems 2007)::

    bits(n) = 47 + 8 n + floor((34 + 8 n - 1) / 4)

The 47 fixed bits are the 44 bits of the frame (SOF, ID, RTR, IDE, r0, DLC,
CRC, delimiters, ACK, EOF) plus the 3-bit interframe space; the 34 + 8n bits
from SOF to the end of the CRC are subject to bit stuffing, at worst one stuff
bit per 4 bits after the first. So the interframe space is already included:
it is not added a second time. 8 data bytes -> 135 bits, 1 byte -> 65 bits.

Frames sent every cycle (SYNC, sensors, commands) count once per cycle; *periodic*
frames (the rig's status frame, every ``cycle_s`` or on change) count at their own rate
in the utilisation, and in full in the worst single cycle (they may land in any one).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

FIXED_BITS_STD = 47
"""Frame bits that are not data and not stuffed, incl. the 3-bit interframe space."""
STUFFABLE_BITS_STD = 34
"""SOF..CRC bits of a standard-ID frame, excluding data."""
DEFAULT_UTILISATION_LIMIT = 0.8


def frame_bits(n_bytes: int) -> int:
    """Worst-case bits on the wire for a standard-ID classic data frame of ``n_bytes``."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {n_bytes}")
    return FIXED_BITS_STD + 8 * n_bytes + (STUFFABLE_BITS_STD + 8 * n_bytes - 1) // 4


@dataclass(frozen=True)
class Budget:
    """Bus load of one control cycle."""

    frames: tuple[tuple[str, int, int], ...]
    """(message name, data bytes, worst-case bits) per frame of the cycle."""
    bitrate_bps: float
    rate_hz: float
    periodic: tuple[tuple[str, int, int, float], ...] = ()
    """(message name, data bytes, worst-case bits, cycle time s) of the periodic frames."""

    @property
    def bits_per_cycle(self) -> int:
        """Worst-case bits of the frames sent every cycle."""
        return sum(bits for _, _, bits in self.frames)

    @property
    def worst_cycle_bits(self) -> int:
        """Bits of the busiest cycle: every periodic frame lands in it too."""
        return self.bits_per_cycle + sum(bits for _, _, bits, _ in self.periodic)

    @property
    def cycle_time_s(self) -> float:
        """Worst-case bus time of the busiest cycle's frames."""
        return self.worst_cycle_bits / self.bitrate_bps

    @property
    def periodic_bps(self) -> float:
        """Mean bus load of the periodic frames, bit/s."""
        return sum(bits / cycle_s for _, _, bits, cycle_s in self.periodic)

    @property
    def utilisation(self) -> float:
        """Fraction of the bus the traffic occupies at ``rate_hz`` (1.0 = saturated)."""
        return (self.bits_per_cycle * self.rate_hz + self.periodic_bps) / self.bitrate_bps

    def max_rate_hz(self, limit: float = DEFAULT_UTILISATION_LIMIT) -> float:
        """Highest loop rate that keeps the utilisation at or below ``limit``."""
        return (limit * self.bitrate_bps - self.periodic_bps) / self.bits_per_cycle

    def explain(self, limit: float = DEFAULT_UTILISATION_LIMIT) -> str:
        """The arithmetic, on one line (for InputError messages and docs)."""
        parts = " + ".join(f"{name} {bits}" for name, _, bits in self.frames)
        per = "".join(
            f" + {name} {bits} bits every {cycle_s * 1e3:g} ms"
            for name, _, bits, cycle_s in self.periodic
        )
        return (
            f"{len(self.frames)} frames/cycle = {parts} = {self.bits_per_cycle} bits worst case "
            f"(47 + 8n + floor((34+8n-1)/4) per frame, interframe space included); "
            f"({self.bits_per_cycle} bits x {self.rate_hz:g} Hz{per}) / "
            f"{self.bitrate_bps:g} bit/s = "
            f"{100 * self.utilisation:.1f} % of the bus (limit {100 * limit:.0f} %, "
            f"max rate {self.max_rate_hz(limit):.0f} Hz)"
        )


def cycle_budget(
    frames: Iterable[tuple[str, int]],
    *,
    bitrate_bps: float,
    rate_hz: float,
    periodic: Iterable[tuple[str, int, float]] = (),
) -> Budget:
    """Budget of a cycle made of ``frames`` = (name, data bytes) at ``rate_hz``, plus
    ``periodic`` = (name, data bytes, cycle time s) frames at their own rate."""
    return Budget(
        tuple((name, n, frame_bits(n)) for name, n in frames),
        float(bitrate_bps),
        float(rate_hz),
        tuple((name, n, frame_bits(n), float(c)) for name, n, c in periodic),
    )
