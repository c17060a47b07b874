"""SynRM plant against scipy solve_ivp (dq model, eqs (1)-(7) with viscous friction),
for constant phase voltages and a PWM pattern on the two-level inverter; the average
model against the switching model; the amplitude-invariant Park convention; switch-off.
"""
import numpy as np
from scipy.integrate import solve_ivp

from plant import Plant
from plant.layout import P_HMAX as L_HMAX
from plant.openloop import constant_gates, run_gates, run_voltages

TS = 100e-6
RS, LD, LQ, J, B, PP = 2.0, 0.148, 0.0672, 0.00239, 0.012, 2.0
VDC = 150.0


def _rhs(u_abc, load):
    v_al = 2 / 3 * (u_abc[0] - 0.5 * (u_abc[1] + u_abc[2]))
    v_be = (u_abc[1] - u_abc[2]) / np.sqrt(3)

    def f(t, z):
        i_d, i_q, w, th = z
        the = PP * th
        v_d = v_al * np.cos(the) + v_be * np.sin(the)
        v_q = -v_al * np.sin(the) + v_be * np.cos(the)
        we = PP * w
        te = 1.5 * PP * (LD - LQ) * i_d * i_q
        return [(v_d - RS * i_d + we * LQ * i_q) / LD, (v_q - RS * i_q - we * LD * i_d) / LQ,
                (te - load(t, w) - B * w) / J, w]
    return f


def reference(segments, x0, load=lambda t, w: 0.0):
    z = np.array(x0, float)
    out = []
    for t0, t1, u in segments:
        z = solve_ivp(_rhs(np.asarray(u, float), load), (t0, t1), z, method="DOP853",
                      rtol=1e-10, atol=1e-13).y[:, -1]
        out.append(z.copy())
    return np.array(out)


def pwm_segments(gates, counts):
    segs = []
    for k, g in enumerate(gates):
        t0 = k * TS
        d = np.clip(g[:3] / counts, 0, 1)
        a, b = TS * (1 - d) / 2, TS * (1 + d) / 2
        edges = sorted({0.0, TS, *a, *b})
        for e0, e1 in zip(edges[:-1], edges[1:]):
            if e1 > e0:
                mid = 0.5 * (e0 + e1)
                legs = np.array([VDC if a[j] <= mid < b[j] else 0.0 for j in range(3)])
                segs.append((t0 + e0, t0 + e1, legs - legs.mean()))
    return segs


def _errors(x, ref):
    i_err = np.max(abs(x[:, :2] - ref[:, :2]))
    w_err = np.max(abs(x[:, 2] - ref[:, 2]))
    print(f"max error: {i_err:.2e} A, {w_err:.2e} rad/s")
    assert i_err < 1e-4, f"current error {i_err:.3g} A"
    assert w_err < 1e-6, f"speed error {w_err:.3g} rad/s"


def test_constant_voltages_match_solve_ivp():
    plant = Plant({"kind": "synrm"}, mechanics={"theta0": 0.3})
    n = 400
    u = np.tile([60.0, -20.0, -40.0], (n, 1))
    res = run_voltages(plant, u)
    ref = reference([(k * TS, (k + 1) * TS, u[k]) for k in range(n)], res.x[0])
    _errors(res.x[1:], ref)
    assert abs(res.x[-1, 2]) > 1.0


def test_pwm_pattern_switching_matches_solve_ivp():
    counts = 5000
    plant = Plant({"kind": "synrm"}, converter={"model": "switching"},
                  load={"constant": 0.2, "viscous": 1e-3})
    n = 400
    k = np.arange(n)
    ang = 2 * np.pi * 25.0 * k * TS                      # a 25 Hz voltage vector
    duty = 0.5 + 0.35 * np.cos(ang[:, None] - np.arange(3) * 2 * np.pi / 3)
    gates = np.zeros((n, 4), np.int32)
    gates[:, :3] = np.round(duty * counts)
    gates[:, 3] = 1
    res = run_gates(plant, gates)
    segs = pwm_segments(gates, counts)
    ends = [i for i, s in enumerate(segs) if abs(s[1] / TS - round(s[1] / TS)) < 1e-9]
    ref = reference(segs, res.x[0], load=lambda t, w: 0.2 + 1e-3 * w)[ends]
    _errors(res.x[1:], ref)
    assert np.max(abs(res.x[:, 2])) > 5.0


