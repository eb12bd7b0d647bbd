"""The plant's codec hot paths (Codec.sensor_encoder, Codec.command_decoder) give what Codec.encode and
Codec.decode give: the same payloads, frames, CRC verdicts, range verdicts and saturation counts."""

from __future__ import annotations

import can
import numpy as np

from hil_suspension.dbc import Axle, Codec, CommandFrame, Contract, SensorFrame


def _fields(msg: can.Message) -> tuple:
    return (msg.arbitration_id, msg.is_extended_id, msg.is_fd, msg.bitrate_switch, msg.dlc, bytes(msg.data), msg.is_rx,
            msg.channel, msg.timestamp, msg.is_remote_frame, msg.is_error_frame, msg.error_state_indicator)


def test_sensor_encoder_is_encode():
    rng = np.random.default_rng(5)
    for contract in (Contract.load(None), Contract.load_plain()):
        fast, slow = Codec(contract), Codec(contract)
        for axle in Axle:
            enc = fast.sensor_encoder(axle)
            for i in range(3000):
                stamp = int(rng.integers(1 << 30)) if contract.secured else None
                body, wheel = float(rng.normal(0, 25)), float(rng.normal(0, 250))  # some out of range
                f = SensorFrame(axle, int(rng.integers(16)), body if i % 50 else float("inf"), wheel, stamp)
                assert _fields(enc(f)) == _fields(slow.encode(f))
        assert fast.saturated == slow.saturated and sum(fast.saturated.values()) > 0


def test_command_decoder_is_decode():
    rng = np.random.default_rng(6)
    for contract in (Contract.load(None), Contract.load_plain()):
        codec = Codec(contract)
        dec = codec.command_decoder()
        for i in range(3000):
            msg = codec.encode(CommandFrame(int(rng.integers(16)), int(rng.integers(16)), float(rng.normal(0, 2000)),
                                            float(rng.normal(0, 2000))))
            if i % 3 == 0:
                msg.data[int(rng.integers(len(msg.data)))] ^= 1 << int(rng.integers(8))  # CRC or range broken
            frame, crc_ok, in_range = dec(msg)
            want = codec.decode(msg)
            assert (frame, crc_ok, in_range) == (want.frame, want.crc_ok, want.in_range)
        short = codec.encode(CommandFrame(1, 1, 0.0, 0.0))
        short.data, short.dlc = short.data[:-1], short.dlc - 1
        assert dec(short) is None  # decode judges it (a length error)
