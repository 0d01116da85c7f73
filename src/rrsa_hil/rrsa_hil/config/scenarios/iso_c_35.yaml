# ISO 8608 class C road at 35 km/h: twice the road-velocity PSD of ISO-B at 70 km/h.
name: iso_c_35
description: ISO-C road at 35 km/h, HIL, inverse compensation
mode: hil
duration: 30.0
seed: 1
parameters:
  road_profile: {kind: iso, iso_class: C, speed_kmh: 35.0}
  bench_plant: {damping: 1000.0}
  compensator: {kind: inverse, f_cut: 250.0, design_damping: 0.0}
