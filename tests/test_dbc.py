"""Tests of the wire contract: the DBC, E2E Profile 2, the typed codec.

Expected bytes are computed here independently of ``dbc`` (struct packing and a
bitwise CRC8H2F), so a change in the DBC or the codec shows as a golden-table diff.

The codec tests run on both packaged contracts: the plain one (``suspension-plain.dbc``,
classical CAN, E2E only) with the golden bytes as they are, and the secured one
(``suspension.dbc``): its secured messages are 12-byte CAN FD frames whose first bytes are the
plain contract's (the authentic PDU, E2E over it only), then the SecOC trailer as the codec
encodes it before a node signs it (FV 0, MAC 0) and zero padding.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import can
import cantools
import pytest
from cantools.autosar import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_suspension.dbc import (
    PACKAGED_DBC,
    Axle,
    Codec,
    CommandFrame,
    Contract,
    DbcError,
    Decoded,
    E2EReceiver,
    E2ESender,
    E2EStatus,
    EcuMode,
    FaultFlag,
    FrameError,
    FrameValueError,
    HeightFrame,
    HilError,
    LengthError,
    SensorFrame,
    StatusFrame,
    TruthFrame,
    UnknownFrameError,
    crc_ok,
    profile2_crc,
    protect,
)
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.dbc.frames import StepEndFrame

DBC_PATH = Path(__file__).resolve().parent.parent / "dbc" / "suspension.dbc"
PLAIN_DBC_PATH = DBC_PATH.with_name("suspension-plain.dbc")

# What the contract is expected to say (stated here on purpose, the code reads it from the DBC).
EXPECTED_IDS = {
    "SENS_FRONT": 0x100,
    "SENS_REAR": 0x101,
    "SENS_HEIGHT": 0x110,
    "ACT_CMD": 0x200,
    "ECU_STATUS": 0x300,
    "PLANT_TRUTH_F": 0x7F0,
    "PLANT_TRUTH_R": 0x7F1,
    # UDS over ISO-TP (on event): functional request, physical request, response
    "DIAG_REQ_FUNC": 0x7DF,
    "DIAG_REQ_PHYS": 0x7E0,
    "DIAG_RESP": 0x7E8,
}
EXPECTED_CYCLE_S = {
    "SENS_FRONT": 0.001,
    "SENS_REAR": 0.001,
    "SENS_HEIGHT": 0.010,
    "ACT_CMD": 0.001,
    "ECU_STATUS": 0.010,
    "PLANT_TRUTH_F": 0.010,
    "PLANT_TRUTH_R": 0.010,
    "DIAG_REQ_FUNC": 0.0,
    "DIAG_REQ_PHYS": 0.0,
    "DIAG_RESP": 0.0,
}
EXPECTED_DATA_IDS = {
    "SENS_FRONT": tuple(range(16, 32)),
    "SENS_REAR": tuple(range(32, 48)),
    "SENS_HEIGHT": tuple(range(48, 64)),
    "ACT_CMD": tuple(range(64, 80)),
    "ECU_STATUS": tuple(range(80, 96)),
}
# The secured contract: the same messages (the E2E-protected ones secured, as CAN FD frames) and STEP_END.
STEP_END_ID = 0x102
EXPECTED_SECURED_IDS = {**EXPECTED_IDS, "STEP_END": STEP_END_ID}
SECURED_MESSAGES = ("SENS_FRONT", "SENS_REAR", "SENS_HEIGHT", "ACT_CMD", "ECU_STATUS")
#: per secured message: SecOCDataID, authentic PDU length (the plain frame; the sensor frames' with
#: their 2-byte sample stamp), secured frame length
EXPECTED_SECOC = {
    "SENS_FRONT": (0x100, 8, 12),
    "SENS_REAR": (0x101, 8, 12),
    "SENS_HEIGHT": (0x110, 6, 12),
    "ACT_CMD": (0x200, 6, 12),
    "ECU_STATUS": (0x300, 8, 12),
    "STEP_END": (STEP_END_ID, 1, 8),
}
#: the secured messages whose authentic PDU ends with a 16-bit sample stamp (bytes 6..7)
STAMPED = ("SENS_FRONT", "SENS_REAR")
CONTRACTS = ["plain", "secured"]
DBC_FILES = [pytest.param(PLAIN_DBC_PATH, id="plain"), pytest.param(DBC_PATH, id="secured")]


def load_contract(which: str) -> Contract:
    return Contract.load_plain() if which == "plain" else Contract.load()


def expected_ids(contract: Contract) -> dict[str, int]:
    return EXPECTED_SECURED_IDS if contract.secured else EXPECTED_IDS


def name_of(contract: Contract, frame_id: int) -> str:
    return next(n for n in contract.message_names if contract.frame_id(n) == frame_id)


def on_contract(contract: Contract, frame_id: int, plain: bytes) -> bytes:
    """The bytes a frame of the plain contract has on ``contract``: on the secured one a secured
    message's plain bytes (its authentic PDU) are followed by the trailer, unsigned (FV 0, MAC 0),
    and padding (0) up to the FD frame length. A sensor frame's authentic PDU there also carries
    its sample stamp (``SNA``, 0xFFFF, for a frame without one), so its E2E CRC covers 2 more bytes."""
    name = name_of(contract, frame_id)
    if contract.secured and name in STAMPED and len(plain) == 6:
        plain = with_p02_crc(plain + b"\xff\xff", contract.data_id_list(name)[plain[1] & 0x0F])
    return plain + bytes(contract.dlc(name) - len(plain))


def frame_on(contract: Contract, frame_id: int, data: bytes) -> can.Message:
    """A data frame with ``frame_id`` in the format ``contract`` gives the message (classical or CAN FD)."""
    fd = contract.is_fd(name_of(contract, frame_id))
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data, is_fd=fd, bitrate_switch=fd)


def like(msg: can.Message, data: bytes, **kw) -> can.Message:
    """A frame with ``msg``'s format (classical or CAN FD) carrying ``data``."""
    kw.setdefault("arbitration_id", msg.arbitration_id)
    return can.Message(is_extended_id=False, data=data, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, **kw)


