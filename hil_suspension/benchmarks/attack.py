"""``hil bench attack``: a third node on the bus that knows the DBC and attacks a running lock-step loop.

The loop runs in this process on python-can's virtual bus (the nodes' code is the same on
vcan); the attacker is another bus participant in its own thread. For every genuine secured
frame it sees (sensor frames from the plant, commands from the ECU) it sends forged ones, of one
kind per run:

- ``forged``: the genuine frame's authentic PDU (valid E2E CRC and counter) with the next
  freshness value and a MAC made with the attacker's own key;
- ``random-mac``: the same with a random truncated MAC (a brute force of the 24-bit MAC:
  about n · 2^-24 accepts are expected by chance, 0.006 in 100 000);
- ``replay``: a genuine frame seen a few steps before, sent again unchanged;
- ``replay-restart``: genuine frames recorded by a first run, sent into a second run that uses
  the same key file (its freshness values kept beside the key across the restart);
- ``remote``: a remote frame of the ID (the old lock-step marker anyone could send);
- ``classical``: the genuine payload as a classical CAN frame on the FD ID.

Reported: frames sent, refused by reason (the nodes' ``secoc_*`` counts), accepted (frames the
nodes took past SecOC beyond those of the clean run: ECU accepts, plant commands, E2E-level
rejections), those still queued when the run ended, the ECU's fallbacks, and whether the vehicle
metrics equal the clean run's bit for bit.
"""

from __future__ import annotations

import dataclasses
import os
import random
import tempfile
import threading
from collections import deque
from pathlib import Path
from typing import Any

import can

from hil_suspension.bench import runner
from hil_suspension.bench.report import build_report
from hil_suspension.bench.scenario import Scenario
from hil_suspension.dbc import Contract
from hil_suspension.dbc.secoc import SecOcSender

from hil_suspension.benchmarks.common import Limit, check_limits

KINDS = ("forged", "random-mac", "replay", "replay-restart", "remote", "classical")
#: ranges of :func:`bench_attack`'s arguments (a run of at least 10 steps of 1 ms)
LIMITS = {"frames": Limit(1, 10_000_000, "frames"), "duration": Limit(0.01, 3600.0, "s", whole=False)}


class Attacker(threading.Thread):
    """Listens on ``channel`` and answers each genuine secured frame with ``per_frame`` forged ones."""

    def __init__(self, channel: str, contract: Contract, kind: str, per_frame: int, budget: int,
                 recorded: list[can.Message] | None = None, record: list[can.Message] | None = None,
                 seed: int = 7) -> None:
        super().__init__(name=f"attacker-{kind}", daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.kind, self.per_frame, self.budget = kind, per_frame, budget
        self.layouts = {contract.frame_id(n): contract.secoc(n) for n in contract.message_names
                        if contract.secoc(n) is not None and contract.sender(n) in ("PLANT", "ECU")
                        and n != "STEP_END"}
        own_key = os.urandom(16)  # the attacker's: it knows the DBC, not the pair's key
        self._forgers = {i: SecOcSender(own_key, lay.data_id, lay.profile) for i, lay in self.layouts.items()}
        self._seen: dict[int, deque[can.Message]] = {i: deque(maxlen=8) for i in self.layouts}
        self._recorded: dict[int, list[can.Message]] = {}
        for m in recorded or []:
            self._recorded.setdefault(m.arbitration_id, []).append(m)
        self._record = record
        self._rng = random.Random(seed)
        self.sent = 0
        self._halt = threading.Event()

    def halt(self) -> None:
        self._halt.set()

    def _forge(self, msg: can.Message) -> can.Message | None:
        lay = self.layouts[msg.arbitration_id]
        data = bytearray(msg.data)
        if self.kind == "remote":
            return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_remote_frame=True, dlc=0)
        if self.kind == "classical":
            return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=8, data=data[:8])
        if self.kind == "replay":
            seen = self._seen[msg.arbitration_id]
            return seen[0] if len(seen) > 2 else None
        if self.kind == "replay-restart":
            same = self._recorded.get(msg.arbitration_id)
            return self._rng.choice(same) if same else None
        fv_byte = lay.authentic
        if self.kind == "forged":
            secured = self._forgers[msg.arbitration_id].protect(bytes(data[:lay.authentic]))
            data[:len(secured)] = secured
            data[fv_byte] = (msg.data[fv_byte] + 1) & 0xFF  # the freshness the receiver expects next
        else:  # random-mac: the next freshness value, a random MAC
            data[fv_byte] = (msg.data[fv_byte] + 1) & 0xFF
            mac = self._rng.getrandbits(8 * lay.profile.mac_bytes).to_bytes(lay.profile.mac_bytes, "big")
            data[fv_byte + lay.profile.fv_bytes:lay.secured_end] = mac
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=msg.dlc, data=data,
                           is_fd=True, bitrate_switch=True)

    def run(self) -> None:
        try:
            while not self._halt.is_set():
                msg = self.bus.recv(timeout=0.05)
                if msg is None or msg.arbitration_id not in self.layouts or msg.is_remote_frame or not msg.is_fd:
                    continue
                if self._record is not None:
                    self._record.append(msg)
                for _ in range(self.per_frame):
                    if self.sent >= self.budget:
                        break
                    forged = self._forge(msg)
                    if forged is not None:
                        self.bus.send(forged)
                        self.sent += 1
                self._seen[msg.arbitration_id].append(msg)
        finally:
            self.bus.shutdown()


