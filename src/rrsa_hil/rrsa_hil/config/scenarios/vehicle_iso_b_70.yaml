# Control-strategy study: Stelvio quarter car with the RRSA as the damper (no bench), ISO-B 70 km/h.
name: vehicle_iso_b_70
description: ISO-B road at 70 km/h, vehicle mode, passive RRSA 2500 Ns/m
mode: vehicle
duration: 30.0
vehicle: stelvio
seed: 1
parameters:
  road_profile: {kind: iso, iso_class: B, speed_kmh: 70.0}
  rrsa_controller: {strategy: passive, c: 2500.0, c_s: 10000.0}
