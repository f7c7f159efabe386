name: temporal
k: 0.05
eps: 0.02
neighbourhood: 6
max_sweeps: 5
graph: pairs
kernels: numba          # numba: compiled data term, neighbour graph and energy (plugins/segmentation/kernels.py) | numpy: the reference
init:
  name: graph_cut
