"""SecOC: the CMAC against RFC 4493, the secured PDU layout, freshness reconstruction, replay and
forgery refusal, persistence across restarts, key files and ``hil keys new``."""

from __future__ import annotations

import argparse
import json
import os
import stat

import pytest

pytest.importorskip("cryptography")

from hil_suspension.dbc.errors import HilError  # noqa: E402
from hil_suspension.dbc.freshness import FreshnessFileError, FreshnessStore  # noqa: E402
from hil_suspension.dbc.secoc import (  # noqa: E402
    KeyFileError, SecOcError, SecOcKey, SecOcProfile, SecOcReceiver,
    SecOcSender, SecOcStatus, authenticator, cmac_aes128, generate_key_file, load_key, reconstruct_fv)

KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")  # RFC 4493's example key
DATA_ID = 0x0123
OK, BAD_MAC, REPLAYED, OUT_OF_WINDOW, BAD_LENGTH = (SecOcStatus.OK, SecOcStatus.BAD_MAC, SecOcStatus.REPLAYED,
                                                   SecOcStatus.OUT_OF_WINDOW, SecOcStatus.BAD_LENGTH)

# RFC 4493 section 4: AES-128-CMAC examples 1..4 (message lengths 0, 16, 40 and 64 bytes)
RFC4493_MESSAGE = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172a" "ae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52ef" "f69f2445df4f9b17ad2b417be66c3710")
RFC4493 = [
    (0, "bb1d6929e95937287fa37d129b756746"),
    (16, "070a16b46b4d4144f79bdd9dd04a287c"),
    (40, "dfa66747de9ae63030ca32611497c827"),
    (64, "51f0bebf7e3b9d92fc49741779363cfe"),
]


def pair(profile: SecOcProfile | None = None, **kwargs) -> tuple[SecOcSender, SecOcReceiver]:
    profile = profile or SecOcProfile()
    return SecOcSender(KEY, DATA_ID, profile), SecOcReceiver(KEY, DATA_ID, profile, **kwargs)


@pytest.mark.parametrize(("length", "mac"), RFC4493)
def test_cmac_is_rfc4493_aes128_cmac(length, mac):
    assert cmac_aes128(KEY, RFC4493_MESSAGE[:length]).hex() == mac


def test_the_mac_is_the_truncated_cmac_over_data_id_payload_and_the_full_freshness_value():
    payload, fv = b"\x10\x20\x30", 0x0102030405060708
    full = cmac_aes128(KEY, b"\x01\x23" + payload + bytes.fromhex("0102030405060708"))
    assert authenticator(KEY, DATA_ID, payload, fv) == full[:3]  # 24 most significant bits
    assert authenticator(KEY, DATA_ID, payload, fv, mac_bits=128) == full
    tx = SecOcSender(KEY, DATA_ID, SecOcProfile(), freshness=fv - 1)
    pdu = tx.protect(payload)
    assert pdu == payload + b"\x08" + full[:3]  # Authentic PDU || FV's 8 least significant bits || MAC
    wide = SecOcSender(KEY, DATA_ID, SecOcProfile(mac_bits=64, fv_bits=12), freshness=fv - 1).protect(payload)
    assert wide == payload + b"\x07\x08" + full[:8]  # 12 FV bits right-aligned in two bytes


@pytest.mark.parametrize("kwargs", [dict(mac_bits=16), dict(mac_bits=28), dict(mac_bits=136), dict(fv_bits=7),
                                    dict(fv_bits=65), dict(window=0), dict(window=256), dict(mac_bits=True)])
def test_profile_lengths_are_checked(kwargs):
    with pytest.raises(SecOcError):
        SecOcProfile(**kwargs)


def test_profile_bounds_are_allowed():
    assert SecOcProfile(mac_bits=128, fv_bits=64, window=2**40).trailer_bytes == 24
    assert SecOcProfile().trailer_bytes == 4