def crc8h2f(data: bytes) -> int:
    """Independent bitwise CRC8H2F: poly 0x2F, init 0xFF, xorout 0xFF, not reflected."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def with_p02_crc(payload: bytes, data_id: int) -> bytes:
    """Independent Profile 2 protection: byte 0 = CRC8H2F(payload[1:] + data_id)."""
    return bytes([crc8h2f(payload[1:] + bytes([data_id]))]) + payload[1:]


@pytest.fixture(scope="module", params=CONTRACTS)
def contract(request) -> Contract:
    return load_contract(request.param)


@pytest.fixture(scope="module")
def plain() -> Contract:
    return Contract.load_plain()


@pytest.fixture(scope="module")
def secured() -> Contract:
    return Contract.load()


@pytest.fixture()
def codec(contract: Contract) -> Codec:
    return Codec(contract)


@pytest.fixture(scope="module")
def shared_codec(contract: Contract) -> Codec:
    """A codec kept across hypothesis examples (decode is stateless)."""
    return Codec(contract)


# --------------------------------------------------------------------------- CRC8H2F

# AUTOSAR SWS CRC Library, CRC8H2F check values.
CRC8H2F_VECTORS = [
    ("00 00 00 00", 0x12),
    ("F2 01 83", 0xC2),
    ("0F AA 00 55", 0xC6),
    ("00 FF 55 11", 0x77),
    ("33 22 55 AA BB CC DD EE FF", 0x11),
    ("92 6B 55", 0x33),
    ("FF FF FF FF", 0x6C),
]


@pytest.mark.parametrize(("hexdata", "expected"), CRC8H2F_VECTORS)
def test_crc8h2f_autosar_check_values(hexdata: str, expected: int) -> None:
    data = bytes.fromhex(hexdata)
    assert crc8h2f(data) == expected
    # cantools computes CRC8H2F(payload[1:] + data_id): put a dummy byte 0 in front, the last byte as data id.
    assert compute_profile2_crc(b"\x00" + data[:-1], data[-1]) == expected
    # and the same through our helper, using a DataIDList that maps the counter nibble to the last byte
    payload = b"\x00" + data[:-1]
    if len(payload) >= 2:
        ids = [data[-1]] * 16
        assert profile2_crc(payload, ids) == expected


def test_crc8h2f_standard_check_value() -> None:
    assert crc8h2f(b"123456789") == 0xDF


def test_crc_matches_cantools_internal_helper() -> None:
    crccheck = pytest.importorskip("crccheck")
    for hexdata, expected in CRC8H2F_VECTORS:
        assert crccheck.crc.Crc8Autosar().calc(bytes.fromhex(hexdata)) == expected


@settings(max_examples=200, deadline=None)
@given(payload=st.binary(min_size=2, max_size=8), ids=st.lists(st.integers(0, 255), min_size=16, max_size=16))
def test_profile2_crc_equals_independent(payload: bytes, ids: list[int]) -> None:
    data_id = ids[payload[1] & 0x0F]
    assert profile2_crc(payload, ids) == crc8h2f(payload[1:] + bytes([data_id]))
    protected = protect(payload, ids)
    assert protected == with_p02_crc(payload, data_id)
    assert crc_ok(protected, ids)


# --------------------------------------------------------------------------- the DBC


@pytest.mark.parametrize("path", DBC_FILES)
def test_dbc_loads_strict_and_matches_expected_layout(path: Path) -> None:
    db = cantools.database.load_file(str(path), strict=True)
    secured = path == DBC_PATH
    assert {m.name: m.frame_id for m in db.messages} == (EXPECTED_SECURED_IDS if secured else EXPECTED_IDS)
    assert {n.name for n in db.nodes} == {"PLANT", "ECU", "TESTER"}
    for m in db.messages:
        assert not m.is_extended_frame
        assert m.comment, m.name
        for s in m.signals:
            if secured and s.name == f"{m.name}_MAC":
                # the truncated MAC is a byte string, most significant byte first: a big-endian
                # signal filling the 3 bytes after the 1-byte freshness value
                authentic = EXPECTED_SECOC[m.name][1]
                assert (s.byte_order, s.start, s.length) == ("big_endian", 8 * (authentic + 1) + 7, 24), s.name
            else:
                assert s.byte_order == "little_endian", s.name


@pytest.mark.parametrize(
    "path",
    [
        pytest.param(PLAIN_DBC_PATH, id="plain"),
        pytest.param(DBC_PATH, id="secured"),
    ],
)
def test_every_signal_has_a_comment(path: Path) -> None:
    db = cantools.database.load_file(str(path), strict=True)
    missing = [s.name for m in db.messages for s in m.signals if not s.comment]
    assert not missing


@pytest.mark.parametrize("path", DBC_FILES)
def test_every_message_round_trips_through_cantools(path: Path) -> None:
    db = cantools.database.load_file(str(path), strict=True)
    for m in db.messages:
        values = {}
        for s in m.signals:
            mid = (s.minimum + s.maximum) / 2 if s.minimum is not None else 0
            values[s.name] = s.conversion.raw_to_scaled(s.conversion.numeric_scaled_to_raw(mid), False)
        decoded = m.decode(m.encode(values, strict=True), decode_choices=False)
        for name, v in values.items():
            assert decoded[name] == pytest.approx(v, abs=1e-12), (m.name, name)


def test_contract_reads_ids_cycle_times_and_attributes(contract: Contract) -> None:
    assert set(contract.message_names) == set(expected_ids(contract))
    for name, frame_id in EXPECTED_IDS.items():
        assert contract.frame_id(name) == frame_id
        assert contract.cycle_time_s(name) == pytest.approx(EXPECTED_CYCLE_S[name])
        assert contract.data_id_list(name) == EXPECTED_DATA_IDS.get(name)
        assert contract.is_protected(name) == (name in EXPECTED_DATA_IDS)
        assert contract.is_test_frame(name) == name.startswith("PLANT_TRUTH")
    assert contract.send_type("ACT_CMD") == "OnEvent"
    assert contract.send_type("SENS_FRONT") == "Cyclic"
    assert contract.sender("ACT_CMD") == "ECU"
    assert contract.receivers("ECU_STATUS") == {"PLANT", "TESTER"}
    assert contract.dlc("ECU_STATUS") == (12 if contract.secured else 8)
    assert contract.signal_range("BODY_ACC_F") == (-39.24, 39.24)
    if contract.secured:
        # STEP_END: the plant's secured end-of-step marker, sent on event, SecOC only (no E2E)
        assert contract.frame_id("STEP_END") == STEP_END_ID
        assert contract.send_type("STEP_END") == "OnEvent"
        assert contract.sender("STEP_END") == "PLANT" and contract.receivers("STEP_END") == {"ECU"}
        assert contract.data_id_list("STEP_END") is None and not contract.is_protected("STEP_END")
        assert not contract.is_test_frame("STEP_END")
        assert contract.dlc("STEP_END") == 8


def test_receive_ids_are_python_can_filters(contract: Contract) -> None:
    def ids(node: str) -> list[int]:
        filters = contract.receive_ids(node)
        assert all(f["can_mask"] == 0x7FF and f["extended"] is False for f in filters)
        return [f["can_id"] for f in filters]

    diag = [0x7DF, 0x7E0]  # the UDS requests (functional, physical)
    assert ids("ECU") == ([0x100, 0x101, STEP_END_ID, 0x110] if contract.secured else [0x100, 0x101, 0x110]) + diag
    assert ids("PLANT") == [0x200, 0x300]
    assert ids("TESTER") == [0x300, 0x7E8, 0x7F0, 0x7F1]
    with pytest.raises(DbcError, match="unknown node 'GATEWAY'; choose from"):
        contract.receive_ids("GATEWAY")


def test_unknown_message_name_lists_choices(contract: Contract) -> None:
    with pytest.raises(DbcError, match=r"unknown message 'FOO'; choose from \['ACT_CMD'"):
        contract.frame_id("FOO")


def test_data_id_lists_are_distinct(contract: Contract) -> None:
    lists = [contract.data_id_list(n) for n in EXPECTED_DATA_IDS]
    assert len(set(lists)) == len(lists)


# --------------------------------------------------------------------------- malformed DBCs


def _assert_one_line(exc: pytest.ExceptionInfo[DbcError]) -> None:
    text = str(exc.value)
    assert text and "\n" not in text
    assert isinstance(exc.value, HilError) and isinstance(exc.value, ValueError)


def test_malformed_dbc_gives_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBU_: PLANT ECU\nBO_ 256 SENS_FRONT: six PLANT\n SG_ garbage here\n')
    with pytest.raises(DbcError, match="malformed DBC") as exc:
        Contract.load(bad)
    _assert_one_line(exc)


def test_missing_dbc_file_gives_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="no such file") as exc:
        Contract.load(tmp_path / "nope.dbc")
    _assert_one_line(exc)


def _edited_dbc(tmp_path: Path, drop: str = "", replace: tuple[str, str] | None = None,
                source: Path = DBC_PATH) -> Path:
    lines = source.read_text().splitlines()
    assert not drop or any(drop in ln for ln in lines), drop
    assert not replace or replace[0] in "\n".join(lines), replace
    if drop:
        lines = [ln for ln in lines if drop not in ln]
    text = "\n".join(lines) + "\n"
    if replace:
        text = text.replace(*replace)
    path = tmp_path / "edited.dbc"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("drop", "replace", "match"),
    [
        ("", ("BO_ 512 ACT_CMD:", "BO_ 512 ACT_COMMAND:"), "lacks message ACT_CMD"),
        ("FORCE_R", None, "lacks signal\\(s\\) FORCE_R"),
        ('"E2EDataIDList"', None, "lacks attribute definition"),
        ('BA_ "E2EDataIDList" BO_ 257', None, "SENS_REAR E2EDataIDList must be 16"),
        ('BA_ "E2EProfile" BO_ 512', None, 'ACT_CMD must have E2EProfile "P02"'),
        ('BA_ "GenMsgCycleTime" BO_ 768', None, "ECU_STATUS needs GenMsgCycleTime > 0"),
        ("", ("32,33,34,35,36,37,38,39,40,41,42,43,44,45,46,47", "16,17,18,19,20,21,22,23,24,25,26,27,28,29,30,31"),
         "share the same E2EDataIDList"),
        ("", ('2 "PASSIVE_FALLBACK"', '2 "PASSIVE"'), "VAL_ table of ECU_MODE"),
    ],
)
@pytest.mark.parametrize("source", DBC_FILES)
def test_dbc_lacking_requirements_is_rejected(tmp_path: Path, drop: str, replace, match: str, source: Path) -> None:
    with pytest.raises(DbcError, match=match) as exc:
        Contract.load(_edited_dbc(tmp_path, drop, replace, source))
    _assert_one_line(exc)


@pytest.mark.parametrize("source", DBC_FILES)
def test_edited_but_complete_dbc_loads(tmp_path: Path, source: Path) -> None:
    path = _edited_dbc(tmp_path, replace=('BA_ "GenMsgCycleTime" BO_ 272 10;', 'BA_ "GenMsgCycleTime" BO_ 272 20;'),
                       source=source)
    edited = Contract.load(path)
    assert edited.cycle_time_s("SENS_HEIGHT") == pytest.approx(0.020)
    assert edited.secured == (source == DBC_PATH)


# --------------------------------------------------------------------------- golden byte tables


def _raw(value: float, scale: float) -> int:
    return round(value / scale)


GOLDEN = [
    (
        SensorFrame(Axle.FRONT, counter=5, body_accel=1.2345, wheel_accel=-98.76),
        0x100,
        with_p02_crc(struct.pack("<BBhh", 0, 5, _raw(1.2345, 0.00125), _raw(-98.76, 0.01)), 16 + 5),
    ),
    (
        SensorFrame(Axle.REAR, counter=15, body_accel=-39.24, wheel_accel=313.8),
        0x101,
        with_p02_crc(struct.pack("<BBhh", 0, 15, -31392, 31380), 32 + 15),
    ),
    (
        HeightFrame(counter=0, susp_defl_front=0.0421, susp_defl_rear=-0.10001),
        0x110,
        with_p02_crc(struct.pack("<BBhh", 0, 0, 4210, -10001), 48 + 0),
    ),
    (
        CommandFrame(counter=9, sensor_counter=7, force_front=-1234.5, force_rear=2500.0),
        0x200,
        with_p02_crc(struct.pack("<BBhh", 0, 9 | (7 << 4), -2469, 5000), 64 + 9),
    ),
    (
        StatusFrame(
            counter=12,
            mode=EcuMode.PASSIVE_FALLBACK,
            fault_flags=FaultFlag.SENSOR_TIMEOUT | FaultFlag.OVERRUN,
            overruns=300,
            rejected=65535,
        ),
        0x300,
        with_p02_crc(struct.pack("<BBHHH", 0, 12 | (2 << 4), 0x0081, 300, 65535), 80 + 12),
    ),
    (
        TruthFrame(Axle.FRONT, body_vel=0.25, wheel_vel=-1.5, susp_defl=0.012345, tire_defl=-0.003),
        0x7F0,
        struct.pack("<hhhh", 2500, -15000, 1234, -300),
    ),
    (
        TruthFrame(Axle.REAR, body_vel=-3.2768, wheel_vel=3.2767, susp_defl=-0.32768, tire_defl=0.32767),
        0x7F1,
        struct.pack("<hhhh", -32768, 32767, -32768, 32767),
    ),
]


@pytest.mark.parametrize(("frame", "frame_id", "expected"), GOLDEN, ids=lambda x: type(x).__name__)
def test_golden_bytes(codec: Codec, frame, frame_id: int, expected: bytes) -> None:
    expected = on_contract(codec.contract, frame_id, expected)
    msg = codec.encode(frame)
    assert msg.arbitration_id == frame_id
    assert msg.is_extended_id is False
    assert msg.dlc == len(expected)
    fd = codec.contract.secured and frame_id in {EXPECTED_IDS[n] for n in SECURED_MESSAGES}
    assert (bool(msg.is_fd), bool(msg.bitrate_switch)) == (fd, fd)
    assert bytes(msg.data).hex(" ") == expected.hex(" ")
    assert not codec.saturated


@pytest.mark.parametrize(("frame", "frame_id", "expected"), GOLDEN, ids=lambda x: type(x).__name__)
def test_golden_bytes_decode(codec: Codec, frame, frame_id: int, expected: bytes) -> None:
    decoded = codec.decode(frame_on(codec.contract, frame_id, on_contract(codec.contract, frame_id, expected)))
    assert isinstance(decoded, Decoded)
    assert decoded.crc_ok and decoded.in_range
    assert decoded.protected == hasattr(frame, "counter")
    assert type(decoded.frame) is type(frame)
    # equal to the sent frame up to one quantisation step of each signal
    for field in frame.__dataclass_fields__:
        sent, got = getattr(frame, field), getattr(decoded.frame, field)
        if isinstance(sent, float):
            assert got == pytest.approx(sent, abs=0.01), field
        else:
            assert got == sent, field


def test_status_frame_types_on_decode(codec: Codec) -> None:
    frame = StatusFrame(3, EcuMode.FAULT, FaultFlag.WRONG_CRC | FaultFlag.ESTIMATOR_DIVERGENCE, 0, 1)
    got = codec.decode(codec.encode(frame)).frame
    assert got == frame
    assert isinstance(got.mode, EcuMode) and isinstance(got.fault_flags, FaultFlag)


def test_message_name(codec: Codec) -> None:
    assert codec.message_name(SensorFrame(Axle.REAR, 0, 0.0, 0.0)) == "SENS_REAR"
    assert codec.message_name(TruthFrame(Axle.FRONT, 0.0, 0.0, 0.0, 0.0)) == "PLANT_TRUTH_F"


# --------------------------------------------------------------------------- saturation and bad values


def test_body_acceleration_saturates_and_is_counted(codec: Codec) -> None:
    msg = codec.encode(SensorFrame(Axle.FRONT, 0, body_accel=100.0, wheel_accel=0.0))
    assert struct.unpack_from("<h", msg.data, 2)[0] == 31392  # 39.24 m/s^2 / 0.00125
    assert codec.saturated["BODY_ACC_F"] == 1
    codec.encode(SensorFrame(Axle.FRONT, 1, body_accel=-math.inf, wheel_accel=-1e6))
    assert codec.saturated == {"BODY_ACC_F": 2, "WHEEL_ACC_F": 1}
    assert codec.decode(msg).frame.body_accel == pytest.approx(39.24)


def test_counters_saturate_at_max(codec: Codec) -> None:
    msg = codec.encode(StatusFrame(0, EcuMode.ACTIVE, FaultFlag.NONE, overruns=70000, rejected=123456))
    assert codec.decode(msg).frame.rejected == 65535
    assert codec.saturated == {"ECU_OVERRUNS": 1, "ECU_REJECTED": 1}


@pytest.mark.parametrize(
    "frame",
    [
        SensorFrame(Axle.FRONT, 0, math.nan, 0.0),
        SensorFrame(Axle.FRONT, 16, 0.0, 0.0),
        SensorFrame(Axle.FRONT, -1, 0.0, 0.0),
        CommandFrame(0, 2.5, 0.0, 0.0),  # type: ignore[arg-type]
    ],
)
def test_bad_values_refuse_to_encode(codec: Codec, frame) -> None:
    with pytest.raises(FrameValueError) as exc:
        codec.encode(frame)
    assert exc.value.reason == "bad_value"


def test_encode_unknown_type(codec: Codec) -> None:
    with pytest.raises(FrameValueError, match="cannot encode str"):
        codec.encode("SENS_FRONT")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- decode errors


def test_foreign_id_is_unknown(codec: Codec) -> None:
    with pytest.raises(UnknownFrameError, match="unknown frame ID 0x123") as exc:
        codec.decode(can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(6)))
    assert exc.value.reason == "unknown_id"
    with pytest.raises(UnknownFrameError):  # right number, wrong ID type
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(6)))
    with pytest.raises(UnknownFrameError):
        codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=6))


def test_wrong_dlc_is_length_error(codec: Codec) -> None:
    good = codec.encode(SensorFrame(Axle.FRONT, 1, 0.0, 0.0))
    dlc = codec.contract.dlc("SENS_FRONT")
    assert dlc == (12 if codec.contract.secured else 6)
    bad = [bytes(good.data)[:5], bytes(good.data) + b"\x00"]
    if codec.contract.secured:  # FD frames of other lengths: the authentic PDU alone, 8 bytes, 16 bytes
        bad += [bytes(good.data)[:6], bytes(good.data)[:8], bytes(good.data) + bytes(4)]
    for data in bad:
        with pytest.raises(LengthError, match=f"SENS_FRONT \\(0x100\\) expects DLC {dlc}") as exc:
            codec.decode(like(good, data))
        assert exc.value.reason == "bad_length"
        assert isinstance(exc.value, FrameError) and isinstance(exc.value, ValueError)


def test_flipped_bit_fails_crc(codec: Codec) -> None:
    good = codec.encode(CommandFrame(4, 4, 100.0, -100.0))
    for bit in range(8 * 6):
        data = bytearray(good.data)
        data[bit // 8] ^= 1 << (bit % 8)
        decoded = codec.decode(like(good, bytes(data)))
        assert decoded.crc_ok is False, bit
    # on the secured contract E2E covers the authentic PDU only: the SecOC trailer is SecOC's to check
    for bit in range(8 * 6, 8 * len(good.data)):
        data = bytearray(good.data)
        data[bit // 8] ^= 1 << (bit % 8)
        assert codec.decode(like(good, bytes(data))).crc_ok is True, bit


def test_masquerade_is_detected_by_data_id(codec: Codec) -> None:
    """A SENS_FRONT payload replayed as SENS_REAR fails the CRC: the DataIDs differ."""
    front = codec.encode(SensorFrame(Axle.FRONT, 6, 1.0, 1.0))
    decoded = codec.decode(like(front, front.data, arbitration_id=0x101))
    assert not decoded.crc_ok


def test_unprotected_frame_reports_crc_ok(codec: Codec) -> None:
    decoded = codec.decode(can.Message(arbitration_id=0x7F0, is_extended_id=False, data=bytes(8)))
    assert decoded.crc_ok and not decoded.protected


def test_raw_value_outside_dbc_range_is_flagged(codec: Codec) -> None:
    payload = with_p02_crc(struct.pack("<BBhh", 0, 1, 32767, 0), 16 + 1)  # 40.96 m/s^2 > 39.24
    decoded = codec.decode(frame_on(codec.contract, 0x100, on_contract(codec.contract, 0x100, payload)))
    assert decoded.crc_ok and not decoded.in_range
    assert decoded.frame.body_accel == pytest.approx(40.95875)


def test_unknown_mode_is_frame_value_error(codec: Codec) -> None:
    payload = with_p02_crc(struct.pack("<BBHHH", 0, 1 | (9 << 4), 0, 0, 0), 80 + 1)
    with pytest.raises(FrameValueError) as exc:
        codec.decode(frame_on(codec.contract, 0x300, on_contract(codec.contract, 0x300, payload)))
    assert exc.value.reason == "bad_value"


KNOWN_IDS = sorted(EXPECTED_SECURED_IDS.values())


@settings(max_examples=500, deadline=None)
@given(
    frame_id=st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF)),
    extended=st.booleans(),
    remote=st.booleans(),
    fd=st.booleans(),
    data=st.one_of(st.binary(min_size=0, max_size=8), st.binary(min_size=12, max_size=12)),
)
def test_decode_never_raises_anything_but_frame_error(
    shared_codec: Codec, frame_id: int, extended: bool, remote: bool, fd: bool, data: bytes
) -> None:
    if not fd:
        data = data[:8]  # a classical frame carries at most 8 bytes
    msg = can.Message(
        arbitration_id=frame_id,
        is_extended_id=extended,
        is_remote_frame=remote and not data and not fd,
        is_fd=fd,
        bitrate_switch=fd,
        data=data,
    )
    contract = shared_codec.contract
    try:
        decoded = shared_codec.decode(msg)
    except FrameError as exc:
        assert exc.reason in {"unknown_id", "bad_length", "bad_value", "malformed", "wrong_format"}
        if exc.reason == "wrong_format":  # only for an FD frame on a classical message or the other way round
            assert fd != contract.is_fd(name_of(contract, frame_id))
        return
    assert isinstance(decoded, Decoded)
    assert isinstance(decoded.crc_ok, bool)
    assert fd == contract.is_fd(name_of(contract, frame_id))


# --------------------------------------------------------------------------- E2E sender and receiver


def test_sender_counts_and_wraps() -> None:
    tx = E2ESender(EXPECTED_DATA_IDS["SENS_FRONT"])
    assert [tx.next_counter() for _ in range(18)] == [*range(16), 0, 1]


def test_sender_protect_writes_counter_and_crc() -> None:
    ids = EXPECTED_DATA_IDS["ACT_CMD"]
    tx = E2ESender(ids, start=15)
    first = tx.protect(bytes([0, 0x70, 1, 2, 3, 4]))
    second = tx.protect(bytes([0, 0x70, 1, 2, 3, 4]))
    assert first == with_p02_crc(bytes([0, 0x7F, 1, 2, 3, 4]), ids[15])
    assert second == with_p02_crc(bytes([0, 0x70, 1, 2, 3, 4]), ids[0])


def test_sender_rejects_bad_data_id_list() -> None:
    with pytest.raises(ValueError, match="16 byte values"):
        E2ESender(range(15))


def _run(rx: E2EReceiver, events) -> list[E2EStatus]:
    return [rx.check(c, ok) for c, ok in events]


def test_receiver_reaches_every_status() -> None:
    S = E2EStatus
    rx = E2EReceiver(max_delta_counter=1)
    got = _run(
        rx,
        [
            (None, True),  # nothing yet
            (3, False),  # CRC wrong before the first good frame
            (3, True),  # first frame
            (4, True),
            (4, True),  # same counter again
            (6, True),  # one lost (5)
            (9, True),  # two lost: beyond the tolerance right after a valid frame
        ],
    )
    assert got == [S.NO_NEW_DATA, S.WRONG_CRC, S.INITIAL, S.OK, S.REPEATED, S.OK_SOME_LOST, S.WRONG_SEQUENCE]
    assert rx.last_counter == 6


def test_receiver_lost_data_and_growing_tolerance() -> None:
    S = E2EStatus
    rx = E2EReceiver(max_delta_counter=1)
    assert _run(rx, [(0, True), (2, True)]) == [S.INITIAL, S.OK_SOME_LOST]
    assert rx.lost_data == 1
    # two polls without data widen the allowed gap from 2 to 4
    assert _run(rx, [(None, True), (None, True), (6, True)]) == [S.NO_NEW_DATA, S.NO_NEW_DATA, S.OK_SOME_LOST]
    assert rx.lost_data == 3


def test_receiver_counter_wrap_is_ok() -> None:
    rx = E2EReceiver()
    statuses = _run(rx, [(c % 16, True) for c in range(10, 40)])
    assert statuses[0] is E2EStatus.INITIAL
    assert all(s is E2EStatus.OK for s in statuses[1:])
    rx2 = E2EReceiver()
    assert _run(rx2, [(15, True), (0, True)]) == [E2EStatus.INITIAL, E2EStatus.OK]
    rx3 = E2EReceiver()
    assert _run(rx3, [(14, True), (0, True)]) == [E2EStatus.INITIAL, E2EStatus.OK_SOME_LOST]


def test_receiver_sync_after_wrong_sequence() -> None:
    S = E2EStatus
    rx = E2EReceiver(max_delta_counter=1, sync_counter_init=2)
    got = _run(rx, [(0, True), (8, True), (9, True), (10, True), (11, True)])
    assert got == [S.INITIAL, S.WRONG_SEQUENCE, S.SYNC, S.SYNC, S.OK]


def test_receiver_sync_after_long_silence() -> None:
    S = E2EStatus
    rx = E2EReceiver(max_delta_counter=15, max_no_new_or_repeated_data=2, sync_counter_init=1)
    got = _run(rx, [(0, True), (None, True), (None, True), (None, True), (1, True), (2, True)])
    assert got == [S.INITIAL, S.NO_NEW_DATA, S.NO_NEW_DATA, S.NO_NEW_DATA, S.SYNC, S.OK]


def test_receiver_without_sync_relocks_eventually() -> None:
    rx = E2EReceiver()
    rx.check(0, True)
    statuses = _run(rx, [(c % 16, True) for c in range(8, 8 + 20)])
    assert statuses[0] is E2EStatus.WRONG_SEQUENCE
    assert statuses[-1] is E2EStatus.OK


def test_receiver_reset() -> None:
    rx = E2EReceiver()
    rx.check(5, True)
    rx.reset()
    assert rx.last_counter is None
    assert rx.check(9, True) is E2EStatus.INITIAL


def test_status_usable() -> None:
    assert {s for s in E2EStatus if s.usable} == {E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL}


@pytest.mark.parametrize("kwargs", [{"max_delta_counter": 0}, {"max_delta_counter": 16}, {"sync_counter_init": -1}])
def test_receiver_rejects_bad_config(kwargs) -> None:
    with pytest.raises(ValueError):
        E2EReceiver(**kwargs)


def test_codec_and_e2e_end_to_end(codec: Codec, contract: Contract) -> None:
    tx = E2ESender(contract.data_id_list("SENS_REAR"), start=13)
    rx = E2EReceiver()
    statuses = []
    for i in range(6):
        decoded = codec.decode(codec.encode(SensorFrame(Axle.REAR, tx.next_counter(), 0.01 * i, -0.02 * i)))
        statuses.append(rx.check(decoded.frame.counter, decoded.crc_ok))
    assert statuses == [E2EStatus.INITIAL] + [E2EStatus.OK] * 5


def test_table_crc_matches_cantools_helper_on_random_payloads():
    """Our table-driven CRC8H2F equals cantools' Profile 2 helper for any payload and data id."""
    import random

    from cantools.autosar import compute_profile2_crc

    from hil_suspension.dbc.e2e import crc8h2f_with_id

    rng = random.Random(7)
    for _ in range(2000):
        payload = bytes(rng.randrange(256) for _ in range(rng.randrange(2, 9)))
        data_id = rng.randrange(256)
        assert crc8h2f_with_id(payload, data_id) == compute_profile2_crc(payload, data_id)


