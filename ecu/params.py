"""What the ECU knows: its nominal model, the SMC gains, the actuator limits.

The ECU does not know the true mass or road. Eq (18) takes the mean of the ranges below:
m in [300, 400] kg (a quarter of a 1.2 t to 1.6 t car, the paper's 342.5 kg inside), mu in
[0.70, 0.95] (dry asphalt; the paper's road gives 0.81 to 0.89 at slip 0.2 over the stop).
"""

from __future__ import annotations

from dataclasses import field, replace
from typing import Any

from abs_common.errors import ConfigError
from abs_common.records import record
from abs_common.regen import MotorParams

from . import controllers
from .setpoint import PeakParams


@record
class VehicleModel:
    J_kgm2: float = 3.5
    R_m: float = 0.33
    c_a: float = 0.2921 / 4
    g_mps2: float = 9.81
    tau_h_s: float = 0.01
    tau_m_s: float = 0.005
    m_min_kg: float = 300.0
    m_max_kg: float = 400.0
    mu_min: float = 0.70
    mu_max: float = 0.95
    mu_peak_max: float = 1.2      # no road's peak friction is above this (dry asphalt: 1.17)
    C4_s_per_m: float = 0.03      # the speed term of eq (5), the paper's, for the peak search
    onset_tolerance: float = 0.02  # rolling slip of a free wheel: omega R within 2 % of V
    free_torque_nm: float = 20.0   # below this brake torque a wheel at onset rolls freely

    @property
    def m_hat_kg(self) -> float:
        return 0.5 * (self.m_max_kg + self.m_min_kg)      # eq (18)

    @property
    def mu_hat(self) -> float:
        return 0.5 * (self.mu_max + self.mu_min)          # eq (18)


@record
class SmcParams:
    slip_setpoint: float = 0.2
    eps: float = 0.1              # sliding gain, eq (14), the paper's
    k: float = 60.0               # error gain, eq (14); the paper's 20 reaches too slowly (docs/design.md, "Departures")
    v_floor_mps: float = 0.5      # slip denominator floor for the controller


@record
class NodeParams:
    """The node's life cycle and its clock schedule (ecu.node, ecu.schedule)."""
    reset_gap_s: float = 1.0        # sensor frames after this long a silence: a new drive
    standstill_mps: float = 0.5     # ... only if the car was last seen below this; else a resume
    resync_gap_s: float = 0.1       # clock schedule: a step after this long without one resyncs
    announce_period_s: float = 0.1  # EcuStatus heartbeats between drives
    release_phase: float = 0.25     # clock schedule: release this fraction of Ts after the sensors
    phase_trim_s: float = 1e-6      # ... and move the phase at most this much a period once locked
    drain_budget: float = 0.5       # ... of Ts for taking the queued frames (a flood cannot take more)
    stale_cycles: int = 10          # ... no step on data older than this many Ts
    stale_min_s: float = 0.02       # ... nor than this


@record
class EcuParams:
    Ts_s: float = 0.002
    # the control law (ecu.controllers): a registered name ("smc", "aftsmc", a plug-in's), a
    # "package.module:Name", or a Controller; always a Controller once built
    controller: Any = "smc"
    model: VehicleModel = field(default_factory=VehicleModel)
    smc: SmcParams = field(default_factory=SmcParams)
    motor: MotorParams = field(default_factory=MotorParams)
    T_hmax_nm: float = 3000.0
    T_mcmd_max_nm: float = 650.0  # the DBC's MotorTorqueRequest maximum (set from the codec)
    adaptive_setpoint: bool = True   # False: the paper's fixed smc.slip_setpoint
    peak: PeakParams = field(default_factory=PeakParams)
    failsafe_fraction: float = 0.85  # FailSafe with a speed signal: this share of the peak force
    stop_torque_nm: float = 1500.0  # below v_floor: at least this (holds the car on any road)
    free_mu: float = 0.02         # |tyre force| / (m g) below this: the wheel rolls freely
    free_steps: int = 10          # ... for this many steps: re-anchor V_hat on omega R
    # reference-speed probes once a vehicle-speed drift has shown (ecu.core._probe): the first
    # this long after the last anchor, then at twice the interval; each gives up after
    # probe_max_s, or when the brake is still on probe_release_s into it; none below
    # probe_min_mps (what is left of the stop is short)
    probe_after_s: float = 1.0
    probe_max_s: float = 0.8
    probe_release_s: float = 0.08
    probe_min_mps: float = 3.0
    lag_speedup: float = 4.0      # actuator lead: >1 drives each lag that much faster (pre-fill)
    # a locked wheel (omega R below lock_slip_margin of V) carries no information on the tyre
    # force (a static brake holds it with whatever the tyre gives): V_hat then follows the
    # sensor, and for lock_settle_s after the wheel turns again (the wheel observer's force
    # estimate re-converging), so no phantom vehicle-speed offset is learnt from a lock
    lock_slip_margin: float = 0.02
    lock_settle_s: float = 0.03
    # cycles from a sample to the plant applying the command that answers it: the instant
    # the control step computes for (ecu.core.step, sample_lag). 0 on both schedules: in
    # lockstep the plant waits for the answer, in real time it applies a command when it
    # arrives (a fraction of a cycle later). 1 for a plant that only takes commands at its
    # next tick (a tick-based actuator of another bench)
    command_delay_cycles: int = 0
    # True: the actuator observers predict each request from when it took effect, on the clock
    # schedule its release's data age into the plant's period (the plant takes a command when
    # it arrives); False (the default): from the period's start, as in lockstep, where it is
    # exact. Measured both ways on the wide sample (docs/design.md): True halves the onset
    # transient of the actuator estimates on the clock schedule and moves nothing else
    command_timing: bool = False
    # the resolution of the state of charge on the bus (the DBC's; set from the codec): the
    # motor's limit the ECU computes from it is that uncertain where k_soc falls (0.8-0.9)
    soc_resolution: float = 0.0
    node: NodeParams = field(default_factory=NodeParams)

    def __post_init__(self) -> None:
        object.__setattr__(self, "controller", controllers.load(self.controller))

    @property
    def kind(self) -> str:
        """The controller's name (result.json, status lines)."""
        return self.controller.name

    @property
    def T_b_max_nm(self) -> float:
        """The most brake torque the actuators give together."""
        return self.T_hmax_nm + self.T_mcmd_max_nm


def from_settings(codec, controller, slip_setpoint: float | str = "adaptive",
                  k: float | None = None, eps: float | None = None,
                  schedule: str = "frame") -> EcuParams:
    """The ECU's parameters from its settings (abs-ecu's flags; the in-process bench uses the
    same): Ts is the DBC's TorqueCommand cycle, the motor request limit the DBC's range."""
    Ts = codec.cycle_s("TorqueCommand")
    if abs(codec.cycle_s("WheelSpeed") - Ts) > 1e-12:
        raise ConfigError(f"{codec.path}: WheelSpeed and TorqueCommand cycle times differ")
    base = SmcParams()
    adaptive = slip_setpoint == "adaptive"
    smc = replace(base, slip_setpoint=base.slip_setpoint if adaptive else float(slip_setpoint),
                  k=base.k if k is None else k, eps=base.eps if eps is None else eps)
    return EcuParams(Ts_s=Ts, controller=controller, smc=smc, adaptive_setpoint=adaptive,
                     T_mcmd_max_nm=codec.signal_range("TorqueCommand", "MotorTorqueRequest")[1],
                     command_delay_cycles=0,
                     soc_resolution=codec.resolution("VehicleStatus", "StateOfCharge"))
