"""Faults and the safe state (docs/safety.md): NaN/inf measurements, a stale sample, a missed
period and a burst of overruns injected into the closed-loop Fig. 4 step; the Controller
object's flags, counters and recovery; latched trips against transient faults."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tscontrol import DrivePars
from tscontrol.control.controller import (
    DIAG_LABELS, MEM_LABELS, N_MEM, Controller, controller_step_function, initial_memory,
)
from tscontrol.control.safety import FAULT_BITS, SafetyConfig, fault_names
from tscontrol.sim.drive_loop import Y_LABELS, replay
from tscontrol.sim.scenarios import Fault, run_drive_step

NAN, INF = float("nan"), float("inf")
K = SafetyConfig().recovery_samples
T_FAULT = 0.002  # in the middle of the transient (the fault-free step enters the band at 5.4 ms)
COUNTER_START = 65500  # the counters wrap around 1.7 ms into the run


@pytest.fixture(scope="module")
def pars():
    return DrivePars()


@pytest.fixture(scope="module")
def baseline(pars):
    return run_drive_step(pars, -7.3, counter_start=COUNTER_START)


CASES = {
    # name: (fault, expected bit, periods the controller sees the fault)
    "nan_current": (Fault("current", T_FAULT, 5, NAN), "current_sample", 5),
    "inf_current": (Fault("current", T_FAULT, 2, INF), "current_sample", 2),
    "inf_angle": (Fault("angle", T_FAULT, 3, INF), "encoder_sample", 3),
    "angle_glitch": (Fault("angle", T_FAULT, 1, 0.2), "encoder_sample", 1),  # 0.6 rad el. off the filter
    "nan_v_dc": (Fault("v_dc", T_FAULT, 4, NAN), "dc_link_sample", 4),
    "stale_6": (Fault("stale", T_FAULT, 6), "stale_sample", 6),
    "stale_60": (Fault("stale", T_FAULT, 60), "stale_sample", 60),
    "missed_period": (Fault("skip", T_FAULT, 1), "missed_period", 1),
    "overrun_burst": (Fault("skip", T_FAULT, 20, every=2), "missed_period", 10),
}


@pytest.fixture(scope="module", params=list(CASES))
def faulty(request, pars):
    fault, bit, n_seen = CASES[request.param]
    return request.param, fault, bit, n_seen, run_drive_step(pars, -7.3, faults=[fault], counter_start=COUNTER_START)


def test_baseline_has_no_fault_across_the_counter_wrap(baseline):
    assert np.all(baseline["fault_flags"] == 0) and np.all(baseline["safe_state"] == 0)
    assert baseline["tick"].min() == 0 and baseline["tick"].max() == 65535  # wrapped
    assert baseline.metrics()["time_to_band"] < 0.006


def test_fault_injected_in_the_closed_loop(faulty, baseline, pars):
    name, fault, bit, n_seen, run = faulty
    h = pars.h
    k0 = int(np.flatnonzero(run.t >= T_FAULT - 0.5 * h)[0])
    flags = run["fault_flags"].astype(int)
    safe = run["safe_state"] > 0.5
    skip = run["skip"] > 0.5
    ran = ~skip  # periods in which the controller's results were used
    # 1. the flag rises at the right sample: the faulty one (a missed period: the next call)
    first = k0 + 1 if fault.kind == "skip" else k0
    hit = np.flatnonzero(((flags & FAULT_BITS[bit]) != 0) & ran)
    assert hit[0] == first, (name, hit[:3], first)
    assert len(hit) == n_seen
    assert np.all(flags[:first] == 0) and not safe[:first].any()
    assert set(fault_names(flags[first])) == {bit}
    # 2. safe from the first faulty sample until K valid samples in a row; then healthy again
    last_bad = hit[-1]
    ran_idx = np.flatnonzero(ran)
    after = ran_idx[ran_idx > last_bad]
    assert np.all(safe[first:last_bad + 1][ran[first:last_bad + 1]])
    assert np.all(safe[after[:K - 1]]) and np.all(flags[after[:K - 1]] == FAULT_BITS["recovering"])
    assert not safe[after[K - 1]] and not safe[after[K - 1]:].any() and np.all(flags[after[K - 1]:] == 0)
    # 3. zero torque reference and the zero vector: a safe period's duty cycles (applied one
    #    period later; an overrun repeats them) are 0.5 on every leg
    duty = run.Y[:, [Y_LABELS.index(c) for c in ("duty_a", "duty_b", "duty_c")]]
    ks = np.flatnonzero(safe & ran)
    assert np.all(run["T_e_ref"][ks] == 0.0)
    assert np.all(duty[ks + 1] == 0.5)
    assert not np.allclose(duty[first - 1], 0.5)  # it was modulating before
    # 4. nothing non-finite anywhere in the controller's outputs (estimates included)
    diag_cols = [Y_LABELS.index(c) for c in DIAG_LABELS]
    assert np.all(np.isfinite(run.Y[:, diag_cols])) and np.all(np.isfinite(duty))
    # 5. the drive stays safe, the step recovers and still reaches the band (and stays)
    m = run.metrics()
    assert m["max_i_s_ratio"] <= 1.0 and m["max_i_s_peak_ratio"] <= 1.0
    assert math.isfinite(m["time_to_band"]) and m["time_to_band"] <= 0.02, m["time_to_band"]
    assert run["fault_count"][-1] == 1
    # the safe state is real: in the zero vector the motor torque decays (tau = L/r_s, 5 ms)
    # instead of following T_e* (-15 Nm in this part of the step)
    assert np.abs(run.T_e - baseline.T_e).max() > 1.0
    assert abs(run.T_e[ks[-1]]) < abs(run.T_e[first]) - 0.5


def test_memory_never_sees_the_bad_value(pars):
    """Whatever an unusable phase current is (NaN, +-inf, absurd), the memory after the sample
    is the same: the filter predicts from the last valid state, the bad value enters nothing."""
    f = controller_step_function(pars)
    c = Controller(pars)
    for k in range(20):
        c.step([0.3, -0.1, -0.2], 0.01 * k, 560.0, -2.0)
    outs = []
    for bad in (NAN, INF, -INF, 1e31, 1e4):
        duty, mem, diag = f([bad, -0.1, -0.2], 0.21, 560.0, -2.0, 0, c.mem, 20, 20)
        outs.append((np.asarray(duty).ravel(), np.asarray(mem).ravel(), np.asarray(diag).ravel()))
        assert np.all(np.isfinite(outs[-1][1])) and np.all(np.isfinite(outs[-1][2]))
        assert np.all(outs[-1][0] == 0.5)
    i_flags = DIAG_LABELS.index("fault_flags")
    for duty, mem, diag in outs[:4]:
        np.testing.assert_array_equal(mem, outs[0][1])
        assert diag[i_flags] == FAULT_BITS["current_sample"]
    # 1e4 A is finite: it is the current-sample fault *and* a latched over-current trip
    assert outs[4][2][i_flags] == FAULT_BITS["current_sample"] | FAULT_BITS["over_current"]


def test_controller_object_flags_recovery_and_counters(pars):
    c = Controller(pars)
    ok = ([0.3, -0.1, -0.2], 0.1, 560.0, -2.0)
    for _ in range(5):
        d = c.step(*ok)
        assert c.fault == 0 and not c.safe_state and not np.allclose(d, 0.5)
    assert c.mem[MEM_LABELS.index("last_tick")] == 4  # auto-increment from 0
    d = c.step([NAN, -0.1, -0.2], 0.1, 560.0, -2.0)  # no exception: data
    assert c.safe_state and c.fault_names == ["current_sample"] and np.all(d == 0.5)
    assert c.diag["T_e_ref"] == 0.0 and c.fault_count == 1
    for k in range(K):
        d = c.step(*ok)
        assert c.safe_state == (k < K - 1)
    assert c.fault == 0 and not np.allclose(d, 0.5) and c.fault_count == 1
    # explicit counters: wrap-around 65535 -> 0 is fine, a jump is a missed period, a repeat stale
    c.reset()
    c.step(*ok, tick=65534, sample_seq=65534)
    c.step(*ok, tick=65535, sample_seq=65535)
    c.step(*ok, tick=0, sample_seq=0)
    assert c.fault == 0
    c.step(*ok, tick=2, sample_seq=1)
    assert c.fault_names == ["missed_period"]
    c.step(*ok, tick=3, sample_seq=1)
    assert c.fault_names == ["stale_sample"]
    c.step(*ok, tick=NAN, sample_seq=INF)
    assert set(c.fault_names) == {"missed_period", "stale_sample"}
    c.step(*ok, tick=-1, sample_seq=-1)  # a caller without counters: checks off
    assert c.fault_names == ["recovering"]
    # the other inputs
    for args, bit in (
        (([0.3, -0.1, -0.2], INF, 560.0, -2.0), "encoder_sample"),
        (([0.3, -0.1, -0.2], 2e6, 560.0, -2.0), "encoder_sample"),
        (([0.3, -0.1, -0.2], 0.1, NAN, -2.0), "dc_link_sample"),
        (([0.3, -0.1, -0.2], 0.1, 560.0, NAN), "reference"),
        (([5.0, -0.1, -0.2], 0.1, 560.0, -2.0), "current_sample"),  # a broken sensor: sum 4.7 A
    ):
        c.reset()
        c.step(*args)
        assert c.fault_names == [bit] and c.safe_state and not c.latched
    with pytest.raises(ValueError):
        c.step([0.0, 0.0, 0.0, 0.0], 0.0, 560.0, 0.0)


def test_latched_trip_needs_reset_transient_faults_do_not(pars):
    c = Controller(pars)
    c.step([1.35 * pars.I_max, -0.6 * pars.I_max, -0.75 * pars.I_max], 0.0, 560.0, -7.3)
    assert c.latched and c.fault_names == ["over_current"] and c.safe_state
    for _ in range(3 * K):
        d = c.step([0.0, 0.0, 0.0], 0.0, 560.0, -7.3)
    assert c.latched and np.all(d == 0.5) and c.diag["fault"] == 1.0
    c.step([0.0, 0.0, 0.0], 0.0, 200.0, -7.3)  # an under-voltage adds its bit
    assert set(c.fault_names) == {"over_current", "dc_link"} and c.fault_count == 2
    c.reset()
    d = c.step([0.0, 0.0, 0.0], 0.0, 560.0, -7.3)
    assert not c.latched and c.fault == 0 and not np.allclose(d, 0.5) and c.fault_count == 0


def test_recovery_reinitialises_the_angle_from_the_encoder(pars):
    """After a long dropout the first valid sample takes the angle from the encoder (the
    prediction drifted) and clears the LQR latch."""
    c = Controller(pars)
    c.reset(x_hat=[100.0, 0.0, 0.0, 100.0, 0.0])  # spinning at 100 rad/s el.
    for _ in range(30):
        c.step([0.0, 0.0, 0.0], NAN, 560.0, 0.0)  # encoder lost
    theta_enc = 1.0
    c.step([0.0, 0.0, 0.0], theta_enc, 560.0, 0.0)
    lines = c.config.kalman.encoder_lines
    th = pars.p * (theta_enc + math.pi / lines)
    assert abs(math.remainder(c.diag["theta_m_hat"] - th, 2 * math.pi)) < 1e-9
    assert c.diag["innovation"] == 0.0 and c.mem[MEM_LABELS.index("lqr_prev")] == 0.0


anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([NAN, INF, -INF]))


@settings(max_examples=150, deadline=None)
@given(i_abc=st.lists(anything, min_size=3, max_size=3), theta=anything, v_dc=anything, ref=anything,
       tick=anything, seq=anything)
def test_any_input_gives_finite_outputs_and_non_finite_ones_the_safe_state(pars, i_abc, theta, v_dc, ref, tick,
                                                                            seq):
    f = controller_step_function(pars)
    mem = initial_memory(pars, x_hat=np.zeros(5))
    duty, mem_next, diag = f(i_abc, theta, v_dc, ref, 0, mem, tick, seq)
    d, m, g = (np.asarray(x).ravel() for x in (duty, mem_next, diag))
    assert np.all(np.isfinite(m)) and np.all(np.isfinite(g)) and np.all((d >= 0) & (d <= 1))
    if not all(math.isfinite(v) for v in [*i_abc, theta, v_dc, ref]):
        assert g[DIAG_LABELS.index("safe_state")] == 1.0 and np.all(d == 0.5)
        assert g[DIAG_LABELS.index("T_e_ref")] == 0.0


def test_python_loop_memory_stays_finite_and_matches_the_compiled_loop(pars):
    """The period-by-period loop (tscontrol.sim.drive_loop.replay, the same U with the faults) gives
    the scenario's trajectory, and its memory is finite in every period."""
    faults = [Fault("current", 0.001, 3, NAN), Fault("stale", 0.003, 4), Fault("skip", 0.005, 6, every=2)]
    run = run_drive_step(pars, -7.3, duration=0.012, faults=faults, counter_start=COUNTER_START)
    py = replay(pars, controller_step_function(pars), run.X0, run.U)
    np.testing.assert_allclose(py["x"][:-1], run.Y[:, :6], rtol=1e-9, atol=1e-9)
    assert np.all(np.isfinite(py["mem"])) and py["mem"].shape[1] == N_MEM
    assert py["mem"][-1, MEM_LABELS.index("fault_count")] == 3


