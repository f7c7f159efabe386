# switches the blobs stage off: the pipeline stops before it
name: none
