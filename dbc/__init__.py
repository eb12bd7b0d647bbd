"""The wire contract: ``suspension.dbc`` and the typed codec around it (frames, counters, CRCs).

Imports nothing of ours. Typical use::

    from hil_suspension.dbc import Codec, E2ESender, SensorFrame, Axle

    codec = Codec()                                   # packaged DBC
    tx = E2ESender(codec.contract.data_id_list("SENS_FRONT"))
    msg = codec.encode(SensorFrame(Axle.FRONT, tx.next_counter(), 0.3, -1.2))
    decoded = codec.decode(msg)                       # Decoded(frame, crc_ok, protected, in_range)
"""

if __name__ != "hil_suspension.dbc":  # this folder imported by its own name, from the repository root
    raise ImportError(f"import hil_suspension.dbc, not {__name__}: the folder dbc/ is installed as hil_suspension.dbc (pip install -e .)")


from .codec import Codec, Decoded
from .contract import PACKAGED_DBC, Contract
from .e2e import E2EReceiver, E2ESender, E2EStatus, crc_ok, profile2_crc, protect
from .errors import DbcError, FrameError, FrameValueError, HilError, LengthError, UnknownFrameError
from .frames import (
    Axle,
    CommandFrame,
    EcuMode,
    FaultFlag,
    Frame,
    HeightFrame,
    SensorFrame,
    StatusFrame,
    TruthFrame,
)

__all__ = [
    "PACKAGED_DBC",
    "Axle",
    "Codec",
    "CommandFrame",
    "Contract",
    "DbcError",
    "Decoded",
    "E2EReceiver",
    "E2ESender",
    "E2EStatus",
    "EcuMode",
    "FaultFlag",
    "Frame",
    "FrameError",
    "FrameValueError",
    "HeightFrame",
    "HilError",
    "LengthError",
    "SensorFrame",
    "StatusFrame",
    "TruthFrame",
    "UnknownFrameError",
    "crc_ok",
    "profile2_crc",
    "protect",
]
