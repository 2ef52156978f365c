# Default rig file of the simulated rig (and the driver model's powertrain knowledge).
# Every key is optional; a missing key takes the value shown here. Units are in the key names.
# Engine: 2.0 l four-cylinder DI turbo petrol, ~194 kW / 350 Nm (paper C's HIL engine);
# gearbox: paper C's ratios incl. final drive. With vehicle preset paper-d the NEDC gives
# about 7 l/100 km (mid-size 2.0 l petrol). See tasks/rig/powertrain.py for the fuel map.
rig:
  name: default
  step_hz: 100.0        # simulation and control (and UDP link) rate [Hz]
  store_hz: 10.0        # rate of the stored trace [Hz]
engine:
  displacement_l: 2.0
  idle_rpm: 800.0
  max_rpm: 6500.0       # rev limiter
  cutoff_rpm: 1100.0    # overrun fuel cut-off above this speed, accelerator released
  full_load_rpm: [800.0, 1000.0, 1500.0, 1800.0, 5300.0, 6000.0, 6500.0]
  full_load_nm:  [150.0, 200.0, 300.0, 350.0, 350.0, 309.0, 270.0]
fuel:
  model: willans-map
  lhv_mj_per_kg: 43.0          # lower heating value of petrol
  density_kg_per_l: 0.745
  eta_max: 0.40                # peak indicated efficiency
  eta_opt_rpm: 2500.0          # speed of the peak
  eta_speed_drop: 0.012        # relative loss per (1000 rpm)^2 away from eta_opt_rpm
  enrich_load: 0.85            # full-load enrichment above this load (T/T_full)
  enrich_drop: 0.20            # relative efficiency loss at full load
  fmep_bar: [0.97, 0.15, 0.05] # friction mean effective pressure a0 + a1 n + a2 n^2, n in krpm
  pmep_bar: 0.6                # pumping mean effective pressure at zero load (0 at full load)
  idle_fuel_gps: 0.15          # fuel rate at idle [g/s] (about 0.72 l/h)
gearbox:
  ratios: [9.97, 5.86, 3.84, 3.68, 2.14]   # incl. final drive (paper C)
  upshift_kmh: [17.0, 30.0, 45.0, 60.0]    # 1->2, 2->3, 3->4, 4->5 above these speeds
  downshift_kmh: [10.0, 22.0, 36.0, 50.0]  # 2->1, 3->2, 4->3, 5->4 below these speeds
  efficiency: 1.0                          # ideal driveline (paper C)
brakes:
  max_decel_mps2: 9.0   # deceleration at full brake pedal
driver:
  kp_per_s: 2.0         # PI on the speed error: force m (kp e + ki integral(e))
  ki_per_s2: 0.5
  feed_forward: true    # m a_ref + road load at the reference speed
  hold_brake: 0.3       # brake pedal while standing
  pedal_lag_s: 0.1      # first-order lag of the pedal actuators (pedal robot), 0 = ideal
  abort_error_kmh: 15.0 # the run stops (incomplete) when |v_ref - v| exceeds this ...
  abort_after_s: 2.0    # ... for this long
  delay_compensation: none  # none = the PI driver as tuned; smith = Smith predictor + look-ahead by the measured delay
road:
  grade: 0.0                       # constant grade (rise/run); or a profile by distance:
  grade_profile_distance_m: null   # e.g. [0, 500, 1000]
  grade_profile: null              # e.g. [0.0, 0.03, 0.0]
  headwind_mps: null               # overrides the vehicle's head wind
link:
  reply_timeout_s: 0.05  # a command whose state has not come back within this (from its first send) is lost
  retransmit_s: null     # an unanswered command is sent again this often (null = reply_timeout_s / 4)
  silent_s: 0.5          # no reply at all for this long: the rig is silent, the run stops
  max_rtt_s: 0.1         # a longer round trip is excessive delay, the run stops
  max_drops: 0           # lost packets tolerated (the run stops at the next)
  max_reordered: 0       # out-of-order states tolerated
  realtime: false        # pace the lock-step loop to wall-clock time
  busy_wait_s: 0.0       # a rig busy with another session is waited for this long, then the run is refused
  protocol_version: null # null = 3 (sessions, key); 1 or 2 to talk to an older rig
  impairment: null       # a seeded impairment on the simulated clock (tasks/rig/impair.py), e.g.
                         # {seed: 0, up: {delay_s: 0.02, jitter_s: 0.005, loss: 0.01}, down: {delay_s: 0.02}}
dyno:                        # hub dynamometers, per axle (paper B's laboratory; tasks/rig/envelope.py)
  enabled: true              # clip the dyno torque at the envelope and check runs against it
  base_rpm: 1000.0           # torque limits up to this axle speed, power limits above
  max_rpm: 2100.0            # maximum axle speed
  continuous_torque_nm: 1180.0
  momentary_torque_nm: 2200.0
  continuous_power_kw: 124.0
  momentary_power_kw: 230.0
  momentary_max_s: 10.0      # longest stretch in the momentary band; ASSUMPTION (paper B gives no duration)
  driven_axles: 1            # 1 = 2WD (one axle on hub dynos), 2 = 4WD (twice the limits: 248 kW continuous)
