# Large outies: 52 shallow arcs bulging into the cell (the relaxed leaf-spring shape).
name: LO
label: L.O.
position: outer
radius_m: 0.28
shape: large-outies
feature:
  kind: outies
  width_m: 0.0338
  depth_m: 0.006
  count: 52
rigidity: rigid
particle_count: 1724
target_phi: 0.65
description: "Large outies: 52 shallow arcs bulging into the cell (the relaxed leaf-spring shape)."