# --------------------------------------------------------------------------- the secured contract


def test_packaged_contracts_secured_and_plain(plain: Contract, secured: Contract) -> None:
    assert PACKAGED_DBC == "suspension.dbc" and PLAIN_DBC == "suspension-plain.dbc"
    assert packaged_dbc(PLAIN_DBC).name == PLAIN_DBC
    assert packaged_dbc(PLAIN_DBC).read_text() == PLAIN_DBC_PATH.read_text()
    assert packaged_dbc().read_text() == DBC_PATH.read_text()
    assert secured.secured and not plain.secured
    assert secured.bitrates() == (500_000, 2_000_000)  # arbitration and CAN FD data phase
    assert not any(plain.is_fd(n) or plain.secoc(n) for n in plain.message_names)


def test_every_secured_message_is_fd_with_bit_rate_switch(secured: Contract) -> None:
    codec = Codec(secured)
    secured_names = {n for n in secured.message_names if secured.secoc(n) is not None}
    assert secured_names == {*SECURED_MESSAGES, "STEP_END"}
    for name in secured.message_names:
        assert secured.is_fd(name) == (name in secured_names), name
        assert secured.database.get_message_by_name(name).is_fd == (name in secured_names), name
    for frame in (*(f for f, _, _ in GOLDEN), StepEndFrame(3)):
        msg = codec.encode(frame)
        name = codec.message_name(frame)
        fd = name in secured_names
        assert (bool(msg.is_fd), bool(msg.bitrate_switch), msg.dlc) == (fd, fd, secured.dlc(name)), name


