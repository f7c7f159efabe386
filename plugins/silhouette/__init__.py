"""Silhouette plugins: foreground masks per view."""
