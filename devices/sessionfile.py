"""The session file's conventions: topic names, metadata records, channel-metadata keys.

One module owns the names that the writer (``acquire.store`` and the session), the importers,
the ``replay`` device and every reader (``processing``) agree on, so a change is made in one
place. It imports nothing of the project: ``devices``, ``acquire`` and ``processing`` may all
import it without an arrow pointing up.

Time base
---------
``log_time`` is the host's arrival time on session time (nanoseconds since the Unix epoch,
monotonic anchored once to UTC at the session's start); ``publish_time`` is the device's own
clock in ns (or the derived one, see :data:`CH_DEVICE_TIME`); the payload's timestamp is the
best estimate of the acquisition time on session time.
"""

from __future__ import annotations

__all__ = [
    "CH_DESCRIPTION",
    "CH_DEVICE",
    "CH_DEVICE_TIME",
    "CH_FRAME_ID",
    "CH_NOMINAL_RATE_HZ",
    "CH_PLUGIN",
    "CH_STREAM",
    "CH_UNITS",
    "CLOCK_PREFIX",
    "DEVICE_TIME_DERIVED",
    "DEVICE_TIME_INSTRUMENT",
    "EVENTS_TOPIC",
    "EV_SESSION_START",
    "EV_SESSION_STOP",
    "EV_TRIAL_START",
    "EV_TRIAL_STOP",
    "LIBRARY",
    "LOG_TOPIC",
    "MD_DEVICE_PREFIX",
    "MD_RIG",
    "MD_SUMMARY",
    "MD_TOUCHRIG",
    "TIME_BASE_REAL",
    "TIME_BASE_VIRTUAL",
    "TRUTH_PREFIX",
    "clock_topic",
    "device_topic",
    "truth_clock_topic",
]

#: The MCAP ``library`` field's first word.
LIBRARY = "touchrig"

# --- topics -----------------------------------------------------------------------------
#: Session and trial events (``foxglove.Event``-like JSON events, one per message).
EVENTS_TOPIC = "/session/events"
#: Log lines of the recorder (``foxglove.Log``).
LOG_TOPIC = "/session/log"
#: Online clock estimates, one topic per device: ``/clock/<device>``.
CLOCK_PREFIX = "/clock/"
#: The virtual scene's ground truth (simulated sessions only).
TRUTH_PREFIX = "/truth/"


def device_topic(device: str, stream: str) -> str:
    """The topic of a device's stream: ``/<device>/<stream>``."""
    return f"/{device}/{stream}"


def clock_topic(device: str) -> str:
    """The topic of a device's online clock estimates: ``/clock/<device>``."""
    return f"{CLOCK_PREFIX}{device}"


def truth_clock_topic(device: str) -> str:
    """The scene's true clock of a device: ``/truth/clock/<device>``."""
    return f"{TRUTH_PREFIX}clock/{device}"


# --- event kinds on EVENTS_TOPIC -------------------------------------------------------
EV_SESSION_START = "session_start"
EV_SESSION_STOP = "session_stop"
EV_TRIAL_START = "trial_start"
EV_TRIAL_STOP = "trial_stop"

# --- metadata records ------------------------------------------------------------------
#: Software, host and time base of the file.
MD_TOUCHRIG = "touchrig"
#: The resolved rig and its trial plan.
MD_RIG = "rig"
#: Written last: how the session stopped, failures, per-device counts.
MD_SUMMARY = "session_summary"
#: ``device/<name>``: a device's plugin, URL and settings.
MD_DEVICE_PREFIX = "device/"

#: ``touchrig`` metadata ``time_base`` values.
TIME_BASE_REAL = "real"
TIME_BASE_VIRTUAL = "virtual"

# --- channel metadata keys of a device stream ------------------------------------------
CH_DEVICE = "device"
CH_PLUGIN = "plugin"
CH_STREAM = "stream"
CH_NOMINAL_RATE_HZ = "nominal_rate_hz"
CH_UNITS = "units"
CH_FRAME_ID = "frame_id"
CH_DESCRIPTION = "description"
#: Whether ``publish_time`` is the instrument's own clock or derived (sample index / rate).
CH_DEVICE_TIME = "device_time"
DEVICE_TIME_INSTRUMENT = "instrument"
DEVICE_TIME_DERIVED = "derived"