@pytest.mark.parametrize("name", [*SECURED_MESSAGES, "STEP_END"])
def test_secoc_layout_of_each_secured_message(secured: Contract, plain: Contract, name: str) -> None:
    data_id, authentic, length = EXPECTED_SECOC[name]
    layout = secured.secoc(name)
    assert layout is not None
    assert layout.data_id == data_id
    # AUTOSAR SecOC profile 1 ("24Bit-CMAC-8Bit-FV")
    assert (layout.profile.mac_bits, layout.profile.fv_bits) == (24, 8)
    assert (layout.profile.fv_bytes, layout.profile.mac_bytes, layout.profile.trailer_bytes) == (1, 3, 4)
    assert (layout.authentic, layout.length) == (authentic, length) == (authentic, secured.dlc(name))
    assert layout.secured_end == authentic + 4 <= length
    if name != "STEP_END":
        assert authentic in (6, 8) and length == 12
        # the authentic PDU is the plain contract's frame (and the sensor frames' stamp)
        assert authentic == plain.dlc(name) + 2 * (name in STAMPED)
        assert plain.secoc(name) is None
    msg = secured.message(name)
    fv = msg.get_signal_by_name(f"{name}_FV")
    assert (fv.start, fv.length, fv.byte_order) == (8 * authentic, 8, "little_endian")