@pytest.mark.parametrize("payload", [b"", b"\x00", b"\x01\x02\x03\x04", bytes(range(60))])
def test_round_trip(payload):
    tx, rx = pair()
    for i in range(1, 4):
        status, out = rx.verify(tx.protect(payload))
        assert (status, out) == (OK, payload)
        assert rx.latest == tx.freshness == i


@pytest.mark.parametrize("profile", [SecOcProfile(), SecOcProfile(mac_bits=32, fv_bits=12), SecOcProfile(fv_bits=64)])
def test_one_flipped_bit_anywhere_is_bad_mac_and_changes_nothing(profile):
    tx, rx = pair(profile)
    rx.verify(tx.protect(b"\x00\x00\x00\x00"))
    pdu = tx.protect(b"\x11\x22\x33\x44")
    for bit in range(8 * len(pdu)):
        bad = bytearray(pdu)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert rx.verify(bytes(bad)) == (BAD_MAC, None), bit
        assert rx.latest == 1
    assert rx.verify(pdu) == (OK, b"\x11\x22\x33\x44")


def test_wrong_key_or_data_id_is_bad_mac():
    pdu = SecOcSender(KEY, DATA_ID).protect(b"abcd")
    assert SecOcReceiver(bytes(16), DATA_ID).verify(pdu)[0] is BAD_MAC
    assert SecOcReceiver(KEY, DATA_ID + 1).verify(pdu)[0] is BAD_MAC
    assert SecOcReceiver(KEY, DATA_ID).verify(pdu)[0] is OK


def test_replayed_pdus_are_refused():
    tx, rx = pair()
    pdus = [tx.protect(bytes([i]) * 4) for i in range(10)]
    for pdu in pdus:
        assert rx.verify(pdu)[0] is OK
    for pdu in pdus:  # the last one, and older ones
        assert rx.verify(pdu) == (REPLAYED, None)
    assert SecOcStatus.STALE is REPLAYED and not REPLAYED.usable
    assert rx.latest == 10
    assert rx.verify(tx.protect(b"next"))[0] is OK


def test_full_freshness_value_profile_refuses_replays_and_far_jumps():
    profile = SecOcProfile(fv_bits=64, window=100)
    tx, rx = pair(profile)
    first = tx.protect(b"a")
    assert rx.verify(first)[0] is OK
    assert rx.verify(first)[0] is REPLAYED
    far = SecOcSender(KEY, DATA_ID, profile, freshness=500).protect(b"b")
    assert rx.verify(far)[0] is OUT_OF_WINDOW and rx.latest == 1
    assert rx.verify(tx.protect(b"c"))[0] is OK


def test_the_truncated_counter_wraps_and_keeps_verifying():
    tx, rx = pair()
    for i in range(3 * 256 + 7):
        status, _ = rx.verify(tx.protect(i.to_bytes(4, "big")))
        assert status is OK, i
    assert rx.latest == 3 * 256 + 7


def test_freshness_value_construction():
    # latest 0x1234: received LSBs above the latest's keep its MSBs, others take MSBs + 1
    assert reconstruct_fv(0x1234, 0x35, 8) == 0x1235
    assert reconstruct_fv(0x1234, 0x34, 8) == 0x1334
    assert reconstruct_fv(0x1234, 0x00, 8) == 0x1300
    assert reconstruct_fv(0x12FF, 0x00, 8) == 0x1300
    assert reconstruct_fv(7, 3, 64) == 3


def test_a_forged_frame_with_a_valid_looking_freshness_value_moves_nothing():
    tx, rx = pair()
    for _ in range(5):
        rx.verify(tx.protect(b"\x00" * 4))
    genuine = tx.protect(b"\x01\x02\x03\x04")
    fv_field = genuine[4:5]  # the very FV the next genuine frame carries
    for forged in (b"\x09\x09\x09\x09" + fv_field + b"\x00\x00\x00",
                   b"\x09\x09\x09\x09" + fv_field + genuine[5:],  # genuine MAC, other payload
                   genuine[:4] + bytes([fv_field[0] + 50]) + genuine[5:]):  # a jump inside the window
        assert rx.verify(forged) == (BAD_MAC, None)
        assert rx.latest == 5
    assert rx.verify(genuine) == (OK, b"\x01\x02\x03\x04")


