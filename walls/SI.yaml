# Small innies: semicircular holes of the particle length scale.
name: SI
label: S.I.
position: outer
radius_m: 0.28
shape: small-innies
feature:
  kind: innies
  width_m: 0.01
  depth_m: 0.005
  count: 112
rigidity: rigid
particle_count: 1784
target_phi: 0.65
description: "Small innies: semicircular holes of the particle length scale."
