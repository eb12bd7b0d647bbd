"""ISO-TP (ISO 15765-2) for the ECU's diagnostics: can-isotp's state machine on an injected clock.

:class:`ClockedTransport` is can-isotp's :class:`isotp.TransportLayerLogic` (the protocol, without
its thread) whose timers (flow-control and consecutive-frame time-outs, STmin) read the clock the
ECU is given, not ``time.perf_counter``: in lock-step the ECU's time is its cycle count times the
DBC cycle, so the diagnostics advance with the simulated loop and never with the machine's speed.
Frames go in through :meth:`ClockedTransport.feed` and come out of :attr:`ClockedTransport.outbox`.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from typing import Any

import can
import isotp
from isotp.tools import Timer

__all__ = ["ClockTimer", "ClockedTransport", "isotp_params"]

#: can-isotp logs each protocol error (counted in :attr:`ClockedTransport.errors` too): to this logger,
#: silent unless the application configures logging
LOGGER = "hil_suspension.ecu.diag.isotp"
logging.getLogger(LOGGER).addHandler(logging.NullHandler())


class ClockTimer(Timer):
    """can-isotp's timer on an injected clock (``clock()`` -> ns)."""

    def __init__(self, clock: Callable[[], int], timeout: float) -> None:
        self._clock = clock
        super().__init__(timeout)

    def start(self, timeout: float | None = None) -> None:
        if timeout is not None:
            self.set_timeout(timeout)
        self.start_time = self._clock()

    def elapsed_ns(self) -> int:
        return 0 if self.start_time is None else self._clock() - self.start_time

    def elapsed(self) -> float:
        return self.elapsed_ns() / 1e9


def isotp_params(transport: dict[str, Any]) -> dict[str, Any]:
    """can-isotp parameters from the diagnostics file's ``[transport]``: classical CAN, padded."""
    return {"stmin": int(transport["stmin_ms"]), "blocksize": int(transport["blocksize"]),
            "tx_data_length": 8, "tx_padding": int(transport["padding"]),
            "max_frame_size": int(transport["max_request"]), "can_fd": False, "logger_name": LOGGER}


class ClockedTransport(isotp.TransportLayerLogic):
    """One ISO-TP link (receive ID, transmit ID) of the ECU, fed frame by frame, on ``clock``."""

    def __init__(self, clock: Callable[[], int], rxid: int, txid: int, params: dict[str, Any]) -> None:
        self._clock = clock
        self._inbox: deque[isotp.CanMessage] = deque()
        #: frames to send, as python-can messages
        self.outbox: list[can.Message] = []
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=rxid, txid=txid)
        super().__init__(rxfn=self._rx, txfn=self._tx, address=address, params=params,
                         error_handler=self._error)
        self.timer_tx_stmin = ClockTimer(clock, 0)
        #: ISO-TP protocol errors seen (a wrong sequence number, a time-out, ...), by class name
        self.errors: dict[str, int] = {}

    def load_params(self) -> None:
        super().load_params()
        self.timer_rx_fc = ClockTimer(self._clock, float(self.params.rx_flowcontrol_timeout) / 1000)
        self.timer_rx_cf = ClockTimer(self._clock, float(self.params.rx_consecutive_frame_timeout) / 1000)

    def _start_rx_fc_timer(self) -> None:
        self.timer_rx_fc = ClockTimer(self._clock, float(self.params.rx_flowcontrol_timeout) / 1000)
        self.timer_rx_fc.start()

    def _start_rx_cf_timer(self) -> None:
        self.timer_rx_cf = ClockTimer(self._clock, float(self.params.rx_consecutive_frame_timeout) / 1000)
        self.timer_rx_cf.start()

    def _error(self, exc: Exception) -> None:
        name = type(exc).__name__
        self.errors[name] = self.errors.get(name, 0) + 1

    def _rx(self, timeout: float) -> isotp.CanMessage | None:
        return self._inbox.popleft() if self._inbox else None

    def _tx(self, m: isotp.CanMessage) -> None:
        self.outbox.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(m.data), dlc=m.dlc,
                                       is_extended_id=False, check=False))

    def feed(self, msg: can.Message) -> None:
        """A frame for this link's receive ID."""
        self._inbox.append(isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=msg.dlc, data=bytes(msg.data),
                                            extended_id=msg.is_extended_id, is_fd=msg.is_fd))

    def idle(self) -> bool:
        """Nothing received, being received or to send: :meth:`process` would do nothing."""
        return (not self._inbox and self.rx_state == self.RxState.IDLE and self.tx_state == self.TxState.IDLE
                and self.tx_queue.empty())

    def sending(self) -> bool:
        """Whether a message is queued or being sent."""
        return self.tx_state != self.TxState.IDLE or not self.tx_queue.empty()

    def take_outbox(self) -> list[can.Message]:
        out, self.outbox = self.outbox, []
        return out
