"""The case file's tables as frozen dataclasses, one per TOML section, every value SI (angles in degrees).

:mod:`flipnlp.case` reads, validates and overrides them; the meaning and source of each
key is in ``docs/model.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

Pair = tuple[float, float]


@dataclass(frozen=True)
class Vehicle:
    length_m: float
    cg_from_nose_m: float
    engine_from_nose_m: float
    inertia_kgm2: float
    mass_wet_kg: float
    mass_dry_kg: float
    isp_s: float
    thrust_max_n: float
    throttle_min: float
    throttle_max: float
    gimbal_max_deg: float
    gimbal_time_constant_s: float
    gimbal_rate_max_degps: float  # the actuator's slew rate: a saturating servo (0: a linear lag)


@dataclass(frozen=True)
class Environment:
    gravity_mps2: float
    air_density_kgm3: float


@dataclass(frozen=True)
class ConstantDragAero:
    model: str
    reference_area_m2: float
    drag_coefficient: float
    cp_from_nose_m: float


@dataclass(frozen=True)
class SurrogateAero:
    model: str
    reference_area_m2: float
    reference_length_m: float
    moment_ref_from_nose_m: float
    weights: str


@dataclass(frozen=True)
class Initial:
    position_m: Pair
    velocity_mps: Pair
    pitch_deg: float
    pitch_rate_degps: float
    gimbal_deg: float


@dataclass(frozen=True)
class Target:
    position_m: Pair
    velocity_mps: Pair
    pitch_deg: float
    pitch_rate_degps: float


@dataclass(frozen=True)
class PathConstraint:
    max_below_target_m: float
    max_vertical_speed_mps: float


@dataclass(frozen=True)
class Time:
    final_time_s: float
    final_time_min_s: float
    final_time_max_s: float
    nodes: int
    rk4_substeps: int
    collocation_degree: int


@dataclass(frozen=True)
class Refine:
    local_error: float  # an interval's largest one-step error, as a fraction of [tolerance], before it is split
    max_passes: int
    max_split: int  # pieces an interval may be split into in one pass


@dataclass(frozen=True)
class Ptr:
    """Successive convexification (:mod:`flipnlp.solvers.ptr`), non-dimensional weights and tolerances."""

    max_iterations: int
    virtual_control_weight: float  # w_vc on the virtual control's l1 norm (exact penalty: above every multiplier)
    trust_region_weight: float  # w_tr on the squared step in units of each variable's range
    gimbal_trust_scale: float  # the gimbal's (state and command) trust-region unit, a fraction of its limit
    step_tolerance: float  # converged when the largest step is below this share of its variable's range...
    virtual_control_tolerance: float  # ...and the virtual control's l1 norm below this
    feasibility_tolerance: float  # a closed-loop re-plan is flown once its largest defect is below this
    subproblem_solver: str  # who solves each convex QP: "clarabel" or "piqp" (flipnlp.case.QP_SOLVERS)


@dataclass(frozen=True)
class Objective:
    smoothness_weight_s: float
    fuel_reference_kg: float  # J counts fuel / this
    switch_altitude_weight: float  # J subtracts this x (altitude at the end of the first phase / reference)
    switch_altitude_reference_m: float


@dataclass(frozen=True)
class Phase:
    """One ``[[phase]]`` table: a stretch of the flight with its own grid, duration and limits (0 = off)."""

    name: str
    intervals: int
    duration_s: float  # the initial guess, and the duration when min = max
    duration_min_s: float
    duration_max_s: float
    engines: float  # thrust between engines x vehicle.throttle_min and engines x throttle_max of thrust_max_n
    isp_s: float  # the phase's specific impulse (its engines')
    gimbal_max_deg: float
    gimbal_rate_max_degps: float  # |d delta / dt| of the actual gimbal (0: off)
    tilt_max_deg: float  # |theta - tilt_about_deg| at the phase's nodes (0: off)
    tilt_about_deg: float  # the pitch the tilt is measured from (the target's for a landing phase)
    glide_slope_deg: float  # |x - x_pad| <= tan(this) (y - y_pad) at the phase's nodes (0: off)


@dataclass(frozen=True)
class Adam:
    iterations: int
    lr_max: float
    lr_min: float
    beta1: float
    beta2: float
    terminal_weight: float
    path_weight: float


@dataclass(frozen=True)
class Sweep:
    speed_mps: float
    flight_path_deg: float
    pitch_deg: float
    pitch_rate_degps: float
    position_m: float


@dataclass(frozen=True)
class Disturbance:
    """Half-widths of the uniform draws (and spreads) of ``flipnlp closed-loop``'s truth (docs/model.md)."""

    thrust_bias: float
    thrust_drift_per_s: float
    gimbal_misalignment_deg: float
    gimbal_time_constant: float
    aero_factor: float
    truth_aero: str
    wind_mps: float
    gust_mps: float
    gust_time_constant_s: float
    gust_step_s: float
    isp: float
    mass_kg: float
    initial_state: float
    nav_position_m: float
    nav_velocity_mps: float
    nav_pitch_deg: float
    nav_pitch_rate_degps: float
    nav_position_bias_m: float
    nav_velocity_bias_mps: float
    nav_pitch_bias_deg: float
    nav_pitch_rate_bias_degps: float
    imu_accel_bias_mps2: float  # the accelerometers' constant bias per run and body axis, uniform in +- this [m/s²]
    imu_velocity_random_walk: float  # ... and their white noise: velocity random walk [m/s per √s]