def test_a_gap_within_the_window_is_accepted_beyond_it_refused():
    tx, rx = pair(SecOcProfile(window=16))
    assert rx.verify(tx.protect(b"x"))[0] is OK
    for _ in range(15):  # 15 lost: the next is 16 ahead
        tx.protect(b"lost")
    assert rx.verify(tx.protect(b"y")) == (OK, b"y") and rx.latest == 17
    for _ in range(16):  # 16 lost: 17 ahead
        tx.protect(b"lost")
    late = tx.protect(b"z")
    assert rx.verify(late) == (OUT_OF_WINDOW, None) and rx.latest == 17
    # the default window (255) follows up to 254 lost frames of an 8-bit FV
    tx, rx = pair()
    for _ in range(254):
        tx.protect(b"lost")
    assert rx.verify(tx.protect(b"w"))[0] is OK


def test_more_lost_frames_than_the_truncated_freshness_value_can_tell_are_refused():
    tx, rx = pair()
    for _ in range(300):
        tx.protect(b"lost")
    assert rx.verify(tx.protect(b"v"))[0] is BAD_MAC and rx.latest == 0


@pytest.mark.parametrize("attempts", [1, 3])
def test_verify_attempts_follow_a_sender_after_more_lost_frames_than_the_fv_can_tell(attempts):
    """(attempts + 1) * 256 - 1 lost frames are followed again; one more are not; a forged frame
    (random MAC, or a genuine MAC over another payload) still moves nothing."""
    from hil_suspension.dbc.secoc import cmac_aes128

    tx, rx = pair(verify_attempts=attempts)
    assert rx.verify(tx.protect(b"a"))[0] is OK
    lost = (attempts + 1) * 256 - 1
    for _ in range(lost):
        tx.protect(b"lost")
    genuine = tx.protect(b"b")
    assert rx.verify(b"c" + genuine[1:]) == (BAD_MAC, None) and rx.latest == 1  # another payload, its MAC
    assert rx.verify(genuine[:-3] + bytes(3)) == (BAD_MAC, None) and rx.resyncs == 0
    assert rx.verify(genuine) == (OK, b"b") and rx.latest == lost + 2 and rx.resyncs == 1
    assert rx.verify(genuine) == (REPLAYED, None)
    assert rx.verify(tx.protect(b"c")) == (OK, b"c") and rx.resyncs == 1  # in step again
    for _ in range(lost + 1):  # one more than the attempts reach
        tx.protect(b"lost")
    assert rx.verify(tx.protect(b"d"))[0] is BAD_MAC and rx.latest == lost + 3
    # the MAC really is over the reconstructed full FV (an independent CMAC)
    assert genuine[-3:] == cmac_aes128(KEY, DATA_ID.to_bytes(2, "big") + b"b" + (lost + 2).to_bytes(8, "big"))[:3]


def test_a_nodes_guard_follows_its_sender_after_a_stall(tmp_path):
    from hil_suspension.dbc import Codec, CommandFrame, Contract
    from hil_suspension.dbc.guard import VERIFY_ATTEMPTS, SecOcGuard
    from hil_suspension.dbc.secoc import generate_key_file

    key = generate_key_file(tmp_path / "k.key")
    contract = Contract.load()
    ecu, plant = SecOcGuard(contract, "ECU", key), SecOcGuard(contract, "PLANT", key)
    codec = Codec(contract)
    cmd = [ecu.sign(codec.encode(CommandFrame(k & 0xF, 0, 0.0, 0.0))) for k in range(VERIFY_ATTEMPTS * 256 + 200)]
    assert plant.verify(cmd[0]) is None
    assert plant.verify(cmd[-1]) is None and plant.resyncs == 1  # 3 * 256 + 198 lost between them
    ecu.close()
    plant.close()


