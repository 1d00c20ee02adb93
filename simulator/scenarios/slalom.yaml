# Slalom at 40 km/h: the slip angle of the front-left wheel varies per revolution (+-4 deg, a
# period of 12 revolutions, 17 m between turns), the load follows the lateral load transfer
# (higher while the wheel is on the outside of the turn: alpha > 0, Fy < 0, to the right).
name: slalom
description: "Slalom at 40 km/h: alpha +-4 deg per revolution (period 12 revolutions), load 509-791 N; 3 ue noise, ADC"
sample_rate_hz: 1000.0
strain_model: bending
side: left
measurement:
  ideal: false
  noise_ue_rms: 3.0
  offset_ue: 50.0
  offset_spread_ue: 10.0
segments:
  - {revolutions: 3, fz_n: 650.0, speed_kmh: 40.0, mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 791.0, speed_kmh: 40.0, slip_angle_deg: [1.04, 2.83, 3.86], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 791.0, speed_kmh: 40.0, slip_angle_deg: [3.86, 2.83, 1.04], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 509.0, speed_kmh: 40.0, slip_angle_deg: [-1.04, -2.83, -3.86], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 509.0, speed_kmh: 40.0, slip_angle_deg: [-3.86, -2.83, -1.04], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 791.0, speed_kmh: 40.0, slip_angle_deg: [1.04, 2.83, 3.86], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 791.0, speed_kmh: 40.0, slip_angle_deg: [3.86, 2.83, 1.04], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 509.0, speed_kmh: 40.0, slip_angle_deg: [-1.04, -2.83, -3.86], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 509.0, speed_kmh: 40.0, slip_angle_deg: [-3.86, -2.83, -1.04], mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 3, fz_n: 650.0, speed_kmh: 40.0, mu_s: 2.0, mu_d: 1.8}
