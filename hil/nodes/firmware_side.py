"""The firmware's side of the link: frames in, ISRs, frames out, for any `Firmware`.

This is the drive's CAN driver and main loop, shared by every way of running firmware
(the in-process runner, the `hil firmware` bus node, replay): one implementation, so that
they are bit-identical by construction.

Per tick k (docs/architecture.md "Time"): `drive_command()` keeps the DriveCommands
received ahead of their millisecond (the host sends them ahead, see hil.nodes.host);
`plant_sample()` latches DriveCommand(m) into the input registers at tick k = 10 m (in
real time: the newest one received, if any), writes PlantSample(k) into the input registers, runs
the firmware's `tick` (fast ISR, then the slow ones that are due) and packs GateCommand(k),
plus DriveStatus(m) on ticks k = 10 m. In lock-step the node first waits until
`command_ready(k)`: the pending command is DriveCommand(m) (alive counter m mod 256).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from firmware.program import Firmware
from hil.faults import FrameFaults
from hil.wire import frames

SLOW_DIVISOR = 10  # fast ticks per 1 kHz host period
MAX_PENDING = 8    # DriveCommands kept ahead of their millisecond


@njit(cache=True, nogil=True, inline="always")  # inlined: the compiled loops call it every tick
def _load_sample(buf, inputs, codes, last_tick, sealed=False):
    """PlantSample bytes -> input registers; returns the tick the firmware runs.

    -1: a short frame (runs nothing); -2: a stale frame (a tick not after `last_tick`, a
    late or repeated copy: runs nothing). A frame with a bad CRC runs the next tick
    (`last_tick + 1`) with `sample_ok = 0` and the previous codes: its bytes are not
    trusted, not even its tick. sealed=True (the batch loop, which packed the frame itself
    and injects no faults) skips the CRC check, which could only pass there: 5 % of that
    loop's instructions."""
    if buf.shape[0] < frames.PLANT_SAMPLE_LEN:
        return np.int64(-1)
    if sealed:
        tick, ok = frames.plant_sample_fields(buf, codes), True
    else:
        tick, ok = frames.unpack_plant_sample(buf, codes)
    r = inputs[0]
    if not ok:
        r.tick = last_tick + 1
        r.sample_ok = 0
        return r.tick
    if last_tick >= 0 and tick <= last_tick:
        return np.int64(-2)
    r.tick = tick
    for ch in range(4):
        r.adc[ch] = codes[ch]
    r.enc_count = codes[4]
    r.plant_status = codes[5]
    r.sample_ok = 1
    return np.int64(tick)


@njit(cache=True, nogil=True)
def _load_command(buf, inputs):
    """DriveCommand bytes -> input registers (marked fresh for the next tick)."""
    reference, mode, flags, alive, ok = frames.unpack_drive_command(buf)
    r = inputs[0]
    r.cmd_ok = 1 if ok else 0
    r.cmd_fresh = 1
    r.cmd_alive = alive
    if ok:
        r.cmd_ref = reference
        r.cmd_mode = mode
        r.cmd_enable = flags & frames.FLAG_ENABLE
    return alive


@njit(cache=True, nogil=True, inline="always")  # inlined: the compiled loops call it every tick
def _emit(inputs, outputs, gate, gate_buf, status_buf, alive):
    """Output registers -> GateCommand(k) bytes, and DriveStatus bytes on 1 kHz ticks.

    Returns True when a DriveStatus was packed."""
    o = outputs[0]
    for leg in range(3):
        gate[leg] = o.cmp[leg]
    gate[3] = o.gate_mode
    tick = inputs[0].tick
    frames.pack_gate_command(tick, gate, gate_buf)
    if tick % SLOW_DIVISOR == 0:
        frames.pack_drive_status(o.status_speed, o.status_torque, o.drive_state, o.fault_code,
                                 alive & 0xFF, status_buf)
        return True
    return False


def as_u8(data) -> np.ndarray:
    """A frame's payload (bytes, bytearray or uint8 array) as a uint8 array, no copy."""
    return data if isinstance(data, np.ndarray) else np.frombuffer(data, dtype=np.uint8)


