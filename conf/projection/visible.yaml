# Occlusion-aware masks: each silhouette pixel to the person whose voxel its ray meets first,
# then the boundary between two people in a view refined by a colour graph cut.
name: visible
inset: 0.4           # voxel faces cast this share of a voxel inside the voxel (a full cube overstates the hull)
fill_px: 8.0         # a pixel whose ray misses the voxels takes the nearest hit's person up to this far
refine: true         # colour graph cut along the boundary between two people in a view
band_px: 20          # pixels on either side of that boundary the cut may relabel
colour_weight: 1.0   # colour term (negative log-likelihood of each person's histogram in the view)
prior_weight: 1.0    # cost of a label other than the ray's
smooth: 4.0          # contrast-sensitive Potts weight between 4-neighbours
bins: 16             # colour histogram bins per RGB channel
kernels: numba       # numba = compiled ray cast and pixel steps; numpy = the numpy / Open3D reference
threads: 2           # views processed side by side by the numba path (its kernels release the GIL)
