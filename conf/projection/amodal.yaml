# Each person's full projection clipped to the silhouette; overlapping where people occlude.
name: amodal
