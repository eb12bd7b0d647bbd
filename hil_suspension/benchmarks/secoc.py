"""The SecOC benchmark (measured and reported, never asserted): the cost of
:meth:`~hil_suspension.dbc.secoc.SecOcSender.protect` and
:meth:`~hil_suspension.dbc.secoc.SecOcReceiver.verify` per frame, and the false-accept rate of
random MACs against a receiver with the default 24-bit MAC.

A 24-bit MAC accepts a random guess with probability 2**-24, far too rarely to count in a
benchmark that runs for seconds; so each forged frame's random MAC is also compared with the
genuine MAC's first one and two bytes: their match rates (expected 2**-8 and 2**-16) show the
truncated MAC's bits to be uniform, and the 24-bit rate is their extrapolation. The forged
frames must also leave the receiver's state untouched: the next genuine frame is checked.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from hil_suspension.dbc.secoc import SecOcProfile, SecOcReceiver, SecOcSender, SecOcStatus, authenticator

from hil_suspension.benchmarks.common import Limit, check_limits, percentiles_us

#: ranges of :func:`bench_secoc`'s arguments (each frame and forgery is kept until the end)
LIMITS = {"n": Limit(1, 1_000_000, "frames"), "forgeries": Limit(1, 10_000_000, "forged frames")}


def _timed(fn, items) -> np.ndarray:
    us = np.empty(len(items))
    clock = time.perf_counter_ns
    for i, item in enumerate(items):
        t0 = clock()
        fn(item)
        us[i] = (clock() - t0) / 1000.0
    return us


def bench_secoc(n: int = 20_000, forgeries: int = 1 << 16, payload_bytes: int = 4, seed: int = 1,
                names: dict[str, str] | None = None) -> dict[str, Any]:
    """Per-frame protect/verify times (µs) of ``n`` frames and ``forgeries`` forged frames' acceptance;
    both checked against :data:`LIMITS` first (an error names them as ``names`` says)."""
    given = check_limits(LIMITS, {"n": n, "forgeries": forgeries}, names)
    n, forgeries = given["n"], given["forgeries"]
    rng = np.random.default_rng(seed)
    key = os.urandom(16)
    profile = SecOcProfile()
    data_id = 0x0123
    tx, rx = SecOcSender(key, data_id, profile), SecOcReceiver(key, data_id, profile)
    payloads = [bytes(rng.integers(0, 256, payload_bytes, dtype=np.uint8)) for _ in range(n)]
    secured: list[bytes] = []
    protect_us = _timed(lambda p: secured.append(tx.protect(p)), payloads)
    statuses: list[SecOcStatus] = []
    verify_us = _timed(lambda s: statuses.append(rx.verify(s)[0]), secured)

    # forged frames: a random payload, the next FV's bits, a random MAC
    latest = rx.latest
    fv_field = ((latest + 1) & 0xFF).to_bytes(1, "big")
    matches = [0, 0, 0]
    accepted = 0
    forged_us = np.empty(forgeries)
    clock = time.perf_counter_ns
    for i in range(forgeries):
        payload = bytes(rng.integers(0, 256, payload_bytes, dtype=np.uint8))
        mac = bytes(rng.integers(0, 256, profile.mac_bytes, dtype=np.uint8))
        genuine = authenticator(key, data_id, payload, latest + 1, profile.mac_bits)
        for k in range(3):
            matches[k] += mac[: k + 1] == genuine[: k + 1]
        t0 = clock()
        status, _ = rx.verify(payload + fv_field + mac)
        forged_us[i] = (clock() - t0) / 1000.0
        if status is SecOcStatus.OK:
            accepted += 1
            latest = rx.latest
            fv_field = ((latest + 1) & 0xFF).to_bytes(1, "big")
    state_kept = rx.latest == latest and rx.verify(tx.protect(b"\x00" * payload_bytes))[0] is SecOcStatus.OK
    rate = {f"{8 * (k + 1)}bit": matches[k] / forgeries for k in range(3)}
    return {
        "frames": n,
        "payload_bytes": payload_bytes,
        "profile": {"mac_bits": profile.mac_bits, "fv_bits": profile.fv_bits, "window": profile.window},
        "protect_us": {"mean_us": float(protect_us.mean()), **percentiles_us(protect_us)},
        "verify_us": {"mean_us": float(verify_us.mean()), **percentiles_us(verify_us)},
        "verify_forged_us": {"mean_us": float(forged_us.mean()), **percentiles_us(forged_us)},
        "all_genuine_ok": all(s is SecOcStatus.OK for s in statuses),
        "forgeries": forgeries,
        "forged_accepted": accepted,
        "forged_accepted_expected": forgeries * 2.0 ** -profile.mac_bits,
        "prefix_match_rate": rate,
        "prefix_match_expected": {"8bit": 2.0 ** -8, "16bit": 2.0 ** -16, "24bit": 2.0 ** -24},
        # the 24-bit rate from the measured ones, the third byte as uniform as the first: P(16) * P(8)
        "false_accept_extrapolated": rate["16bit"] * rate["8bit"],
        "receiver_state_kept": state_kept,
    }


def format_secoc(rep: dict[str, Any]) -> list[str]:
    """The report as text lines."""
    p, v, f = rep["protect_us"], rep["verify_us"], rep["verify_forged_us"]
    m = rep["prefix_match_rate"]
    return [
        f"hil bench secoc: SecOC {rep['profile']['mac_bits']}-bit MAC, {rep['profile']['fv_bits']}-bit FV, "
        f"{rep['payload_bytes']}-byte payload, {rep['frames']} frames",
        f"  protect  mean {p['mean_us']:.2f} us  p50 {p['p50_us']:.2f}  p99 {p['p99_us']:.2f}",
        f"  verify   mean {v['mean_us']:.2f} us  p50 {v['p50_us']:.2f}  p99 {v['p99_us']:.2f}  "
        f"(all genuine OK: {rep['all_genuine_ok']})",
        f"  forged   mean {f['mean_us']:.2f} us  accepted {rep['forged_accepted']} of {rep['forgeries']} "
        f"(expected {rep['forged_accepted_expected']:.2g}); receiver state kept: {rep['receiver_state_kept']}",
        f"  random-MAC prefix matches: 8 bit {m['8bit']:.3g} (2^-8 = {2 ** -8:.3g}), "
        f"16 bit {m['16bit']:.3g} (2^-16 = {2 ** -16:.3g}); 24 bit extrapolated "
        f"{rep['false_accept_extrapolated']:.3g} (2^-24 = {2 ** -24:.3g})",
    ]
