# 1 Hz, 10 mm road sine: the bench's basic tracking check.
name: sine_1hz_10mm
description: 1 Hz 10 mm sine road, HIL, inverse compensation
mode: hil
duration: 30.0
seed: 0
parameters:
  road_profile: {kind: sine, sine_amplitude: 0.01, sine_frequency: 1.0}
  bench_plant: {damping: 1000.0}
  compensator: {kind: inverse, f_cut: 250.0, design_damping: 0.0}