def test_bad_lengths():
    tx, rx = pair(payload_length=4)
    pdu = tx.protect(b"1234")
    assert rx.verify(pdu[:3]) == (BAD_LENGTH, None)
    assert rx.verify(pdu + b"\x00")[0] is BAD_LENGTH
    assert rx.verify(SecOcSender(KEY, DATA_ID).protect(b"12345"))[0] is BAD_LENGTH
    assert rx.verify(pdu)[0] is OK
    assert SecOcReceiver(KEY, DATA_ID).verify(b"")[0] is BAD_LENGTH


def test_data_id_and_key_are_checked():
    with pytest.raises(SecOcError):
        SecOcSender(KEY, 0x10000)
    with pytest.raises(SecOcError):
        SecOcSender(KEY[:15], DATA_ID)
    with pytest.raises(SecOcError):
        SecOcSender(KEY, DATA_ID, freshness=-1)
    with pytest.raises(SecOcError, match="exhausted"):
        SecOcSender(KEY, DATA_ID, freshness=2**64 - 1).protect(b"")


# -- persistence ------------------------------------------------------------------------------


def test_a_restart_refuses_the_replay_and_the_sender_resumes_above(tmp_path):
    key_path = generate_key_file(tmp_path / "secoc.key")
    tx_store = FreshnessStore.beside(key_path, "sender", reserve=8)
    rx_store = FreshnessStore.beside(key_path, "receiver")
    tx = SecOcSender(load_key(key_path), DATA_ID, freshness=tx_store)
    rx = SecOcReceiver(load_key(key_path), DATA_ID, freshness=rx_store)
    old = [tx.protect(bytes([i])) for i in range(20)]
    assert all(rx.verify(p)[0] is OK for p in old)
    rx_store.save()  # the receiver's state as of now; the sender's store needs no save
    used = {rx.latest}

    # "restart": new objects from the same files, the process's memory gone
    tx = SecOcSender(load_key(key_path), DATA_ID, freshness=FreshnessStore.beside(key_path, "sender", reserve=8))
    rx = SecOcReceiver(load_key(key_path), DATA_ID, freshness=FreshnessStore.beside(key_path, "receiver"))
    assert rx.latest == 20 and tx.freshness >= 20
    for pdu in old:
        assert rx.verify(pdu) == (REPLAYED, None)
        assert rx.latest == 20
    new = tx.protect(b"new")
    assert tx.freshness > 20 and tx.freshness not in used
    assert rx.verify(new) == (OK, b"new")


def test_the_sender_never_reuses_a_value_across_crashes(tmp_path):
    path = tmp_path / "tx.fv"
    seen: list[int] = []
    for frames in (0, 1, 7, 8, 9, 3, 30, 0, 2):  # crash after each run: no save() ever called
        tx = SecOcSender(KEY, DATA_ID, freshness=FreshnessStore(path, reserve=8))
        for _ in range(frames):
            tx.protect(b"")
            seen.append(tx.freshness)
    assert seen == sorted(set(seen))  # strictly increasing, so never reused
    store = FreshnessStore(path, reserve=8)
    assert store.sender_start(DATA_ID) >= seen[-1]
    assert store.sender_start(DATA_ID) - seen[-1] < 12  # a restart skips less than 1.5 reserves (prefetch)


@pytest.mark.parametrize("prefetch, writes, bound", [(False, 3, 24), (True, 4, 32)])
def test_the_store_writes_once_per_reserve_and_atomically(tmp_path, prefetch, writes, bound):
    # without prefetch: a blocking write at 1, 9, 17; with it the first is blocking and the next
    # ones (to 16, 24, 32) start in the background at 5, 13, 21, half-way through each reservation
    path = tmp_path / "tx.fv"
    store = FreshnessStore(path, reserve=8, prefetch=prefetch)
    tx = SecOcSender(KEY, DATA_ID, freshness=store)
    for _ in range(24):
        tx.protect(b"")
    store._join()
    assert store.writes == writes
    assert json.loads(path.read_text()) == {"version": 1, "tx": {str(DATA_ID): bound}, "rx": {}}
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tx.fv"]  # no temporary file left


