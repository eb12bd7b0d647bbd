"""Opening a CAN bus: command-line options, a frozen configuration, and one clear error.

Only the given arguments are used (``can.Bus(..., ignore_config=True)``): python-can's
configuration files and ``CAN_*`` environment variables are never read.

Filters
-------
``open_bus(config, filters=...)`` passes python-can filter dicts
(``{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}``) as ``can_filters``.
On ``socketcan`` they become kernel filters (``CAN_RAW_FILTER``): frames that do not match
never reach the process, so a node only wakes for its own frames. On ``virtual`` (and any
interface without hardware filtering) python-can applies the same filters in software inside
``BusABC.recv``: the result is the same, but every frame still costs a wake-up.

>>> import argparse
>>> parser = add_bus_arguments(argparse.ArgumentParser())
>>> BusConfig.from_args(parser.parse_args([]))
BusConfig(interface='socketcan', channel='vcan0', bitrate=None, explicit=False, emulate_bitrate=None, emulate_data_bitrate=2000000)
>>> BusConfig.from_args(parser.parse_args(["-i", "virtual"]))
BusConfig(interface='virtual', channel='vcan0', bitrate=None, explicit=True, emulate_bitrate=None, emulate_data_bitrate=2000000)

Bit-rate emulation
------------------
``--emulate-bitrate BPS`` (``BusConfig.emulate_bitrate``) makes :func:`open_bus` return a
:class:`runtime.bitrate.BitrateBus`: each frame takes its worst-case transmission time at
that rate (vcan and ``virtual`` have no bit rate of their own); a CAN FD frame with bit-rate
switch has its data phase at ``--emulate-data-bitrate`` (``BusConfig.emulate_data_bitrate``,
default 2 Mbit/s, :data:`runtime.canbits.DEFAULT_DATA_BITRATE`). Given the DBC contract,
:func:`open_bus` first refuses a schedule that needs more than 100 % of that rate.

Interfaces
----------
Any python-can interface, and ``hil-local`` (:data:`LOCAL_INTERFACE`,
:class:`runtime.localbus.LocalBus`): separate processes of this host over AF_UNIX stream
sockets in one directory per channel, for hosts without SocketCAN. ``open_bus`` opens it
directly; ``can.Bus(interface="hil-local", ...)`` finds it by its entry point.
"""

from __future__ import annotations

import argparse
import errno
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import can.interfaces

from hil_suspension.dbc.values import one_line as _one_line

from .canbits import DEFAULT_DATA_BITRATE
from .errors import BusUnavailableError, RuntimeConfigError
from .localbus import INTERFACE as LOCAL_INTERFACE  # separate processes of one host (AF_UNIX sockets)
from .localbus import LocalBus

__all__ = [
    "BusConfig",
    "add_bus_arguments",
    "open_bus",
    "socketcan_available",
    "DEFAULT_INTERFACE",
    "DEFAULT_CHANNEL",
    "LOCAL_INTERFACE",
]

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNEL = "vcan0"

_SYS_NET = Path("/sys/class/net")
_ARPHRD_CAN = 280  # /sys/class/net/<dev>/type of a CAN device
_IFF_UP = 0x1
_IFNAMSIZ = 16  # Linux interface names are at most 15 characters

# argparse dests where add_bus_arguments stores the parser's defaults for from_args
_DEFAULT_INTERFACE_DEST = "_bus_default_interface"
_DEFAULT_CHANNEL_DEST = "_bus_default_channel"


