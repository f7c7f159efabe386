name: graph_cut
k: 0.05
eps: 0.02
neighbourhood: 6
max_sweeps: 5
use_unobserved: true
merged_radius: 0.0
graph: pairs
kernels: numba          # numba: compiled data term, neighbour graph and energy (plugins/segmentation/kernels.py) | numpy: the reference
temporal_weight: auto   # auto: 0.5 on rigs of <= 6 cameras, else 0 | number >= 0: weight of the previous frame's labels in the data term
sole_owner: auto       # true: a hull component whose observed blobs are all one person's goes to that person (blob_term.sole_owner_term); auto: on rigs of 6+ cameras (fewer leave ghost components)
