# Skin/shoe colour thresholds (OpenCV HSV: H 0..180) + multi-view fusion + identities.
# Detection, fusion and identity parameters: _colour.yaml.
defaults:
  - _colour
  - _self_

name: skin_color
color_space: hsv
skin_lower: [5, 60, 50]
skin_upper: [22, 165, 255]
shoe_lower: [50, 110, 40]
shoe_upper: [80, 255, 255]
