# Large innies: 52 shallow arcs cut into the wall (leaf-spring length scale).
name: LI
label: L.I.
position: outer
radius_m: 0.28
shape: large-innies
feature:
  kind: innies
  width_m: 0.0338
  depth_m: 0.006
  count: 52
rigidity: rigid
particle_count: 1747
target_phi: 0.65
description: "Large innies: 52 shallow arcs cut into the wall (leaf-spring length scale)."