def test_secoc_data_ids_are_distinct(secured: Contract) -> None:
    ids = [secured.secoc(n).data_id for n in secured.message_names if secured.secoc(n) is not None]
    assert len(ids) == len(set(ids)) == 6


_counter = st.integers(0, 15)
_frames_with_e2e = st.one_of(
    st.builds(SensorFrame, st.sampled_from(list(Axle)), _counter, st.floats(-50, 50), st.floats(-400, 400)),
    st.builds(HeightFrame, _counter, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)),
    st.builds(CommandFrame, _counter, _counter, st.floats(-2e4, 2e4), st.floats(-2e4, 2e4)),
    st.builds(StatusFrame, _counter, st.sampled_from(list(EcuMode)),
              st.integers(0, 0x3FF).map(FaultFlag), st.integers(0, 70000), st.integers(0, 70000)),
)


@settings(max_examples=300, deadline=None)
@given(frame=_frames_with_e2e)
def test_secured_e2e_crc_equals_the_plain_contracts(plain: Contract, secured: Contract, frame) -> None:
    """The same values give the same authentic PDU, E2E CRC included, on both contracts."""
    plain_msg, secured_msg = Codec(plain).encode(frame), Codec(secured).encode(frame)
    n = len(plain_msg.data)
    assert secured_msg.arbitration_id == plain_msg.arbitration_id
    # FV, MAC (unsigned: 0) and padding after the authentic PDU (a sensor frame's with its stamp)
    assert bytes(secured_msg.data) == on_contract(secured, plain_msg.arbitration_id, bytes(plain_msg.data))
    if not isinstance(frame, SensorFrame):
        assert bytes(secured_msg.data[:n]) == bytes(plain_msg.data)
    name = name_of(secured, secured_msg.arbitration_id)
    a = secured.secoc(name).authentic  # the E2E CRC, computed independently over the authentic PDU
    assert bytes(secured_msg.data[:a]) == with_p02_crc(bytes(secured_msg.data[:a]), secured.data_id_list(name)[plain_msg.data[1] & 0x0F])
    got_plain, got_secured = Codec(plain).decode(plain_msg), Codec(secured).decode(secured_msg)
    assert got_secured.crc_ok and got_plain.crc_ok
    assert got_secured.frame == got_plain.frame


