"""The bus budget (dbc.budget) of the shipped CAN layouts: the refusal of a hot path that cannot fit
its period, the load warnings, the loop latency and the decimation that fits, and the budget of
every shipped preset as RunPlan.of checks it."""

from __future__ import annotations

import pytest

import hil
from dbc.budget import HOT_LIMIT, TOTAL_LIMIT, budget, fitting_every
from dbc.busload import frame_time
from dbc.layouts import LAYOUTS, LOGGING_MODES
from experiments import presets
from firmware_model.boards import BOARDS
from hil import Experiment, HilError
from hil.experiment.bus import RAMP_REF_RATE, frame_lengths
from hil.running.plan import RunPlan

LENGTHS = frame_lengths()
#: The shipped board layouts: (layout, sample rate, task time), as the boards give them.
BOARD_CASES = [("ds1103-fd5-2ch", 10_000.0, 20e-6), ("ds1104-fd5", 4_000.0, 40e-6)]


def t_fd(n_bytes: int) -> float:
    """Worst-case CAN FD frame time at 1/5 Mbit/s (dbc.busload)."""
    return frame_time(n_bytes, True, 1e6, 5e6, stuffing=True, brs=True)


def t_fd_by_hand(n_bytes: int) -> float:
    """The same from the bit counts: 17 arbitration bits + their 4 stuff bits + 13 tail bits at
    1 Mbit/s; ESI, DLC, data, the dynamic stuff bits after BRS, stuff count, CRC-17 and its 6
    fixed stuff bits at 5 Mbit/s (payloads of 8, 12 and 16 bytes are valid FD lengths)."""
    data_field = 5 + 8 * n_bytes
    dynamic = (17 + data_field - 1) // 4 - (17 - 1) // 4
    return (17 + 4 + 13) / 1e6 + (data_field + dynamic + 4 + 17 + 6) / 5e6


def fitted(name: str, f_s: float, task: float, logging: str, ref_rate: float = RAMP_REF_RATE):
    every = fitting_every(LAYOUTS[name], LENGTHS, f_s, task_time=task, logging=logging, ref_rate=ref_rate)
    return every, budget(LAYOUTS[name], LENGTHS, f_s, task_time=task, telemetry_every=every, truth_every=every,
                         logging=logging, ref_rate=ref_rate)


def test_frame_times_independently():
    assert LENGTHS["BENCH_Meas"][1] == 16 and LENGTHS["TGT_Pwm"][1] == 12 and LENGTHS["BENCH_Adc"][1] == 8
    for n, us in ((16, 72.6), (12, 64.6), (8, 56.6)):
        assert t_fd(n) == pytest.approx(us * 1e-6, abs=1e-12)
        assert t_fd_by_hand(n) == pytest.approx(us * 1e-6, abs=1e-12)


def test_rig_2025_at_10_khz_is_refused_with_the_figures():
    b = budget(LAYOUTS["rig-2025"], LENGTHS, 10_000.0, task_time=20e-6, telemetry_every=1, truth_every=1)
    meas, pwm = t_fd(16), t_fd(12)
    assert (round(meas * 1e6, 1), round(pwm * 1e6, 1), round((meas + pwm) * 1e6, 1)) == (72.6, 64.6, 137.2)
    f_max = 1.0 / (meas + pwm)
    assert round(f_max) == 7289
    assert b.f_max == pytest.approx(f_max, rel=1e-12)
    problems = b.problems()
    assert len(problems) == 1
    p = problems[0]
    for text in ("channel A", "BENCH_Meas 72.6 us", "TGT_Pwm 64.6 us", "= 137.2 us", "per 100 us period",
                 "1/5 Mbit/s", "rig-2025", "at most 7289 Hz"):
        assert text in p, (text, p)
    a = b.channels[0]
    assert a.hot_time == pytest.approx(meas + pwm, abs=1e-15)
    assert a.hot_load == pytest.approx((meas + pwm) / 100e-6, rel=1e-12)


def test_rig_2025_at_4_khz_fits_but_warns_on_the_total_load():
    b = budget(LAYOUTS["rig-2025"], LENGTHS, 4_000.0, task_time=40e-6, telemetry_every=1, truth_every=1)
    assert b.problems() == []
    a = b.channels[0]
    assert a.hot_load == pytest.approx((t_fd(16) + t_fd(12)) * 4000, rel=1e-12)
    assert a.hot_load < HOT_LIMIT
    # every frame of the layout by hand: hot frames, telemetry (32 B) and truth (24 B) at 4 kHz,
    # HIL_Ref (12 B) at 10 Hz, three heartbeats (8 B) at 100 Hz; all worst-case at 1/5 Mbit/s
    by_hand = ((t_fd(16) + t_fd(12) + frame_time(32, True, 1e6, 5e6) + frame_time(24, True, 1e6, 5e6)) * 4000
               + t_fd(12) * 10 + 3 * t_fd(8) * 100)
    assert a.total_load == pytest.approx(by_hand, rel=1e-12)
    assert a.total_load > TOTAL_LIMIT
    warnings = b.warnings()
    assert len(warnings) == 1
    assert "channel A" in warnings[0] and "over 90%" in warnings[0] and f"{by_hand:.0%}" in warnings[0]


