# One probe insertion through the four back muscles of paper 001 at its 0.5 mm/s, to 45 mm
# (past the latissimus dorsi, iliocostalis and longissimus into the multifidus), 1 s hold,
# retraction at 5 mm/s. Sampled at 100 Hz: 5 um of travel per sample while inserting.
rate_hz: 100
accel: 0.05             # m/s^2
approach: 0.002         # m
insertions:
  - {speed: '0.5 mm/s', depth: '45 mm', hold: 1.0, retract_speed: '5 mm/s', pause: 0.5}
repeats: 1