@pytest.mark.parametrize(("frame", "frame_id", "expected"), GOLDEN[:5], ids=lambda x: type(x).__name__)
def test_classical_frame_on_a_secured_id_is_wrong_format(secured: Contract, frame, frame_id: int,
                                                         expected: bytes) -> None:
    codec = Codec(secured)
    good = codec.encode(frame)
    assert good.is_fd
    # the secured bytes in a classical frame, and the old classical frame of the plain contract
    for data in (bytes(good.data), expected):
        with pytest.raises(FrameError, match="is a CAN FD frame; got a classical frame") as exc:
            codec.decode(can.Message(arbitration_id=frame_id, is_extended_id=False, data=data))
        assert exc.value.reason == "wrong_format"
        assert isinstance(exc.value, ValueError) and not isinstance(exc.value, LengthError)


def test_fd_frame_on_a_classical_message_is_wrong_format(plain: Contract, secured: Contract) -> None:
    truth = Codec(secured).encode(TruthFrame(Axle.FRONT, 0.1, 0.2, 0.01, 0.002))
    assert not truth.is_fd  # bench-only frames stay classical on the secured contract
    sens = Codec(plain).encode(SensorFrame(Axle.FRONT, 1, 0.0, 0.0))
    for codec, msg in ((Codec(secured), truth), (Codec(plain), sens), (Codec(plain), truth)):
        with pytest.raises(FrameError, match="is a classical CAN frame; got a CAN FD frame") as exc:
            codec.decode(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=msg.data,
                                     is_fd=True, bitrate_switch=True))
        assert exc.value.reason == "wrong_format"