def test_one_prefetch_extends_every_data_id_so_interleaved_senders_never_wait(tmp_path):
    # a node sends several secured messages at the same rate: they reach half of their reservations
    # together, and one background write must cover them all (a prefetch for one DataID only left the
    # others to block on an fsync at their bounds, once per reserve per DataID, in the loop's thread)
    ids = (0x0100, 0x0101, 0x0110, 0x0200)
    store = FreshnessStore(tmp_path / "tx.fv", reserve=8)
    senders = [SecOcSender(KEY, d, freshness=store) for d in ids]
    for _ in range(60):
        for tx in senders:
            tx.protect(b"")
    store._join()
    assert store.waits == len(ids)  # the first frame of each DataID only, nothing after
    restarted = FreshnessStore(tmp_path / "tx.fv", reserve=8)
    for d in ids:  # still at most 1.5 reserves skipped on a restart, for every DataID
        assert 60 <= restarted.sender_start(d) < 60 + 12


def test_a_sender_whose_prefetch_finished_early_never_waits(tmp_path):
    # each background reservation done before the sender reaches its old bound (a fast disk, a slow
    # sender): the finished writer must not keep the next prefetch from starting
    store = FreshnessStore(tmp_path / "tx.fv", reserve=8)
    tx = SecOcSender(KEY, DATA_ID, freshness=store)
    for _ in range(200):
        tx.protect(b"")
        store._wait_idle()  # the write is done; the store itself has not looked yet
    assert store.waits == 1  # the first frame only
    assert store.writes == 1 + len(range(5, 201, 8))  # then one ahead of time at 5, 13, 21, ... (every 8)


def test_two_senders_of_one_data_id_in_one_store_cannot_reuse_values(tmp_path):
    store = FreshnessStore(tmp_path / "tx.fv")
    a = SecOcSender(KEY, DATA_ID, freshness=store)
    b = SecOcSender(KEY, DATA_ID, freshness=store)
    a.protect(b"")
    with pytest.raises(SecOcError, match="already used"):
        b.protect(b"")


@pytest.mark.parametrize("text", ["", "{", "[]", '{"version": 2, "tx": {}, "rx": {}}', '{"version": 1}',
                                  '{"version": 1, "tx": {"x": 1}, "rx": {}}',
                                  '{"version": 1, "tx": {"1": -1}, "rx": {}}', '{"version": 1, "tx": {"1": 1.5}, "rx": {}}',
                                  '{"version": 1, "tx": {}, "rx": {"1": true}}', '{"version": 1, "tx": {"65536": 1}, "rx": {}}'])
def test_a_malformed_store_is_one_error(tmp_path, text):
    path = tmp_path / "bad.fv"
    path.write_text(text)
    with pytest.raises(FreshnessFileError, match="malformed"):
        FreshnessStore(path)


# -- key files ---------------------------------------------------------------------------------


def test_generate_and_load_a_key_file(tmp_path):
    path = generate_key_file(tmp_path / "k")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    text = path.read_text()
    assert len(text) == 33 and text.endswith("\n") and int(text, 16) >= 0
    key = load_key(path)
    assert key == SecOcKey(bytes.fromhex(text))
    assert generate_key_file(tmp_path / "k2").read_text() != text  # random


def test_a_key_file_is_never_overwritten(tmp_path):
    path = tmp_path / "k"
    path.write_text("precious")
    with pytest.raises(KeyFileError, match="already exists"):
        generate_key_file(path)
    assert path.read_text() == "precious"


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o602, 0o644, 0o660, 0o666])
def test_a_key_file_open_to_group_or_others_is_refused(tmp_path, mode):
    path = generate_key_file(tmp_path / "k")
    os.chmod(path, mode)
    with pytest.raises(KeyFileError) as err:
        load_key(path)
    message = str(err.value)
    assert f"{mode:04o}" in message and "chmod 600" in message and "\n" not in message
    assert isinstance(err.value, HilError)


