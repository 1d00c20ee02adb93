# Formula Student skidpad: a steady right-hand circle (9.1 m radius, 42 km/h, 1.5 g lateral) on
# the outer front-left wheel. ISO 8855: the tire slips at alpha = +7.7 deg and the road pushes
# it to the right (Fy = -1.5 Fz, toward the centre of the circle). Friction of a slick on dry
# asphalt (mu_s 2.0, mu_d 1.8); entry and exit straight. Measurement chain on.
name: skidpad
description: "Skidpad: right-hand circle at 42 km/h, 1.5 g on the outer front-left wheel (alpha 7.7 deg, 750 N); 3 ue noise, ADC"
sample_rate_hz: 1000.0
strain_model: bending
side: left
measurement:
  ideal: false
  noise_ue_rms: 3.0
  offset_ue: 50.0
  offset_spread_ue: 10.0
segments:
  - {revolutions: 4, fz_n: 690.0, speed_kmh: 42.0, mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 30, fz_n: 750.0, speed_kmh: 42.0, slip_angle_deg: 7.7, mu_s: 2.0, mu_d: 1.8}
  - {revolutions: 4, fz_n: 690.0, speed_kmh: 42.0, mu_s: 2.0, mu_d: 1.8}
