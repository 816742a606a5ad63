# Smooth rigid circle.
name: smooth
label: smooth
position: outer
radius_m: 0.28
shape: smooth
feature:
  kind: none
  width_m: 0.0
  depth_m: 0.0
  count: 0
rigidity: rigid
particle_count: 1715
target_phi: 0.65
description: "Smooth rigid circle."
