# Braking in a right-hand turn (combined slip) on the outer front-left wheel: a straight, then
# braking at slip -0.04 and 4 m/s^2 while cornering at alpha = +4 deg, then the corner alone.
# Fx and Fy share one friction budget: Fy is smaller while braking at the same slip angle.
name: braking-in-a-turn
description: "Braking in a turn: alpha 4 deg with slip -0.04 (combined slip) from 50 km/h, then the corner alone; 3 ue noise, ADC"
sample_rate_hz: 1000.0
strain_model: bending
side: left
measurement:
  ideal: false
  noise_ue_rms: 3.0
  offset_ue: 50.0
  offset_spread_ue: 10.0
segments:
  - {revolutions: 4, fz_n: 690.0, speed_kmh: 50.0, mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 8, fz_n: 900.0, speed_kmh: 50.0, slip_ratio: -0.04, accel_mps2: -4.0, slip_angle_deg: 4.0, mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 8, fz_n: 800.0, speed_mps: 10.0, slip_angle_deg: 4.0, mu_s: 2.0, mu_d: 1.8}