@dataclass(frozen=True, slots=True)
class BusConfig:
    """Which bus to open.

    Attributes
    ----------
    interface
        python-can interface name (``'socketcan'``, ``'virtual'``, ...).
    channel
        Channel for that interface (``'vcan0'``; any string names a ``virtual`` channel).
    bitrate
        Bit rate in bit/s, or ``None`` to leave it to the interface (vcan has no bit rate;
        on socketcan the bit rate is set with ``ip link``, not by python-can).
    explicit
        Whether the user gave any of ``-i/-c/-b`` on the command line (not compared).
    emulate_bitrate
        Bit rate in bit/s that :func:`open_bus` emulates with a
        :class:`~runtime.bitrate.BitrateBus`, or ``None`` (default) for none.
    emulate_data_bitrate
        With ``emulate_bitrate``: the data-phase bit rate of CAN FD frames with bit-rate
        switch, bit/s (default :data:`runtime.canbits.DEFAULT_DATA_BITRATE`).
    """

    interface: str = DEFAULT_INTERFACE
    channel: str = DEFAULT_CHANNEL
    bitrate: int | None = None
    explicit: bool = field(default=False, compare=False)
    emulate_bitrate: int | None = None
    emulate_data_bitrate: int = DEFAULT_DATA_BITRATE

    def __post_init__(self) -> None:
        if not self.interface:
            raise RuntimeConfigError("CAN interface name is empty")
        if not str(self.channel):
            raise RuntimeConfigError(f"CAN channel name is empty for interface {self.interface!r}")
        if self.bitrate is not None and int(self.bitrate) <= 0:
            raise RuntimeConfigError(f"bitrate must be > 0 bit/s; got {self.bitrate}")
        if self.emulate_bitrate is not None and int(self.emulate_bitrate) <= 0:
            raise RuntimeConfigError(f"emulated bit rate must be > 0 bit/s; got {self.emulate_bitrate}")
        if int(self.emulate_data_bitrate) <= 0:
            raise RuntimeConfigError(f"emulated data bit rate must be > 0 bit/s; got {self.emulate_data_bitrate}")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusConfig:
        """Resolve parsed options of :func:`add_bus_arguments` into a configuration.

        Options left out take the defaults given to :func:`add_bus_arguments`;
        ``explicit`` is true when at least one of them was given.
        """
        interface = getattr(args, "interface", None)
        channel = getattr(args, "channel", None)
        bitrate = getattr(args, "bitrate", None)
        explicit = interface is not None or channel is not None or bitrate is not None
        return cls(
            interface=interface if interface is not None else getattr(args, _DEFAULT_INTERFACE_DEST, DEFAULT_INTERFACE),
            channel=channel if channel is not None else getattr(args, _DEFAULT_CHANNEL_DEST, DEFAULT_CHANNEL),
            bitrate=bitrate,
            explicit=explicit,
            emulate_bitrate=getattr(args, "emulate_bitrate", None),
            emulate_data_bitrate=getattr(args, "emulate_data_bitrate", None) or DEFAULT_DATA_BITRATE,
        )

    def describe(self) -> str:
        """``'socketcan:vcan0'`` or ``'virtual:hil @ 500000 bit/s'``."""
        text = f"{self.interface}:{self.channel}"
        text = f"{text} @ {self.bitrate} bit/s" if self.bitrate else text
        return f"{text} (emulating {self.emulate_bitrate} bit/s)" if self.emulate_bitrate else text


