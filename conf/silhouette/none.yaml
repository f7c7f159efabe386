# switches the silhouette stage off: the pipeline stops before it
name: none