class FirmwareSide:
    """One firmware instance and its link buffers."""

    def __init__(self, firmware: Firmware, firmware_cfg: dict, board_cfg: dict, plan=None):
        self.firmware = firmware
        # bus faults this side applies as a sender, and the host's DriveCommand faults it
        # must know of so as not to wait for a command that will not come (hil.faults)
        self.gate_faults = FrameFaults(plan, "GateCommand")
        self.status_faults = FrameFaults(plan, "DriveStatus")
        self.command_faults = FrameFaults(plan, "DriveCommand")
        self.last_tick = -1       # the last tick run
        self.stale_samples = 0    # PlantSamples refused as late or repeated copies
        self.out_gates: list = []   # the GateCommand frames to send for the last tick run
        self.out_status: list = []  # the DriveStatus frames to send for it
        (self.inputs, self.state, self.params, self.outputs,
         self.counters, self.timing, self.probe) = firmware.new_memory(firmware_cfg, board_cfg)
        self._tick = firmware.tick
        self._codes = np.zeros(6, dtype=np.int32)
        self._probe_codes = np.zeros(6, dtype=np.int32)
        self._gate = np.zeros(4, dtype=np.int32)
        self.gate_buf = np.zeros(frames.GATE_COMMAND_LEN, dtype=np.uint8)
        self.status_buf = np.zeros(frames.DRIVE_STATUS_LEN, dtype=np.uint8)
        self.status_alive = 0
        self._pending: dict[int, np.ndarray] = {}  # alive counter -> DriveCommand bytes
        self.latest_only = False  # real time: latch the newest command, do not wait

    def drive_command(self, data) -> int:
        """Keep a DriveCommand until its 1 kHz tick; returns its alive counter."""
        arr = np.zeros(frames.DRIVE_COMMAND_LEN, dtype=np.uint8)
        payload = as_u8(data)[:frames.DRIVE_COMMAND_LEN]
        arr[:len(payload)] = payload
        alive = int(arr[6])
        self._pending[alive] = arr
        if len(self._pending) > MAX_PENDING:
            self._pending.pop(next(iter(self._pending)))
        return alive

    def command_ready(self, k: int) -> bool:
        """True unless tick k is a 1 kHz tick still waiting for its DriveCommand(k/10)."""
        if k % SLOW_DIVISOR != 0 or ((k // SLOW_DIVISOR) & 0xFF) in self._pending:
            return True
        return bool(self.command_faults.idx) and self.command_faults.count(k) == 0  # dropped

    def _latch_command(self, k: int) -> None:
        alive = (k // SLOW_DIVISOR) & 0xFF
        command = self._pending.pop(alive, None)
        if command is None and self.latest_only and self._pending:
            command = self._pending.pop(next(reversed(self._pending)))
        if command is not None:
            _load_command(command, self.inputs)

    def next_tick(self, data) -> int:
        """The tick a PlantSample would run, without running it: its tick if its CRC is
        good and it is newer than the last tick run, the next tick for a bad CRC, -1 for a
        stale or short frame."""
        buf = as_u8(data)
        if len(buf) < frames.PLANT_SAMPLE_LEN:
            return -1
        tick, ok = frames.unpack_plant_sample(buf, self._probe_codes)
        if not ok:
            return self.last_tick + 1
        return int(tick) if tick > self.last_tick else -1

    def plant_sample(self, data: np.ndarray) -> tuple[int, bool]:
        """Run tick k from PlantSample(k). Returns (k, status_sent).

        `gate_buf` then holds GateCommand(k) and, when status_sent, `status_buf` holds
        DriveStatus(k / 10). A short frame returns (-1, False) and runs nothing."""
        k = int(_load_sample(as_u8(data), self.inputs, self._codes, self.last_tick))
        if k < 0:
            if k == -2:
                self.stale_samples += 1
            self.out_gates, self.out_status = [], []
            return k, False
        self.last_tick = k
        self.inputs[0]["cmd_fresh"] = 0
        if k % SLOW_DIVISOR == 0:
            self._latch_command(k)
        self._tick(self.inputs, self.state, self.params, self.outputs,
                   self.counters, self.timing, self.probe)
        sent = bool(_emit(self.inputs, self.outputs, self._gate, self.gate_buf,
                          self.status_buf, self.status_alive))
        if sent:
            self.status_alive = (self.status_alive + 1) & 0xFF
        if self.gate_faults.idx:
            self.out_gates = self.gate_faults.send(k, self.gate_buf)
        else:
            self.out_gates = [self.gate_buf]
        if not sent:
            self.out_status = []
        elif self.status_faults.idx:
            self.out_status = self.status_faults.send(k, self.status_buf)
        else:
            self.out_status = [self.status_buf]
        return k, sent

    def protection_counters(self) -> dict:
        """The firmware's protection state (firmware.protection.REPORTED_STATE) and this
        side's own counters, for report.json."""
        from firmware.board import FAULT_NAMES
        from firmware.protection import REPORTED_STATE

        s = self.state[0]
        out = {name: int(s[name]) for name in REPORTED_STATE if name in self.state.dtype.names}
        if "prot_fault" in out:
            out["prot_fault_name"] = FAULT_NAMES.get(out["prot_fault"], "unknown")
        out["stale_samples"] = self.stale_samples
        return out
