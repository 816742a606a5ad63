# Small outies: semicircular bumps of the particle length scale.
name: SO
label: S.O.
position: outer
radius_m: 0.28
shape: small-outies
feature:
  kind: outies
  width_m: 0.01
  depth_m: 0.005
  count: 112
rigidity: rigid
particle_count: 1740
target_phi: 0.65
description: "Small outies: semicircular bumps of the particle length scale."
