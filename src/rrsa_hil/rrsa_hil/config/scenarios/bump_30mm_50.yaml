# Three 30 mm cosine bumps (0.5 m long, 20 m apart) at 50 km/h.
name: bump_30mm_50
description: three 30 mm bumps at 50 km/h, HIL, inverse compensation
mode: hil
duration: 6.0
seed: 0
parameters:
  road_profile: {kind: bump, speed_kmh: 50.0, bump_height: 0.03, bump_length: 0.5, bump_count: 3,
                 bump_spacing: 20.0, bump_start: 0.5}
  bench_plant: {damping: 1000.0}
  compensator: {kind: inverse, f_cut: 250.0, design_damping: 0.0}
