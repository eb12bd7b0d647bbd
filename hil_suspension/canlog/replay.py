"""Playing a log onto a bus with its original timing: ``hil replay``'s library.

:func:`plan_replay` reads a log and schedules its frames (:func:`schedule`); :func:`replay` sends
them onto a bus (:func:`play`). Each frame is due at ``start + (t - t0) / speed`` on a monotonic clock, ``t0`` being the
timestamp of the first frame played: an absolute schedule, so a late frame never delays the
ones after it (no drift). ``fast`` sends as fast as the bus takes them. ``loops=N`` plays
the log N times, each pass starting where the previous one's last frame was due. Error
frames cannot be sent and are skipped (counted).

python-can's ``can.MessageSync`` does the same pacing but sleeps on its own clock; the
schedule here takes a :class:`runtime.Clock`, so tests run it on :class:`runtime.FakeClock`
without sleeping.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import can

from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import ConfigError, check_int, check_number, one_line
from hil_suspension.runtime import BusConfig, Clock, MonotonicClock, StopFlag, open_bus
from hil_suspension.runtime.canbits import DEFAULT_DATA_BITRATE, message_phase_bits

from hil_suspension.canlog.logio import read_log

#: longest single sleep, s: the stop flag is looked at least this often during a long gap
POLL_S = 0.1
#: most frames one replay plans: the plan is kept in memory (a frame and its offset, some 600 bytes),
#: so 10 million frames are some 6 GB; more passes than that are a bigger log or a second replay
MAX_PLANNED_FRAMES = 10_000_000


class ReplayError(HilError, OSError):
    """The bus refused a frame while replaying."""


class ReplayConfigError(ConfigError):
    """A replay that cannot be done as asked: a bad speed or loop count, too many frames, or a log
    whose traffic does not fit in the emulated bit rate."""


def _checked(speed: float, loops: int) -> tuple[float, int]:
    return (check_number(speed, "replay speed", positive=True, error=ReplayConfigError),
            check_int(loops, "replay loop count", low=1, error=ReplayConfigError))


def _pass_period(frames: Sequence[can.Message]) -> float:
    """Seconds of one pass at speed 1: the log's span plus its mean interval (1 s for one frame)."""
    span = frames[-1].timestamp - frames[0].timestamp
    return span + (span / (len(frames) - 1) if len(frames) > 1 else 1.0)


def sendable(msg: can.Message) -> can.Message:
    """A copy of a logged frame to send: same ID, flags and data, no channel or timestamp.

    (python-can's socketcan sends a frame that names a channel to *that* interface.)
    """
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, dlc=msg.dlc,
                       data=None if msg.is_remote_frame else bytes(msg.data or b""), check=False)


def schedule(messages: Sequence[can.Message], speed: float = 1.0, loops: int = 1,
             ids: Iterable[int] | None = None) -> Iterator[tuple[int, can.Message]]:
    """``(offset_ns, frame)`` for every frame to play, offsets from the start of the replay.

    ``offset = round((t - t0) / speed * 1e9)`` plus, on pass ``k``, ``k`` times the period of
    one pass: its span ``t_last - t0`` plus the mean interval between its frames (so the seam
    between passes keeps the log's rhythm; a one-frame log repeats every second), over ``speed``.
    Error frames and IDs not in ``ids`` are left out.

    >>> msgs = [can.Message(timestamp=t, arbitration_id=0x100) for t in (5.0, 5.5, 6.0)]
    >>> [off for off, _ in schedule(msgs, speed=2.0, loops=2)]
    [0, 250000000, 500000000, 750000000, 1000000000, 1250000000]
    """
    speed, loops = _checked(speed, loops)
    keep = None if ids is None else set(ids)
    frames = [m for m in messages if not m.is_error_frame and (keep is None or m.arbitration_id in keep)]
    if not frames:
        return
    if len(frames) * loops > MAX_PLANNED_FRAMES:
        raise ReplayConfigError(f"replay loop count {loops} x {len(frames)} frames is {len(frames) * loops} frames; "
                                f"at most {MAX_PLANNED_FRAMES} are planned at once (the plan is kept in memory)")
    t0 = frames[0].timestamp
    period = _pass_period(frames)
    for k in range(loops):
        for m in frames:
            yield round((k * period + (m.timestamp - t0)) / speed * 1e9), m


@dataclass(frozen=True, slots=True)
class ReplayStats:
    """What :func:`play` did; lateness is send time minus due time (0 with ``fast``)."""

    sent: int
    duration_s: float
    max_late_s: float
    reason: str


def play(plan: Iterable[tuple[int, can.Message]], send: Callable[[can.Message], None], clock: Clock,
         stop: StopFlag | None = None, fast: bool = False,
         progress: Callable[[int], object] | None = None) -> ReplayStats:
    """Send each planned frame at ``start + offset_ns`` on ``clock`` (or at once with ``fast``);
    ``progress(1)`` after each frame sent (e.g. a tqdm bar's ``update``)."""
    start = clock.now_ns()
    sent = 0
    max_late = 0
    reason = "done"
    poll = int(POLL_S * 1e9)
    for offset, msg in plan:
        if not fast:
            due = start + offset
            while (now := clock.now_ns()) < due - poll and not stop:
                clock.sleep_until_ns(now + poll)
            if stop:
                reason = stop.reason or "stopped"
                break
            clock.sleep_until_ns(due)
            max_late = max(max_late, clock.now_ns() - due)
        elif stop:
            reason = stop.reason or "stopped"
            break
        send(sendable(msg))
        sent += 1
        if progress is not None:
            progress(1)
    return ReplayStats(sent, (clock.now_ns() - start) * 1e-9, max_late * 1e-9, reason)


