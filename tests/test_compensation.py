"""Tests of the firmware's inverter model and its dead-time / device-drop compensation
(firmware_model/inverter_model.py and its use in TargetApplication.step).

The reference is the bench's averaged leg written out here from the specification (not
imported from host/), eqs. (1)-(2) of firmware_model/inverter_model.py:
    i > 0:  u = (d - t_d f)(u_dc - v_on) - (1 - d + t_d f) v_d - r_on i
    i < 0:  u = (d + t_d f)(u_dc + v_d) + (1 - d - t_d f) v_on - r_on i
with the factors d -+ t_d f clamped to [0, 1] and no dead time at d = 0 or 1 exactly.
"""

from __future__ import annotations

import math
import random

import pytest

import firmware_model.app as app_module
from firmware_model.app import FLUXING, MODE_RUN, RUN, TargetApplication, TargetConfig
from firmware_model.boards import get_board
from firmware_model.inverter_model import InverterModel, compensate_duty, model_voltage
from firmware_model.machine_model import MotorModel
from firmware_model.modulation import duties_to_voltage, pole_voltages_to_vector

_SQRT3_2 = math.sqrt(3.0) / 2.0


def bench_pole_voltage(d: float, i: float, u_dc: float, t_d: float, f: float, v_on: float, v_d: float,
                       r_on: float) -> float:
    """The specification's averaged leg for i != 0 (the reference of these tests)."""
    d = min(max(d, 0.0), 1.0)
    tf = 0.0 if d in (0.0, 1.0) else t_d * f
    if i > 0.0:
        e = min(max(d - tf, 0.0), 1.0)
        return e * (u_dc - v_on) - (1.0 - e) * v_d - r_on * i
    e = min(max(d + tf, 0.0), 1.0)
    return e * (u_dc + v_d) + (1.0 - e) * v_on - r_on * i


def random_model(rng: random.Random, **kw) -> InverterModel:
    f = rng.choice((4_000.0, 10_000.0, 16_000.0))
    prm = {"compensate": True, "dead_time": rng.uniform(0.0, 3e-6), "v_on": rng.uniform(0.0, 2.5),
           "v_on_diode": rng.uniform(0.0, 2.0), "r_on": rng.uniform(0.0, 0.3), "band": rng.uniform(0.01, 0.5),
           "f_pwm": f}
    prm.update(kw)
    return InverterModel(**prm)


# =========================================================================================
# (a) the compensation inverts the bench's leg
# =========================================================================================

def test_compensated_duty_gives_the_ideal_voltage_through_the_bench_formulas():
    # 1e-9 V: the inversion is exact algebra, a few float operations on numbers of at most
    # ~1e3 V (rounding ~1e-13); a wrong sign or a missing term is >= 1e-3 V.
    rng = random.Random(1)
    checked = 0
    for _ in range(20_000):
        m = random_model(rng)
        u_dc = rng.uniform(24.0, 800.0)
        d = rng.uniform(0.0, 1.0)
        i = rng.choice((-1.0, 1.0)) * rng.uniform(m.band, 10.0)     # away from zero: outside the band
        tf = m.dead_time_fraction
        dp = compensate_duty(d, i, u_dc, *m.params())
        assert 0.0 <= dp <= 1.0
        if not tf < dp < 1.0 - tf:      # the ideal voltage is beyond what the leg can make: clipped
            continue
        checked += 1
        u = bench_pole_voltage(dp, i, u_dc, m.dead_time, m.f_pwm, m.v_on, m.v_on_diode, m.r_on)
        assert abs(u - d * u_dc) < 1e-9, (m, u_dc, d, i, dp, u)
        # the firmware's model of the duty sent is the bench's leg
        assert model_voltage(dp, i, u_dc, *m.params()) == pytest.approx(u, abs=1e-9)
    assert checked > 17_000


def test_model_voltage_is_the_bench_leg_outside_the_band_including_the_clamps():
    rng = random.Random(2)
    for _ in range(20_000):
        m = random_model(rng, dead_time=rng.uniform(0.0, 0.4) / 10_000.0, f_pwm=10_000.0)
        u_dc = rng.uniform(24.0, 800.0)
        d = rng.choice((0.0, 1.0, rng.uniform(0.0, 0.05), rng.uniform(0.95, 1.0), rng.uniform(0.0, 1.0),
                        rng.uniform(-0.5, 1.5)))
        i = rng.choice((-1.0, 1.0)) * rng.uniform(m.band, 10.0)
        u = bench_pole_voltage(d, i, u_dc, m.dead_time, m.f_pwm, m.v_on, m.v_on_diode, m.r_on)
        assert model_voltage(d, i, u_dc, *m.params()) == pytest.approx(u, abs=1e-9)


