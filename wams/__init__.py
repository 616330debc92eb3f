"""Wide-area measurement system (WAMS) numerical core: link model, PDC, PMU frames.

Pure Python + numpy, no bus dependency. Time in seconds on a caller-supplied clock (simulation time
in lockstep runs, ``time.monotonic()`` in wall-clock runs); per unit on 100 MVA, angles in radians,
frequency in Hz (60 Hz nominal). Every random element is seeded (``numpy.random.default_rng``).

* :mod:`wams.channel` -- one-way link: latency, jitter, loss (Bernoulli or Gilbert-Elliott),
  FIFO or reordering, fault windows (extra latency, loss burst, partition).
* :mod:`wams.pdc` -- phasor data concentrator: groups frames by time stamp, releases complete
  sets at once and partial ones after a wait window, in time order.
* :mod:`wams.pmu` -- PMU frames from plant quantities: angle-based frequency and ROCOF, noise,
  measurement faults, placement from config data.
* :mod:`wams.c37118` -- IEEE C37.118.2 frames (data, CFG-1/2/3, header, command), CRC-CCITT, the
  STAT word and the frame flags, a streaming frame splitter (no sockets).
* :mod:`wams.c37118_map` -- the PMUs' readings as a C37.118.2 stream and back (stations, units,
  IDCODEs, time stamps).
"""
from .channel import GilbertElliott, Link, LinkConfig
from .pdc import PDC, AlignedSet
from .pmu import (FAULT_KINDS, FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED, PMU, PMUConfig, PMUReading,
                  line_id, placement_from_dict)

__all__ = [
    "GilbertElliott", "Link", "LinkConfig",
    "PDC", "AlignedSet",
    "PMU", "PMUConfig", "PMUReading", "placement_from_dict", "line_id",
    "FAULT_KINDS", "FLAG_INVALID", "FLAG_STALE", "FLAG_TIME_UNLOCKED",
]
