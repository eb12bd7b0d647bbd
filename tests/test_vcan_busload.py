"""``hil bench busload`` on real vcan: our exact-stuffing bus load against ``canbusload -e``.

Marked ``vcan``: runs natively where vcan0 exists, or in ``hil vm`` (``bash tests/run.sh --vcan``).
About 20-30 s of VM time: 1500 + 750 frames from cangen (at least three one-second canbusload intervals).
"""

from __future__ import annotations

import shutil

import pytest

from hil_suspension.runtime import socketcan_available
from hil_suspension.benchmarks.busload import TOLERANCE_PP, bench_busload

pytestmark = pytest.mark.vcan


@pytest.mark.timeout(120)
def test_bus_load_agrees_with_canbusload(tmp_path):
    ok, why = socketcan_available("vcan0")
    if not ok:
        pytest.skip(why)
    if shutil.which("canbusload") is None:
        pytest.skip("can-utils not installed")
    rep, lines = bench_busload(channel="vcan0", bitrate=500_000, frames=1500, gap_ms=1.0, out=tmp_path)
    c = rep["comparison"]
    # exact over the whole run; per interval up to a frame on the other side of each edge (two concurrent
    # senders can reach canbusload's socket and candump's in different orders: 64643 against 64632 bits once)
    assert c["total_bits_ours"] == c["total_bits_canbusload"], "\n".join(lines)
    assert c["bits_within_edge_frames"], "\n".join(lines)
    assert abs(c["difference_pp"]) <= TOLERANCE_PP, "\n".join(lines)