def test_no_dead_time_where_the_leg_does_not_switch():
    m = InverterModel(dead_time=2e-6, v_on=1.0, v_on_diode=0.8, r_on=0.1)
    u_dc = 300.0
    assert m.model_voltage(1.0, 2.0, u_dc) == pytest.approx(u_dc - 1.0 - 0.2, abs=1e-12)   # upper IGBT
    assert m.model_voltage(1.0, -2.0, u_dc) == pytest.approx(u_dc + 0.8 + 0.2, abs=1e-12)  # upper diode
    assert m.model_voltage(0.0, 2.0, u_dc) == pytest.approx(-0.8 - 0.2, abs=1e-12)          # lower diode
    assert m.model_voltage(0.0, -2.0, u_dc) == pytest.approx(1.0 + 0.2, abs=1e-12)          # lower IGBT
    # just inside: the whole dead time is lost (t_d f = 0.02 of the period)
    assert m.model_voltage(1.0 - 1e-12, 2.0, u_dc) == pytest.approx(0.98 * 299.0 - 0.02 * 0.8 - 0.2, abs=1e-6)


def test_the_compensation_is_exact_inside_the_band_too():
    # Both branches have the slope u_dc + v_d - v_on in d, so the blended model of the blended
    # duty is the ideal voltage at any current, not only outside the band.
    rng = random.Random(3)
    checked = 0
    for _ in range(20_000):
        m = random_model(rng)
        u_dc = rng.uniform(24.0, 800.0)
        d = rng.uniform(0.0, 1.0)
        i = rng.uniform(-1.2, 1.2) * m.band
        tf = m.dead_time_fraction
        dp = m.compensate_duty(d, i, u_dc)
        if not tf < dp < 1.0 - tf:
            continue
        checked += 1
        assert abs(m.model_voltage(dp, i, u_dc) - d * u_dc) < 1e-9
        # and the model is the linear blend of the two legs there
        s = min(max(i / m.band, -1.0), 1.0)
        u_p = bench_pole_voltage(dp, 1.0, u_dc, m.dead_time, m.f_pwm, m.v_on, m.v_on_diode, 0.0) - m.r_on * i
        u_m = bench_pole_voltage(dp, -1.0, u_dc, m.dead_time, m.f_pwm, m.v_on, m.v_on_diode, 0.0) - m.r_on * i
        assert m.model_voltage(dp, i, u_dc) == pytest.approx(0.5 * (1 + s) * u_p + 0.5 * (1 - s) * u_m, abs=1e-9)
    assert checked > 17_000


def test_compensated_duty_is_clamped_and_an_uncharged_link_is_left_alone():
    m = InverterModel(compensate=True, dead_time=2e-6, v_on=1.5, v_on_diode=1.0, r_on=0.2)
    assert m.compensate_duty(1.0, 5.0, 300.0) == 1.0
    assert m.compensate_duty(0.0, -5.0, 300.0) == 0.0
    assert m.compensate_duty(1.3, -5.0, 300.0) <= 1.0
    for u_dc in (0.0, 0.5, 1.0, math.nan):
        assert m.compensate_duty(0.5, 3.0, u_dc) == 0.5


# =========================================================================================
# (c) dead time only: the correction is t_d f sign(i), linear inside the band
# =========================================================================================

@pytest.mark.parametrize("f_pwm, t_d, band", [(10_000.0, 2e-6, 0.1), (4_000.0, 3e-6, 0.25), (16_000.0, 1e-6, 0.05)])
def test_dead_time_only_correction(f_pwm, t_d, band):
    m = InverterModel(compensate=True, dead_time=t_d, f_pwm=f_pwm, band=band)
    tf = t_d * f_pwm
    rng = random.Random(4)
    for _ in range(5_000):
        d = rng.uniform(0.1, 0.9)
        u_dc = rng.uniform(24.0, 800.0)
        i = rng.uniform(band, 20.0)
        assert m.compensate_duty(d, i, u_dc) - d == pytest.approx(tf, abs=1e-15)
        assert m.compensate_duty(d, -i, u_dc) - d == pytest.approx(-tf, abs=1e-15)
        x = rng.uniform(-1.0, 1.0)
        assert m.compensate_duty(d, x * band, u_dc) - d == pytest.approx(x * tf, abs=1e-15)
    assert m.compensate_duty(0.5, 0.0, 300.0) == 0.5
    # the error the correction removes: -u_dc t_d f sign(i) away from zero
    assert m.model_voltage(0.5, 3.0, 300.0) - 150.0 == pytest.approx(-300.0 * tf, abs=1e-12)
    assert m.model_voltage(0.5, -3.0, 300.0) - 150.0 == pytest.approx(300.0 * tf, abs=1e-12)