def test_missing_and_malformed_key_files_are_one_error_line_without_the_content(tmp_path):
    with pytest.raises(KeyFileError, match="not found"):
        load_key(tmp_path / "nope")
    for content in ("", "00" * 15, "00" * 17, "zz" * 16, "00" * 16 + "\nextra"):
        path = tmp_path / "bad"
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
        os.write(fd, content.encode())
        os.close(fd)
        with pytest.raises(KeyFileError, match="malformed") as err:
            load_key(path)
        assert "\n" not in str(err.value) and (not content or content.strip() not in str(err.value))
    os.mkdir(tmp_path / "dir", 0o700)
    with pytest.raises(KeyFileError):
        load_key(tmp_path / "dir")


def test_keys_never_appear_in_repr_or_str(tmp_path):
    path = generate_key_file(tmp_path / "k")
    hex_key = path.read_text().strip()
    key = load_key(path)
    store = FreshnessStore(tmp_path / "fv")
    objects = [key, SecOcSender(key, DATA_ID, freshness=store), SecOcReceiver(key, DATA_ID), store,
               SecOcSender(KEY, DATA_ID)]
    for obj in objects:
        for text in (repr(obj), str(obj)):
            assert hex_key not in text.lower() and KEY.hex() not in text.lower()
            assert repr(bytes.fromhex(hex_key)) not in text and repr(KEY) not in text
    with pytest.raises(TypeError):
        import pickle
        pickle.dumps(key)


def test_hil_keys_new_prints_the_path(tmp_path, capsys):
    from hil_suspension.cli import keys

    parser = argparse.ArgumentParser(prog="hil")
    keys.add_parser(parser.add_subparsers(dest="command"))
    path = tmp_path / "node.key"
    args = parser.parse_args(["keys", "new", str(path)])
    assert args.func(args) == 0
    assert capsys.readouterr().out == f"{path}\n"
    assert load_key(path)
    with pytest.raises(KeyFileError):
        args.func(args)


def test_hil_keys_new_through_the_hil_command(tmp_path, capsys):
    from hil_suspension import cli

    if "keys" not in cli.SUBCOMMANDS:
        pytest.skip("'keys' not yet in hil_suspension.cli.SUBCOMMANDS")
    path = tmp_path / "node.key"
    assert cli.main(["keys", "new", str(path)]) == 0
    assert capsys.readouterr().out == f"{path}\n"
    assert cli.main(["keys", "new", str(path)]) == 2
    assert capsys.readouterr().err.startswith(f"error: key file {path} already exists")


def test_the_benchmark_reports():
    from hil_suspension.benchmarks.secoc import bench_secoc, format_secoc

    rep = bench_secoc(n=200, forgeries=256)
    assert rep["all_genuine_ok"] and rep["receiver_state_kept"]
    assert rep["protect_us"]["mean_us"] > 0 and rep["verify_us"]["mean_us"] > 0
    assert len(format_secoc(rep)) == 5


# -- the node-level layer on the secured contract (dbc.guard) --------------------------------


def _pair(tmp_path):
    from hil_suspension.dbc import Codec, Contract
    from hil_suspension.dbc.guard import SecOcGuard

    contract = Contract.load()
    key = generate_key_file(tmp_path / "pair.key")
    return Codec(contract), SecOcGuard(contract, "PLANT", key), SecOcGuard(contract, "ECU", key), key