def test_average_mode_matches_switching_period_mean():
    n = 400
    k = np.arange(n)
    duty = 0.5 + 0.3 * np.cos(2 * np.pi * 20.0 * k[:, None] * TS - np.arange(3) * 2 * np.pi / 3)
    gates = np.zeros((n, 4), np.int32)
    gates[:, :3] = np.round(duty * 5000)
    gates[:, 3] = 1
    sw = run_gates(Plant({"kind": "synrm"}, converter={"model": "switching"}), gates)
    av = run_gates(Plant({"kind": "synrm"}, converter={"model": "average"}), gates)
    # the same mean phase voltages every tick
    assert np.allclose(sw.y[:, :3], av.y[:, :3], atol=1e-9)
    # centred PWM: the valley sample is the ripple's mean, so the currents agree to
    # second order in the ripple; the ripple itself is ~Vdc Ts/L ~ 0.2 A
    i_amp = np.max(abs(sw.m[:, :3]))
    assert i_amp > 2.0
    assert np.max(abs(sw.m[:, :3] - av.m[:, :3])) < 0.01 * i_amp
    assert np.max(abs(sw.state("w_M") - av.state("w_M"))) < 0.01 * np.max(abs(sw.state("w_M")))


def test_park_is_amplitude_invariant_and_d_aligned():
    # a phase-a current with the rotor d axis on phase a: i_d = I, i_q = 0
    plant = Plant({"kind": "synrm"}, mechanics={"rotor": "locked", "theta0": 0.0})
    res = run_voltages(plant, np.tile([20.0, -10.0, -10.0], (3000, 1)))
    i_d, i_q = res.x[-1, 0], res.x[-1, 1]
    ia, ib, ic = res.m[-1, :3]
    assert abs(i_q) < 1e-12 and i_d > 0
    assert ia == np.float64(ia) and abs(ia - i_d) < 1e-12          # amplitude invariance
    assert abs(ib + 0.5 * i_d) < 1e-12 and abs(ic + 0.5 * i_d) < 1e-12
    t_end = res.t[-1]
    assert abs(i_d - 20.0 / RS * (1 - np.exp(-t_end * RS / LD))) < 1e-9   # L_d, r_s circuit
    # rotate the rotor by 90 electrical degrees: the same field is now on -q
    plant = Plant({"kind": "synrm"}, mechanics={"rotor": "locked", "theta0": np.pi / 4})
    res = run_voltages(plant, np.tile([20.0, -10.0, -10.0], (3000, 1)))
    assert abs(res.x[-1, 0]) < 1e-9
    assert abs(res.x[-1, 1] + 20.0 / RS * (1 - np.exp(-t_end * RS / LQ))) < 1e-9   # L_q now


def test_switch_off_currents_decay_to_exactly_zero_through_diodes():
    plant = Plant({"kind": "synrm"}, converter={"model": "switching"})
    on = constant_gates(300, 1, 0, 0, 0b011)          # STATE: a up, b and c down
    off = constant_gates(300, 0, 0, 0, 0)             # enable clear
    res = run_gates(plant, np.vstack([on, off]))
    i_abc = res.m[:, :3]
    assert abs(i_abc[300, 0]) > 5.0
    assert np.all(i_abc[-50:] == 0.0)                  # exactly zero at the end
    # energy returns to the bus: the currents reach zero in finite time (a free decay at
    # 0 V, tau = L/r > 30 ms, never would): about 15 A through ~0.1 H against ~100 V
    k_zero = np.argmax(np.all(i_abc[300:] == 0.0, axis=1))
    assert 0 < k_zero < 300
    free = i_abc[300, 0] * np.exp(-k_zero * TS * RS / LD)
    assert free > 0.5 * i_abc[300, 0]
    assert np.all(np.sign(i_abc[300:300 + k_zero, 0]) >= 0)       # no reversal


def test_one_step_per_tick_is_accurate_at_top_speed():
    """SynRM takes a whole 100 us tick in one RK4 step (DEFAULT_H_MAX): at 150 rad/s
    (w_e h = 0.03 rad per step, the scenarios' top speed) it must stay within the bounds."""
    plant = Plant({"kind": "synrm"}, mechanics={"theta0": 0.2})
    assert plant.p[L_HMAX] == TS
    plant.x[2] = 150.0
    n = 300
    u = np.tile([80.0, -10.0, -70.0], (n, 1))
    res = run_voltages(plant, u)
    ref = reference([(k * TS, (k + 1) * TS, u[k]) for k in range(n)], res.x[0])
    _errors(res.x[1:], ref)
    assert np.max(abs(res.x[:, :2])) > 1.0     # currents flowed against the speed voltage
