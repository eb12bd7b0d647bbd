"""A node's SecOC layer on the contract: sign what it sends, verify what it receives, first.

:class:`SecOcGuard` holds one :class:`~hil_suspension.dbc.secoc.SecOcSender` per secured
message the node sends and one :class:`~hil_suspension.dbc.secoc.SecOcReceiver` per secured
message it receives (the DBC's senders and receivers), all on one key and one freshness store
(``<key>.<node>.fv``, kept beside the key, so a replay across a restart is refused as well).

A frame is signed last, just before it goes on the bus (after the E2E CRC and after any fault
the plant injects into what its software sends), and verified first, before any E2E or
estimator state sees it: a forged or replayed frame changes nothing but a rejection count.
Pure computing except :meth:`SecOcGuard.save` (the store's file).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import can

from .contract import Contract
from .trailer import SecOcLayout
from .freshness import FreshnessStore
from .secoc import KeyFileError, SecOcKey, SecOcReceiver, SecOcSender, SecOcStatus, load_key
from .wire import data_frame

__all__ = ["SecOcGuard", "REJECT_REASONS", "guard_for", "check_frame", "receiver_for"]

#: rejection reason of each refused status, as the nodes count them
REJECT_REASONS = {
    SecOcStatus.BAD_MAC: "secoc_bad_mac",
    SecOcStatus.REPLAYED: "secoc_replayed",
    SecOcStatus.OUT_OF_WINDOW: "secoc_out_of_window",
    SecOcStatus.BAD_LENGTH: "secoc_bad_length",
}


#: a node's receivers try this many FV ranges beyond the reconstructed one (SecOcReceiver's
#: ``verify_attempts``): a message follows its sender again after up to 4 * 256 - 1 frames lost (a
#: receiver that stalled about a second at 1 kHz), for up to 5 MACs per forged frame instead of 2
VERIFY_ATTEMPTS = 3


def receiver_for(key: SecOcKey | bytes, layout: SecOcLayout, freshness: FreshnessStore | int = 0,
                 verify_attempts: int = 0) -> SecOcReceiver:
    """The SecOC receiver of a secured message with ``layout``."""
    return SecOcReceiver(key, layout.data_id, layout.profile, freshness, payload_length=layout.authentic,
                         verify_attempts=verify_attempts)


def check_frame(layout: SecOcLayout, receiver: SecOcReceiver, msg: can.Message) -> SecOcStatus:
    """The SecOC status of ``msg``, a frame of a message with ``layout``: a remote, error, classical
    or wrong-length frame is BAD_LENGTH, padding outside the MAC that is not 0 BAD_MAC (it would be
    malleable), else what ``receiver`` says (whose state moves only on OK)."""
    data = bytes(msg.data) if msg.data is not None else b""
    if msg.is_remote_frame or msg.is_error_frame or not msg.is_fd or len(data) != layout.length:
        return SecOcStatus.BAD_LENGTH
    end = layout.secured_end
    if end < len(data) and any(data[end:]):
        return SecOcStatus.BAD_MAC
    return receiver.verify(data[:end] if end < len(data) else data)[0]


class SecOcGuard:
    """Signs the secured messages ``node`` sends and verifies those it receives.

    Parameters
    ----------
    contract
        The (secured) contract.
    node
        The DBC node this guard speaks for (``'PLANT'``, ``'ECU'``).
    key_path
        The key file (``hil keys new``; refused when others may read it).
    """

    def __init__(self, contract: Contract, node: str, key_path: str | Path) -> None:
        key = load_key(key_path)
        self.store = FreshnessStore.beside(key_path, node.lower())
        self._tx: dict[int, tuple[SecOcLayout, SecOcSender]] = {}
        self._rx: dict[int, tuple[SecOcLayout, SecOcReceiver]] = {}
        for name in contract.message_names:
            layout = contract.secoc(name)
            if layout is None:
                continue
            frame_id = contract.frame_id(name)
            if contract.sender(name) == node:
                self._tx[frame_id] = (layout, SecOcSender(key, layout.data_id, layout.profile, self.store))
            elif node in contract.receivers(name):
                self._rx[frame_id] = (layout, receiver_for(key, layout, self.store, VERIFY_ATTEMPTS))
        # per ID what a frame's signing and checking need, resolved once (they run per frame): the
        # frame length, the authentic PDU's end, the secured PDU's end, and the sender's trailer or
        # the receiver's verify
        self._signers = {i: (lay.length, lay.authentic, lay.secured_end, tx.trailer) for i, (lay, tx) in self._tx.items()}
        self._checkers = {i: (lay.length, lay.secured_end, rx.accept, rx.verify) for i, (lay, rx) in self._rx.items()}
        #: refused frames by reason (``secoc_bad_mac``, ``secoc_replayed``, ...)
        self.rejected: Counter[str] = Counter()

    def sign(self, msg: can.Message) -> can.Message:
        """``msg`` with its SecOC trailer filled in (unchanged when the node does not secure that ID)."""
        entry = self._signers.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id:
            return msg
        length, authentic, end, trailer = entry
        data = msg.data
        if len(data) != length or not msg.is_fd or msg.is_remote_frame:
            return msg  # a frame the contract cannot carry (a wrong-DLC fault): sent as it is, refused
        payload = bytes(data[:authentic])
        signed = bytearray(payload + trailer(payload) + data[end:] if end < length else payload + trailer(payload))
        return data_frame(msg.arbitration_id, signed, True, msg.dlc, msg.bitrate_switch)  # the sender's DLC and BRS

    def carries(self, msg: can.Message) -> bool:
        """Whether ``msg`` has the shape a signed frame of its ID needs (FD, the DBC length)."""
        entry = self._tx.get(msg.arbitration_id) or self._rx.get(msg.arbitration_id)
        if entry is None:
            return True
        return bool(msg.is_fd) and not msg.is_remote_frame and len(msg.data) == entry[0].length

    def secures(self, frame_id: int) -> bool:
        """Whether frames with ``frame_id`` reaching this node must be authenticated."""
        return frame_id in self._rx

    def verify(self, msg: can.Message) -> str | None:
        """``None`` when ``msg`` may go on to E2E (authentic, or not a secured message of this node),
        else the reason it is refused (counted in :attr:`rejected`). Receiver state moves only on
        an authentic frame."""
        entry = self._checkers.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id:
            return None
        length, end, accept, verify = entry
        data = msg.data
        # check_frame's tests, in its order, on a well-formed frame with no padding after the MAC at once
        if (end == length and not msg.is_remote_frame and not msg.is_error_frame and msg.is_fd and data is not None
                and len(data) == length):
            data = bytes(data)
            if accept(data):  # the usual frame (SecOcReceiver.accept: what verify says OK to)
                return None
            status = verify(data)[0]
        else:
            status = check_frame(*self._rx[msg.arbitration_id], msg)
        if status is SecOcStatus.OK:
            return None
        reason = REJECT_REASONS.get(status, f"secoc_{status.name.lower()}")
        self.rejected[reason] += 1
        return reason

    @property
    def resyncs(self) -> int:
        """Frames accepted after more lost frames than the truncated FV can follow (the receivers'
        ``verify_attempts``, :data:`VERIFY_ATTEMPTS`)."""
        return sum(rx.resyncs for _, rx in self._rx.values())

    def save(self) -> None:
        """Write the freshness values sent and accepted to the store's file (atomic)."""
        self.store.save()

    def close(self) -> None:
        """Save, and end the store's background writer (the node's shutdown)."""
        self.store.save()
        self.store.close()


def guard_for(contract: Contract, node: str, key_path: str | Path | None) -> SecOcGuard | None:
    """The SecOC layer of ``node`` on ``contract``: ``None`` for a contract without secured
    messages; a secured contract without a key is one error line."""
    if not contract.secured:
        return None
    if key_path is None:
        raise KeyFileError(f"the contract {contract.source} is secured (SecOC): give the node pair's key "
                           "file with --key FILE (hil keys new FILE), or run the plain contract (hil run --no-secoc)")
    return SecOcGuard(contract, node, key_path)
