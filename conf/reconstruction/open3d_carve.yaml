name: open3d_carve
resolution: 64
bounds: null
outside: reject
