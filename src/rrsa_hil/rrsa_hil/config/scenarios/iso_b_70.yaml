# Default lab scenario: quarter car (Jeep in HIL mode, Stelvio in vehicle mode) on an ISO 8608 class B road at 70 km/h, HIL with
# inverse compensation (f_cut 250 Hz, designed at 0 Ns/m), bench damping 1000 Ns/m.
name: iso_b_70
description: ISO-B road at 70 km/h, HIL, inverse compensation
mode: hil
duration: 30.0
seed: 1
parameters:
  road_profile: {kind: iso, iso_class: B, speed_kmh: 70.0}
  bench_plant: {damping: 1000.0}
  compensator: {kind: inverse, f_cut: 250.0, design_damping: 0.0}
  rrsa_controller: {strategy: passive, c: 2500.0}
