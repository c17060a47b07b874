"""Sensors: ADC codes (resolution, clamp, offset/gain, seeded noise), encoder, DC bus."""
import math

import numpy as np
import pytest

from plant.sensors import SensorParams, new_rng, sample


def _codes(m, rng=None, **kw):
    sp = SensorParams(**kw).pack()
    codes = np.zeros(6, np.int32)
    sample(np.asarray(m, float), sp, new_rng(0) if rng is None else rng, codes)
    return codes


def test_adc_current_codes_resolution_and_inverse():
    # 12 bit, +-20 A: 4096 codes over 40 A, zero at 2048
    lsb = 40.0 / 4096
    codes = _codes([0.0, 5.0, -7.3, 300.0, 0.0])
    assert codes[0] == 2048
    assert codes[1] == round(5.0 / lsb) + 2048
    assert codes[2] == math.floor(-7.3 / lsb + 0.5) + 2048
    assert codes[3] == round(300.0 / 500.0 * 4096)
    # firmware/board.py's inverse recovers the value within half a code
    for code, value in ((codes[1], 5.0), (codes[2], -7.3)):
        assert abs((code - 2048) * lsb - value) <= 0.5 * lsb
    # 10 bit: four times coarser
    c10 = _codes([5.0, 0, 0, 0, 0], adc_bits=10)
    assert c10[0] == round(5.0 / (40.0 / 1024)) + 512


def test_adc_clamps_to_the_code_range():
    codes = _codes([25.0, -25.0, 19.999, 600.0, 0.0])
    assert codes[0] == 4095 and codes[1] == 0 and codes[2] == 4095 and codes[3] == 4095
    codes = _codes([0.0, 0.0, 0.0, -5.0, 0.0])
    assert codes[3] == 0


def test_adc_offset_and_gain_errors():
    base = _codes([4.0, 0.0, 0, 200.0, 0])
    shifted = _codes([4.0, 0.0, 0, 200.0, 0], adc_offset=3.0, adc_gain=1.1)
    assert shifted[1] == base[1] + 3
    assert shifted[0] == math.floor(4.0 * 1.1 / 40.0 * 4096 + 2048 + 3 + 0.5)
    assert shifted[3] == math.floor(200.0 * 1.1 / 500.0 * 4096 + 3 + 0.5)


def test_adc_noise_is_seeded_reproducible_and_has_the_asked_rms():
    sp = SensorParams(adc_noise=2.0, adc_bits=16).pack()
    m = np.array([0.0, 0.0, 0.0, 250.0, 0.0])

    def run(seed, n=20000):
        rng = new_rng(seed)
        codes = np.zeros(6, np.int32)
        out = np.empty((n, 4))
        for k in range(n):
            sample(m, sp, rng, codes)
            out[k] = codes[:4]
        return out
    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    dev = a[:, 0] - 32768
    assert abs(dev.mean()) < 0.05
    assert np.sqrt(np.mean(dev**2)) == pytest.approx(np.sqrt(4.0 + 1 / 12), rel=0.03)
    assert abs(np.corrcoef(a[:, 0], a[:, 1])[0, 1]) < 0.03   # channels independent


def test_encoder_counts_both_directions_with_uint16_wrap_and_index():
    sp = SensorParams(encoder_lines=1024).pack()   # 4096 counts per revolution
    rng = new_rng(1)
    codes = np.zeros(6, np.int32)
    counts, status = [], []
    thetas = np.concatenate([np.linspace(0.001, 40.0, 4001), np.linspace(40.0, -3.0, 4301)])
    for th in thetas:
        sample(np.array([0, 0, 0, 0, th]), sp, rng, codes)
        counts.append(codes[4])
        status.append(codes[5])
    counts = np.array(counts)
    expect = np.floor(thetas * 4096 / (2 * np.pi)).astype(np.int64) & 0xFFFF
    assert np.array_equal(counts, expect)
    assert counts.min() >= 0 and counts.max() <= 0xFFFF
    assert counts.max() > 60000                    # 40 rad = 26080 counts, -3 rad wraps
    # index: once per revolution crossed, both ways (6 forward, 6 + 1 back, through 0)
    assert sum(status) == int(40.0 / (2 * np.pi)) * 2 + 1
    # reversed direction counts down
    sp_rev = SensorParams(encoder_direction=-1).pack()
    sample(np.array([0, 0, 0, 0, 0.01]), sp_rev, new_rng(1), codes)
    assert codes[4] == (math.floor(-0.01 * 4096 / (2 * math.pi)) & 0xFFFF)
    # index disabled
    sp_no = SensorParams(encoder_index=False).pack()
    rng = new_rng(1)
    seen = 0
    for th in np.linspace(0, 20, 500):
        sample(np.array([0, 0, 0, 0, th]), sp_no, rng, codes)
        seen += codes[5]
    assert seen == 0


def test_sensor_parameter_errors_name_the_key():
    with pytest.raises(ValueError, match="sensors.encoder_lines: must be a power of two"):
        SensorParams(encoder_lines=1000)
    with pytest.raises(ValueError, match="sensors.adc_bits"):
        SensorParams(adc_bits=20)
    with pytest.raises(ValueError, match="sensors.adc_nose: unknown key"):
        SensorParams.from_dict({"adc_nose": 1.0})


def test_precomputed_scales_give_the_formula_codes_exactly():
    """`pack` derives 2^bits, the current scale, the zero code and the revolution shift
    once; the codes must be those of the documented formula, computed here per call."""
    rng = np.random.default_rng(11)
    for bits, gain, offset, lines, direction in ((12, 1.0, 0.0, 1024, 1), (16, 1.013, -3.5, 256, -1),
                                                 (10, 0.97, 2.25, 4096, 1), (8, 1.0, 0.0, 1, -1)):
        sp = SensorParams(adc_bits=bits, adc_gain=gain, adc_offset=offset, encoder_lines=lines,
                          encoder_direction=direction).pack()
        state = new_rng(0)
        codes = np.zeros(6, np.int32)
        full = 2.0 ** bits
        cpr = 4 * lines
        prev_rev = None
        for _ in range(300):
            m = np.array([*rng.uniform(-25.0, 25.0, 3), rng.uniform(0.0, 550.0),
                          rng.uniform(-50.0, 50.0)])
            sample(m, sp, state, codes)
            zero = 0.5 * full + offset
            scale = gain * full / (2.0 * 20.0)
            for ch in range(3):
                want = min(max(math.floor(m[ch] * scale + zero + 0.5), 0), full - 1)
                assert codes[ch] == want
            assert codes[3] == min(max(math.floor(m[3] * gain * full / 500.0 + offset + 0.5), 0),
                                   full - 1)
            absolute = math.floor(direction * m[4] * cpr / (2.0 * math.pi))
            assert codes[4] == absolute & 0xFFFF
            rev = absolute // cpr   # Python's floor division, negative angles included
            assert codes[5] == (0 if prev_rev is None or rev == prev_rev else 1)
            prev_rev = rev
