"""The band-corner capture on drives whose shaft-speed band binds (``SQTOCConfig.capture_speed_band``,
``SQTOCConfig.capture_holds_top``; beyond the paper, ``docs/sqtoc.md``).

Drive 168 of the sweep (``benchmarks/bench_drives.py``): ``k1 sigma w3 = 0.955 w2``, so a swing in
the ``(x3, q = x2/(k1 sigma))`` plane wider than the ``x3`` band has ``x2`` outside its band, and
one turn of the shaft is about 430 periods.  Case 2 of ``generate_cases(drive, 20, 0)``; the
reference is the admissible sampled settle optimum (an exact LP, HiGHS).
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from tscontrol.cases import generate_cases
from tscontrol.control.sqtoc import MODES, SQTOCConfig, settle_halfwidth, speed_halfwidth
from tscontrol.optimal import sampled_limit
from tscontrol.params import DrivePars
from tscontrol.sim.abstract_loop import simulate_abstract
from tscontrol.targets import band_halfwidth

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_drives import _sqtoc_config, abstract_gaps  # noqa: E402

DRIVE_168 = dict(p=5, r_s=1.4810467676265775, psi_m=0.34698256727101534, L_d=0.0039158796323336175,
                 L_q=0.02394419154426652, J_m=0.0031044770024844883, J_l=0.025206280073329947,
                 c=373.8808698943188, h=3.968765436252132e-05, v_dc=313.7285416150337, I_max=14.402316074799247)

#: Drive 93 of the sweep: ``k1 sigma w3 = 1.30 w2`` too, but a quarter turn of the shaft is 15 periods.
DRIVE_93 = dict(p=6, r_s=4.984326016812998, psi_m=0.16649831449857996, L_d=0.02162905855847949,
                L_q=0.023601911171557948, J_m=0.001320457909423379, J_l=0.003847922175896627,
                c=1053.3733824256071, h=0.00010401278026602023, v_dc=445.414416820344, I_max=12.182593469361155)

NO_SPEED_BAND = dataclasses.replace(SQTOCConfig(), capture_speed_band=False)
#: The top handed to the time-optimal law, as before ``capture_holds_top``, the final arc's side
#: rule (``final_arc``) and the in-band hold (``capture_hold_band``), each of which since keeps
#: that law from reversing at the top.
TOP_TO_LAW = dataclasses.replace(SQTOCConfig(), capture_holds_top=False, final_arc=0.0, capture_hold_band=False)


@pytest.fixture(scope="module")
def drive():
    return DrivePars(**DRIVE_168)


@pytest.fixture(scope="module")
def case(drive):
    return generate_cases(drive, 20, seed=0)[2]


@pytest.fixture(scope="module")
def optimum(drive, case):
    return sampled_limit(drive, case.x_init, case.x3_ref, case.d, target="settle", M=120)


def test_presets_and_halfwidths(pars, drive):
    assert SQTOCConfig().capture_speed_band and SQTOCConfig().capture_holds_top
    assert not SQTOCConfig.paper().capture_speed_band and not SQTOCConfig.equilibrium().capture_holds_top
    a, w = drive.abstract, band_halfwidth(drive)
    assert speed_halfwidth(drive) == pytest.approx(w[2] / (a.k1 * a.sigma), rel=1e-12)
    # the drive: the x2 band is about as narrow as the x3 band (settle_halfwidth keeps w3);
    # Table 1: 5.2 x3 bands wide
    assert settle_halfwidth(drive) == pytest.approx(w[3]) and speed_halfwidth(drive) < 1.1 * w[3]
    assert speed_halfwidth(pars) > 5 * band_halfwidth(pars)[3]


def test_the_capture_keeps_x2_in_the_band_and_settles_at_the_optimum(drive, case, optimum):
    """Default: 102 samples, the admissible optimum's 102; it never leaves the band once in it.
    Without the speed band the capture took a brake swing of 1.5 x2 bands and waited a quarter
    turn for x2 (205 samples)."""
    h = drive.h
    run = simulate_abstract(drive, case, duration=0.03, config=SQTOCConfig())
    assert run.time_to_band() <= optimum.T + 0.5 * h
    assert run.time_to_band() == run.entry_time()
    assert run.max_abs_x0() <= drive.abstract.x0_hat + 1e-9
    wide = simulate_abstract(drive, case, duration=0.03, config=NO_SPEED_BAND)
    assert wide.time_to_band() >= 1.8 * optimum.T
    # while it waited, the capture held the state with x3 in its band and x2 out of it
    w = band_halfwidth(drive)
    err = np.abs(wide.x[:-1] - wide.x_ss) / w
    waiting = (wide.mode == MODES["capture"]) & (err[:, 3] <= 1) & (err[:, 2] > 1)
    assert waiting.sum() >= 50


def test_a_brake_swing_whose_x2_enters_the_band_soon_is_still_taken():
    """Drive 93, case 8: the brake swing has ``x2`` out of its band for 5 periods after the ramp
    (within ``capture_periods`` plus the ramp's time), and the capture takes it: 19 samples, the
    admissible optimum's 19, with the rollback's last period as the blend makes it
    (``final_arc=0``).  Refusing every swing wider than the ``x2`` band gave 30 samples
    (measured before the rule allowed the later entry).  The default splits that last period
    at the rollback's landing (``final_arc``) and the capture that follows takes 21 samples:
    the split's one cost seen, against 10-30 % gained on the drives whose final arc is long
    (``test_the_final_arc_is_followed_to_the_band``, ``docs/sqtoc.md``)."""
    drive = DrivePars(**DRIVE_93)
    c = generate_cases(drive, 20, seed=0)[8]
    opt = sampled_limit(drive, c.x_init, c.x3_ref, c.d, target="settle", M=120)
    for config, late in ((dataclasses.replace(SQTOCConfig(), final_arc=0.0), 0), (SQTOCConfig(), 2)):
        run = simulate_abstract(drive, c, duration=0.03, config=config)
        assert round(run.time_to_band() / drive.h) == round(opt.T / drive.h) + late
        err = np.abs(run.x[:-1] - run.x_ss) / band_halfwidth(drive)
        assert np.sum((run.mode == MODES["capture"]) & (err[:, 2] > 1)) >= 3


def test_the_capture_holds_the_top_until_the_lqr_takes_over(drive, case):
    """Handing the top of the last swing to the time-optimal law fired a period of reversal there
    (with x0 held at the edge of its band, the LQR could not take over yet): the state left the
    band and settled 100 samples later.  The default has no time-optimal mode after the entry."""
    run = simulate_abstract(drive, case, duration=0.03, config=SQTOCConfig())
    k_in = int(round(run.entry_time() / drive.h))
    after = run.mode[k_in:]
    assert set(np.unique(after).astype(int)) <= {MODES["capture"], MODES["lqr"]}
    top = simulate_abstract(drive, case, duration=0.03, config=TOP_TO_LAW)
    assert top.entry_time() == run.entry_time()
    assert MODES["reversal"] in top.mode[k_in:]
    assert top.time_to_band() >= top.entry_time() + 90 * drive.h


def test_table1_loops_unchanged(pars):
    """On Table 1 neither rule changes a closed loop (here the first 40 cases; all 1050 of
    ``benchmarks/bench_sqtoc_gap.py`` are the same bit for bit)."""
    old = dataclasses.replace(SQTOCConfig(), capture_speed_band=False, capture_holds_top=False)
    for c in generate_cases(pars, 40, 0):
        a = simulate_abstract(pars, c, duration=0.02, config=SQTOCConfig())
        b = simulate_abstract(pars, c, duration=0.02, config=old)
        assert np.array_equal(a.T_e_ref, b.T_e_ref), c.index


def test_the_sweeps_settle_gap_sees_the_change(drive):
    """``benchmarks/bench_drives.py --abstract-only [--set ...]`` reports the SQTOC's gap to the
    admissible sampled settle optimum per case: on drive 168's case 2 about 0 with the default and
    above +80 % with both capture rules off (``--set capture_speed_band=False capture_holds_top=False``)."""
    new = abstract_gaps(drive, 3)
    old = abstract_gaps(drive, 3, _sqtoc_config(["capture_speed_band=False", "capture_holds_top=False"]))
    assert new["stpm_verified"] == old["stpm_verified"] == "3/3"
    assert len(new["settle_gaps"]) == 3 and abs(new["settle_gaps"][2]) <= 0.01
    assert old["settle_gaps"][2] >= 0.8
    with pytest.raises(SystemExit, match="not a scalar field"):
        _sqtoc_config(["capture_speed_bands=False"])


#: Drive 10 of ``benchmarks/bench_drives.py`` (seed 0): the x2 band binds (``w2/(k1 sigma)`` is 0.30
#: of the x3 band), the final arcs last 20-50 periods, so the capture cannot take them over.
DRIVE_10 = dict(p=2, r_s=0.7426566016245935, psi_m=0.07845473328901764, L_d=0.0143312965168229,
                L_q=0.014444290881475355, J_m=0.005408825350750501, J_l=0.006114440593727526,
                c=286.1432463477436, h=0.00010079510023564281, v_dc=307.995864761786, I_max=116.76447636539984)


@pytest.mark.parametrize("index", [0, 1, 3])
def test_the_final_arc_is_followed_to_the_band(index):
    """The rollback lands on Gamma's final-arc circle inside a period; without the split period
    and the final arc's side (``final_arc=0``) the next plans saw the state a hair across Gamma
    and started a second manoeuvre: 20-30 % later than the admissible settle optimum (measured
    26.2, 19.9, 30.3 %).  With them the loop settles at that optimum."""
    drive = DrivePars(**DRIVE_10)
    c = generate_cases(drive, 20, seed=0)[index]
    opt = sampled_limit(drive, c.x_init, c.x3_ref, c.d, target="settle", M=120)
    run = simulate_abstract(drive, c, duration=0.05, config=SQTOCConfig())
    assert run.time_to_band() <= opt.T + 0.5 * drive.h
    assert not run.leaves_band_after_entry()
    assert run.max_abs_x0() <= drive.abstract.x0_hat + 1e-9
    # one manoeuvre: once the rollback is over, no reversal (a second manoeuvre's start) before
    # the band; the final arc itself runs as expansion (u = u_e) or the capture
    k_in = int(round(run.entry_time() / drive.h))
    rolled = np.flatnonzero(run.mode[:k_in] == MODES["rollback"])
    assert rolled.size and not np.isin(run.mode[rolled[-1]:k_in], [MODES["reversal"]]).any()
    old = simulate_abstract(drive, c, duration=0.05, config=dataclasses.replace(SQTOCConfig(), final_arc=0.0))
    assert old.time_to_band() >= 1.15 * opt.T


def test_the_final_arc_side_stays_off_gammas_hold_arc(pars):
    """Deployed case 51 of Table 1 (a -12.9 Nm step with the load turning at -218 rad/s el.): its
    swing is held at the torque limit next to Gamma's hold arc.  The side rule applied wherever
    ``x3`` lay near Gamma flipped the side there and started a second manoeuvre (6.36 -> 7.93 ms);
    held to Gamma's final arc (off the torque limit, near it in ``x0`` too) it leaves the loop
    as it was without the final arc."""
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.sqtoc import sqtoc_preset
    from tscontrol.sim.scenarios import run_drive_step

    case = generate_cases(pars, 60, 0)[51]
    times = []
    for final_arc in (0.05, 0.0):
        cfg = dataclasses.replace(sqtoc_preset("settle"), final_arc=final_arc)
        run = run_drive_step(pars, case.x3_ref, d=case.d, omega_l0=case.omega_l0, plant="drive-avg", duration=0.03,
                             x_init=case.x_init, seed=case.index, controller_config=ControllerConfig(sqtoc=cfg),
                             jit=True)
        times.append(run.metrics()["time_to_band"])
        assert MODES["reversal"] not in run["sqtoc_mode"][: int(round(times[-1] / pars.h))]
    assert times[0] == times[1] == pytest.approx(6.36e-3, abs=0.5 * pars.h)
