name: temporal
k: 0.05
eps: 0.02
neighbourhood: 6
max_sweeps: 5
graph: pairs
init:
  name: graph_cut
