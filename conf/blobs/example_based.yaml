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
# Colour classes learned from the take (plugins/blobs/learn_colours.py): null = the
# samples / examples above; auto = learn at sequence start from the first frames where the
# people stand apart; or the path of a file written by `mvmocap colours TAKE --out FILE`.
model: null
learn:
  frames: 3            # frames (people apart) to learn from
  stride: 2            # frames 0, stride, 2*stride, ... are looked at
  search: 60           # no further than this many frames into the take
  threshold: 0.5       # minimum posterior of a class colour bin
  other_weight: 8.0    # uniform "any other colour" density, in units of the class's pixels
  resolution: 64       # voxels per axis of the learning hull
skin_geometry: null    # faces/hands/shoes told apart by size and position (null: where the model needs it)
part_size: 0.16        # largest face/hand blob side, fraction of the person's height in the view
face_band: 0.1         # face kept from a larger skin blob at the top of a person, fraction of height
foot_height: 0.25      # with skin_geometry: a skin blob below this share of its person's height is a foot (bare feet); 0 = off
