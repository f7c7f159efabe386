"""Built-in mvmocap plugins: one module per algorithm, grouped by stage."""