def test_zero_parameters_are_the_identity_to_the_bit():
    m = InverterModel(compensate=True)
    rng = random.Random(5)
    for _ in range(20_000):
        d = rng.choice((0.0, 1.0, rng.uniform(0.0, 1.0)))
        i = rng.uniform(-1.0, 1.0) * rng.choice((0.05, 1.0, 10.0))
        u_dc = rng.uniform(0.0, 800.0)
        assert m.compensate_duty(d, i, u_dc) == d
        assert model_voltage(d, i, u_dc, *m.params()) == d * u_dc
    for _ in range(1000):
        d = [rng.uniform(0.0, 1.0) for _ in range(3)]
        u_dc = rng.uniform(0.0, 800.0)
        assert pole_voltages_to_vector(*(x * u_dc for x in d)) == duties_to_voltage(*d, u_dc)


# =========================================================================================
# The task: synthetic measurement counts
# =========================================================================================

LSB = 20.0 / 65536       # the boards' 16-bit +-10 V ADC; calibration 1 V/A and 0.01 V/V
ENC_K = 4 * 2048 / (2.0 * math.pi)


def make_app(inv: InverterModel, **kw) -> TargetApplication:
    model = MotorModel(15.6808, 0.043, 0.4806, 7.1839, 2, 0.0056, 0.0023)    # alonge2014
    cfg = TargetConfig(board=get_board("DS1103"), model=model, fluxing_time=0.01, flux_ready=0.0,
                       inverter_model=inv, **kw)
    app = TargetApplication(cfg)
    app.set_reference(MODE_RUN, 152.0, 0.3, 0.0)
    return app


def adc(x: float) -> int:
    return max(-32768, min(32767, round(x / LSB)))


def drive(app: TargetApplication, n: int, seed: int, tracking: bool, u_dc: float = 560.0,
          record: list | None = None, w_m: float = 150.0) -> list[tuple]:
    """Step the task n samples. The currents are synthetic: a rotating vector with noise
    (``tracking`` False) or the task's own reference of the sample before plus noise (a
    current loop that follows, so the voltages stay in the linear range). Returns per sample
    (state, d_a, d_b, d_c, u_next, i_a, i_b, (theta, omega_s, i_d_ref, i_q_ref) of the FOC,
    what ``record`` holds after the step)."""
    rng = random.Random(seed)
    out = []
    i_ab = 0j
    for k in range(n):
        t = k * app.T_s
        if tracking:
            foc = app.foc
            i_ab = complex(foc.i_d_ref, foc.i_q_ref) * complex(math.cos(foc.theta), math.sin(foc.theta))
            i_ab += complex(rng.gauss(0.0, 0.02), rng.gauss(0.0, 0.02))
        else:
            i_ab = 2.0 * complex(math.cos(2 * w_m * t + 0.3), math.sin(2 * w_m * t + 0.3))
            i_ab += complex(rng.gauss(0.0, 0.2), rng.gauss(0.0, 0.2))
        ia = adc(i_ab.real)
        ib = adc(-0.5 * i_ab.real + _SQRT3_2 * i_ab.imag)
        enc = round(w_m * t * ENC_K) & 0xFFFFFF
        if record is not None:
            record.clear()
        app.step(ia, ib, enc, 0, adc(u_dc * 0.01 + rng.gauss(0.0, 0.002)))
        foc = app.foc
        out.append((app.state, app.d_a, app.d_b, app.d_c, app.u_next, ia * LSB, ib * LSB,
                    (foc.theta, foc.omega_s, foc.i_d_ref, foc.i_q_ref), tuple(record) if record is not None else ()))
    return out


@pytest.mark.parametrize("tracking", [False, True])
@pytest.mark.parametrize("polarity", ["reference", "measured"])
def test_zero_parameters_leave_the_task_bit_identical(tracking, polarity):
    """(b) compensate on with a model of all zeros: the same duties and u_next, to the bit, as
    compensate off (the band still blends: 0.1 A, crossed by the noisy currents)."""
    a = drive(make_app(InverterModel()), 400, 7, tracking)
    b = drive(make_app(InverterModel(compensate=True, polarity=polarity)), 400, 7, tracking)
    assert {s for s, *_ in a} >= {FLUXING, RUN}
    assert a == b


def test_compensate_off_is_the_default():
    app = make_app(InverterModel())
    assert app.cfg.inverter_model == InverterModel() and not app._compensate
    assert TargetConfig(board=get_board("DS1103"), model=app.model).inverter_model == InverterModel()