def _run(scenario: Scenario, out: Path, attacker_args: dict[str, Any] | None) -> tuple[dict[str, Any], Attacker | None]:
    out.mkdir(parents=True, exist_ok=True)
    bus, _ = runner.choose_bus(scenario.run)
    contract = runner.contract_of(scenario)
    pcfg, ecfg = runner.secure(scenario, out, contract)
    pcfg = dataclasses.replace(pcfg, result=str(out / "plant.npz"))
    ecfg = dataclasses.replace(ecfg, result=str(out / "ecu.npz"))
    attacker = None
    if attacker_args is not None:
        attacker = Attacker(bus.channel, contract, **attacker_args)
        attacker.start()
    try:
        runner.run_in_process(pcfg, ecfg, bus)
    finally:
        if attacker is not None:
            attacker.halt()
            attacker.join(10.0)
    return build_report(pcfg, ecfg, out, bus, True), attacker


def _used(rep: dict[str, Any]) -> int:
    """Frames the nodes took past SecOC: accepted by the ECU, commands applied by the plant, and
    every E2E-level rejection (a forged frame that got past SecOC would be one of these)."""
    n = sum((rep["ecu"].get("accepted") or {}).values()) + int(rep["plant"]["commands"])
    for node in ("plant", "ecu"):
        n += sum(v for k, v in (rep[node].get("rejected") or {}).items() if not k.startswith("secoc_"))
    return n


def _refused(rep: dict[str, Any]) -> dict[str, int]:
    out: dict[str, int] = {}
    for node in ("plant", "ecu"):
        for reason, n in (rep[node].get("rejected") or {}).items():
            if reason.startswith("secoc_"):
                out[f"{node}:{reason}"] = n
    return out


def bench_attack(frames: int = 100_000, kinds: tuple[str, ...] = KINDS, duration: float = 10.0,
                 out: Path | None = None, names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """Each kind of attack, ``frames`` forged frames against a lock-step run of ``duration`` s; the
    numbers checked against :data:`LIMITS` first (an error names them as ``names`` says)."""
    given = check_limits(LIMITS, {"frames": frames, "duration": duration}, names)
    frames, duration = given["frames"], given["duration"]
    if not kinds:
        raise ValueError(f"no attack given; choose from {list(KINDS)}")
    for kind in kinds:
        if kind not in KINDS:
            raise ValueError(f"unknown attack {kind!r}; choose from {list(KINDS)}")
    base = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="hil-attack-"))
    key_dir = base / "pair"
    key_dir.mkdir(parents=True, exist_ok=True)
    key = key_dir / "secoc.key"
    if not key.exists():
        from hil_suspension.dbc.secoc import generate_key_file

        generate_key_file(key)
    scenario = Scenario().with_values(duration=duration, in_process=True, key=str(key))
    steps = int(round(duration / Contract.load().cycle_time_s("SENS_FRONT")))
    per_frame = max(1, -(-frames // (3 * steps)))  # three genuine secured frames a step (2 sensor, 1 command)
    recording: list[can.Message] = []
    clean, _ = _run(scenario, base / "clean", {"kind": "forged", "per_frame": 0, "budget": 0, "record": recording})
    report: dict[str, Any] = {"frames_per_kind": frames, "duration_s": duration, "steps": steps,
                              "clean": {"fallbacks": clean["ecu"]["fallbacks"], "refused": _refused(clean)},
                              "attacks": {}}
    lines = [f"hil bench attack: {frames} forged frames of each kind against a {duration:g} s lock-step run "
             f"({steps} steps), SecOC 24-bit MAC"]
    for kind in kinds:
        args = {"kind": kind, "per_frame": per_frame, "budget": frames,
                "recorded": recording if kind == "replay-restart" else None}
        rep, attacker = _run(scenario, base / kind, args)
        refused = _refused(rep)
        sent = attacker.sent if attacker is not None else 0
        n_refused = sum(refused.values())
        same = rep["metrics"] == clean["metrics"]
        accepted = _used(rep) - _used(clean)  # beyond what the genuine frames alone give
        row = {"sent": sent, "refused": refused, "accepted": accepted,
               "unprocessed": sent - n_refused - accepted,  # still queued when the run ended
               "fallbacks": rep["ecu"]["fallbacks"], "metrics_equal_clean": same, "ecu_updates": rep["ecu"]["updates"]}
        if kind == "random-mac":
            row["expected_false_accepts"] = sent * 2.0 ** -24
        report["attacks"][kind] = row
        verdict = "PASS" if row["accepted"] == 0 and row["fallbacks"] == 0 and same else "FAIL"
        extra = (f", {row['expected_false_accepts']:.4f} expected by chance" if kind == "random-mac" else "")
        lines.append(f"  {kind:15s} sent {sent:7d}  accepted {row['accepted']}{extra}  refused {n_refused} "
                     f"{refused}  still queued at the end {row['unprocessed']}  fallbacks {row['fallbacks']}  "
                     f"metrics {'= clean' if same else 'DIFFER'}: {verdict}")
    return report, lines
