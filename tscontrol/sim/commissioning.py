"""A simulated commissioning run: identify the drive, then deploy the default controller.

What a drive engineer does on a rig before the first time-optimal step, here on the
toolbox's plant model (``plant_pars`` is the "real" drive the controller does not know):

1. **current noise**: the phase currents measured at standstill with the inverter off
   (``noise_periods`` samples); their RMS sets the current observer's gain
   ``current_filter_gain`` so that the noise reaching the torque stays at the level the
   defaults were tuned for, scaled to the drive's torque band
   (:func:`~tscontrol.control.tuning.current_gain_for_noise`,
   :func:`~tscontrol.control.tuning.nominal_current_noise`);
2. **electrical parameters**: a sequence of torsional-torque steps (``levels``, each held
   ``dwell`` seconds, with a high-speed phase) under the adaptive controller
   (:meth:`ControllerConfig.adaptive`); ``L_d, L_q, r_s, psi_m`` from its log by least
   squares (:func:`tscontrol.control.identify.electrical_least_squares`);
3. **encoder**: its counts per revolution from the smallest angle step in the same log
   (:func:`encoder_lines_from_log`), for the filter's measurement noise (deployed with the
   variance ``(q/2)^2`` of the quantisation error's bound, :data:`DEPLOYED_R_SCALE`);
4. **mechanics**: the same sequence again, the controller now built on the corrected
   electrical parameters and the encoder's resolution, so its torque and its measurement
   model are right; ``J_m, J_l, c`` from the adaptive filter's final estimates
   (:func:`tscontrol.control.identify.corrected_mechanics`).

The result's ``pars`` and ``controller_config`` are what to deploy.  Runs 2 and 3 take
``len(levels) * dwell`` each (0.52 s of drive time by default).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from tscontrol.control.controller import ControllerConfig
from tscontrol.control.identify import ElectricalFit, corrected_mechanics, electrical_least_squares, electrical_pars
from tscontrol.control.kalman import ADAPT_LABELS
from tscontrol.control.tuning import (  # noqa: F401 (NOMINAL_CURRENT_NOISE re-exported)
    NOMINAL_CURRENT_NOISE, current_gain_for_noise, nominal_current_noise,
)
from tscontrol.errors import InputError
from tscontrol.params import DrivePars
from tscontrol.sim.plants import PlantConfig
from tscontrol.sim.scenarios import DriveRun, run_drive_step

#: T_s levels of the identification sequence [Nm]: steps of both signs and sizes, then a
#: long positive level that spins the drive up (the back-EMF makes psi_m observable),
#: a brake and a return.
DEFAULT_LEVELS = (5.0, -5.0, 8.0, -8.0, 3.0, -3.0, 8.0, 8.0, 8.0, 0.0, -8.0, -8.0, 0.0)
#: The deployed filter's encoder variance is ``(q/2)^2``, the square of the quantisation
#: error's bound, instead of the uniform distribution's ``q^2/12``: near standstill the error
#: is not white but a slowly varying offset of up to ``q/2``.  With ``q^2/12`` one case of
#: 20 that ends near standstill with a 1024-line encoder settles at 8.5x the optimum; with
#: ``(q/2)^2`` at 1.7x, and the 4096-line rows do not change (docs/commissioning.md).
DEPLOYED_R_SCALE = 3.0


def encoder_lines_from_log(theta_enc) -> int:
    """Counts per revolution of an encoder from its angle log [rad mech.]: ``2 pi`` over the
    smallest angle step seen (the log must move by single counts somewhere)."""
    d = np.abs(np.diff(np.asarray(theta_enc, float).ravel()))
    d = np.minimum(d, 2 * np.pi - d)  # a wrap of the revolution counter
    d = d[d > 1e-9]
    if d.size == 0:
        raise InputError("the encoder did not move during the commissioning run")
    return int(round(2 * np.pi / d.min()))


@dataclass(frozen=True)
class CommissioningConfig:
    """The identification sequence.

    Parameters
    ----------
    levels : tuple of float
        T_s references [Nm], each held ``dwell`` [s] (must be reachable).
    dwell : float
    noise_periods : int
        Standstill samples for the current-noise estimate (0: keep the gain).
    plant : "drive-avg" or "drive-pwm"
    """

    levels: tuple = DEFAULT_LEVELS
    dwell: float = 0.04
    noise_periods: int = 2000
    plant: str = "drive-avg"


@dataclass
class CommissioningResult:
    """Result of :func:`commission`.

    Attributes
    ----------
    pars : DrivePars
        Identified parameters (electrical from the fit, mechanics from the adaptive filter).
    controller_config : ControllerConfig
        The default controller with the current observer gain for the measured noise and
        the filter set to the measured encoder resolution (variance ``(q/2)^2``).
    encoder_lines : int
        Measured counts per revolution.
    current_noise : float
        Measured current noise [A rms per phase].
    electrical : ElectricalFit
    a : (3,) ndarray
        The adaptive filter's final relative errors of the second run.
    runs : list of DriveRun
        The two identification runs.
    """

    pars: DrivePars
    controller_config: ControllerConfig
    current_noise: float
    encoder_lines: int
    electrical: ElectricalFit
    a: np.ndarray
    runs: list = field(default_factory=list)

    def errors(self, true_pars: DrivePars) -> dict:
        """Relative error of each identified parameter against ``true_pars``."""
        names = ("J_m", "J_l", "c", "L_d", "L_q", "r_s", "psi_m")
        return {n: getattr(self.pars, n) / getattr(true_pars, n) - 1.0 for n in names}


def _sequence_run(pars, plant_pars, cfg, cc, seed, noise_std, plant_config, jit=True) -> DriveRun:
    levels = tuple(float(v) for v in cfg.levels)

    def profile(t):
        return levels[min(int(t / cfg.dwell), len(levels) - 1)]

    return run_drive_step(pars, levels[0], duration=cfg.dwell * len(levels), plant=cfg.plant, plant_pars=plant_pars,
                          controller_config=cc, ref_profile=profile, seed=seed, noise_std=noise_std,
                          plant_config=plant_config, jit=jit)


def commission(pars: DrivePars, plant_pars: DrivePars | None = None, config: CommissioningConfig | None = None,
               seed: int = 0, noise_std: float = 0.05, plant_config: PlantConfig | None = None) -> CommissioningResult:
    """Identify ``plant_pars`` starting from the nominal ``pars`` (see the module docstring).

    ``noise_std`` and ``plant_config`` describe the simulated rig's sensors (current noise
    [A rms], encoder); the procedure only sees what a rig would measure.
    """
    cfg = config or CommissioningConfig()
    plant_pars = plant_pars or pars
    if cfg.dwell <= 0 or not cfg.levels:
        raise InputError("the commissioning sequence needs levels and a dwell > 0")
    for v in cfg.levels:
        pars.abstract.check_reachable(float(v), 0.0, name="commissioning level")
    # 1. current noise at standstill, inverter off: what the ADC reads is the noise
    noise = float("nan")
    gain = 1.0
    if cfg.noise_periods > 0:
        rng = np.random.default_rng([seed, 1])
        samples = rng.normal(0.0, noise_std, (int(cfg.noise_periods), 3)) if noise_std > 0 else np.zeros((1, 3))
        noise = float(np.sqrt(np.mean(samples**2)))
        gain = current_gain_for_noise(noise, nominal_current_noise(pars))  # the drive's own nominal (rule 5)
    runs = []

    def log_fit(run):
        return electrical_least_squares(
            pars.h, np.column_stack([run["i_a_meas"], run["i_b_meas"], run["i_c_meas"]]),
            np.column_stack([run["duty_a"], run["duty_b"], run["duty_c"]]), run["v_dc"], run["theta_m_hat"],
            run["omega_m_hat"])

    # 2. electrical parameters
    cc = ControllerConfig.adaptive(current_filter_gain=min(gain, ControllerConfig.adaptive().current_filter_gain))
    run1 = _sequence_run(pars, plant_pars, cfg, cc, seed, noise_std, plant_config)
    runs.append(run1)
    ele = log_fit(run1)
    pars1 = electrical_pars(pars, ele)
    # 3. encoder resolution
    lines = encoder_lines_from_log(run1["theta_enc"])
    cc = dataclasses.replace(cc, kalman=dataclasses.replace(cc.kalman, encoder_lines=lines))
    # 4. mechanics, with the right torque and measurement model
    # (a controller built once for these parameters: the virtual machine is cheaper than a compile)
    run2 = _sequence_run(pars1, plant_pars, cfg, cc, seed + 1, noise_std, plant_config, jit=False)
    runs.append(run2)
    a = np.array([run2[n][-1] for n in ADAPT_LABELS])
    identified = corrected_mechanics(pars1, a)
    base = ControllerConfig()
    deployed = dataclasses.replace(base, current_filter_gain=gain,
                                   kalman=dataclasses.replace(base.kalman, encoder_lines=lines,
                                                              r_scale=DEPLOYED_R_SCALE))
    return CommissioningResult(pars=identified, controller_config=deployed, current_noise=noise, encoder_lines=lines,
                               electrical=ele, a=a, runs=runs)
