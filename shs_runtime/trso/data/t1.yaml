# T1: the primary task region
# Geometry of the default MuJoCo scene (hal/sim/scene.py): the task panel's face is the plane
# x = 0.50 m (normal -x, towards the robot), the support panel is coplanar to its left
# (y 0.15..0.55 m). Regenerate the solved configuration with:
#   shs-trso optimise shs_runtime/trso/data/t1.yaml --out shs_runtime/trso/data/t1_support.yaml
format: shs-trso-region/1
name: T1
description: 20 x 20 cm at shoulder height in front of the right shoulder; the left hand braces on the support panel.
working_side: right
task_surface:
  point: [0.50, -0.20, 1.00]
  normal: [-1.0, 0.0, 0.0]
task_region:
  centre: [0.50, -0.15, 1.00]
  size: [0.20, 0.20]
samples:
  grid: [2, 2]
  include_centre: true
  forces: {min: 0.0, max: 75.0, count: 6}
support_surface:
  point: [0.50, 0.35, 1.00]
  normal: [-1.0, 0.0, 0.0]
support_region:
  centre: [0.50, 0.30, 1.05]
  size: [0.20, 0.20]
friction:
  ground: 0.8
  support_hand: 0.5
feet:
  rectangle_x: [-0.09, 0.09]
  rectangle_y: [-0.145, 0.145]
  nominal_position: [0.0, 0.0]
  position_bounds_x: [-0.15, 0.25]   # >= -0.15: the approach (bow) reaches the support point with the CoM over the feet and the waist below 0.4 of its limit
  position_bounds_y: [-0.30, 0.30]