@dataclass(frozen=True)
class TruthPhysics:
    """What ``flipnlp closed-loop``'s truth has and the planner does not (docs/model.md, "The truth")."""

    throttle_time_constant_s: float
    gimbal_rate_max_degps: float
    density_scale_height_m: float
    pad_altitude_m: float
    wind_reference_height_m: float
    wind_shear_exponent: float


@dataclass(frozen=True)
class Guidance:
    """Shrinking-horizon re-planning of ``flipnlp closed-loop`` (docs/model.md)."""

    replan_every_s: float
    latency_intervals: int
    predict: bool
    flyout_s: float
    max_iterations: int
    solver_iterations_per_s: float
    solver: str  # "ipopt" or "ptr": who re-solves in flight
    ptr_iterations: int  # PTR: convex subproblems per attempt (a real-time iteration scheme)
    ptr_max_iterations: int  # PTR: the re-timing after a failed re-plan: at most this many while not flyable
    ptr_iterations_per_s: float  # PTR's speed on the flight computer (a re-solve's iterations charge its time)
    ptr_trust_region_weight: float  # PTR: the re-plans' trust-region weight w_tr (the cold solve's is [ptr]'s)
    ptr_final_s: float  # PTR: re-plans whose landing is less than this away [s] (0: none) ...
    ptr_final_trust_region_weight: float  # ... use this trust-region weight instead
    replan_budget_intervals: int  # a re-plan's attempts share this many intervals' iterations (0: each its own limit)
    free_time_fallback: bool
    retime_guess_s: float
    retime_guess_fraction: float  # ... or this share of the time left, if longer [-]
    final_box_s: float  # with less than this left [s], re-plans aim inside the envelope's box (0: off)
    final_box_fraction: float  # that box's half-widths as a fraction of the [touchdown] envelope [-]
    engine_time_constant_s: float  # the guidance's model of the engine's throttle lag [s] (0: it follows at once)
    density_scale_height_m: float  # the guidance's atmosphere: density falling from the pad's [m] (0: constant)
    gimbal_rate_max_degps: float  # the guidance's model of the gimbal servo's slew limit [deg/s] (0: the vehicle's)
    throttle_rate_max_per_s: float  # the plans' throttle slew, so that a lagging engine follows them [1/s] (0: free)
    throttle_effort_weight: float  # plans also pay this x the full-thrust fuel flow per throttle² [-] (0: fuel alone)
    estimate: bool
    estimation_prior: float
    estimation_drift: float
    estimation_aero_drift: float  # the aerodynamic factor's random walk per square-root second
    estimation_wind_mps: float
    estimation_shape_prior: float  # the aerodynamics' crossflow blend and axial ratio: prior std around 0 (0: none)
    estimation_noise_mps: float
    estimation_noise_kg: float
    estimation_imu: bool  # the factor estimator measures each interval's velocity change with the accelerometers
    nav_accel_noise_mps2: float
    nav_angular_accel_noise_degps2: float
    nav_mass_flow_noise_kgps: float
    nav_mass_consider: bool  # the filter's mass is a consider state: flown with the burn, never moved by readings
    gimbal_trim_prior_deg: float  # the gimbal trim: the servo offset's prior standard deviation [deg] (0: no trim) ...
    gimbal_trim_noise_deg: float  # ... and the encoder's reading against the servo model per interval [deg]
    alternative_sigmas: float
    thrust_reserve: float
    reserve_halvings: int  # a reserve that makes a re-plan infeasible is halved this often before its release
    reserve_attempt_intervals: float  # Ipopt: the reserve's attempt spends at most this many intervals' iterations
    upright_final_s: float
    upright_pitch_deg: float
    upright_pitch_rate_degps: float
    fuel_reserve_kg: float  # plans end with this much fuel above the dry mass, for the descent after them [kg]
    approach_floor_mps: float  # fixed-time plans stay above the gate + this x their time left [m/s] (0: off) ...
    approach_floor_s: float  # ... counted up to this long [s]: before, the floor is flat
    gate_height_m: float  # plans end this high above the pad [m] (0: on it) ...
    gate_speed_mps: float  # ... sinking this fast [m/s]: from there the terminal descent holds that speed ...
    descent_hold_s: float  # ... to contact, in legs this long [s] while propellant lasts (0: none, ends with its plan)
    descent_position_m: float  # the descent's LQR: Bryson's position deviation [m] (the rest: [lqr]'s) ...
    descent_velocity_mps: float  # ... velocity [m/s] ...
    descent_gimbal_deg: float  # ... and gimbal command [deg]
    descent_calm_fraction: float  # the descent hovers until within this fraction of [touchdown] (0: sinks at once) ...
    descent_hover_max_s: float  # ... for at most this long [s]; then it sinks (descent_hold_s)
    handover_below_gate: bool  # the descent takes over once the navigation's height is at the gate or below it
    gate_throttle_band: float  # plans reach the gate at the weight's throttle, within this over the upright stretch [-]
    tracking: str  # LQR feedback around the plan flown: "off", "stale" (plans flown on) or "always"


