name: nearest_blob
eps: 0.02
use_unobserved: true