@pytest.mark.parametrize("polarity", ["reference", "measured"])
@pytest.mark.parametrize("tracking", [False, True])
def test_the_estimators_get_the_commanded_voltage(monkeypatch, polarity, tracking):
    """(d) With the compensation, u_next (the firmware's reconstruction from the compensated
    duties and its model) is the commanded voltage, that of the duties before compensation,
    within 1e-6 V where no duty clips, and the duties sent are not those."""
    pre: list = []
    svpwm = app_module.svpwm_duties

    def recording(u_alpha, u_beta, u_dc):
        d = svpwm(u_alpha, u_beta, u_dc)
        pre.append((d, u_dc))
        return d

    monkeypatch.setattr(app_module, "svpwm_duties", recording)
    inv = InverterModel(compensate=True, dead_time=2e-6, v_on=1.2, v_on_diode=0.9, r_on=0.15, band=0.2,
                        polarity=polarity)
    tf = inv.dead_time_fraction
    rows = drive(make_app(inv), 600, 11, tracking, record=pre)
    checked = 0
    largest = 0.0
    for state, d_a, d_b, d_c, u_next, *_, rec in rows:
        if state not in (FLUXING, RUN):
            assert not rec
            continue
        ((d0, u_dc),) = rec
        if not all(tf < d < 1.0 - tf for d in (d_a, d_b, d_c)):
            continue
        checked += 1
        assert abs(u_next - duties_to_voltage(*d0, u_dc)) < 1e-6
        largest = max(largest, max(abs(x - y) for x, y in zip((d_a, d_b, d_c), d0, strict=True)))
    assert checked > (550 if tracking else 200)     # the untracked currents drive the voltage into the limit
    assert largest > 0.9 * tf           # the duties were compensated


@pytest.mark.parametrize("polarity", ["reference", "measured"])
def test_the_polarity_current(polarity):
    """Dead time only and a band wider than the currents: d' - d = t_d f i/band, which
    reads back the current each phase was compensated for."""
    band = 50.0
    inv = InverterModel(compensate=True, dead_time=2e-6, band=band, polarity=polarity)
    tf = inv.dead_time_fraction
    app = make_app(inv)
    rows = drive(app, 300, 13, True)
    rows_ref = drive(make_app(InverterModel()), 300, 13, True)
    seen = 0
    for row, row_ref in zip(rows, rows_ref, strict=True):
        state, d_a, d_b, d_c, _, i_a, i_b, foc, _ = row
        if state not in (FLUXING, RUN):
            continue
        # the task without compensation ran the same (an encoder drive: the current model
        # does not use the voltage), so its state of sample k gives the expected currents
        assert row_ref[0] == state and row_ref[7] == foc
        d0 = row_ref[1:4]
        got = [band * (x - y) / tf for x, y in zip((d_a, d_b, d_c), d0, strict=True)]
        if polarity == "measured":
            want = [i_a, i_b, -i_a - i_b]
        else:
            th = foc[0] + 1.5 * app.T_s * foc[1]
            i_ab = complex(foc[2], foc[3]) * complex(math.cos(th), math.sin(th))
            want = [i_ab.real, -0.5 * i_ab.real + _SQRT3_2 * i_ab.imag, -0.5 * i_ab.real - _SQRT3_2 * i_ab.imag]
        assert got == pytest.approx(want, abs=1e-6)
        seen += 1
    assert seen > 250


# =========================================================================================
# (e) validation
# =========================================================================================

@pytest.mark.parametrize("kw, field", [
    ({"dead_time": -1e-6}, "dead_time"),
    ({"v_on": -0.1}, "v_on"),
    ({"v_on_diode": -0.1}, "v_on_diode"),
    ({"r_on": -0.01}, "r_on"),
    ({"r_on": math.nan}, "r_on"),
    ({"dead_time": 50e-6}, "dead_time"),                        # = 0.5/f_pwm at 10 kHz
    ({"dead_time": 130e-6, "f_pwm": 4_000.0}, "dead_time"),     # > 0.5/f_pwm = 125 us
    ({"band": 0.0}, "band"),
    ({"band": -0.1}, "band"),
    ({"f_pwm": 0.0}, "f_pwm"),
    ({"f_pwm": -10_000.0}, "f_pwm"),
    ({"polarity": "predicted"}, "polarity"),
    ({"compensate": "yes"}, "compensate"),
])
def test_validation_names_the_field(kw, field):
    with pytest.raises(ValueError, match=rf"inverter_model\.{field}\b"):
        InverterModel(**kw)