@dataclass(frozen=True, slots=True)
class ReplayPlan:
    """A log read and scheduled (:func:`plan_replay`): ``(offset_ns, frame)`` in sending order, and
    the log's error frames, which cannot be sent."""

    frames: list[tuple[int, can.Message]]
    skipped: int
    #: the replay's length on the clock, ns: every pass with the seam after it (0: nothing to play)
    length_ns: int = 0
    #: e.g. the log is truncated: what was read before the cut is played
    warnings: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.frames)


#: frames all stamped at one instant are sent back to back; longer than this at the emulated bit
#: rate looks like a hang to a user, and no log of a real bus is like that
MAX_INSTANT_S = 1.0


def bus_load(plan: ReplayPlan, bitrate: int, data_bitrate: int = DEFAULT_DATA_BITRATE) -> dict[str, float | int]:
    """What the planned frames need of a bus at ``bitrate`` (CAN FD data phases at ``data_bitrate``),
    with worst-case stuffing as :class:`runtime.bitrate.BitrateBus` holds them: ``load`` (a fraction of
    the replay's length), ``busy_s`` (their transmission time), ``length_s`` and ``min_bitrate``
    (bit/s; 0 when the data phases alone fill the bus). ``load`` is None when every frame is stamped at
    one instant (the replay's length is 0)."""
    nominal = data = 0
    busy_ns = 0
    for _, msg in plan.frames:
        bits = message_phase_bits(msg, "worst")
        nominal, data = nominal + bits.nominal, data + bits.data
        busy_ns += bits.duration_ns(bitrate, data_bitrate)
    length_s = plan.length_ns * 1e-9
    free_s = length_s - data / data_bitrate
    min_rate = -(-nominal // free_s) if free_s > 0 else 0
    return {"load": busy_ns * 1e-9 / length_s if length_s > 0 else None, "busy_s": busy_ns * 1e-9,
            "length_s": length_s, "min_bitrate": int(min_rate), "frames": len(plan)}


def check_fits(plan: ReplayPlan, bitrate: int, data_bitrate: int = DEFAULT_DATA_BITRATE,
               speed: float = 1.0) -> dict[str, float | int]:
    """:func:`bus_load`, or one :class:`ReplayConfigError` saying the load when the frames need more
    than the whole bus at ``bitrate`` over the replay's length (at ``speed``, as planned): a timed
    replay would then fall further and further behind its schedule."""
    load = bus_load(plan, bitrate, data_bitrate)
    if load["load"] is None:  # every frame at one instant: no schedule to fall behind, only the time to send them
        if load["busy_s"] <= MAX_INSTANT_S:
            return load
        raise ReplayConfigError(
            f"the log's {load['frames']} frames are all stamped at one instant; at {bitrate} bit/s they take "
            f"{load['busy_s']:.3f} s to send back to back (at most {MAX_INSTANT_S:g} s is replayed so): emulate a "
            f"higher bit rate")
    if load["load"] <= 1.0:
        return load
    advice = (f"emulate at least {load['min_bitrate']} bit/s" if load["min_bitrate"]
              else "the CAN FD data phases alone fill the bus: raise the data bit rate")
    raise ReplayConfigError(
        f"the log's {load['frames']} frames need {100 * load['load']:.1f} % of {bitrate} bit/s at speed {speed:g} "
        f"({load['busy_s']:.3f} s of worst-case transmission time in {load['length_s']:.3f} s): they do not fit; "
        f"{advice}, or replay at a lower speed")


def plan_replay(path: str | Path, speed: float = 1.0, loops: int = 1, ids: Iterable[int] | None = None) -> ReplayPlan:
    """Read the log at ``path`` and :func:`schedule` it: all of it now, so that a malformed log or a
    bad ``speed``/``loops`` fails before any bus is opened.

    Raises
    ------
    LogFileError
        The log cannot be read.
    ReplayConfigError
        ``speed`` not a finite number > 0, ``loops`` not a whole number >= 1, or more than
        :data:`MAX_PLANNED_FRAMES` frames.
    """
    speed, loops = _checked(speed, loops)
    warnings: list[str] = []
    messages = list(read_log(path, warnings.append))
    frames = list(schedule(messages, speed, loops, ids))
    played = [m for _, m in frames[:len(frames) // loops]] if frames else []
    length = round(loops * _pass_period(played) / speed * 1e9) if played else 0
    return ReplayPlan(frames, sum(m.is_error_frame for m in messages), length, tuple(warnings))


def replay(bus_config: BusConfig, plan: ReplayPlan | Iterable[tuple[int, can.Message]], *,
           stop: StopFlag | None = None, fast: bool = False, clock: Clock | None = None,
           progress: Callable[[int], object] | None = None) -> ReplayStats:
    """Open ``bus_config``'s bus and :func:`play` ``plan`` onto it (on ``clock``, a monotonic one by
    default), until done or ``stop``; ``progress`` as :func:`play` takes it.

    Raises
    ------
    ReplayError
        The bus refused a frame (within a second).
    """
    frames = plan.frames if isinstance(plan, ReplayPlan) else plan
    with open_bus(bus_config) as bus:
        def send(msg: can.Message) -> None:
            try:
                bus.send(msg, timeout=1.0)
            except can.CanError as exc:
                raise ReplayError(f"bus refused frame 0x{msg.arbitration_id:03X}: {one_line(exc)}") from exc

        return play(frames, send, clock if clock is not None else MonotonicClock(), stop, fast=fast,
                    progress=progress)