def test_dropout_at_full_speed_recovers_or_trips(pars):
    """Speed mode at 2 pi 50 rad/s el.: a 20-period NaN dropout recovers (current within I_max,
    the speed loop resumes); 300 periods of the zero vector (an active short circuit at this
    speed) build 1.39 I_max and latch the over-current trip (docs/safety.md)."""
    from tscontrol.sim.scenarios import run_speed_scenario

    base = run_speed_scenario(pars, duration=0.36)
    j = int(round(0.34 / pars.h))
    short = run_speed_scenario(pars, duration=0.36, faults=[Fault("current", 0.3, 20, NAN)])
    assert int(short["safe_state"].sum()) == 20 + K - 1
    assert short.i_s.max() <= pars.I_max and not np.any(short["fault_flags"].astype(int) & 3)
    assert abs(short["omega_l"][j] - base["omega_l"][j]) < 0.5
    long = run_speed_scenario(pars, duration=0.36, faults=[Fault("current", 0.3, 300, NAN)])
    fl = long["fault_flags"].astype(int)
    assert fl[-1] & FAULT_BITS["over_current"] and long["safe_state"][-1] == 1.0
    assert 1.3 * pars.I_max < long.i_s.max() < 1.45 * pars.I_max


def test_nan_burst_on_the_switched_pwm_plant(pars):
    run = run_drive_step(pars, -7.3, plant="drive-pwm", faults=[Fault("current", T_FAULT, 5, NAN)])
    k0 = int(np.flatnonzero(run.t >= T_FAULT - 0.5 * pars.h)[0])
    safe = np.flatnonzero(run["safe_state"] > 0.5)
    np.testing.assert_array_equal(safe, np.arange(k0, k0 + 5 + K - 1))
    duty = run.Y[:, [Y_LABELS.index(c) for c in ("duty_a", "duty_b", "duty_c")]]
    assert np.all(duty[safe + 1] == 0.5)
    m = run.metrics()
    assert m["max_i_s_peak_ratio"] <= 1.0 and m["time_to_band"] < 0.01


