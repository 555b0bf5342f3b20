# Five insertions at the paper 000 test speeds from 70 to 500 mm/min (Table 3 without the
# 10 mm/min runs), each at a fresh site: 20 mm deep, 1 s hold, retraction at 500 mm/min.
# Sampled at 200 Hz to keep the example bags small (about 1.3 MB each with 1 N noise).
rate_hz: 200
accel: 0.05             # m/s^2, stage acceleration limit
approach: 0.002         # m of free space before the surface
insertions:
  - {speed: '70 mm/min', depth: '20 mm', hold: 1.0, retract_speed: '500 mm/min', pause: 0.5}
  - {speed: '100 mm/min', depth: '20 mm', hold: 1.0, retract_speed: '500 mm/min', pause: 0.5}
  - {speed: '150 mm/min', depth: '20 mm', hold: 1.0, retract_speed: '500 mm/min', pause: 0.5}
  - {speed: '250 mm/min', depth: '20 mm', hold: 1.0, retract_speed: '500 mm/min', pause: 0.5}
  - {speed: '500 mm/min', depth: '20 mm', hold: 1.0, retract_speed: '500 mm/min', pause: 0.5}
repeats: 1
