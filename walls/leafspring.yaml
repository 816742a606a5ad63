# 52 compliant leaf springs, the L.O. shape when relaxed.
name: leafspring
label: leafspring
position: outer
radius_m: 0.28
shape: large-outies
feature:
  kind: outies
  width_m: 0.0338
  depth_m: 0.006
  count: 52
rigidity: compliant
spring_constant_n_per_m: 400.0  # stiffness of one leaf, N per m of deflection
particle_count: 1724
target_phi: 0.65
description: "52 compliant leaf springs, the L.O. shape when relaxed."
