name: connected_components
connectivity: 26
eps: 0.02
use_unobserved: true
