# Colour model learned from examples (HS histograms). examples: [{image, mask, kind}];
# samples: {kind: [[R,G,B], ...]} (null = the studio palette); see the module docstring.
# Detection, fusion and identity parameters: _colour.yaml.
defaults:
  - _colour
  - _self_

name: example_based
examples: []
samples: null
negative_samples: null
hist_bins: [30, 32]
smooth: 1.0
threshold: 0.5
other_weight: 1.0
min_value: 40
