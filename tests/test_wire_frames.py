"""hil/wire/frames.py against the DBC: numba packing agrees with cantools, both ways.

The reference is `hil/wire/hil.dbc` read by cantools (and a bitwise CRC written here,
independent of the table-driven one). Random values are seeded; edge values and
saturation are checked explicitly.
"""
import numpy as np
import pytest

from hil.wire import frames as f
from hil.wire.dbc import database

N_RANDOM = 1500  # per frame and direction
U8 = np.uint8


def crc8_bitwise(data: bytes) -> int:
    """CRC-8/AUTOSAR, the textbook bit-at-a-time way (independent of the table)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def message(frame_id):
    return database().get_message_by_frame_id(frame_id)


def cantools_frame(frame_id, raw: dict) -> bytes:
    """Encode raw signal values with cantools, with the CRC byte computed over the rest."""
    msg = message(frame_id)
    body = msg.encode({**raw, "crc": 0}, scaling=False, strict=True)
    return msg.encode({**raw, "crc": crc8_bitwise(body[:-1])}, scaling=False, strict=True)


def random_raw(rng, frame_id) -> dict:
    """Random raw values over every signal's full DBC range (CRC left out)."""
    out = {}
    for sig in message(frame_id).signals:
        if sig.name == "crc":
            continue
        if sig.is_signed:
            lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
        else:
            lo, hi = 0, (1 << sig.length) - 1
        out[sig.name] = int(rng.integers(lo, hi, endpoint=True))
    return out


# --- the DBC itself -------------------------------------------------------------------

def test_dbc_loads_strict_with_fd_frames_and_the_frame_table():
    db = database()
    assert {m.frame_id for m in db.messages} == set(f.FRAMES)
    for frame_id, (name, length, is_fd, _brs) in f.FRAMES.items():
        msg = db.get_message_by_frame_id(frame_id)
        assert (msg.name, msg.length, msg.is_fd, msg.is_extended_frame) == \
            (name, length, is_fd, False)
        assert msg.signals[-1].name == "crc" and msg.signals[-1].start == 8 * (length - 1)
        assert all(s.byte_order == "little_endian" for s in msg.signals)
        # the signals tile the payload exactly: no gap, no overlap
        bits = sorted((s.start, s.length) for s in msg.signals)
        assert sum(n for _, n in bits) == 8 * length
        assert all(a + n == b for (a, n), (b, _) in zip(bits, bits[1:]))
    assert db.get_message_by_name("GateCommand").is_fd
    assert db.get_message_by_name("PlantSample").is_fd
    assert not db.get_message_by_name("DriveStatus").is_fd


def test_struct_layouts_match_the_frame_lengths():
    assert f.GATE_COMMAND_STRUCT.size == f.GATE_COMMAND_LEN
    assert f.PLANT_SAMPLE_STRUCT.size == f.PLANT_SAMPLE_LEN
    assert f.DRIVE_COMMAND_STRUCT.size == f.DRIVE_COMMAND_LEN
    assert f.DRIVE_STATUS_STRUCT.size == f.DRIVE_STATUS_LEN


# --- CRC ------------------------------------------------------------------------------

def test_crc8_autosar_check_value():
    assert f.crc8_autosar(np.frombuffer(b"123456789", U8), 9) == 0xDF
    assert crc8_bitwise(b"123456789") == 0xDF
    assert f.crc8_autosar(np.zeros(0, U8), 0) == 0x00  # init ^ xorout


def test_crc8_table_agrees_with_bitwise_on_random_data():
    rng = np.random.default_rng(3)
    for _ in range(300):
        # one block, several (CRC8_BLOCK = 16), a partial last one
        data = rng.integers(0, 256, int(rng.integers(1, 64)), dtype=U8)
        assert f.crc8_autosar(data, len(data)) == crc8_bitwise(data.tobytes())
    for n in range(0, 3 * f.CRC8_BLOCK + 2):   # every length across the block boundaries
        data = rng.integers(0, 256, n + 3, dtype=U8)
        assert f.crc8_autosar(data, n) == crc8_bitwise(data[:n].tobytes())


