# Driven inner wall: holes one particle wide.
name: inner-SI
label: S.I. (inner)
position: inner
radius_m: 0.15
shape: small-innies
feature:
  kind: innies
  width_m: 0.01
  depth_m: 0.005
  count: 60
rigidity: rigid
description: "Driven inner wall: holes one particle wide."
