"""Dataset plugins: the synthetic studio and on-disk folders."""
