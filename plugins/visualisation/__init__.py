"""Drawing of results for commands and figures (images, point clouds); no stage plugins."""