@pytest.mark.parametrize("logging", LOGGING_MODES)
@pytest.mark.parametrize(("name", "f_s", "task"), BOARD_CASES)
def test_board_layouts_fit_with_the_fitting_decimation(name, f_s, task, logging):
    _, b = fitted(name, f_s, task, logging)
    assert b.problems() == []
    assert b.warnings() == []
    for c in b.channels:
        assert c.hot_load < HOT_LIMIT, c.name
        assert c.total_load < TOTAL_LIMIT, c.name
    d = b.as_dict()
    assert d["warnings"] == [] and set(d["channels"]) == {c.name for c in LAYOUTS[name].channels}
    assert any(line.startswith("  loop latency:") for line in b.lines())


def test_hot_load_by_hand():
    _, b = fitted("ds1103-fd5-2ch", 10_000.0, 20e-6, "channel")
    ch = {c.name: c for c in b.channels}
    assert ch["A"].hot_load == pytest.approx(t_fd(8) / 100e-6, rel=1e-12)        # BENCH_Adc
    assert ch["B"].hot_load == pytest.approx(t_fd(12) / 100e-6, rel=1e-12)       # TGT_Pwm
    assert ch["L"].hot_load == 0.0
    _, b4 = fitted("ds1104-fd5", 4_000.0, 40e-6, "channel")
    assert b4.channels[0].hot_load == pytest.approx((t_fd(8) + t_fd(12)) / 250e-6, rel=1e-12)


def test_loop_latency_and_delay_periods():
    _, b3 = fitted("ds1103-fd5-2ch", 10_000.0, 20e-6, "channel")
    lat3 = t_fd(LENGTHS["BENCH_Adc"][1]) + 20e-6 + t_fd(LENGTHS["TGT_Pwm"][1])
    assert b3.latency == pytest.approx(lat3, abs=1e-12)
    assert b3.latency > 100e-6 and b3.delay_periods == 2
    assert b3.latency_worst >= b3.latency
    _, b4 = fitted("ds1104-fd5", 4_000.0, 40e-6, "channel")
    lat4 = t_fd(8) + 40e-6 + t_fd(12)
    assert b4.latency == pytest.approx(lat4, abs=1e-12)
    assert b4.latency < 250e-6 and b4.delay_periods == 1
    assert b4.latency_worst >= b4.latency
    assert b4.delay_periods_worst >= b4.delay_periods


@pytest.mark.parametrize("ref_rate", [10.0, RAMP_REF_RATE])
@pytest.mark.parametrize("logging", LOGGING_MODES)
@pytest.mark.parametrize(("name", "f_s", "task"), BOARD_CASES)
def test_fitting_every_is_the_smallest(name, f_s, task, logging, ref_rate):
    every, b = fitted(name, f_s, task, logging, ref_rate)
    assert 1 <= every < 1000
    assert all(c.total_load <= TOTAL_LIMIT for c in b.channels)
    if every > 1:
        worse = budget(LAYOUTS[name], LENGTHS, f_s, task_time=task, telemetry_every=every - 1,
                       truth_every=every - 1, logging=logging, ref_rate=ref_rate)
        assert any(c.total_load > TOTAL_LIMIT for c in worse.channels)
    if logging == "decimated":
        assert every > 1        # telemetry and truth every sample do not fit the control channels


def _preset_runs() -> list[tuple[str, Experiment]]:
    out = []
    for name in presets():
        exp = hil.load_experiment(name)
        out.append((name, exp))
        # every variant; of a Monte Carlo study draw 0 (the draws of the presets leave the bus alone)
        out.extend((f"{name}[{label}]", v) for label, _, where, v in exp.iter_variants() if not where["draw"])
    return out


@pytest.mark.slow
def test_every_shipped_preset_has_a_clean_budget():
    runs = _preset_runs()
    assert len(presets()) >= 20 and len(runs) > len(presets())
    for name, exp in runs:
        plan = RunPlan.of(exp)
        bud = plan.can.budget
        assert bud.problems() == [], name
        assert bud.warnings() == [], name
        assert bud.f_s == BOARDS[exp.board].f_s, name
        assert bud.layout.name == BOARDS[exp.board].can_layout, name


def test_rig_2025_on_ds1103_is_refused_by_the_plan():
    d = {"name": "rig2025", "board": "DS1103", "motor": "alonge2014", "duration": 0.01,
         "bench": {"u_dc": 560.0}, "can": {"layout": "rig-2025"},
         "schedule": [{"t": 0.0, "mode": "RUN", "flux": 1.0, "speed": 0.0}]}
    exp = Experiment.from_dict(d, "<test>")
    with pytest.raises(HilError) as err:
        RunPlan.of(exp)
    msg = str(err.value)
    f_max = 1.0 / (t_fd(16) + t_fd(12))
    for text in ("<test>", "channel A", "137.2 us", "100 us period", f"{f_max:.0f} Hz", "7289 Hz"):
        assert text in msg, (text, msg)