@pytest.mark.parametrize("frame_id", sorted(f.FRAMES))
def test_every_single_bit_flip_is_detected(frame_id):
    rng = np.random.default_rng(frame_id)
    good = np.frombuffer(cantools_frame(frame_id, random_raw(rng, frame_id)), U8).copy()
    unpack = {
        f.GATE_COMMAND_ID: lambda b: f.unpack_gate_command(b, np.zeros(4, np.int32))[1],
        f.PLANT_SAMPLE_ID: lambda b: f.unpack_plant_sample(b, np.zeros(6, np.int32))[1],
        f.DRIVE_COMMAND_ID: lambda b: f.unpack_drive_command(b)[-1],
        f.DRIVE_STATUS_ID: lambda b: f.unpack_drive_status(b)[-1],
    }[frame_id]
    assert unpack(good)
    for bit in range(8 * len(good)):
        bad = good.copy()
        bad[bit // 8] ^= 1 << (bit % 8)
        assert not unpack(bad), f"flip of bit {bit} not detected"


# --- GateCommand ----------------------------------------------------------------------

def test_gate_command_pack_agrees_with_cantools():
    rng = np.random.default_rng(10)
    msg = message(f.GATE_COMMAND_ID)
    out = np.zeros(12, U8)
    for i in range(N_RANDOM):
        tick = int(rng.integers(0, 1 << 40))  # wraps modulo 2^32
        # mostly in range, sometimes beyond: compare values saturate
        gate = rng.integers(-2000, 70000, 4).astype(np.int32) if i % 4 == 0 else \
            rng.integers(0, 65536, 4).astype(np.int32)
        gate[3] = rng.integers(0, 256)
        assert f.pack_gate_command(tick, gate, out) == 12
        raw = msg.decode(out.tobytes(), scaling=False, decode_choices=False)
        assert raw["tick"] == tick % (1 << 32)
        assert [raw["cmp_a"], raw["cmp_b"], raw["cmp_c"]] == \
            [min(max(int(c), 0), 65535) for c in gate[:3]]
        mode = int(gate[3])
        assert (raw["gate_enable"], raw["gate_kind"], raw["gate_reserved"]) == \
            (mode & 1, (mode >> 1) & 3, mode >> 3)
        assert raw["crc"] == crc8_bitwise(out[:11].tobytes())
        assert f.GATE_COMMAND_STRUCT.unpack(out.tobytes())[:5] == \
            (raw["tick"], raw["cmp_a"], raw["cmp_b"], raw["cmp_c"], mode)


def test_gate_command_unpack_agrees_with_cantools():
    rng = np.random.default_rng(11)
    gate = np.zeros(4, np.int32)
    for _ in range(N_RANDOM):
        raw = random_raw(rng, f.GATE_COMMAND_ID)
        data = np.frombuffer(cantools_frame(f.GATE_COMMAND_ID, raw), U8)
        tick, ok = f.unpack_gate_command(data, gate)
        assert ok and tick == raw["tick"]
        mode = raw["gate_enable"] | raw["gate_kind"] << 1 | raw["gate_reserved"] << 3
        assert list(gate) == [raw["cmp_a"], raw["cmp_b"], raw["cmp_c"], mode]
        fields = np.zeros(4, np.int32)   # the unchecked read of the batch loop: the same fields
        assert f.gate_command_fields(data, fields) == tick and np.array_equal(fields, gate)


def test_gate_command_edges_and_short_buffer():
    out = np.zeros(12, U8)
    gate = np.zeros(4, np.int32)
    for tick, cmp, mode in [(0, 0, 0), ((1 << 32) - 1, 65535, 255), (1 << 32, -1, 5)]:
        f.pack_gate_command(tick, np.array([cmp, cmp, cmp, mode], np.int32), out)
        t, ok = f.unpack_gate_command(out, gate)
        assert ok and t == tick % (1 << 32)
        assert list(gate) == [min(max(cmp, 0), 65535)] * 3 + [mode]
    before = out.copy()
    assert f.pack_gate_command(1, gate, np.zeros(11, U8)) == 0
    assert f.unpack_gate_command(out[:11], gate) == (0, False)
    assert np.array_equal(out, before)


# --- PlantSample ----------------------------------------------------------------------

def test_plant_sample_pack_agrees_with_cantools():
    rng = np.random.default_rng(20)
    msg = message(f.PLANT_SAMPLE_ID)
    out = np.zeros(16, U8)
    for i in range(N_RANDOM):
        tick = int(rng.integers(0, 1 << 40))
        codes = rng.integers(0, 4096, 6).astype(np.int32)
        codes[4] = rng.integers(-(1 << 20), 1 << 20)  # an encoder count wraps
        codes[5] = rng.integers(0, 256)
        if i % 5 == 0:
            codes[:4] = rng.integers(-100, 70000, 4)  # ADC codes saturate
        assert f.pack_plant_sample(tick, codes, out) == 16
        raw = msg.decode(out.tobytes(), scaling=False, decode_choices=False)
        assert raw["tick"] == tick % (1 << 32)
        assert [raw[k] for k in ("adc_ia", "adc_ib", "adc_ic", "adc_vdc")] == \
            [min(max(int(c), 0), 65535) for c in codes[:4]]
        assert raw["encoder"] == int(codes[4]) % 65536
        assert raw["status"] == codes[5]
        assert raw["crc"] == crc8_bitwise(out[:15].tobytes())
        assert f.PLANT_SAMPLE_STRUCT.unpack(out.tobytes()) == tuple(raw.values())


def test_plant_sample_unpack_agrees_with_cantools():
    rng = np.random.default_rng(21)
    codes = np.zeros(6, np.int32)
    names = ("adc_ia", "adc_ib", "adc_ic", "adc_vdc", "encoder", "status")
    for _ in range(N_RANDOM):
        raw = random_raw(rng, f.PLANT_SAMPLE_ID)
        data = np.frombuffer(cantools_frame(f.PLANT_SAMPLE_ID, raw), U8)
        tick, ok = f.unpack_plant_sample(data, codes)
        assert ok and tick == raw["tick"]
        assert list(codes) == [raw[k] for k in names]


# --- DriveCommand ---------------------------------------------------------------------

def test_drive_command_pack_agrees_with_cantools():
    rng = np.random.default_rng(30)
    msg = message(f.DRIVE_COMMAND_ID)
    out = np.zeros(8, U8)
    cases = [(int(rng.integers(-(1 << 33), 1 << 33)) if i % 5 == 0
              else int(rng.integers(-(1 << 31), 1 << 31)),
              int(rng.integers(0, 256)), int(rng.integers(0, 256)), int(rng.integers(0, 999)))
             for i in range(N_RANDOM)]
    cases += [(0, 0, 0, 0), (2**31 - 1, 255, 255, 255), (-2**31, 1, 1, 256), (2**40, 0, 1, 1)]
    for reference, mode, flags, alive in cases:
        assert f.pack_drive_command(reference, mode, flags, alive, out) == 8
        raw = msg.decode(out.tobytes(), scaling=False, decode_choices=False)
        expect_ref = min(max(reference, -2**31), 2**31 - 1)
        assert raw["reference"] == expect_ref
        assert (raw["drive_mode"], raw["enable"], raw["flags_reserved"], raw["alive"]) == \
            (mode, flags & f.FLAG_ENABLE, flags >> 1, alive % 256)
        assert raw["crc"] == crc8_bitwise(out[:7].tobytes())
        scaled = msg.decode(out.tobytes(), decode_choices=False)
        assert scaled["reference"] == pytest.approx(expect_ref * f.REFERENCE_SCALE, abs=1e-9)
        assert f.DRIVE_COMMAND_STRUCT.unpack(out.tobytes())[:4] == \
            (expect_ref, mode, flags, alive % 256)


def test_drive_command_unpack_agrees_with_cantools():
    rng = np.random.default_rng(31)
    for _ in range(N_RANDOM):
        raw = random_raw(rng, f.DRIVE_COMMAND_ID)
        data = np.frombuffer(cantools_frame(f.DRIVE_COMMAND_ID, raw), U8)
        reference, mode, flags, alive, ok = f.unpack_drive_command(data)
        assert ok
        assert (reference, mode, flags, alive) == (
            raw["reference"], raw["drive_mode"], raw["enable"] | raw["flags_reserved"] << 1,
            raw["alive"])


# --- DriveStatus ----------------------------------------------------------------------

def test_drive_status_pack_agrees_with_cantools_encode_in_range():
    """Physical float32 values in range: our bytes are cantools' encoding of the same value."""
    rng = np.random.default_rng(40)
    msg = message(f.DRIVE_STATUS_ID)
    out = np.zeros(8, U8)
    for _ in range(N_RANDOM):
        speed = np.float32(rng.uniform(-327.68, 327.67))
        torque = np.float32(rng.uniform(-32.768, 32.767))
        state, fault, alive = (int(v) for v in rng.integers(0, 256, 3))
        assert f.pack_drive_status(speed, torque, state, fault, alive, out) == 8
        body = msg.encode({"speed": float(speed), "torque": float(torque), "drive_state": state,
                           "fault": fault, "alive": alive, "crc": 0}, strict=True)
        assert out[:7].tobytes() == body[:7]
        assert out[7] == crc8_bitwise(body[:7])
        decoded = msg.decode(out.tobytes(), decode_choices=False)
        got = f.unpack_drive_status(out)
        assert got[-1]
        assert got[:5] == (decoded["speed"], decoded["torque"], state, fault, alive)
        assert abs(got[0] - speed) <= 0.005 + 1e-9 and abs(got[1] - torque) <= 0.0005 + 1e-9


def test_drive_status_saturates_speed_and_torque():
    msg = message(f.DRIVE_STATUS_ID)
    out = np.zeros(8, U8)
    cases = [  # (speed, torque) -> (speed raw, torque raw)
        ((0.0, 0.0), (0, 0)),
        ((327.67, 32.767), (32767, 32767)),
        ((-327.68, -32.768), (-32768, -32768)),
        ((400.0, 1e6), (32767, 32767)),
        ((-1e9, -40.0), (-32768, -32768)),
        ((np.inf, -np.inf), (32767, -32768)),
        ((np.nan, np.nan), (0, 0)),
        ((0.005, 0.0005), (0, 0)),    # half-way rounds to even, as cantools' round()
        ((0.015, -0.0015), (2, -2)),
    ]
    for dtype in (np.float32, np.float64):
        for (speed, torque), (speed_raw, torque_raw) in cases:
            f.pack_drive_status(dtype(speed), dtype(torque), 3, 7, 9, out)
            raw = msg.decode(out.tobytes(), scaling=False, decode_choices=False)
            if dtype is np.float64 or speed in (0.0, 400.0, -1e9) or not np.isfinite(speed):
                assert (raw["speed"], raw["torque"]) == (speed_raw, torque_raw), (speed, torque)
            else:  # float32 of a decimal is not the decimal: within one bit
                assert abs(raw["speed"] - speed_raw) <= 1 and abs(raw["torque"] - torque_raw) <= 1
            assert (raw["drive_state"], raw["fault"], raw["alive"]) == (3, 7, 9)
            # the saturated frame is exactly cantools' encoding of the clamped raw values
            assert out.tobytes() == cantools_frame(f.DRIVE_STATUS_ID, {
                "speed": raw["speed"], "torque": raw["torque"], "drive_state": 3,
                "fault": 7, "alive": 9})


def test_drive_status_unpack_agrees_with_cantools():
    rng = np.random.default_rng(41)
    msg = message(f.DRIVE_STATUS_ID)
    for _ in range(N_RANDOM):
        raw = random_raw(rng, f.DRIVE_STATUS_ID)
        data = cantools_frame(f.DRIVE_STATUS_ID, raw)
        scaled = msg.decode(data, decode_choices=False)
        speed, torque, state, fault, alive, ok = f.unpack_drive_status(np.frombuffer(data, U8))
        assert ok
        assert (speed, torque) == (scaled["speed"], scaled["torque"])
        assert (state, fault, alive) == (raw["drive_state"], raw["fault"], raw["alive"])
        assert f.DRIVE_STATUS_STRUCT.unpack(data)[:2] == (raw["speed"], raw["torque"])


def test_short_buffers_are_refused_without_writing():
    assert f.pack_plant_sample(0, np.zeros(6, np.int32), np.zeros(15, U8)) == 0
    assert f.pack_drive_command(0, 0, 0, 0, np.zeros(7, U8)) == 0
    assert f.pack_drive_status(0.0, 0.0, 0, 0, 0, np.zeros(7, U8)) == 0
    codes = np.full(6, -1, np.int32)
    assert f.unpack_plant_sample(np.zeros(15, U8), codes) == (0, False)
    assert list(codes) == [-1] * 6
    assert f.unpack_drive_command(np.zeros(7, U8))[-1] is False
    assert f.unpack_drive_status(np.zeros(7, U8))[-1] is False
