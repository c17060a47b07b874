"""SRM plant against scipy solve_ivp: constant voltages, a PWM pattern, the diode case.

The reference integrates model (3) (or the flux model (2)) piecewise between the PWM
edges at rtol 1e-10, with a terminal event where a phase current reaches zero; the phase
is then held at zero while its voltage is <= 0, as the asymmetric bridge's diodes do.
"""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant import Plant
from plant.openloop import constant_gates, run_gates, run_voltages

TS = 100e-6
R, L0, L1, NR, J, PSI_S = 5.0, 0.030, 0.020, 8, 0.001, 0.25
I_TOL = 1e-4    # [A]
W_TOL = 1e-6    # [rad/s]


def _ind(theta):
    ang = NR * theta - np.arange(3) * 2 * np.pi / 3
    return L0 - L1 * np.cos(ang), NR * L1 * np.sin(ang)


def _rhs(u, conducting, b, load, saturating):
    def f(t, z):
        q, w, th = z[:3], z[3], z[4]
        ind, kk = _ind(th)
        if saturating:
            i = -(PSI_S / ind) * np.log1p(-q / PSI_S)
            dq = u - R * i
            x = i * ind / PSI_S
            te = np.sum(kk * PSI_S**2 / ind**2 * (1 - np.exp(-x) - x * np.exp(-x)) * conducting)
        else:
            i = q
            dq = (u - (R + kk * w) * i) / ind
            te = np.sum(0.5 * kk * i * i * conducting)
        dq = dq * conducting
        return [*dq, (te - load(t, w) - b * w) / J, w]
    return f


def reference(segments, x0, b=0.0, load=lambda t, w: 0.0, saturating=False):
    """States at the end of each segment: segments = [(t0, t1, (u_a, u_b, u_c)), ...]."""
    i0 = np.array(x0[:3], float)
    if saturating:
        ind, _ = _ind(x0[4])
        q = -PSI_S * np.expm1(-i0 * ind / PSI_S)
    else:
        q = i0
    z = np.array([*q, x0[3], x0[4]], float)
    out = []
    for t0, t1, u in segments:
        u = np.asarray(u, float)
        tau = t0
        while tau < t1:
            conducting = np.array([0.0 if (z[j] <= 0 and u[j] <= 0) else 1.0 for j in range(3)])
            events = []
            for j in range(3):
                if conducting[j] and z[j] > 0:
                    ev = (lambda jj: lambda t, zz: zz[jj])(j)
                    ev.terminal, ev.direction = True, -1
                    events.append((j, ev))
            sol = solve_ivp(_rhs(u, conducting, b, load, saturating), (tau, t1), z, method="DOP853",
                            rtol=1e-10, atol=1e-13, events=[e for _, e in events] or None)
            z = sol.y[:, -1].copy()
            tau = sol.t[-1]
            if sol.status == 1:
                for k, (j, _) in enumerate(events):
                    if len(sol.t_events[k]):
                        z[j] = 0.0
        out.append(z.copy())
    res = np.array(out)
    if saturating:
        for k in range(len(res)):
            ind, _ = _ind(res[k, 4])
            res[k, :3] = np.where(res[k, :3] > 0, -(PSI_S / ind) * np.log1p(-res[k, :3] / PSI_S), 0.0)
    return res


def pwm_segments(gates, counts, vdc, n0=0):
    """Reference segments of PWM gate commands (bipolar chopping), tick by tick."""
    segs = []
    for k, g in enumerate(gates):
        t0 = (n0 + k) * TS
        d = np.clip(g[:3] / counts, 0, 1)
        a, b = TS * (1 - d) / 2, TS * (1 + d) / 2
        edges = sorted({0.0, TS, *a, *b})
        for e0, e1 in zip(edges[:-1], edges[1:]):
            if e1 - e0 <= 0:
                continue
            mid = 0.5 * (e0 + e1)
            u = [vdc if a[j] <= mid < b[j] else -vdc for j in range(3)]
            segs.append((t0 + e0, t0 + e1, u))
    return segs


def _last_of_tick(segs, n):
    """Indices of the segment ending each tick."""
    ends = np.array([s[1] for s in segs])
    return [int(np.argmin(abs(ends - (k + 1) * TS))) for k in range(n)]