def test_step_end_encodes_and_decodes(secured: Contract) -> None:
    codec = Codec(secured)
    assert codec.message_name(StepEndFrame(0)) == "STEP_END"
    for counter in range(16):
        msg = codec.encode(StepEndFrame(counter))
        assert (msg.arbitration_id, msg.is_extended_id, msg.dlc) == (STEP_END_ID, False, 8)
        assert msg.is_fd and msg.bitrate_switch
        # STEP_END_CNT in the low nibble of byte 0 (the authentic PDU), FV and MAC unsigned (0), padding
        assert bytes(msg.data) == bytes([counter]) + bytes(7)
        decoded = codec.decode(msg)
        assert decoded == Decoded(StepEndFrame(counter), crc_ok=True, protected=False, in_range=True)
    for bad in (16, -1, 2.5):
        with pytest.raises(FrameValueError) as exc:
            codec.encode(StepEndFrame(bad))  # type: ignore[arg-type]
        assert exc.value.reason == "bad_value"
    with pytest.raises(FrameError) as exc:  # a bare classical frame on its ID
        codec.decode(can.Message(arbitration_id=STEP_END_ID, is_extended_id=False, data=bytes(8)))
    assert exc.value.reason == "wrong_format"
    with pytest.raises(LengthError, match=r"STEP_END \(0x102\) expects DLC 8"):
        codec.decode(can.Message(arbitration_id=STEP_END_ID, is_extended_id=False, data=bytes(12), is_fd=True))
    with pytest.raises(UnknownFrameError):  # the bare remote frame is no end-of-step marker on the secured contract
        codec.decode(can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True, dlc=6))