def test_filter_keeps_updating_through_a_dc_link_fault_and_coasts_through_a_current_fault(pars):
    """A fault that leaves the currents and the angle usable (NaN v_dc) keeps the Kalman
    measurement update running; a NaN current makes it coast (no update, innovation 0)."""
    for bad, updates in (((0.0, NAN), True), ((NAN, 560.0), False)):
        c = Controller(pars)
        c.reset(x_hat=[50.0, 0.0, 0.0, 50.0, 0.0])
        theta = 0.0
        innov = []
        for k in range(20):
            theta += 50.0 / pars.p * pars.h * 1.01  # 1 % faster than the filter thinks
            i_a, v_dc = bad if 5 <= k < 15 else (0.0, 560.0)
            c.step([i_a, 0.0, 0.0], theta, v_dc, 0.0)
            if 5 <= k < 15:
                assert c.safe_state
                innov.append(c.diag["innovation"])
                assert c.mem[MEM_LABELS.index("coasting")] == (0.0 if updates else 1.0)
        assert (np.abs(innov) > 0).all() if updates else np.all(np.array(innov) == 0.0)


@settings(max_examples=40, deadline=None)
@given(kinds=st.lists(st.sampled_from(["ok", "ok", "ok", "nan_i", "inf_theta", "nan_v", "nan_ref", "stale", "skip"]),
                      min_size=10, max_size=40))
def test_safe_state_is_on_exactly_until_K_valid_samples_follow_the_last_fault(pars, kinds):
    c = Controller(pars)
    c.reset(x_hat=[20.0, 0.0, 0.0, 20.0, 0.0])
    tick = seq = 100
    since_fault = K  # valid samples in a row
    for kind in ["ok"] + kinds:  # (the first call after a reset has no counters to compare with)
        tick += 2 if kind == "skip" else 1
        seq += 0 if kind == "stale" else 1
        i_a = NAN if kind == "nan_i" else 0.1
        theta = INF if kind == "inf_theta" else 0.0
        v_dc = NAN if kind == "nan_v" else 560.0
        ref = NAN if kind == "nan_ref" else -1.0
        d = c.step([i_a, -0.05, -0.05], theta, v_dc, ref, tick=tick % 65536, sample_seq=seq % 65536)
        since_fault = 0 if kind != "ok" else min(since_fault + 1, K)
        assert c.safe_state == (since_fault < K)
        assert (c.fault == 0) == (since_fault == K)
        assert not c.latched and np.all(np.isfinite(c.mem))
        if c.safe_state:
            assert np.all(d == 0.5) and c.diag["T_e_ref"] == 0.0