@dataclass(frozen=True)
class Touchdown:
    """The closed-loop landing envelope at t_f (not the optimiser's verification tolerances)."""

    position_m: float
    velocity_mps: float
    pitch_deg: float
    pitch_rate_degps: float


@dataclass(frozen=True)
class Lqr:
    """Time-varying LQR tracking of the nominal optimum, a closed-loop baseline (docs/model.md).

    Bryson's rule: each field is the deviation that costs one unit, per node; the terminal
    state's weights are ``terminal_weight`` times the running ones.
    """

    position_m: float
    velocity_mps: float
    pitch_deg: float
    pitch_rate_degps: float
    throttle: float
    gimbal_deg: float
    terminal_weight: float
    throttle_reserve: float  # the tracked nominal keeps the throttle this far below its maximum [-]


@dataclass(frozen=True)
class Tolerance:
    position_m: float
    velocity_mps: float
    pitch_deg: float
    pitch_rate_degps: float
    bound_relative: float
    gimbal_rate_degps: float  # a phase's gimbal-rate limit may be exceeded by this at a re-simulated node


@dataclass(frozen=True)
class Flip:
    max_time_s: float
    pitch_band_deg: float
    enforce: bool


@dataclass(frozen=True)
class Scaling:
    length_m: float
    velocity_mps: float
    mass_kg: float


@dataclass(frozen=True)
class Numerics:
    speed_floor_mps: float