def test_the_guard_signs_what_its_node_sends_and_verifies_what_it_receives(tmp_path):
    from hil_suspension.dbc import Axle, SensorFrame

    codec, plant, ecu, _ = _pair(tmp_path)
    msg = plant.sign(codec.encode(SensorFrame(Axle.FRONT, 1, 0.5, -1.0)))
    assert msg.is_fd and len(msg.data) == 12 and any(msg.data[8:12])  # FV and MAC after the 8-byte authentic PDU
    assert ecu.verify(msg) is None  # authentic: on to E2E
    assert codec.decode(msg).crc_ok  # the CRC covers the authentic PDU only
    assert ecu.verify(msg) == "secoc_replayed"  # the same frame again
    assert ecu.sign(msg) is msg  # the ECU does not send SENS_FRONT: left alone
    assert plant.verify(msg) is None  # nor does the plant receive it: not its to check


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: bytearray(m.data[:5]) + bytes(7), "secoc_bad_mac"),          # a payload byte changed
    (lambda m: bytearray(m.data[:11]) + b"\x01", "secoc_bad_mac"),          # the MAC's last byte
    (lambda m: bytearray(m.data[:9]) + bytes([m.data[9] ^ 1]) + bytes(2), "secoc_bad_mac"),  # one MAC bit
])
def test_a_changed_frame_is_refused_and_changes_nothing(tmp_path, mutate, reason):
    import can

    from hil_suspension.dbc import Axle, SensorFrame

    codec, plant, ecu, _ = _pair(tmp_path)
    genuine = plant.sign(codec.encode(SensorFrame(Axle.FRONT, 1, 0.5, -1.0)))
    forged = can.Message(arbitration_id=genuine.arbitration_id, is_extended_id=False, dlc=12,
                         data=bytes(mutate(genuine)), is_fd=True, bitrate_switch=True)
    assert ecu.verify(forged) == reason
    assert ecu.verify(genuine) is None  # the forged one moved no state
    assert ecu.rejected == {reason: 1}


def test_classical_remote_and_short_frames_on_a_secured_id_are_refused(tmp_path):
    import can

    from hil_suspension.dbc import CommandFrame

    codec, plant, ecu, _ = _pair(tmp_path)
    cmd = ecu.sign(codec.encode(CommandFrame(1, 1, 100.0, -100.0)))
    for msg in (can.Message(arbitration_id=cmd.arbitration_id, is_extended_id=False, dlc=8, data=cmd.data[:8]),
                can.Message(arbitration_id=cmd.arbitration_id, is_extended_id=False, is_remote_frame=True, dlc=0),
                can.Message(arbitration_id=cmd.arbitration_id, is_extended_id=False, dlc=8, data=cmd.data[:8],
                            is_fd=True)):
        assert plant.verify(msg) == "secoc_bad_length"
    assert plant.verify(cmd) is None


def test_a_replay_across_a_restart_is_refused_when_the_freshness_was_saved(tmp_path):
    from hil_suspension.dbc import Axle, Contract, SensorFrame
    from hil_suspension.dbc.guard import SecOcGuard

    codec, plant, ecu, key = _pair(tmp_path)
    first = [plant.sign(codec.encode(SensorFrame(Axle.REAR, k & 0xF, 0.1, 0.2))) for k in range(5)]
    assert [ecu.verify(m) for m in first] == [None] * 5
    plant.save()
    ecu.save()
    # both restart on the same key file: the sender goes on above what it used, the receiver refuses the old
    plant2, ecu2 = SecOcGuard(Contract.load(), "PLANT", key), SecOcGuard(Contract.load(), "ECU", key)
    reasons = [ecu2.verify(m) for m in first]
    assert None not in reasons and set(reasons) <= {"secoc_replayed", "secoc_bad_mac"}, reasons
    fresh = plant2.sign(codec.encode(SensorFrame(Axle.REAR, 5, 0.1, 0.2)))
    assert ecu2.verify(fresh) is None


def test_a_secured_contract_without_a_key_is_one_error_line():
    from hil_suspension.dbc import Contract
    from hil_suspension.dbc.guard import guard_for
    from hil_suspension.dbc.secoc import KeyFileError

    assert guard_for(Contract.load_plain(), "ECU", None) is None
    with pytest.raises(KeyFileError, match=r"is secured \(SecOC\): give the node pair's key file with --key FILE"):
        guard_for(Contract.load(), "ECU", None)