def test_plain_contract_has_no_step_end(plain: Contract) -> None:
    codec = Codec(plain)
    with pytest.raises(FrameValueError, match="cannot encode StepEndFrame"):
        codec.encode(StepEndFrame(1))
    with pytest.raises(UnknownFrameError, match="unknown frame ID 0x102") as exc:
        codec.decode(can.Message(arbitration_id=STEP_END_ID, is_extended_id=False, data=bytes(8), is_fd=True))
    assert exc.value.reason == "unknown_id"


def test_latest_writer_writes_the_latest_item_raises_its_errors_and_ends_its_thread():
    import threading

    from hil_suspension.dbc.background import LatestWriter

    gate, written = threading.Event(), []

    def write(item):
        gate.wait()  # the first write holds the thread until the test lets it go
        if item == "bad":
            raise OSError("disk full")
        written.append(item)

    w = LatestWriter(write, "test-writer")
    w.put(1)
    w.put(2)
    w.put(3)  # 2 was replaced by 3 before the thread took it (or 1 was)
    gate.set()
    w.flush()
    assert written[-1] == 3 and len(written) <= 2 and w.idle
    w.put("bad")
    with pytest.raises(OSError, match="disk full"):
        w.flush()
    w.put(4)
    w.close()
    assert written[-1] == 4 and not any(t.name == "test-writer" for t in threading.enumerate())