def _positive_int(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer bit rate, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a bit rate > 0, got {value}")
    return value


def add_bus_arguments(
    parser: argparse.ArgumentParser,
    default_interface: str = DEFAULT_INTERFACE,
    default_channel: str = DEFAULT_CHANNEL,
    *,
    with_data_bitrate: bool = False,
) -> argparse.ArgumentParser:
    """Add python-can style ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate`` to ``parser``.

    The options default to ``None`` so that :meth:`BusConfig.from_args` can tell whether the
    user gave them; the defaults shown in ``--help`` are stored on the namespace under
    private names. With ``with_data_bitrate``, also ``--emulate-data-bitrate`` (opt-in until
    every command that takes it has a place for it). Returns ``parser`` for chaining.
    """
    group = parser.add_argument_group("CAN bus")
    group.add_argument(
        "-i", "--interface", default=None, metavar="NAME",
        help=f"python-can interface, e.g. socketcan or virtual (default: {default_interface})",
    )
    group.add_argument(
        "-c", "--channel", default=None, metavar="CHANNEL",
        help=f"CAN channel, e.g. vcan0 (default: {default_channel})",
    )
    group.add_argument(
        "-b", "--bitrate", default=None, type=_positive_int, metavar="BITS_PER_S",
        help="bit rate in bit/s (default: the interface's own; vcan has none)",
    )
    group.add_argument(
        "--emulate-bitrate", default=None, type=_positive_int, metavar="BPS",
        help="hold every sent frame for its worst-case transmission time at BPS bit/s, one frame at a "
             "time as this node sees the bus (default: off)",
    )
    if with_data_bitrate:
        group.add_argument(
            "--emulate-data-bitrate", default=None, type=_positive_int, metavar="BPS",
            help="with --emulate-bitrate: the data-phase bit rate of CAN FD frames with bit-rate switch, "
                 f"bit/s (default: {DEFAULT_DATA_BITRATE})",
        )
    parser.set_defaults(**{_DEFAULT_INTERFACE_DEST: default_interface, _DEFAULT_CHANNEL_DEST: default_channel})
    return parser


# -- socketcan probing -----------------------------------------------------------------


def _create_fix(channel: str) -> str:
    # hil vcan up also sets the CAN FD MTU (72) that the secured contract's frames need
    return f"sudo hil vcan up {channel}"


def _af_can_problem() -> str | None:
    """``None`` if this kernel can make a raw CAN socket, else a short reason."""
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return "not in this Python build"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:  # "Address family not supported by protocol"
            return "not in this kernel"
        return exc.strerror or str(exc)
    sock.close()
    return None


def socketcan_available(channel: str = DEFAULT_CHANNEL) -> tuple[bool, str]:
    """Probe whether ``channel`` can be opened with python-can's ``socketcan`` interface.

    Returns
    -------
    (ok, message)
        ``ok`` is true when the kernel has SocketCAN and ``channel`` is an up CAN device;
        ``message`` is one line: what was found, or what is wrong and how to fix it.
    """
    channel = str(channel)
    if not channel or len(channel) >= _IFNAMSIZ or "/" in channel or channel in (".", "..") or any(
        c.isspace() for c in channel
    ):
        return False, f"{channel!r} is not a valid Linux network interface name"
    problem = _af_can_problem()
    if problem is not None:
        # short (hil run prints it inside its note), and naming the channel: the user may have named it
        return False, f"no SocketCAN (AF_CAN: {problem}) for {channel!r}; use hil vm or --interface virtual"
    dev = _SYS_NET / channel
    if not dev.exists():
        return False, f"socketcan channel {channel!r} does not exist; create it with: {_create_fix(channel)}"
    try:
        dev_type = int((dev / "type").read_text().strip())
        flags = int((dev / "flags").read_text().strip(), 0)
    except (OSError, ValueError) as exc:
        return False, f"cannot read {dev}: {exc}"
    if dev_type != _ARPHRD_CAN:
        return False, f"network interface {channel!r} is not a CAN device (type {dev_type}, expected {_ARPHRD_CAN})"
    if not flags & _IFF_UP:
        return False, f"socketcan channel {channel!r} is down; bring it up with: sudo ip link set up {channel}"
    return True, f"socketcan channel {channel!r} is up"


# -- opening -----------------------------------------------------------------------------



def open_bus(
    config: BusConfig,
    filters: can.typechecking.CanFilters | None = None,
    receive_own_messages: bool = False,
    *,
    contract: Any = None,
    clock: Any = None,
) -> can.BusABC:
    """Open the bus described by ``config``; the caller owns it (use it as a context manager).

    Parameters
    ----------
    config
        Interface, channel and bit rate.
    filters
        python-can filter dicts, or ``None`` to receive every frame. Kernel filters on
        socketcan, software filters on virtual (see the module docstring).
    receive_own_messages
        Whether this bus also receives the frames it sends.
    contract
        With ``config.emulate_bitrate``: the :class:`dbc.Contract` whose schedule must fit
        in that bit rate (:func:`runtime.canbits.check_schedule_fits`); ``None`` skips the check.
    clock
        With ``config.emulate_bitrate``: the clock of the :class:`~runtime.bitrate.BitrateBus`
        (default :class:`~runtime.clock.MonotonicClock`).

    Raises
    ------
    BusUnavailableError
        With one line saying what is missing and how to get it: no SocketCAN in the kernel,
        channel absent or down, unknown interface, or any python-can/OS error while opening.
    RuntimeConfigError
        When ``contract``'s schedule does not fit in ``config.emulate_bitrate``.
    """
    if config.emulate_bitrate and contract is not None:
        from .canbits import check_schedule_fits

        check_schedule_fits(contract, config.emulate_bitrate, config.emulate_data_bitrate)
    interface = config.interface
    if interface not in can.interfaces.VALID_INTERFACES and interface != LOCAL_INTERFACE:
        raise BusUnavailableError(
            f"unknown CAN interface {interface!r}; choose from "
            f"{sorted(can.interfaces.VALID_INTERFACES | {LOCAL_INTERFACE})}"
        )
    if interface == "socketcan":
        ok, message = socketcan_available(config.channel)
        if not ok:
            raise BusUnavailableError(message)
    kwargs: dict[str, Any] = {}
    if config.interface == "socketcan":
        kwargs["fd"] = True  # the secured contract's frames are CAN FD (vcan needs MTU 72: hil vcan up sets it)
    if config.bitrate is not None:
        kwargs["bitrate"] = int(config.bitrate)
    try:
        if interface == "virtual":  # python-can's virtual bus, its per-frame copy made cheap (runtime.virtual)
            from .virtual import LocalVirtualBus

            bus = LocalVirtualBus(channel=config.channel, can_filters=filters,
                                  receive_own_messages=receive_own_messages, **kwargs)
        elif interface == LOCAL_INTERFACE:  # with or without its entry point installed
            bus = LocalBus(channel=config.channel, can_filters=filters,
                           receive_own_messages=receive_own_messages, **kwargs)
        else:
            bus = can.Bus(
                interface=interface,
                channel=config.channel,
                can_filters=filters,
                receive_own_messages=receive_own_messages,
                ignore_config=True,
                **kwargs,
            )
    except (can.CanError, OSError, ImportError) as exc:
        raise BusUnavailableError(
            f"cannot open CAN bus {config.describe()}: {_one_line(exc) or type(exc).__name__}"
        ) from exc
    if filters and interface == "socketcan":
        # python-can binds the socket before it sets the kernel filter: whatever arrived in
        # between (on a busy bus, foreign frames) sits in the queue unfiltered. Drop it.
        while bus.recv(timeout=0.0) is not None:
            pass
    if config.emulate_bitrate:
        from .bitrate import BitrateBus
        from .clock import MonotonicClock

        return BitrateBus(bus, config.emulate_bitrate, clock if clock is not None else MonotonicClock(),  # type: ignore[return-value]
                          data_bitrate=config.emulate_data_bitrate)
    return bus