def _assert_close(x_plant, x_ref, i_tol=I_TOL, w_tol=W_TOL):
    i_err = np.max(abs(x_plant[:, :3] - x_ref[:, :3]))
    w_err = np.max(abs(x_plant[:, 3] - x_ref[:, 3]))
    assert i_err < i_tol, f"current error {i_err:.3g} A"
    assert w_err < w_tol, f"speed error {w_err:.3g} rad/s"
    print(f"max error: {i_err:.2e} A, {w_err:.2e} rad/s")
    return i_err, w_err


@pytest.mark.parametrize("flux_model", ["linear", "saturating"])
def test_constant_voltages_match_solve_ivp(flux_model):
    plant = Plant({"kind": "srm", "flux_model": flux_model}, converter={"v_dc": 100.0},
                  mechanics={"theta0": 0.05})
    n = 300
    u = np.tile([40.0, 0.0, 25.0], (n, 1))
    res = run_voltages(plant, u)
    ref = reference([(k * TS, (k + 1) * TS, u[k]) for k in range(n)], res.x[0],
                    saturating=flux_model == "saturating")
    _assert_close(res.x[1:], ref)
    assert abs(res.x[-1, 3]) > 1.0     # the rotor was accelerated
    assert np.all(res.x[:, 1] == 0.0)  # 0 V on a dead phase: exactly no current


def test_pwm_pattern_switching_matches_solve_ivp():
    counts, vdc = 5000, 100.0
    plant = Plant({"kind": "srm"}, converter={"model": "switching", "v_dc": vdc,
                                              "pwm_period_counts": counts},
                  mechanics={"theta0": 0.1, "b": 1e-3})
    rng = np.random.default_rng(3)
    n = 300
    gates = np.zeros((n, 4), np.int32)
    gates[:, 0] = rng.integers(2600, 4500, n)     # phase a pushed up
    gates[:, 1] = rng.integers(1500, 3000, n)     # phase b: mostly falling, hits zero
    gates[:, 2] = 5000 - gates[:, 0] // 2
    gates[:, 3] = 1                               # enable, PWM
    res = run_gates(plant, gates)
    segs = pwm_segments(gates, counts, vdc)
    ref = reference(segs, res.x[0], b=1e-3)[_last_of_tick(segs, n)]
    i_err, w_err = _assert_close(res.x[1:], ref)
    assert np.all(res.x[:, :3] >= 0.0)
    assert abs(res.x[-1, 3]) > 0.5


def test_diode_current_falls_to_zero_and_stays_exactly_zero():
    vdc = 100.0
    plant = Plant({"kind": "srm"}, converter={"model": "switching", "v_dc": vdc},
                  mechanics={"theta0": 0.02})
    n_on, n_off = 40, 100
    gates = np.vstack([constant_gates(n_on, 2, 1, 0, 0b011),     # STATE: a on, b freewheel
                       constant_gates(n_off, 0, 0, 0, 0b011)])   # STATE: all off (-Vdc)
    res = run_gates(plant, gates)
    segs = [(k * TS, (k + 1) * TS, [vdc, 0.0, -vdc] if k < n_on else [-vdc] * 3)
            for k in range(n_on + n_off)]
    ref = reference(segs, res.x[0])
    _assert_close(res.x[1:], ref)
    ia = res.state("i_a")
    assert ia[n_on] > 1.0                     # it did conduct
    assert np.all(res.x[:, :3] >= 0.0)        # never negative
    zero_from = np.argmax(ia[n_on:] == 0.0) + n_on
    assert zero_from < n_on + 40              # -Vdc drives it to zero within a few ms
    assert np.all(ia[zero_from:] == 0.0)      # and it stays exactly zero
    # while held at zero, no voltage is applied, and the mean voltage shows the crossing
    assert np.all(res.output("u_a")[zero_from:] == 0.0)
    assert -vdc < res.output("u_a")[zero_from - 1] <= 0.0


