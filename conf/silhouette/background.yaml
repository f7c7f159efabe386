name: background
method: auto              # plate (given) | estimate (from the take) | online (plates from past frames, no look-ahead) | mog2 | knn | median; auto: plate, else estimate, else mog2 (live)
learn_frames: 30
learning_rate: 0.0
history: 100
var_threshold: 16.0
knn_dist2: 400.0
median_window: 15
chroma_threshold: 8.0
brightness_threshold: 12.0
shadow_min: 0.4
bright_max: 1.2
blur_px: 0
open_px: 1
close_px: 2
fill_holes_area: 400
min_area: 150
area_fraction: 0.0004     # min_area is at least this share of the image
hole_fraction: 0.001      # fill_holes_area is at least this share of the image
volume_fraction: 0.5      # keep regions with at least this share of pixels looking into the capture volume (0 = off)
plate_samples: 24         # frames spread over the take to estimate plates from
plate_work_size: 320      # long side of the estimate's statistics image, pixels
noise_sigmas: 3.0         # thresholds >= this many times the estimated noise (estimated plates)
normalise_gain: true      # divide out each frame's global gain against the plate (flicker, auto exposure)
hull_passes: 1             # estimated plates: refine with the other views (plates -> hull -> plates), 0 = off
hull_min_views: 6         # ... only with at least this many cameras
dim_max: 0.8              # darker than this share of the plate (same chroma) is a person, unless the plate's texture shows through (a shadow); 0 = off
shadow_ncc: 0.6           # least texture correlation of a shadow with the plate
texture_sigmas: 2.0       # with the hull refinement: a guessed plate may differ from the samples by this many local colour spreads more (tiled floors)
static_objects: true      # with the hull refinement: remove from the plates what stood still in the capture volume all the take
floor_consistency: true   # ... found also where the other views agree on the floor behind a plate pixel and it does not (no rare colour needed)
still_columns: true       # with static_objects: a still object on the floor ending below 1.2 m (a still person's legs) is extended to a 1.9 m column whose plate is guessed again
head_caps: true           # with static_objects: the space up to 0.3 m above a still person (top 1.0-1.9 m) is tested for a head the plates hold
floor_transfer: true      # with the hull refinement: fill guessed floor from the other views through the floor plane
floor_one_view: true      # ... also where one other view alone sees that floor (false: two must agree)
online_every: 10          # online: a sample every this many frames (spacing doubles when plate_samples are full)
online_min_samples: 4     # online: samples before the first plate estimate (MOG2 until then)
kernels: numba            # numba: compiled plate test and clean-up | numpy: the reference code; the same masks