def test_saturating_small_current_limit_is_linear():
    u = np.tile([0.05, 0.02, 0.0], (200, 1))   # currents of ~10 mA: x = i L/psi_s ~ 1e-3
    lin = run_voltages(Plant({"kind": "srm"}, mechanics={"rotor": "locked", "theta0": 0.1}), u)
    sat = run_voltages(Plant({"kind": "srm", "flux_model": "saturating"},
                             mechanics={"rotor": "locked", "theta0": 0.1}), u)
    i_lin = lin.x[-1, :3]
    assert i_lin[0] > 5e-3
    assert np.allclose(sat.x[:, :3], lin.x[:, :3], rtol=2e-3, atol=1e-9)
    assert np.allclose(sat.output("T_e"), lin.output("T_e"), rtol=5e-3, atol=1e-12)
    # and at large current the saturating phase carries more current for the same volts
    big = np.tile([100.0, 0.0, 0.0], (200, 1))
    lin_b = run_voltages(Plant({"kind": "srm"}, mechanics={"rotor": "locked", "theta0": 0.1}), big)
    sat_b = run_voltages(Plant({"kind": "srm", "flux_model": "saturating"},
                               mechanics={"rotor": "locked", "theta0": 0.1}), big)
    assert sat_b.x[50, 0] > 1.05 * lin_b.x[50, 0]


def test_saturating_torque_is_the_co_energy_derivative():
    # dW'/dtheta at constant current by central differences on W'(i, theta)
    plant = Plant({"kind": "srm", "flux_model": "saturating"},
                  mechanics={"rotor": "locked", "theta0": 0.03})
    u = np.tile([150.0, 0.0, 0.0], (30, 1))
    res = run_voltages(plant, u)
    i, th = res.x[-1, 0], res.x[-1, 4]

    def coenergy(theta):
        f = _ind(theta)[0][0] / PSI_S
        return PSI_S * (i - (1 - math.exp(-i * f)) / f)
    h = 1e-6
    torque = (coenergy(th + h) - coenergy(th - h)) / (2 * h)
    # the tick-mean output vs the end value: compare with one more tick held at that current
    y = np.zeros(5)
    x = res.x[-1].copy()
    r_i = R * i
    plant.kernel_step_voltages(x, plant.p, np.array([r_i, 0.0, 0.0]), 0.0, 1e-9, y)
    assert y[3] == pytest.approx(torque, rel=1e-5)
    assert i > 5.0   # deep in saturation (x = i L/psi_s > 1)


@pytest.mark.parametrize("model", ["average", "switching"])
@pytest.mark.parametrize("flux_model", ["linear", "saturating"])
def test_the_zero_crossing_search_lands_on_the_zero_and_hands_its_step_over(model, flux_model):
    # plant.srm._crossing_time: a conducting phase driven to zero by -Vdc within a step.
    # Its first point is the frozen equation's zero; the result must be the RK4 step's own
    # zero (|psi| <= 1e-11 Wb there), and the state it hands over must be the one the
    # caller's `_step` to that time would compute, bit for bit (the caller reuses it)
    from plant import srm
    from plant.mechanics import constants as mechanics_constants

    plant = Plant({"kind": "srm", "flux_model": flux_model},
                  converter={"model": model, "v_dc": 600.0},
                  mechanics={"rotor": "driven", "driven_speed": 100.0, "theta0": 0.3})
    p = plant.p
    q, mc = srm._constants(p), mechanics_constants(p)
    h = 100e-6 if model == "average" else 50e-6
    cs = (math.cos(NR * 0.3), math.sin(NR * 0.3))
    u = (-600.0, 0.0, 0.0)
    searched = 0
    for psi0 in (0.004, 0.01, 0.02):   # crossings early, mid and late in the step
        z = (psi0, 0.0, 0.0, 100.0, 0.3, 0.0, 0.0, 0.0)
        args = (q, mc, *u, 1.0, 0.0, 0.0, 0.0)
        z1, _ = srm._step(z, cs, h, *args)
        if z1[0] >= 0.0:
            continue
        t, z_at, cs_at, landed = srm._crossing_time(z, cs, h, 0, *args, z1[0])
        searched += 1
        assert 0.0 < t < h
        assert landed and abs(z_at[0]) <= 1e-11
        z_again, cs_again = srm._step(z, cs, t, *args)
        assert z_again == z_at and cs_again == cs_at
        # and the frozen estimate it started from was close: the RK4 zero is within 5 %
        ind, _ = srm._inductances_cs(q, *cs)
        a = R / ind[0] if flux_model == "linear" else None
        if a is not None:
            assert abs(math.log1p(a * psi0 / 600.0) / a - t) < 0.05 * t
    assert searched == 3
